"""Command line: ``python -m r2et_blender retarget ...`` (bpy module) and ``blender -c r2et ...``.

Errors are one line on stderr and a non-zero exit code; in a batch, one bad file does not stop
the others.
"""
from __future__ import annotations

import argparse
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
    rt.add_argument("--method", "-m", default="copy", help="retargeting method (see `methods`)")
    rt.add_argument("--fps", type=float, default=None, help="sampling rate (default: the source's frame rate)")
    rt.add_argument("--no-extras", action="store_true", help="do not copy bones outside the 22 (fingers, ...)")
    rt.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    sub.add_parser("methods", help="list the retargeting methods")
    mp = sub.add_parser("mapping", help="show the detected bone mapping of a rig file")
    mp.add_argument("file")
    mp.add_argument("--save", metavar="JSON", help="write the mapping to a JSON file")
    return parser


def output_path(out: str, source: Path, target: Path, fmt: str, batch: bool) -> Path:
    """Where the result for ``source`` goes."""
    if "{source}" in out or "{target}" in out:
        return Path(out.format(source=source.stem, target=target.stem))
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


def run_retarget(args: argparse.Namespace) -> int:
    import bpy

    from .blender import file_io, pipeline

    sources = [Path(s) for s in args.source]
    target = Path(args.target)
    batch = len(sources) > 1
    try:
        outs = [output_path(args.out, s, target, args.format, batch) for s in sources]
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    failures = 0
    try:
        from tqdm import tqdm
        bar = tqdm(total=len(sources), unit="clip", disable=args.quiet or not batch, file=sys.stderr)
    except ImportError:  # tqdm is optional inside a stock Blender
        bar = None
    for src, out in zip(sources, outs):
        try:
            bpy.ops.wm.read_homefile(use_empty=True)
            target_objs = file_io.import_file(target)
            target_arm = file_io.pick_armature(target_objs, role="target", path=target)
            source_objs = file_io.import_file(src)
            source_arm = file_io.pick_armature(source_objs, role="source", path=src)
            report = pipeline.retarget_objects(source_arm, target_arm, method=args.method, fps=args.fps,
                                               copy_extras=not args.no_extras)
            from .blender import scene_reader

            start, end = scene_reader.action_range(target_arm)
            file_io.export_file(out, target_arm, scene_reader.skinned_meshes(target_arm),
                                (int(round(start)), int(round(end))))
            if not args.quiet:
                print(f"{src.name}: {report.summary()} -> {out}", file=sys.stderr)
        except Exception as exc:  # one bad file must not stop the batch
            failures += 1
            print(f"error: {src.name}: {_one_line(exc)}", file=sys.stderr)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return 1 if failures else 0


def run_mapping(args: argparse.Namespace) -> int:
    import bpy

    from .blender import file_io, scene_reader
    from .core import mapping

    try:
        bpy.ops.wm.read_homefile(use_empty=True)
        objs = file_io.import_file(args.file)
        arm = file_io.pick_armature(objs, role="target", path=args.file)
        m = mapping.detect_mapping(scene_reader.bone_list(arm))
    except Exception as exc:
        print(f"error: {Path(args.file).name}: {_one_line(exc)}", file=sys.stderr)
        return 1
    print(f"preset: {m.preset or 'generic'}")
    for joint, bone in m.joints.items():
        print(f"  {joint:14s} {bone}")
    for joint in m.missing():
        print(f"  {joint:14s} (missing)")
    if args.save:
        m.save(args.save)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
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
