"""Command line: ``python -m r2et_blender retarget ...`` (bpy module) and ``blender -c r2et ...``.

Errors are one line on stderr (``error: FILE: message``) and a non-zero exit code: 2 for bad
options and paths (nothing is read), 1 when a file fails; in a batch, one bad file does not stop
the others and the run ends with one summary line. Everything cheap is checked before any work
(:mod:`.core.input_checks`, :mod:`.core.bvh_check`): no output may be an input, every output
must be writable, sources and the target must be readable files of their format. Blender's
importer and exporter chatter is silenced unless ``--verbose``. ``--strength`` / ``--balance``:
:mod:`.cli_balance`.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Sequence

from .cli_balance import BalanceSpec, apply_balance, parse_balance  # noqa: F401  (BalanceSpec re-exported)
from .r2et.variants import BACKENDS, R2ET_VARIANTS, check_weights_file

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
    rt.add_argument("--fps", default=None, help="sampling rate in frames per second (default: the source's rate)")
    rt.add_argument("--no-extras", action="store_true", help="do not copy bones outside the 22 (fingers, ...)")
    rt.add_argument("--source-mapping", type=Path, metavar="JSON",
                    help="bone mapping of the source rig (saved with `mapping --save`, edited as needed)")
    rt.add_argument("--target-mapping", type=Path, metavar="JSON", help="bone mapping of the target rig")
    rt.add_argument("--weights", type=Path, metavar="FILE",
                    help="R²ET weights to use instead of the bundled ones (.pt for torch, .npz for numpy)")
    rt.add_argument("--backend", choices=BACKENDS, default=None,
                    help="where R²ET runs (default auto: torch when installed and its weights fit, else numpy)")
    rt.add_argument("--strength", metavar="K",
                    help="R²ET: global strength k of the learned gate, 0..1 (t = k·gain·w; default: the model's)")
    rt.add_argument("--balance", metavar="SPEC",
                    help="R²ET: balance of the shape joints, as the add-on's sliders: semantics (all fixed "
                         "at w=0), shape (fixed at w=1), learned (the gate, default) or a JSON file "
                         '{"LeftArm": {"mode": "fixed", "weight": 0.3}, ...}')
    rt.add_argument("--source-armature", metavar="NAME",
                    help="the armature to read in each source file (default: the animated one with most bones)")
    rt.add_argument("--target-armature", metavar="NAME",
                    help="the armature to use in the target file (default: the one that deforms a mesh, most bones)")
    rt.add_argument("--quiet", "-q", action="store_true", help="no progress bar, no summary lines: errors only")
    rt.add_argument("--verbose", "-v", action="store_true",
                    help="show what Blender's importers and exporters print (on stdout)")
    sub.add_parser("methods", help="list the retargeting methods")
    for name, (_, text) in SUBPROGRAMS.items():
        sub.add_parser(name, help=text, add_help=False)
    mp = sub.add_parser("mapping", help="show the detected bone mapping of a rig file")
    mp.add_argument("file")
    mp.add_argument("--save", metavar="JSON", help="write the mapping to a JSON file")
    mp.add_argument("--armature", metavar="NAME", help="the armature to read (default: the one that deforms a mesh)")
    mp.add_argument("--verbose", "-v", action="store_true", help="show what Blender's importer prints")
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


def _set_backend(backend: str | None, weights: Path | None, method: str) -> None:
    """``--backend`` / ``--weights``: re-register every R²ET variant after the core's one weights
    check (R2ETError / ValueError, one line)."""
    from .core import methods
    from .core.errors import R2ETError

    if backend is None and weights is None:
        return
    backend = backend or "auto"
    if weights is not None:
        try:
            check_weights_file(weights, backend)
        except R2ETError as exc:
            raise ValueError(f"--weights: {exc}") from None
    got = methods.set_backend(backend, weights_file=weights)
    if got is None and method in R2ET_VARIANTS:
        raise ValueError(f"no R²ET weights for the {backend} backend; give them with --weights")


def _load_target(file_io, target: Path, name: str | None, notes: list | None = None):
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    objects = file_io.import_file(target, notes)
    return file_io.pick_armature(objects, role="target", path=target, name=name, notes=notes)


def _options(args: argparse.Namespace):
    """Everything checked before a file is imported (raises ValueError / R2ETError, one line):
    the options, the method, the mappings, and every output path (its suffix; never an input;
    never the output of another source). Returns (fps, balance spec, R²ET method or None,
    source mapping, target mapping, sources, target, outputs)."""
    from .blender import file_io
    from .core import input_checks
    from .core.mapping import BoneMapping
    from .core.methods import get_method, resolve_method

    fps = input_checks.check_fps(args.fps)
    spec = parse_balance(args.balance, args.strength)
    _set_backend(args.backend, args.weights, args.method)
    chosen, note = resolve_method(args.method)
    if spec is not None and chosen not in R2ET_VARIANTS:
        given = "/".join(o for o, v in (("--balance", args.balance), ("--strength", args.strength)) if v is not None)
        raise ValueError(f"{given} needs R²ET: a {get_method(chosen).label} run has no R²ET intermediates "
                         "to balance" + (f" ({note})" if note else ""))
    r2et_method = get_method(chosen) if chosen in R2ET_VARIANTS else None
    src_map = BoneMapping.load(args.source_mapping) if args.source_mapping else None
    tgt_map = BoneMapping.load(args.target_mapping) if args.target_mapping else None
    sources = [Path(s) for s in args.source]
    target = Path(args.target)
    outs = [output_path(args.out, s, target, args.format, len(sources) > 1) for s in sources]
    for out in outs:
        if out.suffix.lower() not in file_io.OUTPUT_SUFFIXES:
            raise ValueError(f"{out.name}: unsupported output format '{out.suffix}' "
                             f"(use {', '.join(file_io.OUTPUT_SUFFIXES)})")
    balance_file = Path(args.balance) if args.balance and Path(args.balance).is_file() else None
    input_checks.refuse_collisions(outs, [*sources, target, args.source_mapping, args.target_mapping,
                                          balance_file, args.weights])
    return fps, spec, r2et_method, src_map, tgt_map, sources, target, outs


def _batch_summary(written: int, failed: list[str]) -> str:
    """``2 of 3 written, 1 failed: broken.bvh``."""
    total = written + len(failed)
    line = f"{written} of {total} written"
    return line + (f", {len(failed)} failed: {', '.join(failed)}" if failed else "")


def retarget_file(src: Path, out: Path, load_target, *, method: str, fps, copy_extras: bool, spec, r2et_method,
                  source_mapping=None, target_mapping=None, source_armature: str | None = None,
                  verbose: bool = False, notes: list | None = None, readout: bool = False):
    """One motion file onto the target that ``load_target()`` puts in a fresh scene (and
    returns), written to ``out``: the file checked (cheap: a bad source costs no target import),
    imported, retargeted (:func:`.blender.pipeline.retarget_objects`), re-blended with ``spec``
    for R²ET, exported over the action's frame range. Returns the report; raises on failure.
    Used by ``retarget`` and by each task of ``library``."""
    from .blender import file_io, pipeline, scene_reader

    def quiet():
        return file_io.quiet_output(not verbose)

    file_io.check_input(src, notes)
    with quiet():
        target_arm = load_target()
        objects = file_io.import_file(src, checked=True)
    source_arm = file_io.pick_armature(objects, role="source", path=src, name=source_armature, notes=notes)
    report = pipeline.retarget_objects(source_arm, target_arm, method=method, fps=fps, copy_extras=copy_extras,
                                       source_mapping=source_mapping, target_mapping=target_mapping,
                                       readout=readout)
    if r2et_method is not None:  # the balance sliders' values, re-blended where asked
        apply_balance(target_arm, spec, r2et_method)
    start, end = scene_reader.action_range(target_arm)
    with quiet():
        file_io.export_file(out, target_arm, scene_reader.skinned_meshes(target_arm),
                            (int(round(start)), int(round(end))))
    return report


def run_retarget(args: argparse.Namespace) -> int:
    from .core import input_checks
    from .core.errors import R2ETError

    err = sys.stderr  # ours only: Blender's chatter is silenced (or goes to stdout with --verbose)
    try:
        fps, spec, r2et_method, src_map, tgt_map, sources, target, outs = _options(args)
    except (ValueError, R2ETError) as exc:
        print(f"error: {_one_line(exc) if isinstance(exc, R2ETError) else exc}", file=err)
        return 2
    except Exception as exc:  # noqa: BLE001  (one line, never a traceback)
        print(f"error: {_one_line(exc)}", file=err)
        return 2
    from .blender import file_io, scene_reader

    quiet = (lambda: file_io.quiet_output(not args.verbose))
    failed: list[str] = []
    unwritable = set()
    for out, src in zip(outs, sources):
        try:
            input_checks.check_writable(out)
        except R2ETError as exc:
            print(_error_line(out, exc), file=err)
            unwritable.add(out)
            failed.append(src.name)
    if len(unwritable) == len(outs):
        return 1
    target_notes: list[str] = []
    try:  # a bad target fails every source: say so once
        with quiet():
            target_arm = _load_target(file_io, target, args.target_armature, target_notes)
        scene_reader.read_character(target_arm, mapping=tgt_map)
    except Exception as exc:  # noqa: BLE001
        print(_error_line(target, exc), file=err)
        return 1
    # the target as checked is in a fresh scene, only read: the first source to need a target
    # takes it as it is (a single clip imports the target once), every later one imports it anew
    checked = [target_arm]

    def load_target():
        return checked.pop() if checked else _load_target(file_io, target, args.target_armature)

    progress = _Progress(len(sources), err, enabled=len(sources) > 1 and not args.quiet)
    for src, out in zip(sources, outs):
        if out in unwritable:
            progress.update(src.name)
            continue
        notes = list(target_notes)
        try:
            report = retarget_file(src, out, load_target,
                                   method=args.method, fps=fps, copy_extras=not args.no_extras,
                                   source_mapping=src_map, target_mapping=tgt_map, spec=spec,
                                   r2et_method=r2et_method, source_armature=args.source_armature,
                                   verbose=args.verbose, notes=notes)
            if not args.quiet:
                extra = f"; balance: {spec.label}" if spec is not None else ""
                extra += "".join(f"; {n}" for n in notes)
                progress.write(f"{src.name}: {report.summary()}{extra} -> {out}")
        except Exception as exc:  # noqa: BLE001  (one bad file must not stop the batch)
            failed.append(src.name)
            progress.write(_error_line(src, exc))
        progress.update(src.name)
    progress.close()
    if len(sources) > 1 and not args.quiet:
        print(_batch_summary(len(sources) - len(failed), failed), file=err)
    return 1 if failed else 0


def run_mapping(args: argparse.Namespace) -> int:
    import bpy

    from .blender import file_io, scene_reader
    from .core import input_checks, mapping

    err = sys.stderr
    try:
        if args.save:
            input_checks.refuse_collisions([Path(args.save)], [Path(args.file)])
        with file_io.quiet_output(not args.verbose):
            bpy.ops.wm.read_homefile(use_empty=True)
            objs = file_io.import_file(args.file)
        arm = file_io.pick_armature(objs, role="target", path=args.file, name=args.armature)
        m = mapping.detect_mapping(scene_reader.bone_list(arm))
    except Exception as exc:  # noqa: BLE001  (one line, never a traceback)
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
        except Exception as exc:  # noqa: BLE001
            print(_error_line(Path(args.save), exc), file=err)
            return 1
    return 0


SUBPROGRAMS = {
    "demo": ("demo", "the embedded default: demo motion onto a bundled bulky character"),
    "dataset": ("dataset.build", "build the training/validation cache from ../shared"),
    "bench": ("evaluation.cli", "benchmark methods on motions × characters (Table 1 measures)"),
    "train": ("training.cli", "train the R²ET networks (stage 1, stage 2 or both) on the dataset cache"),
    "library": ("library.cli", "retarget a motion library (clips × characters) on a dask cluster"),
}
"""Subcommands that own their whole argument list (``r2et demo --help`` shows theirs)."""


def main(argv: Sequence[str] | None = None) -> int:
    """Run a subcommand; returns the exit code. A reader that closes the pipe early
    (``r2et methods | head``) ends the run quietly (exit code 1, no BrokenPipe traceback)."""
    try:
        code = _main(argv)
        sys.stdout.flush()  # inside the try: a closed pipe shows here, not at interpreter exit
        return code
    except BrokenPipeError:
        try:  # Python's own flush at exit must not raise again
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError, AttributeError):  # no real stdout (e.g. a test's capture)
            pass
        return 1


def _main(argv: Sequence[str] | None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in SUBPROGRAMS:
        import importlib

        name = f"{__package__}.{SUBPROGRAMS[argv[0]][0]}"
        try:
            return importlib.import_module(name).main(argv[1:])
        except ModuleNotFoundError as exc:  # one line, never a traceback
            if exc.name and name.startswith(exc.name):  # the extension zip leaves the tools out
                print(f"error: 'r2et {argv[0]}' is a tool of the repository, not part of the add-on; "
                      "run it from a checkout (pip install -e \".[test]\")", file=sys.stderr)
            else:
                from .core.optional import install_hint

                print(f"error: 'r2et {argv[0]}' needs {exc.name}, which is not installed; "
                      f"install it with: {install_hint(exc.name or '')}", file=sys.stderr)
            return 2
        except ImportError as exc:
            from .core.optional import MissingExtra

            if not isinstance(exc, MissingExtra):
                raise
            print(f"error: {exc}", file=sys.stderr)
            return 2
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
