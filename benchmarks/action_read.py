"""Benchmark: reading a source action's poses, three ways, on the full-retarget benchmark's source.

Run: .venv/bin/python benchmarks/action_read.py [--frames 1000] [--repeat 5]

The source (``full_retarget.build_scene``: the bundled thin_woman playing the demo motion,
``--frames`` frames, one key per frame and bone channel) is sampled at every frame by
(1) ``frame_set`` and ``foreach_get`` per frame (the scene reader's fallback,
``scene_reader.frame_set_poses``), (2) the bulk reader (``action_sampler.sample``: keyframes by
``foreach_get``, numpy interpolation and forward kinematics), and (3) Blender's own
``FCurve.evaluate`` called per curve and frame (the alternative to numpy interpolation; curves
only, no pose). Prints the best and median seconds and the largest difference of (2) from (1).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import full_retarget  # noqa: E402  (sets up the environment and sys.path)
import numpy as np  # noqa: E402
from bpy_extras import anim_utils  # noqa: E402

from r2et_blender.blender import action_sampler, scene_reader  # noqa: E402


def timed(fn, repeat: int) -> tuple[list[float], object]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return times, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    src, *_ = full_retarget.build_scene("thin_woman", "obese_man", args.frames, 0)
    bones = scene_reader.ordered_bones(src)
    frames = scene_reader.sample_frames(*scene_reader.action_range(src), 30.0, None)
    ad = src.animation_data
    curves = list(anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot).fcurves)
    keys = sum(len(fc.keyframe_points) for fc in curves)
    print(f"action read: {len(frames)} frames of '{src.name}' ({len(bones)} bones, {len(curves)} F-curves, {keys:,} keys); "
          f"{args.repeat} runs; problem for the bulk reader: {action_sampler.problem(src)}")

    def by_frame_set():
        steps = scene_reader.frame_set_poses(src, bones, frames)
        while True:
            try:
                next(steps)
            except StopIteration as done:
                return done.value

    def by_evaluate():
        return np.array([[fc.evaluate(f) for f in frames] for fc in curves])

    rows = [("frame_set per frame", *timed(by_frame_set, args.repeat)),
            ("bulk (numpy)", *timed(lambda: action_sampler.sample(src, bones, frames), args.repeat)),
            ("FCurve.evaluate (curves only)", *timed(by_evaluate, max(1, args.repeat // 2)))]
    for name, times, _ in rows:
        print(f"  {name:32s} best {min(times) * 1000:8.1f} ms, median {statistics.median(times) * 1000:8.1f} ms")
    ref, bulk = rows[0][2], rows[1][2]
    print(f"  bulk − frame_set: pose matrices ≤ {np.abs(bulk[0] - ref[0]).max():.2e}, worlds ≤ "
          f"{np.abs(bulk[1] - ref[1]).max():.2e} (armature units)")


if __name__ == "__main__":
    main()
