"""``python -m r2et_blender train`` (or ``python -m r2et_blender.training``): train R²ET.

  train --preset cpu --out runs/NAME [--stage 1|2|both] [--resume] [--cache DIR]
        [--characters DIR] [--threads 2] [--seed 0] [--set stage1.epochs=3 ...]

The motions come from the dataset cache (``CACHE/dataset/train.npz``, built by
``python -m r2et_blender dataset``), the characters from the bundled cast whose cards say
``"split": "train"`` (their tensors and distance fields are cached under ``CACHE``).

On several workers: ``torchrun --nproc-per-node N -m r2et_blender train ...`` (the same global
batch, split over the workers; :mod:`.distributed`).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..paths import CHARACTERS_DIR as DEFAULT_CHARACTERS


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="r2et train", description="Train the R²ET networks (both stages).")
    ap.add_argument("--preset", default="cpu", help="training preset: cpu (≤ 90 min on 2 cores) or paper")
    ap.add_argument("--config", type=Path, default=None, help="a config.json to start from instead of a preset")
    ap.add_argument("--out", required=True, type=Path, help="run folder (checkpoints, logs, final.pt)")
    ap.add_argument("--stage", choices=("1", "2", "both"), default="both")
    ap.add_argument("--resume", action="store_true", help="continue the run in --out after its last epoch")
    ap.add_argument("--init", type=Path, default=None,
                    help="with --stage 2: the stage-1 checkpoint to start from (default OUT/stage1.pt)")
    ap.add_argument("--cache", type=Path, default=None, help="cache folder (default $R2ET_CACHE or .cache)")
    ap.add_argument("--characters", type=Path, default=DEFAULT_CHARACTERS, help="character folder (.glb + .json cards)")
    ap.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
    ap.add_argument("--seed", type=int, default=None, help="random seed (default: the preset's, 0)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="override a config field, e.g. stage1.epochs=2 or stage2.steps_per_epoch=50")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from ..core.errors import R2ETError

    try:
        return _run(args)
    except (R2ETError, FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: continue later with --resume (from the last completed epoch)", file=sys.stderr)
        return 130


def _run(args) -> int:
    import torch

    from ..dataset import bandai
    from .config import TrainConfig, train_preset
    from .data import load_characters, load_motion_data
    from .distributed import from_environment
    from .trainer import Trainer

    cfg = TrainConfig.load(args.config) if args.config else train_preset(args.preset)
    overrides = list(args.overrides) + [f"threads={args.threads}"]
    if args.seed is not None:
        overrides.append(f"seed={args.seed}")
    cfg = cfg.override(overrides)
    torch.set_num_threads(cfg.threads)
    cache = args.cache or bandai.default_cache()
    t0 = time.perf_counter()
    motions = load_motion_data(cache, "train", cfg.window)
    workers = from_environment()
    if not workers.is_main:
        workers.barrier()  # rank 0 fills the characters' cache first, the others read it
    chars = load_characters(args.characters, cache, "train", progress=not args.quiet and workers.is_main)
    if workers.is_main:
        workers.barrier()
        print(f"data: {len(motions.clip_lengths)} clips, {motions.num_frames} frames, {motions.num_windows} windows; "
              f"{len(chars)} training characters ({', '.join(c.name for c in chars)}) "
              f"[{time.perf_counter() - t0:.0f} s]", flush=True)
    stages = {"1": (1,), "2": (2,), "both": (1, 2)}[args.stage]
    info = {"cache": str(cache), "characters_dir": str(args.characters)}
    trainer = Trainer(cfg, args.out, motions, chars, progress=not args.quiet, data_info=info, workers=workers)
    try:
        final = trainer.run(stages, resume=args.resume, init=args.init)
    finally:
        workers.close()
    if final is None and workers.is_main:
        print("nothing to do: the requested stages are finished")
    return 0


if __name__ == "__main__":
    sys.exit(main())
