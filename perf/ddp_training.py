"""``train`` under torchrun, 2 CPU workers (gloo) against 1 process: loss curves on the tiny
synthetic run (:mod:`r2et_blender.training.synthetic_run`) for the same global batch.

  python perf/ddp_training.py [--steps 150] [--batch 8] [--stage both] [--every 25]

Three runs: one process with seed 0, one process with seed 1 (the noise: what another seed
changes), two torchrun workers with seed 0. Prints the mean loss of every ``--every`` steps for
each, the largest gap between the 2-worker and the 1-process curve, the largest gap between the two
seeds, and each run's wall time (process starts included) with the machine's load average.
"""
from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run(out: Path, workers: int, seed: int, args) -> float:
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={workers}"] \
        if workers > 1 else [sys.executable]
    cmd += ["-m", "r2et_blender.training.synthetic_run", "--out", str(out), "--steps", str(args.steps),
            "--batch", str(args.batch), "--stage", args.stage, "--seed", str(seed)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=dict(os.environ, OMP_NUM_THREADS="1"), capture_output=True, text=True)
    if proc.returncode != 0:
        sys.exit(f"failed: {' '.join(cmd)}\n{proc.stderr[-2000:]}")
    return time.perf_counter() - t0


def curve(out: Path, every: int) -> list[float]:
    with open(out / "losses.csv", newline="") as fh:
        total = [float(r["total"]) for r in csv.DictReader(fh)]
    return [sum(total[i:i + every]) / len(total[i:i + every]) for i in range(0, len(total), every)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=150, help="steps per stage")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--stage", choices=("1", "2", "both"), default="both")
    ap.add_argument("--every", type=int, default=25, help="steps per point of the printed curves")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="r2et_ddp_bench_"))
    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; stage {args.stage}, {args.steps} steps "
          f"per stage, global batch {args.batch}")
    runs = {"1 process, seed 0": (1, 0), "1 process, seed 1": (1, 1), "2 workers, seed 0": (2, 0)}
    curves, walls = {}, {}
    for name, (n, seed) in runs.items():
        out = work / name.replace(" ", "_").replace(",", "")
        walls[name] = run(out, n, seed, args)
        curves[name] = curve(out, args.every)
    print(f"mean loss per {args.every} steps:")
    for name, c in curves.items():
        print(f"  {name}: {' '.join(f'{v:.3f}' for v in c)}   ({walls[name]:.0f} s wall)")
    ref = curves["1 process, seed 0"]
    gap = max(abs(a - b) for a, b in zip(curves["2 workers, seed 0"], ref))
    noise = max(abs(a - b) for a, b in zip(curves["1 process, seed 1"], ref))
    print(f"largest gap, 2 workers vs 1 process: {gap:.4f}; seed 1 vs seed 0 (the noise): {noise:.4f}; "
          f"load average {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
