"""Command line: ``python -m r2et_blender retarget ...`` (bpy module) and ``blender -c r2et ...``.

Errors are one line on stderr and a non-zero exit code; in a batch, one bad file does not stop
the others.

``retarget --strength K --balance SPEC`` sets the balance sliders of an R²ET result as the add-on
does: the run's result is re-blended from its cached intermediates
(:func:`.blender.balance.reblend_object`) and the sliders' values (``Object.r2et_balance``) are
stored on the target, so that the keys of a written .blend and its sliders agree. Every R²ET run
stores the values of its own blend.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

FORMATS = ("blend", "fbx", "glb", "bvh")
BACKENDS = ("auto", "torch", "numpy")
"""R²ET backends (``core.methods.BACKENDS``; repeated here so that ``--help`` imports nothing heavy)."""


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


# ============================================================================ balance (R²ET)

BALANCE_PRESETS = ("semantics", "shape", "learned")
"""``--balance`` presets: the balance panel's buttons Semantics Only, Shape Only, Reset to Learned."""
MODE_VALUES = {"learned": 0, "fixed": 1}
"""Stored value of each balance mode (the items of ``Object.r2et_balance.<joint>.mode``)."""
DEFAULT_FIXED_WEIGHT = 0.5
"""The fixed-weight slider's default (kept where a setting leaves the weight alone)."""
_GAIN_RANGE, _WEIGHT_RANGE = (0.0, 2.0), (0.0, 1.0)


@dataclass
class BalanceSpec:
    """What ``--strength`` / ``--balance`` ask for: the sliders' values to re-blend with."""

    label: str
    strength: float | None
    """k; None: the run's own (the model's default, or the method's)."""
    joints: dict | None
    """Balance joint name → (mode, gain, weight); None: the method's own (``--strength`` alone)."""


def balance_joints() -> tuple[str, ...]:
    """The joints with balance sliders: the ones the shape module moves."""
    from .core import skeleton

    return tuple(skeleton.JOINTS[j] for j in skeleton.SHAPE_JOINTS)


def _number(value, what: str, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{what} must be a number, got {json.dumps(value)}")
    x = float(value)
    if not (math.isfinite(x) and lo <= x <= hi):
        raise ValueError(f"{what} must be between {lo:g} and {hi:g}, got {value}")
    return x


def _balance_file(path: Path) -> tuple[dict, float | None]:
    """A JSON balance file: {joint: {"mode", "gain", "weight"}, ..., optional "strength"}. Joints
    it leaves out are learned with gain 1; an entry without "mode" is fixed when it gives a
    weight and no gain, else learned."""
    name = path.name
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValueError(f"--balance {name}: cannot read it ({exc.strerror or exc})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"--balance {name}: not valid JSON ({exc})".splitlines()[0]) from None
    if not isinstance(data, dict):
        raise ValueError(f"--balance {name}: expected a JSON object mapping joint names to settings")
    names = balance_joints()
    joints = {j: ("learned", 1.0, DEFAULT_FIXED_WEIGHT) for j in names}
    strength = None
    for key, entry in data.items():
        if key == "strength":
            strength = _number(entry, f"--balance {name}: strength", 0.0, 1.0)
            continue
        if key not in names:
            raise ValueError(f"--balance {name}: unknown joint '{key}'; the balance joints are {', '.join(names)}")
        if not isinstance(entry, dict):
            raise ValueError(f"--balance {name}: {key} needs an object like "
                             '{"mode": "fixed", "weight": 0.5} or {"mode": "learned", "gain": 1.0}')
        bad = sorted(set(entry) - {"mode", "gain", "weight"})
        if bad:
            raise ValueError(f"--balance {name}: {key}: unknown setting(s) {', '.join(bad)}; use mode, gain, weight")
        mode = entry.get("mode", "fixed" if "weight" in entry and "gain" not in entry else "learned")
        if mode not in MODE_VALUES:
            raise ValueError(f"--balance {name}: {key}: unknown mode {json.dumps(mode)}; use learned or fixed")
        gain = _number(entry.get("gain", 1.0), f"--balance {name}: {key} gain", *_GAIN_RANGE)
        weight = _number(entry.get("weight", DEFAULT_FIXED_WEIGHT), f"--balance {name}: {key} weight",
                         *_WEIGHT_RANGE)
        joints[key] = (mode, gain, weight)
    return joints, strength


def parse_balance(balance: str | None, strength: str | None) -> BalanceSpec | None:
    """``--balance`` / ``--strength`` checked (ValueError, one line); None when neither is given."""
    if balance is None and strength is None:
        return None
    k = None
    if strength is not None:
        try:
            k = float(strength)
        except ValueError:
            raise ValueError(f"--strength must be a number between 0 and 1, got '{strength}'") from None
        if not (math.isfinite(k) and 0.0 <= k <= 1.0):
            raise ValueError(f"--strength must be between 0 and 1, got {strength}")
    if balance is None:
        return BalanceSpec(label=f"strength {k:g}", strength=k, joints=None)
    names = balance_joints()
    if balance in BALANCE_PRESETS:
        joints = {j: {"semantics": ("fixed", 1.0, 0.0), "shape": ("fixed", 1.0, 1.0),
                      "learned": ("learned", 1.0, DEFAULT_FIXED_WEIGHT)}[balance] for j in names}
        label = balance
    else:
        path = Path(balance)
        if not path.is_file():
            raise ValueError(f"--balance: no such file '{balance}' (use {', '.join(BALANCE_PRESETS)} "
                             "or a JSON file)")
        joints, file_k = _balance_file(path)
        k = file_k if k is None else k  # --strength wins over the file's
        label = path.name
    if k is not None:
        label += f", strength {k:g}"
    return BalanceSpec(label=label, strength=k, joints=joints)


def method_joints(method_obj) -> dict:
    """The sliders' values of a method's own blend (as ``balance.sync_settings`` sets them)."""
    from .core import blend, skeleton

    weights, fixed = blend.blend_coefficients(getattr(method_obj, "joint_weights", None),
                                              getattr(method_obj, "joint_modes", None))
    out = {}
    for name in balance_joints():
        j = skeleton.JOINT_INDEX[name]
        if fixed[j]:
            out[name] = ("fixed", 1.0, float(min(max(weights[j], 0.0), 1.0)))
        else:
            out[name] = ("learned", float(min(max(weights[j], _GAIN_RANGE[0]), _GAIN_RANGE[1])),
                         DEFAULT_FIXED_WEIGHT)
    return out


def balance_settings(cache, strength: float, joints: dict):
    """Slider values for a whole clip as ``balance.Settings`` (for ``balance.reblend_object``),
    without the add-on's registered properties."""
    import numpy as np

    from .blender import balance
    from .core import blend, skeleton

    n, t = skeleton.NUM_JOINTS, cache.num_frames
    gain, weight, fixed = np.ones(n), np.ones(n), np.zeros(n, dtype=bool)
    for name, (mode, g, w) in joints.items():
        i = skeleton.JOINT_INDEX[name]
        gain[i], weight[i], fixed[i] = g, w, mode == "fixed"
    weights = np.broadcast_to(blend.balance_weights(gain, weight, fixed), (t, n))
    return balance.Settings(strength=np.full(t, float(strength)), weights=weights,
                            fixed=np.broadcast_to(fixed, (t, n)), animated=[])


def store_balance_settings(obj, strength: float, joints: dict) -> None:
    """Write ``Object.r2et_balance`` (strength, per joint mode / gain / weight) into the object's
    storage of add-on properties, whether or not the add-on is registered in this process (it is
    not with ``python -m r2et_blender``): the sliders show these values once the .blend is opened
    with the add-on. Raw storage, so no slider's update callback re-blends meanwhile."""
    from .blender import balance

    values = {"strength": float(strength), "status": ""}
    for name, (mode, gain, weight) in joints.items():
        values[name] = {"mode": MODE_VALUES[mode], "gain": float(gain), "weight": float(weight)}
    _update_group(obj.bl_system_properties_get(do_create=True), balance.PROP, values)


def _update_group(parent, key: str, values: dict) -> None:
    """``parent[key]`` updated with ``values`` (nested dicts: groups); an existing group (the
    registered property's) is updated in place, since it cannot be replaced."""
    if key not in parent:
        parent[key] = {}
    group = parent[key]
    for k, v in values.items():
        if isinstance(v, dict):
            _update_group(group, k, v)
        else:
            group[k] = v


def apply_balance(target_obj, spec: BalanceSpec | None, method_obj) -> None:
    """After an R²ET run onto ``target_obj``: re-blend its result action with ``spec`` (the
    add-on's re-blend, :func:`.blender.balance.reblend_object`) and store the sliders' values
    the keys now have. ``spec`` None: the run's own blend, stored only."""
    from .blender import balance

    action = target_obj.animation_data.action if target_obj.animation_data else None
    if spec is None and (action is None or balance.CACHE_KEY not in action):
        return  # no sliders for this result (the run's report says why); nothing was asked
    cache = balance.load_cache(action)
    strength = cache.strength if spec is None or spec.strength is None else spec.strength
    joints = method_joints(method_obj) if spec is None or spec.joints is None else spec.joints
    if spec is not None:
        balance.reblend_object(target_obj, balance_settings(cache, strength, joints))
    store_balance_settings(target_obj, strength, joints)


def _set_backend(backend: str | None, weights: Path | None, method: str) -> None:
    """``--backend`` / ``--weights``: re-register R²ET (R2ETError / ValueError, one line)."""
    from .core import methods

    if backend is None and weights is None:
        return
    backend = backend or "auto"
    if weights is not None:
        suffix = weights.suffix.lower()
        if suffix not in (".pt", ".npz"):
            raise ValueError(f"--weights: '{weights.name}' is no R²ET weights file (.pt for torch, .npz for numpy)")
        if weights.is_file() and (backend, suffix) in (("torch", ".npz"), ("numpy", ".pt")):
            other = ".pt" if suffix == ".npz" else ".npz"
            raise ValueError(f"--weights: '{weights.name}' runs on the {'numpy' if suffix == '.npz' else 'torch'} "
                             f"backend; give the {other} file for --backend {backend}")
    got = methods.set_backend(backend, weights_file=weights)
    if got is None and method in methods.R2ET_VARIANTS:
        raise ValueError(f"no R²ET weights for the {backend} backend; give them with --weights")


def _load_target(file_io, target: Path):
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    return file_io.pick_armature(file_io.import_file(target), role="target", path=target)


def run_retarget(args: argparse.Namespace) -> int:
    from .blender import file_io, pipeline, scene_reader
    from .core.errors import R2ETError
    from .core.methods import get_method

    err = sys.stderr  # ours only: Blender's importers' chatter goes to stdout
    try:
        from .core.methods import R2ET_VARIANTS, resolve_method

        spec = parse_balance(args.balance, args.strength)
        _set_backend(args.backend, args.weights, args.method)
        chosen, note = resolve_method(args.method)
        if spec is not None and chosen not in R2ET_VARIANTS:
            given = "/".join(o for o, v in (("--balance", args.balance), ("--strength", args.strength)) if v is not None)
            raise ValueError(f"{given} needs R²ET: a {get_method(chosen).label} run has no R²ET intermediates "
                             "to balance" + (f" ({note})" if note else ""))
        r2et_method = get_method(chosen) if chosen in R2ET_VARIANTS else None
    except (ValueError, R2ETError) as exc:
        print(f"error: {_one_line(exc) if isinstance(exc, R2ETError) else exc}", file=err)
        return 2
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
                if r2et_method is not None:  # the balance sliders' values, re-blended where asked
                    apply_balance(target_arm, spec, r2et_method)
                start, end = scene_reader.action_range(target_arm)
                file_io.export_file(out, target_arm, scene_reader.skinned_meshes(target_arm),
                                    (int(round(start)), int(round(end))))
                if not args.quiet:
                    extra = f"; balance: {spec.label}" if spec is not None else ""
                    progress.write(f"{src.name}: {report.summary()}{extra} -> {out}")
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
