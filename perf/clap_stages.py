"""Diagnostic: where along R²ET's inference the performer's claps (hands touching each other) are
kept or lost, on the validation split's windows of some action groups.

    .venv/bin/python perf/clap_stages.py [--groups bow,byebye] [--all-windows] [--method r2et]

The windows and pairs are the validation benchmark's (``bench --split val``: its evenly spread
windows, six pairs per window cycling through the validation cast's ordered pairs); with
``--all-windows`` every window of those groups, each on the pairs the same cycling gives it.
For every window·pair whose performer claps (:func:`..core.self_contacts.find` on the
performer's body), the method retargets it once; the stages' outputs are recorded on the way
(the shape guard's, the contact step's, the push-out's and the clap hold's rotations, the last
call of each) and each is measured like the benchmark's ``hand_hand`` *kept*
(``evaluation/self_contact.py``: the share of the performer's clap frames where the target's
hands are within 3 cm). Rows: Copy, q^γ, each stage, the result. Prints one table; nothing is
written.
"""
from __future__ import annotations

import argparse

import numpy as np

import _env  # noqa: F401  (Blender user folder, cache, sys.path: perf/_env.py)

from r2et_blender.core import methods as methods_mod  # noqa: E402
from r2et_blender.core import self_contacts as SC  # noqa: E402
from r2et_blender.core.types import Motion  # noqa: E402
from r2et_blender.dataset import bandai  # noqa: E402
from r2et_blender.evaluation import cli, runner  # noqa: E402
from r2et_blender.evaluation import self_contact as measures  # noqa: E402
from r2et_blender.r2et import inference  # noqa: E402
from contact_stages import STAGES, recording  # noqa: E402  (the same stages, recorded the same way)

def _windows(motions, groups: set[str], all_windows: bool) -> list[tuple[int, Motion]]:
    """(index for the pair cycling, window) of the groups' windows, as the benchmark picks them."""
    wins = [(bm, w) for bm in motions for w in runner.windows_of(bm.motion)]
    if all_windows:
        return [(i, w) for i, (bm, w) in enumerate(wins) if runner.action_group(bm.name) in groups]
    pick = np.linspace(0, len(wins) - 1, cli.VAL_PROTOCOL["max_windows"]).round().astype(int)
    wins = [wins[i] for i in sorted(set(pick))]
    return [(i, w) for i, (bm, w) in enumerate(wins) if runner.action_group(bm.name) in groups]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--groups", default="bow,byebye")
    ap.add_argument("--all-windows", action="store_true")
    ap.add_argument("--method", default="r2et")
    args = ap.parse_args()
    runner.register_tool_methods()
    motions = cli.load_cached_motions(bandai.default_cache(), "val")
    chars = {c.name: c.character for c in cli.load_file_characters(cli.bundled_characters("val"))}
    names = sorted(chars)
    pairs = [(a, b) for a in names for b in names if a != b]
    per = cli.VAL_PROTOCOL["pairs_per_window"]
    copy, method = methods_mod.get_method("copy"), methods_mod.get_method(args.method)
    seen: dict[str, np.ndarray] = {}
    originals = [(module, fn, getattr(module, fn)) for _, module, fn in STAGES]
    for (name, module, fn), (_, _, orig) in zip(STAGES, originals):
        setattr(module, fn, recording(seen, name, orig))
    kept: dict[str, list] = {}
    try:
        for index, win in _windows(motions, set(args.groups.split(",")), args.all_windows):
            for k in range(per):
                a, b = pairs[(index * per + k) % len(pairs)]
                played = copy.retarget(win, chars[a])
                perf = Motion(name=win.name, rotations=played.rotations, root_positions=played.root_positions,
                              fps=win.fps, offsets=chars[a].offsets, source=chars[a])
                geo_a, geo_b = inference.contact_geometry(chars[a]), inference.contact_geometry(chars[b])
                found = SC.find(geo_a, perf.rotations)
                if not found.frames("hand_hand").all(axis=-1).any():
                    continue
                seen.clear()
                ref = copy.retarget(perf, chars[b])
                res = method.retarget(perf, chars[b])
                poses = {"Copy": ref.rotations, "q^γ": res.info.get("q_sem", ref.rotations)}
                poses.update({name: seen[name] for name, _, _ in STAGES if name in seen})
                poses["final"] = res.rotations
                for name, q in poses.items():
                    kept.setdefault(name, []).extend(
                        measures.measure(geo_a, perf.rotations, geo_b, q, found)["hand_hand"]["kept"])
    finally:
        for module, fn, orig in originals:
            setattr(module, fn, orig)
    print(f"method {args.method}, groups {args.groups}, {'every window' if args.all_windows else 'the benchmark’s windows'}:"
          " the performer's clap frames as each stage leaves them")
    print(f"{'stage':14s} {'claps kept %':>13s} {'frames':>7s}")
    for name in ("Copy", "q^γ", *(n for n, _, _ in STAGES), "final"):
        if name in kept:
            print(f"{name:14s} {100.0 * np.mean(kept[name]):13.1f} {len(kept[name]):7d}")


if __name__ == "__main__":
    main()
