"""The self-contact benchmark (issue #15): the contact-rich clips of :mod:`.contact_set`, performed
by one validation character and retargeted onto another, measured by the benchmark's runner
(penetration, semantic error, the self-contact measures of :mod:`.self_contact`).

    python -m r2et_blender.evaluation.contact_bench --out runs/contact [--methods copy,r2et,r2et_no_claps,r2et_transfer]

Pairs (:data:`PAIRS`, validation characters): thin→bulky, bulky→thin, average→tall. Prints one
table per pair and one pooled over the pairs (frame-weighted means; kept shares and location
errors pooled over the frames of every pair); writes ``results.json``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from ..core import self_contacts as SC
from . import contact_set, runner

PAIRS: tuple[tuple[str, str], ...] = (("thin_woman", "obese_woman"), ("overweight_man", "thin_woman"),
                                      ("teen_boy", "stocky_man"))
DEFAULT_METHODS = "copy,r2et,r2et_no_claps,r2et_transfer"
_TYPES = (*SC.TYPES, "hand_body")


def _fmt(v, pattern="{:.1f}") -> str:
    return "–" if v is None else pattern.format(v)


def table(per_method: dict[str, dict]) -> str:
    """Markdown: per method, penetration, semantic error, and per contact type kept % / median
    location error (cm)."""
    head = ["method", "penetration %", "semantic ×1000"] + [f"{t} kept % / err cm" for t in _TYPES]
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, s in per_method.items():
        sc = s["self_contact"]
        cells = [name, _fmt(s["penetration_pct"], "{:.2f}"), _fmt(s["semantic_x1000"], "{:.2f}")]
        cells += [f"{_fmt(sc[t]['kept_pct'])} / {_fmt(sc[t]['location_error_median_cm'])} (n={sc[t]['frames']})"
                  for t in _TYPES]
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)


def pooled(runs: list[dict], method: str) -> dict:
    """Frame-weighted penetration and semantic error and the self-contact figures pooled from the
    per-pair accumulators' raw lists (kept in ``runs`` under ``_raw``)."""
    from .self_contact import ContactAcc

    stats = [r["methods"][method]["all"] for r in runs]
    frames = np.array([s["frames"] for s in stats], dtype=np.float64)
    acc = ContactAcc()
    for r in runs:
        acc.add(r["_raw"][method])
    return {"penetration_pct": float(np.average([s["penetration_pct"] for s in stats], weights=frames)),
            "semantic_x1000": float(np.average([s["semantic_x1000"] for s in stats], weights=frames)),
            "self_contact": acc.summary(), "frames": int(frames.sum())}


def main(argv=None) -> int:
    from ..dataset import bandai
    from .cli import bundled_characters, load_file_characters

    ap = argparse.ArgumentParser(prog="r2et contact bench", description=__doc__.splitlines()[0])
    ap.add_argument("--methods", default=DEFAULT_METHODS)
    ap.add_argument("--cache", type=Path, default=bandai.default_cache())
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--frame-step", type=int, default=2)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    runner.register_tool_methods()
    files = {p.stem: p for p in bundled_characters("val")}
    names = sorted({n for pair in PAIRS for n in pair})
    missing = [n for n in names if n not in files]
    if missing:
        print(f"error: validation characters not found: {', '.join(missing)}", file=sys.stderr)
        return 1
    chars = {c.name: c for c in load_file_characters([files[n] for n in names])}
    runs = []
    for a, b in PAIRS:
        clips = [runner.BenchMotion(m.name, "contact", m) for m in contact_set.contact_clips(chars[a].character, args.cache)]
        res = _evaluate(clips, [chars[a], chars[b]], methods, (a, b), args.frame_step)
        res["pair"] = [a, b]
        runs.append(res)
        print(f"\n## {a} → {b}\n\n{table({m: res['methods'][m]['all'] for m in methods})}")
    total = {m: pooled(runs, m) for m in methods}
    print(f"\n## pooled over {len(PAIRS)} pairs\n\n{table(total)}")
    args.out.mkdir(parents=True, exist_ok=True)
    for r in runs:
        r.pop("_raw")
    (args.out / "results.json").write_text(json.dumps({"pairs": runs, "pooled": total}, indent=1, default=float))
    print(f"\nwrote {args.out / 'results.json'} in {time.perf_counter() - t0:.0f} s")
    return 0


def _evaluate(clips, characters, methods, pair, frame_step) -> dict:
    """:func:`.runner.evaluate` on one pair, with each method's raw self-contact lists kept."""
    from . import self_contact

    raw = {m: self_contact.ContactAcc() for m in methods}
    original = self_contact.measure
    calls = []   # the runner measures once per (window, method), in the order of ``methods``

    def measure(*args, **kwargs):
        out = original(*args, **kwargs)
        calls.append(out)
        return out

    self_contact.measure = measure
    try:
        res = runner.evaluate(clips, characters, methods, pairs=[pair], frame_step=frame_step, progress=False,
                              trace=False)
    finally:
        self_contact.measure = original
    for i, out in enumerate(calls):
        raw[methods[i % len(methods)]].add(out)
    res["_raw"] = {m: {t: {"kept": raw[m].kept[t], "error_cm": raw[m].error_cm[t]} for t in SC.TYPES} for m in methods}
    return res


if __name__ == "__main__":
    sys.exit(main())
