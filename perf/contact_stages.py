"""Diagnostic: where along R²ET's inference the performer's body contacts are kept or lost, on
the contact-rich clips of issue #15 (``evaluation/contact_set.py``) for one performer → target
pair of validation characters.

    .venv/bin/python perf/contact_stages.py [--performer overweight_man] [--target thin_woman]
                                            [--method r2et]

For every clip window the performer plays on its own body (as the contact benchmark does), the
method retargets it once; the stages' outputs are recorded on the way (the contact guard's, the
contact step's, the push-out's and the clap hold's rotations, the last call of each) and each
is measured like the benchmark's self-contact measures (``evaluation/self_contact.py``):
``hand_torso`` kept (share of the performer's hand-on-torso frames where the target's hand is
within 2 cm of its body hulls) with its median location error, and ``forearm_torso`` kept.
Rows: Copy, q^γ (the skeleton-aware pose, as returned), each stage in the inference's order
with the push-out (the guard of the shape correction, the contact step, the push-out, the hold;
without the push-out the step comes before the guard; without a shape guard the guard row is the
skeleton check's, on q^γ), and the final blend by the gate and the
strength (``--method`` decides which stages run). Prints one table (a stage that ran on some windows only, e.g. the
clap hold, counts those windows' frames); nothing is written.
"""
from __future__ import annotations

import argparse

import numpy as np

import _env  # noqa: F401  (Blender user folder, cache, sys.path: perf/_env.py)

from r2et_blender.core import contact_guard, contact_step, push_out  # noqa: E402
from r2et_blender.core import methods as methods_mod  # noqa: E402
from r2et_blender.core import self_contacts as SC  # noqa: E402
from r2et_blender.core.types import Motion  # noqa: E402
from r2et_blender.dataset import bandai  # noqa: E402
from r2et_blender.evaluation import cli, contact_set, runner  # noqa: E402
from r2et_blender.evaluation import self_contact as measures  # noqa: E402
from r2et_blender.r2et import inference  # noqa: E402

STAGES = (("guard", contact_guard, "guard_shape"), ("contact step", contact_step, "contact_step"),
          ("push-out", push_out, "push_out"), ("clap hold", push_out, "hold_together"))
"""(row name, module, function) of the recorded stages: each function's first output (its
rotations) is kept, last call of a run (the guard runs twice: in the skeleton check and on the
shape correction)."""


def recording(store: dict, name: str, fn):
    """``fn`` wrapped so that each call stores its first output (its rotations) in ``store[name]``."""
    def wrapped(*args, **kwargs):
        out = fn(*args, **kwargs)
        store[name] = np.array(out[0] if isinstance(out, tuple) else out)
        return out

    return wrapped


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--performer", default="overweight_man")
    ap.add_argument("--target", default="thin_woman")
    ap.add_argument("--method", default="r2et")
    args = ap.parse_args()
    runner.register_tool_methods()
    files = {p.stem: p for p in cli.bundled_characters("val")}
    chars = {c.name: c for c in cli.load_file_characters([files[args.performer], files[args.target]])}
    a, b = chars[args.performer], chars[args.target]
    copy, method = methods_mod.get_method("copy"), methods_mod.get_method(args.method)
    geo_a, geo_b = inference.contact_geometry(a.character), inference.contact_geometry(b.character)
    seen: dict[str, np.ndarray] = {}
    originals = [(module, fn, getattr(module, fn)) for _, module, fn in STAGES]
    for (name, module, fn), (_, _, orig) in zip(STAGES, originals):
        setattr(module, fn, recording(seen, name, orig))
    rows: dict[str, dict[str, list]] = {}
    try:
        for clip in contact_set.contact_clips(a.character, bandai.default_cache()):
            for win in runner.windows_of(clip):
                played = copy.retarget(win, a.character)
                perf = Motion(name=win.name, rotations=played.rotations, root_positions=played.root_positions,
                              fps=win.fps, offsets=a.character.offsets, source=a.character)
                found = SC.find(geo_a, perf.rotations)
                seen.clear()
                ref = copy.retarget(perf, b.character)
                res = method.retarget(perf, b.character)
                poses = {"Copy": ref.rotations, "q^γ": res.info.get("q_sem", ref.rotations)}
                poses.update({name: seen[name] for name, _, _ in STAGES if name in seen})
                poses["final"] = res.rotations
                for name, q in poses.items():
                    m = measures.measure(geo_a, perf.rotations, geo_b, q, found)
                    row = rows.setdefault(name, {"kept": [], "error": [], "forearm": []})
                    row["kept"] += m["hand_torso"]["kept"]
                    row["error"] += m["hand_torso"]["error_cm"]
                    row["forearm"] += m["forearm_torso"]["kept"]
    finally:
        for module, fn, orig in originals:
            setattr(module, fn, orig)
    print(f"{args.performer} → {args.target}, method {args.method}: the performer's hand-on-torso frames as each"
          " stage leaves them")
    print(f"{'stage':14s} {'hand_torso kept %':>18s} {'median error cm':>16s} {'forearm_torso kept %':>21s} {'frames':>7s}")
    for name in ("Copy", "q^γ", *(n for n, _, _ in STAGES), "final"):
        if name not in rows:
            continue
        row = rows[name]
        kept = 100.0 * np.mean(row["kept"]) if row["kept"] else float("nan")
        err = float(np.median(row["error"])) if row["error"] else float("nan")
        fore = 100.0 * np.mean(row["forearm"]) if row["forearm"] else float("nan")
        print(f"{name:14s} {kept:18.1f} {err:16.1f} {fore:21.1f} {len(row['kept']):7d}")


if __name__ == "__main__":
    main()
