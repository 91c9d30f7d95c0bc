"""Benchmark: write 1,000 frames × 22 bones as keys through the key writer (bulk foreach_set).

Run: .venv/bin/python perf/key_writing.py [--frames 1000] [--repeat 5]
Prints the best and median wall time of ``key_writer.write_result`` on a synthetic
Mixamo-named character (fingers included, so the rig has more than 22 bones; the 22 mapped
bones get one key per frame per channel, the others one rest key).
"""
from __future__ import annotations

import argparse
import statistics
import time

import _env  # noqa: F401  (Blender user folder, cache, sys.path: perf/_env.py)

import bpy  # noqa: E402
import numpy as np  # noqa: E402

from r2et_blender.blender import key_writer, scene_reader  # noqa: E402
from r2et_blender.core import quaternion as Q  # noqa: E402
from r2et_blender.core.types import RetargetResult  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    import rigs

    bpy.ops.wm.read_homefile(use_empty=True)
    arm, _ = rigs.build_character("mixamo", "T", with_mesh=False)
    rig = scene_reader.read_rig(arm)
    rng = np.random.default_rng(0)
    t = args.frames
    rot = Q.normalize(Q.identity((t, 22)) + 0.2 * rng.normal(size=(t, 22, 4)))
    root = np.cumsum(0.01 * rng.normal(size=(t, 3)), axis=0) + rig.tpose_offsets[0]
    result = RetargetResult("bench", rot, root, fps=30.0)
    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        rep = key_writer.write_result(arm, rig, result, action_name="bench")
        times.append(time.perf_counter() - t0)
    print(f"key writing: {t} frames, {rep.bones_keyed} animated bones of {len(rig.bone_names)}, {rep.keys} keys")
    print(f"  best {min(times)*1000:.1f} ms, median {statistics.median(times)*1000:.1f} ms over {args.repeat} runs")


if __name__ == "__main__":
    main()
