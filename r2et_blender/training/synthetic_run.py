"""A small training run on synthetic data (:mod:`.synthetic`: ellipsoid characters, random smooth
motions) with tiny networks: the check that one process and ``torchrun`` workers train alike.

  python -m r2et_blender.training.synthetic_run --out DIR [--steps 20] [--batch 8] [--stage 1|2|both]
  torchrun --nproc-per-node 2 -m r2et_blender.training.synthetic_run --out DIR ...

Writes the trainer's usual run folder (``losses.csv`` per step, checkpoints, ``final.pt``; no
``curves.png``).
Dropout and the random gate replacement are off, so that N workers and one process differ only
by the order of float sums and, in stage 1, the discriminator's batch-norm statistics (computed
per worker on its share of the batch).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

TINY_MODEL = dict(q_token=8, q_width=16, q_heads=2, q_mlp=16, skel_token=8, skel_width=8, skel_heads=2, skel_mlp=8,
                  decoder_hidden=[16], shape_hidden=[16], gate_hidden=[16], dropout=0.0, shape_dropout=0.0,
                  gate_ones_prob=0.0)
"""Networks small enough for a test (a few milliseconds per step); no dropout and no random gate
replacement, whose random draws differ between one batch and its shards."""
WINDOW = 32


def tiny_config(steps: int, batch: int, epochs: int = 1, seed: int = 0):
    """A :class:`.config.TrainConfig` of ``epochs`` × ``steps`` steps of ``batch`` windows per stage."""
    from .config import StageConfig, TrainConfig

    return TrainConfig(preset="tiny", model=dict(TINY_MODEL), stage1=StageConfig(epochs, steps, batch, 1e-3, 0),
                       stage2=StageConfig(epochs, steps, batch, 1e-3, 0), window=WINDOW, threads=1,
                       vertex_samples=16, seed=seed)


def synthetic_data():
    """(motions, characters): six synthetic clips and three characters of different build."""
    from . import synthetic
    from .data import TrainCharacter

    chars = [synthetic.synthetic_character("slim", scale=1.0, width=0.9, limb_radius=0.035),
             synthetic.synthetic_character("broad", scale=1.1, width=1.4, limb_radius=0.05),
             synthetic.synthetic_character("short", scale=0.85, width=1.1, cross_leg_weight=0.2)]
    motions = synthetic.synthetic_motions(num_clips=6, frames=64, window=WINDOW, seed=1)
    return motions, [TrainCharacter(c) for c in chars]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m r2et_blender.training.synthetic_run", description=__doc__)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--steps", type=int, default=20, help="steps per epoch (default 20)")
    ap.add_argument("--epochs", type=int, default=1, help="epochs per stage (default 1)")
    ap.add_argument("--batch", type=int, default=8, help="global batch size (default 8)")
    ap.add_argument("--stage", choices=("1", "2", "both"), default="1")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--resume", action="store_true")
    args = ap.parse_args(argv)
    import torch

    from .distributed import from_environment
    from .trainer import Trainer

    torch.set_num_threads(1)
    workers = from_environment()
    motions, chars = synthetic_data()
    stages = {"1": (1,), "2": (2,), "both": (1, 2)}[args.stage]
    trainer = Trainer(tiny_config(args.steps, args.batch, args.epochs, args.seed), args.out, motions, chars, progress=False,
                      workers=workers)
    trainer.plot = lambda: None  # no curves.png: drawing it costs seconds per epoch, more than the steps
    try:
        trainer.run(stages, resume=args.resume)
    finally:
        workers.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
