"""Quick look at R²ET weights or a training checkpoint on the validation split (minutes, not the
full benchmark): Copy against the R²ET variants on a few windows.

    .venv/bin/python perf/r2et_probe.py runs/NAME/checkpoint.pt --skeleton --windows 40
    .venv/bin/python perf/r2et_probe.py runs/NAME/final.pt --windows 8 --pairs 3

``--skeleton``: semantic error and jitter of the skeleton-aware module alone (w/oGW), no meshes
(about 20 s); mean, median, 90th percentile and the share of samples better than Copy.
``--split train``: the same on the training cast and training windows (how well the networks fit).
``--no-step``: the R²ET variants without the contact step (``core/contact_step.py``).
``--motions train|val``: the windows of another split than the characters' (default: the same), to
tell unseen bodies from unseen motions, e.g. ``--split val --motions train``.
Otherwise: the benchmark's measures (penetration, contact, semantic, MSE, jitter) for Copy, full
R²ET, w/oGW and w/oW through ``bench.runner`` on ``--windows`` windows × ``--pairs`` pairs
(about 1 min for 8 × 3). Needs the dataset cache (``python -m r2et_blender dataset``).
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import _env  # Blender user folder, cache, sys.path (perf/_env.py)

REPO = _env.ROOT


def load(path: Path):
    import torch

    from r2et_blender.r2et.config import R2ETConfig
    from r2et_blender.r2et.torch_model import R2ET
    from r2et_blender.r2et.torch_networks import Normalization
    from r2et_blender.r2et.model_io import load_model

    if path.name.startswith("final") or path.parent.name == "models":
        return load_model(path)[0]
    ck = torch.load(path, weights_only=False)  # a training checkpoint (stage1.pt, checkpoint.pt)
    model = R2ET(R2ETConfig.from_dict(ck["config"]["model"]), Normalization.from_stats(ck["normalization"]))
    model.load_state_dict(ck["model"])
    print(f"checkpoint: stage {ck['stage']}, epoch {ck['epoch']}")
    return model.eval()


def skeleton_probe(model, chars, windows) -> None:
    import numpy as np

    from r2et_blender.core import kinematics, metrics
    from r2et_blender.core.methods import Copy
    from r2et_blender.core.types import Motion
    from r2et_blender.r2et.methods import R2ETMethod

    copy, wogw = Copy(), R2ETMethod(model, strength=0.0)
    pairs = [(a, b) for a in chars for b in chars if a is not b]
    sem = {"copy": [], "r2et_wo_gw": []}
    jit = []
    for wi, win in enumerate(windows):
        for k in range(4):
            a, b = pairs[(wi * 4 + k) % len(pairs)]
            perf = copy.retarget(win, a.character)
            pm = Motion(name=win.name, rotations=perf.rotations, root_positions=perf.root_positions, fps=win.fps,
                        offsets=a.character.offsets, source=a.character)
            pos_a = kinematics.forward_kinematics(pm.rotations, a.character.offsets, root_position=pm.root_positions)[1]
            out = {}
            for name, m in (("copy", copy), ("r2et_wo_gw", wogw)):
                r = m.retarget(pm, b.character)
                out[name] = kinematics.forward_kinematics(r.rotations, b.character.offsets,
                                                          root_position=r.root_positions)[1]
                sem[name].append(metrics.semantic_error(pos_a, out[name]))
            h = b.character.height
            jit.append(metrics.jitter(out["r2et_wo_gw"], h) / metrics.jitter(out["copy"], h))
    c = np.array(sem["copy"])
    for name, v in sem.items():
        v = np.array(v)
        print(f"{name:11s} sem mean {v.mean():.3f} median {np.median(v):.3f} p90 {np.percentile(v, 90):.3f} "
              f"better than Copy {np.mean(v < c):.0%}")
    print(f"r2et_wo_gw jitter ×Copy {np.mean(jit):.2f} (median {np.median(jit):.2f}); {len(c)} samples")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("weights", type=Path)
    ap.add_argument("--skeleton", action="store_true", help="skeleton-aware module only, no meshes")
    ap.add_argument("--windows", type=int, default=None, help="windows (default 40 with --skeleton, else 8)")
    ap.add_argument("--pairs", type=int, default=3, help="pairs per window for the mesh probe")
    ap.add_argument("--split", choices=("val", "train"), default="val",
                    help="val: unseen characters and motions; train: the training cast on training windows")
    ap.add_argument("--motions", choices=("val", "train"), default=None,
                    help="the motions' split (default: --split's)")
    ap.add_argument("--no-step", action="store_true",
                    help="the R²ET variants without the contact step (what the networks alone do)")
    ap.add_argument("--cache", type=Path, default=REPO / ".cache")
    args = ap.parse_args(argv)
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp())
    import numpy as np
    import torch

    torch.set_num_threads(1)
    from r2et_blender.evaluation import cli, runner
    from r2et_blender.r2et.methods import R2ETMethod

    model = load(args.weights)
    chars = cli.load_file_characters(cli.bundled_characters(args.split))
    motions = cli.load_cached_motions(args.cache, args.motions or args.split)
    if args.skeleton:
        wins = [w for bm in motions for w in runner.windows_of(bm.motion)]
        pick = np.linspace(0, len(wins) - 1, args.windows or 40).round().astype(int)
        skeleton_probe(model, chars, [wins[i] for i in pick])
        return 0
    step = not args.no_step
    extra = {"r2et": R2ETMethod(model, contact_step=step), "r2et_wo_gw": R2ETMethod(model, strength=0.0),
             "r2et_wo_w": R2ETMethod(model, joint_modes="fixed", joint_weights=1.0, contact_step=step),
             "r2et_no_checks": R2ETMethod(model, contact_step=step, checks=False)}
    r = runner.evaluate(motions, chars, ["copy", *extra], extra_methods=extra, max_windows=args.windows or 8,
                        pairs_per_window=args.pairs, frame_step=4, progress=False)
    for name, v in r["methods"].items():
        a = v["all"]
        print(f"{name:11s} pen {a['penetration_pct']:.2f} % contact {a['contact_cm']:.2f} cm kept {a['contact_kept_pct']:.0f} % "
              f"sem {a['semantic_x1000']:.3f} mse {a['mse']:.3f} jitter ×Copy {a['jitter_vs_copy']:.2f} "
              f"skate {a['foot_skate_cm_per_frame']:.3f} (Copy {a['foot_skate_copy_cm_per_frame']:.3f}) "
              f"torso {a['torso_change_median_deg'] or 0:.2f}° below floor {a['below_floor_cm']:.2f} "
              f"(Copy {a['below_floor_copy_cm']:.2f}) cm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
