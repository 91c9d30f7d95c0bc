"""Benchmark: how well Copy reproduces the source's world bone directions.

Run: .venv/bin/python perf/copy_accuracy.py [CLIP.bvh ...]
Without arguments it unpacks the two clips of tests/test_copy_bandai.py from
../shared/data/motions/bandai-namco/dataset-1-subset.tar.xz into a temporary folder. For each clip
and each test character (Mixamo T-pose, Unreal A-pose in cm, Rigify A-pose Y-up) it prints the
largest per-segment median and 95th-percentile angle error (degrees) over all frames.
"""
from __future__ import annotations

import sys
import tarfile
import tempfile
from pathlib import Path

import _env  # Blender user folder, cache, sys.path (perf/_env.py)
ROOT = _env.ROOT

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import rigs  # noqa: E402
import test_copy_bandai as T  # noqa: E402
from r2et_blender.blender import file_io, pipeline  # noqa: E402


def _clips(args: list[str]) -> list[Path]:
    if args:
        return [Path(a) for a in args]
    tmp = Path(tempfile.mkdtemp())
    archive = ROOT.parent / "shared/data/motions/bandai-namco/dataset-1-subset.tar.xz"
    with tarfile.open(archive, "r:xz") as tar:
        for m in tar:
            if m.name.rsplit("/", 1)[-1] in T.CLIPS:
                (tmp / m.name.rsplit("/", 1)[-1]).write_bytes(tar.extractfile(m).read())
    return sorted(tmp.glob("*.bvh"))


def main() -> None:
    for clip in _clips(sys.argv[1:]):
        for target in T.TARGETS:
            bpy.ops.wm.read_homefile(use_empty=True)
            src = file_io.pick_armature(file_io.import_file(clip), role="source")
            tgt, _ = rigs.build_character(location=(1.5, 0.0, 0.0), **target)
            report = pipeline.retarget_objects(src, tgt)
            frames = np.arange(1, report.frames + 1)
            a = T._segment_directions(src, frames)
            b = T._segment_directions(tgt, frames)
            err = np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))
            print(f"{clip.stem:32s} {target['convention']:7s} rest {target['rest']}: "
                  f"max median {np.median(err, 0).max():.3f}°, max p95 {np.percentile(err, 95, 0).max():.3f}° "
                  f"({report.frames} frames, {len(T.SEGMENTS)} segments)")


if __name__ == "__main__":
    main()
