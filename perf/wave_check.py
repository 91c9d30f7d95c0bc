"""The do-no-harm case of the README: a real Bandai Namco wave read from its BVH onto the bundled
average-build man, Copy against R²ET with and without the checks: how far each hand's height
moves from Copy's (cm) and how far the spine, neck and head turn from Copy's directions (°).

    .venv/bin/python perf/wave_check.py [CLIP.bvh] [--methods r2et,r2et_no_checks]

Default clip: dataset-1_bye_feminine_001.bvh from the dataset cache (python -m r2et_blender
dataset unpacks it) or ../shared's archive. Runs through the one data path (evaluation.cli loaders).
"""
from __future__ import annotations

import argparse
import sys
import tarfile
import tempfile
from pathlib import Path

import numpy as np

import _env  # Blender user folder, cache, sys.path (perf/_env.py)

REPO = _env.ROOT
CLIP = "dataset-1_bye_feminine_001.bvh"


def _clip(path: str | None) -> Path:
    if path:
        return Path(path)
    cached = REPO / ".cache" / "bandai" / "dataset-1-subset" / CLIP
    if cached.is_file():
        return cached
    archive = REPO.parent / "shared" / "data" / "motions" / "bandai-namco" / "dataset-1-subset.tar.xz"
    out = Path(tempfile.mkdtemp()) / CLIP
    with tarfile.open(archive, "r:xz") as tar:
        member = next(m for m in tar if m.name.endswith("/" + CLIP) or m.name == CLIP)
        out.write_bytes(tar.extractfile(member).read())
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("clip", nargs="?")
    ap.add_argument("--target", type=Path, default=REPO / "assets" / "characters" / "average_man.glb")
    ap.add_argument("--methods", default="r2et,r2et_no_checks")
    args = ap.parse_args(argv)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    from r2et_blender.evaluation import cli
    from r2et_blender.core import kinematics, skeleton
    from r2et_blender.core.harm_metrics import torso_change_deg
    from r2et_blender.core.methods import get_method

    motion = cli.load_file_motions([_clip(args.clip)])[0].motion
    character = cli.load_file_characters([args.target])[0].character
    hands = [skeleton.JOINT_INDEX["LeftHand"], skeleton.JOINT_INDEX["RightHand"]]

    def heights(result):
        pos = kinematics.forward_kinematics(result.rotations, character.offsets, root_position=result.root_positions)[1]
        return pos[:, hands, 1]

    copy = get_method("copy").retarget(motion, character)
    h_copy = heights(copy)
    print(f"{motion.name} onto {character.name}: {motion.num_frames} frames; Copy's highest hand "
          f"{h_copy.max():.2f} m")
    for name in args.methods.split(","):
        res = get_method(name).retarget(motion, character)
        d = np.abs(heights(res) - h_copy) * 100.0
        torso = torso_change_deg(res.rotations, copy.rotations)
        print(f"{name:15s} hand height vs Copy: left max {d[:, 0].max():.1f} cm (mean {d[:, 0].mean():.1f}), "
              f"right max {d[:, 1].max():.1f} cm (mean {d[:, 1].mean():.1f}); spine/neck/head vs Copy "
              f"median {np.median(torso):.1f}°, max {torso.max():.1f}°")
    return 0


if __name__ == "__main__":
    sys.exit(main())
