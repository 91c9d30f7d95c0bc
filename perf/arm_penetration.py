"""Left/right arm penetration of one validation window, performed by one character and retargeted
onto each other character of the validation cast: Copy, R²ET w/oGW (q^γ), R²ET without the
contact guard and R²ET, through the benchmark's own measures (``core.metrics``).

    .venv/bin/python perf/arm_penetration.py --window dataset-1_bye_old_001@0 --source stocky_man [--arm left_arm]

Prints one row per target: the share (%) of the arm's vertices inside the posed torso and head,
every 4th frame, per method. Needs the dataset cache (``python -m r2et_blender dataset``).
"""
from __future__ import annotations

import argparse
import sys

import _env  # Blender user folder, cache, sys.path (perf/_env.py)
ROOT = _env.ROOT

METHODS = ("copy", "r2et_wo_gw", "r2et_no_guard", "r2et")


def main() -> int:
    import numpy as np
    import torch

    from r2et_blender.evaluation import cli, runner
    from r2et_blender.core import metrics, methods
    from r2et_blender.core.types import Motion
    from r2et_blender.dataset import bandai

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--window", default="dataset-1_bye_old_001@0", help="validation window name (clip@start)")
    ap.add_argument("--source", default="stocky_man")
    ap.add_argument("--arm", default="left_arm", choices=("left_arm", "right_arm"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    wins = {w.name if "@" in w.name else f"{w.name}@0": w
            for bm in cli.load_cached_motions(bandai.default_cache(), "val") for w in runner.windows_of(bm.motion)}
    if args.window not in wins:
        print(f"error: no validation window '{args.window}'", file=sys.stderr)
        return 1
    win = wins[args.window]
    chars = {c.name: c for c in cli.load_file_characters(cli.bundled_characters("val"))}
    a = chars[args.source]
    perf = methods.get_method("copy").retarget(win, a.character)
    motion = Motion(name=win.name, rotations=perf.rotations, root_positions=perf.root_positions, fps=win.fps,
                    offsets=a.character.offsets, source=a.character)
    frames = np.arange(0, win.num_frames, 4)
    print(f"{args.window} performed by {args.source}: {args.arm} vertices inside the body, %")
    print(f"{'target':16s}" + "".join(f"{m:>15s}" for m in METHODS))
    for name, b in chars.items():
        if name == args.source:
            continue
        row = []
        for m in METHODS:
            res = methods.get_method(m).retarget(motion, b.character)
            posed, _ = metrics.pose_mesh(b.geo, res.rotations, res.root_positions, b.character.offsets)
            mesh = metrics.mesh_measures(b.geo, posed, frames)
            row.append(100.0 * float(mesh.inside[args.arm].sum()) / (mesh.counted[args.arm] * len(frames)))
        print(f"{name:16s}" + "".join(f"{v:15.1f}" for v in row))
    return 0


if __name__ == "__main__":
    sys.exit(main())
