"""Sweep of the contact guard's settings (``core/contact_guard.py``: how deep a hand may rest in
the body, REST, and how much deeper than q^γ the shape correction may take a hand or forearm
beyond that, STEP) on a cached split, through the benchmark's runner: R²ET without the guard,
then with each setting, on the same windows and pairs as ``bench --split``.

    .venv/bin/python perf/guard_tolerance.py --split train --settings 0.02:0.005,0.03:0.005 [--weights models/r2et_cpu.pt]

Prints one row per variant (penetration %, contact cm, kept %, semantic ×1000) and writes
``--out``/results.json. Needs the dataset cache (``python -m r2et_blender dataset``).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import _env  # Blender user folder, cache, sys.path (perf/_env.py)
ROOT = _env.ROOT


def main() -> int:
    import torch

    from r2et_blender.evaluation import cli, runner
    from r2et_blender.core import methods
    from r2et_blender.dataset import bandai

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", choices=("train", "val"), default="train")
    ap.add_argument("--settings", default="0.02:0.005,0.03:0.005", help="REST:STEP pairs in metres, comma-separated")
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.weights is not None:
        methods.set_backend("auto", args.weights)
    motions = cli.load_cached_motions(bandai.default_cache(), args.split)
    characters = cli.load_file_characters(cli.bundled_characters(args.split))
    variants = {"r2et_no_guard": methods.get_method("r2et_no_guard")}
    for item in args.settings.split(","):
        rest, _, step = item.partition(":")
        m = methods.get_method("r2et")
        m.guard_rest, m.guard_tolerance = (float(rest), 0.0), float(step)
        variants[f"r2et_rest_{float(rest) * 100:g}_step_{float(step) * 100:g}cm"] = m
    results = runner.evaluate(motions, characters, list(variants), extra_methods=variants, progress=False,
                              trace=False, **{k: v for k, v in cli.VAL_PROTOCOL.items()})
    print(f"split {args.split}: {results['windows']} windows × {results['pairs_per_window']} pairs")
    print(f"{'variant':22s} {'pen %':>6s} {'contact cm':>10s} {'kept %':>6s} {'sem':>6s}")
    for name in variants:
        row = results["methods"][name]["all"]
        print(f"{name:22s} {row['penetration_pct']:6.2f} {row['contact_cm']:10.2f} {row['contact_kept_pct']:6.0f} "
              f"{row['semantic_x1000']:6.3f}")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "results.json").write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
