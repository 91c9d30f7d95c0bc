"""Command line: ``python -m r2et_blender retarget ...`` (bpy module) and ``blender -c r2et ...``.

Errors are one line on stderr and a non-zero exit code; in a batch, one bad file does not stop
the others.
"""
from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path
from typing import Sequence

FORMATS = ("blend", "fbx", "glb", "bvh")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="r2et", description="Retarget character animation (R²ET for Blender).")
    sub = parser.add_subparsers(dest="command", required=True)
    rt = sub.add_parser("retarget", help="retarget motion file(s) onto a character file")
    rt.add_argument("--source", "-s", nargs="+", required=True, metavar="MOTION",
                    help="motion file(s): .bvh, .fbx, .glb/.gltf or .blend with an animated armature")
    rt.add_argument("--target", "-t", required=True, metavar="CHARACTER",
                    help="character file: .fbx, .glb/.gltf, .blend (armature + skinned mesh) or .bvh")
    rt.add_argument("--out", "-o", required=True, metavar="OUT",
                    help="output file (.blend/.fbx/.glb/.bvh); for several sources a folder or a "
                         "path containing {source}")
    rt.add_argument("--format", choices=FORMATS, default="blend", help="output format when OUT is a folder")
    rt.add_argument("--method", "-m", default="auto",
                    help="retargeting method (see `methods`; default auto: R²ET once its weights exist, else Copy)")
    rt.add_argument("--fps", type=float, default=None, help="sampling rate (default: the source's frame rate)")
    rt.add_argument("--no-extras", action="store_true", help="do not copy bones outside the 22 (fingers, ...)")
    rt.add_argument("--source-mapping", type=Path, metavar="JSON",
                    help="bone mapping of the source rig (saved with `mapping --save`, edited as needed)")
    rt.add_argument("--target-mapping", type=Path, metavar="JSON", help="bone mapping of the target rig")
    rt.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    sub.add_parser("methods", help="list the retargeting methods")
    for name, (_, text) in SUBPROGRAMS.items():
        sub.add_parser(name, help=text, add_help=False)
    mp = sub.add_parser("mapping", help="show the detected bone mapping of a rig file")
    mp.add_argument("file")
    mp.add_argument("--save", metavar="JSON", help="write the mapping to a JSON file")
    return parser


def output_path(out: str, source: Path, target: Path, fmt: str, batch: bool) -> Path:
    """Where the result for ``source`` goes."""
    if "{source}" in out or "{target}" in out:
        # Plain replacement: other braces in a path are no format fields.
        p = Path(out.replace("{source}", source.stem).replace("{target}", target.stem))
        return p if p.suffix else p.with_name(f"{p.name}.{fmt}")
    p = Path(out)
    if p.suffix and not p.is_dir():
        if batch:
            raise ValueError("several sources need --out to be a folder or to contain {source}")
        return p
    return p / f"{source.stem}_{target.stem}.{fmt}"


def _one_line(exc: BaseException) -> str:
    from .core.errors import R2ETError

    text = str(exc).strip().splitlines()
    msg = text[0] if text else ""
    return msg if isinstance(exc, R2ETError) else f"{type(exc).__name__}: {msg}"


def _error_line(path: Path, exc: BaseException) -> str:
    """``error: <file>: <message>``, naming the file once (file_io's messages start with it)."""
    msg = _one_line(exc)
    for name in (str(path), path.name):
        if msg.startswith(name + ":"):
            return f"error: {msg}"
    return f"error: {path.name}: {msg}"


class _Progress:
    """A tqdm bar on stderr for batches (plain ``[i/n]`` lines without tqdm, e.g. in a stock
    Blender); messages go through it so that they never land in the middle of the bar."""

    def __init__(self, total: int, stream, enabled: bool):
        self.stream, self.total, self.done, self.bar = stream, total, 0, None
        self.enabled = enabled
        if enabled:
            try:
                from tqdm import tqdm
            except ImportError:  # tqdm is optional inside a stock Blender
                return
            self.bar = tqdm(total=total, unit="clip", file=stream)

    def write(self, line: str) -> None:
        if self.bar is not None:
            self.bar.write(line, file=self.stream)
        else:
            print(line, file=self.stream, flush=True)

    def update(self, name: str) -> None:
        self.done += 1
        if self.bar is not None:
            self.bar.update(1)
        elif self.enabled:
            self.write(f"[{self.done}/{self.total}] {name}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _load_target(file_io, target: Path):
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    return file_io.pick_armature(file_io.import_file(target), role="target", path=target)


def run_retarget(args: argparse.Namespace) -> int:
    from .blender import file_io, pipeline, scene_reader
    from .core.methods import get_method

    err = sys.stderr  # ours only: Blender's importers' chatter goes to stdout
    try:
        from .core.methods import resolve_method

        resolve_method(args.method)
    except Exception as exc:
        print(f"error: {_one_line(exc)}", file=err)
        return 2
    from .core.mapping import BoneMapping

    try:
        src_map = BoneMapping.load(args.source_mapping) if args.source_mapping else None
        tgt_map = BoneMapping.load(args.target_mapping) if args.target_mapping else None
    except Exception as exc:
        print(f"error: {_one_line(exc)}", file=err)
        return 2
    sources = [Path(s) for s in args.source]
    target = Path(args.target)
    batch = len(sources) > 1
    try:
        outs = [output_path(args.out, s, target, args.format, batch) for s in sources]
        for out in outs:
            if out.suffix.lower() not in file_io.OUTPUT_SUFFIXES:
                raise ValueError(f"{out.name}: unsupported output format '{out.suffix}' "
                                 f"(use {', '.join(file_io.OUTPUT_SUFFIXES)})")
        if len(set(outs)) < len(outs):
            raise ValueError("several sources would write the same output file; "
                             "put {source} in --out or use a folder")
    except ValueError as exc:
        print(f"error: {exc}", file=err)
        return 2
    with contextlib.redirect_stderr(sys.stdout):
        # A bad target fails every source: say so once.
        try:
            scene_reader.read_rig(_load_target(file_io, target), role="target", mapping=tgt_map)
        except Exception as exc:
            print(_error_line(target, exc), file=err)
            return 1
        failures = 0
        progress = _Progress(len(sources), err, enabled=batch and not args.quiet)
        for src, out in zip(sources, outs):
            try:
                target_arm = _load_target(file_io, target)
                source_arm = file_io.pick_armature(file_io.import_file(src), role="source", path=src)
                report = pipeline.retarget_objects(source_arm, target_arm, method=args.method, fps=args.fps,
                                                   copy_extras=not args.no_extras, source_mapping=src_map,
                                                   target_mapping=tgt_map)
                start, end = scene_reader.action_range(target_arm)
                file_io.export_file(out, target_arm, scene_reader.skinned_meshes(target_arm),
                                    (int(round(start)), int(round(end))))
                if not args.quiet:
                    progress.write(f"{src.name}: {report.summary()} -> {out}")
            except Exception as exc:  # one bad file must not stop the batch
                failures += 1
                progress.write(_error_line(src, exc))
            progress.update(src.name)
        progress.close()
    return 1 if failures else 0


def run_mapping(args: argparse.Namespace) -> int:
    import bpy

    from .blender import file_io, scene_reader
    from .core import mapping

    err = sys.stderr
    try:
        with contextlib.redirect_stderr(sys.stdout):
            bpy.ops.wm.read_homefile(use_empty=True)
            objs = file_io.import_file(args.file)
            arm = file_io.pick_armature(objs, role="target", path=args.file)
            m = mapping.detect_mapping(scene_reader.bone_list(arm))
    except Exception as exc:
        print(_error_line(Path(args.file), exc), file=err)
        return 1
    print(f"preset: {m.preset or 'generic'}")
    for joint, bone in m.joints.items():
        print(f"  {joint:14s} {bone}")
    for joint in m.missing():
        print(f"  {joint:14s} (missing)")
    if args.save:
        try:
            m.save(args.save)
        except Exception as exc:
            print(_error_line(Path(args.save), exc), file=err)
            return 1
    return 0


SUBPROGRAMS = {
    "demo": ("demo", "the embedded default: demo motion onto a bundled bulky character"),
    "dataset": ("dataset.build", "build the training/validation cache from ../shared"),
    "bench": ("bench.cli", "benchmark methods on motions × characters (Table 1 measures)"),
    "train": ("training.cli", "train the R²ET networks (stage 1, stage 2 or both) on the dataset cache"),
}
"""Subcommands that own their whole argument list (``r2et demo --help`` shows theirs)."""


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in SUBPROGRAMS:
        import importlib

        module = importlib.import_module(f".{SUBPROGRAMS[argv[0]][0]}", __package__)
        return module.main(argv[1:])
    args = build_parser().parse_args(argv)
    if args.command == "methods":
        from .core.methods import available_methods, get_method

        for name in available_methods():
            m = get_method(name)
            print(f"{name:16s} {m.description}")
        return 0
    if args.command == "mapping":
        return run_mapping(args)
    return run_retarget(args)


if __name__ == "__main__":
    sys.exit(main())
