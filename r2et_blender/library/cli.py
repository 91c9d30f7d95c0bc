"""``python -m r2et_blender library``: retarget a motion library (clips × characters) on dask.

  library --motions DIR_OR_GLOB ... --characters FILE_DIR_OR_GLOB ... --out DIR
          [--scheduler tcp://HOST:8786 | --workers N] [--manifest FILE] [--method M] [--fps F]
          [--format blend|fbx|glb|bvh] [--weights FILE] [--backend B] [--strength K] [--balance SPEC]
          [--no-extras] [--no-resume] [--quiet]

One task per (clip, character) (:mod:`.records`: idempotent, skipped when done, redone when an
input or a setting changed), run on a dask cluster (:mod:`.cluster`) by worker processes with one
bpy each (:mod:`.tasks`); the results table goes to ``OUT/results.csv`` and ``OUT/results.md``
(:mod:`.report`). Exit code 0 when every task is done, 1 when one failed (the others still
ran), 2 for bad options or inputs (nothing ran). Needs the ``cluster`` extra (dask, distributed).
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ..cli import BACKENDS, FORMATS


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="r2et library",
                                 description="Retarget every clip onto every character on a dask cluster.")
    ap.add_argument("--motions", nargs="+", default=[], metavar="DIR_OR_GLOB",
                    help="motion files, folders or glob patterns (quote them: 'clips/**/*.bvh')")
    ap.add_argument("--characters", nargs="+", default=[], metavar="FILE_DIR_OR_GLOB",
                    help="character files, folders or glob patterns")
    ap.add_argument("--manifest", type=Path, metavar="FILE",
                    help="the (clip, character) pairs instead of the cross product: CSV with a "
                         "'clip,character' header, or JSON [[clip, character], ...]")
    ap.add_argument("--out", "-o", required=True, type=Path, metavar="DIR",
                    help="output folder (outputs, their .json records, results.csv and results.md)")
    where = ap.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="a running dask scheduler (tcp://HOST:8786) whose workers see the same paths")
    where.add_argument("--workers", type=int, default=None,
                       help="worker processes of the local cluster (default: the CPU count)")
    ap.add_argument("--format", choices=FORMATS, default="blend", help="output format (default blend)")
    ap.add_argument("--method", "-m", default="auto", help="retargeting method (see `methods`; default auto)")
    ap.add_argument("--fps", default=None, help="sampling rate in frames per second (default: each clip's)")
    ap.add_argument("--no-extras", action="store_true", help="do not copy bones outside the 22 (fingers, ...)")
    ap.add_argument("--weights", type=Path, metavar="FILE",
                    help="R²ET weights instead of the bundled ones (every worker must be able to read it)")
    ap.add_argument("--backend", choices=BACKENDS, default=None, help="where R²ET runs (default auto)")
    ap.add_argument("--strength", metavar="K", help="R²ET: global strength of the learned gate, 0..1")
    ap.add_argument("--balance", metavar="SPEC", help="R²ET: semantics, shape, learned or a JSON file (see retarget)")
    ap.add_argument("--no-resume", dest="resume", action="store_false",
                    help="run every task again, even those done (default: skip what is done)")
    ap.add_argument("--quiet", "-q", action="store_true", help="no progress bar, no per-task lines: errors only")
    return ap


def settings_from(args):
    """The run's :class:`.records.Settings` (checked as ``retarget`` checks them)."""
    from dataclasses import asdict

    from .. import cli
    from ..core import input_checks, methods
    from ..r2et import variants
    from .records import Settings, file_hash

    fps = input_checks.check_fps(args.fps)
    spec = cli.parse_balance(args.balance, args.strength)
    cli._set_backend(args.backend, args.weights, args.method)
    chosen, _ = methods.resolve_method(args.method)
    if spec is not None and chosen not in variants.R2ET_VARIANTS:
        raise ValueError(f"--balance/--strength need R²ET, not {chosen}")
    weights_hash = None
    if chosen in variants.R2ET_VARIANTS:
        backend = methods.set_backend(args.backend or "auto", args.weights)
        used = args.weights or variants.bundled(variants.BUNDLED_WEIGHTS if backend == "torch"
                                                else variants.BUNDLED_NUMPY_WEIGHTS)
        weights_hash = file_hash(Path(used))
    return Settings(method=chosen, fps=fps, format=args.format, copy_extras=not args.no_extras,
                    backend=args.backend, weights=str(args.weights.resolve()) if args.weights else None,
                    weights_hash=weights_hash, balance=asdict(spec) if spec is not None else None)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from ..core.errors import R2ETError
    from . import cluster

    err = sys.stderr
    try:
        cluster._distributed()  # a missing extra: one line before anything is read
        if args.workers is not None and args.workers < 1:
            raise ValueError("--workers must be at least 1")
        from .inputs import make_tasks, pairs_from

        settings = settings_from(args)
        pairs = pairs_from(args.motions, args.characters, args.manifest, args.out)
        args.out.mkdir(parents=True, exist_ok=True)
        tasks = make_tasks(pairs, settings, args.out)
    except (ValueError, R2ETError, OSError) as exc:
        print(f"error: {str(exc).splitlines()[0]}", file=err)
        return 2
    from .run import run_library

    return run_library(tasks, args.out, scheduler=args.scheduler, workers=args.workers or os.cpu_count() or 1,
                       resume=args.resume, quiet=args.quiet, stream=err)


if __name__ == "__main__":
    sys.exit(main())
