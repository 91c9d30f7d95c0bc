"""``r2et library`` on 1 and 2 dask workers against the single-process batch (``r2et retarget``).

  python perf/library_scaling.py [--clips 6] [--characters 2] [--frames 150] [--method auto]
                                       [--workers 1 2] [--keep DIR]

A library of ``--clips`` Bandai Namco clips (from ../shared, extracted into a temporary folder,
cut to ``--frames`` frames) × ``--characters`` bundled characters, written as BVH. Prints the wall
time of each run (the library's include starting the LocalCluster and bpy in each worker), the
speed-up of each worker count over one worker, whether every library output equals the
single-process batch's byte for byte, the median per-task seconds (the tasks' own, from
``results.csv``), the machine's load average, and the cost of 10,000 clips × 50 characters on N
workers from that per-task time (tasks × per-task seconds / N; the character preparations, at
most one per worker and character, and the cluster's start are left out: minutes, not hours).
"""
from __future__ import annotations

import argparse
import csv
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("R2ET_SHARED", REPO.parent / "shared"))
ARCHIVE = SHARED / "data" / "motions" / "bandai-namco" / "dataset-1-subset.tar.xz"
CHARACTERS = REPO / "assets" / "characters"


def extract_clips(folder: Path, count: int, frames: int) -> list[Path]:
    """The first ``count`` clips of the archive (by name), each cut to ``frames`` frames."""
    out = []
    with tarfile.open(ARCHIVE, "r:xz") as tar:
        members = sorted((m for m in tar if m.name.endswith(".bvh")), key=lambda m: m.name)[:count]
        for m in members:
            text = tar.extractfile(m).read().decode()
            head, motion = text.split("MOTION", 1)
            lines = motion.strip().splitlines()
            body = [ln for ln in lines[2:] if ln.strip()][:frames]
            path = folder / Path(m.name).name
            path.write_text(head + f"MOTION\nFrames: {len(body)}\n{lines[1]}\n" + "\n".join(body) + "\n")
            out.append(path)
    return out


def cli(*args) -> float:
    """Run ``python -m r2et_blender ARGS`` (quiet); returns its wall time in seconds."""
    env = dict(os.environ, OMP_NUM_THREADS="1", BLENDER_USER_RESOURCES=tempfile.mkdtemp(),
               XDG_CACHE_HOME=tempfile.mkdtemp())
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "r2et_blender", *map(str, args)], env=env,
                          capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"failed: r2et {' '.join(map(str, args))}\n{proc.stderr[-2000:]}")
    return dt


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=int, default=6)
    ap.add_argument("--characters", type=int, default=2)
    ap.add_argument("--frames", type=int, default=150, help="frames kept of each clip (30 fps)")
    ap.add_argument("--method", default="auto")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--keep", type=Path, help="work in this folder and keep it (default: a temporary one)")
    args = ap.parse_args()
    work = args.keep or Path(tempfile.mkdtemp(prefix="r2et_library_bench_"))
    (work / "clips").mkdir(parents=True, exist_ok=True)
    clips = extract_clips(work / "clips", args.clips, args.frames)
    chars = sorted(CHARACTERS.glob("*.glb"))[:args.characters]
    tasks = len(clips) * len(chars)
    print(f"library: {len(clips)} clips of {args.frames} frames × {len(chars)} characters = {tasks} tasks, "
          f"method {args.method}, BVH outputs; {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")
    single = work / "single"
    t_single = sum(cli("retarget", "-s", *clips, "-t", c, "-o", single / ("{source}__" + c.stem + ".bvh"),
                       "-m", args.method, "-q") for c in chars)
    print(f"single-process batch (r2et retarget, one run per character): {t_single:.1f} s")
    walls, per_task = {}, {}
    for n in args.workers:
        out = work / f"library_{n}"
        walls[n] = cli("library", "--motions", work / "clips", "--characters", *chars, "--out", out,
                       "--workers", n, "--format", "bvh", "-m", args.method, "--no-resume", "-q")
        with open(out / "results.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
        per_task[n] = statistics.median(float(r["seconds"]) for r in rows)
        same = all((out / r["output"]).read_bytes() ==
                   (single / f"{Path(r['clip']).stem}__{Path(r['character']).stem}.bvh").read_bytes() for r in rows)
        print(f"library, {n} worker(s): {walls[n]:.1f} s wall, median task {per_task[n]:.2f} s, "
              f"outputs equal to the single-process batch: {same}; load average {os.getloadavg()[0]:.1f}")
    base = min(args.workers)
    for n in args.workers:
        if n != base:
            print(f"speed-up {n} workers over {base}: {walls[base] / walls[n]:.2f}×")
    t = per_task[base]
    print(f"estimate for 10,000 clips × 50 characters at {t:.2f} s per task (the {base}-worker median; "
          f"clips of {args.frames} frames):")
    for n in (1, 16, 64, 256):
        hours = (500_000 * t / n) / 3600
        print(f"  {n:4d} workers: {hours:8.1f} h")
    if args.keep is None:
        print(f"(work folder {work} left for inspection; remove it when done)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
