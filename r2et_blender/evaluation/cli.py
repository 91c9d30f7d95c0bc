"""``python -m r2et_blender bench``: the benchmark on files or on the dataset cache.

  bench --motions M.bvh ... --characters C.glb ... --out DIR [--pairs all|PAIRS.json] [--methods copy,copy_raw_root]
  bench --split val --out DIR            # cached validation motions × the bundled validation characters
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from . import report, runner

DEFAULT_METHODS = "copy,copy_raw_root"
VAL_PROTOCOL = {"max_windows": 28, "pairs_per_window": 6, "frame_step": 4}
"""Defaults with --split: sized so a run of a few methods fits in minutes on 2 cores."""


def load_file_characters(paths: list[Path]) -> list[runner.BenchCharacter]:
    from ..dataset.characters import read_character_file

    out = []
    for p in paths:
        ch = read_character_file(p)
        ch.name = p.stem
        card = p.with_suffix(".json")
        split = ""
        if card.is_file():
            split = {"train": "seen", "val": "unseen"}.get(json.loads(card.read_text()).get("split", ""), "")
        out.append(runner.bench_character(ch, split, p))
    return out


def load_file_motions(paths: list[Path], fps: float = 30.0) -> list[runner.BenchMotion]:
    import bpy

    from ..blender import file_io, scene_reader

    out = []
    for p in paths:
        bpy.ops.wm.read_homefile(use_empty=True)
        arm = file_io.pick_armature(file_io.import_file(p), role="source", path=p)
        motion, _ = scene_reader.read_motion(arm, fps=fps, extras=False)
        motion.name = p.stem
        out.append(runner.BenchMotion(p.stem, "", motion))
    return out


def load_cached_motions(cache: Path, split: str) -> list[runner.BenchMotion]:
    """Evaluation windows of a cached split, integrated back to world root motion."""
    from ..core import root_motion
    from ..core.types import Motion

    path = Path(cache) / "dataset" / f"{split}.npz"
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: run `python -m r2et_blender dataset` first")
    label = {"train": "seen", "val": "unseen"}[split]
    out = []
    with np.load(path) as z:
        starts = np.concatenate([[0], np.cumsum(z["clip_lengths"])[:-1]])
        clip_of = np.searchsorted(starts, z["eval_windows"], side="right") - 1
        for s, c in zip(z["eval_windows"], clip_of):
            sl = slice(int(s), int(s) + runner.WINDOW)
            offsets = z["offsets"][c].astype(np.float64)
            fm = root_motion.FacingMotion(z["rotations"][sl].astype(np.float64), z["velocity"][sl].astype(np.float64),
                                          offsets[0].copy(), 0.0)
            rot, pos = root_motion.from_facing(fm)
            name = f"{z['clip_names'][c]}@{int(s - starts[c])}"
            out.append(runner.BenchMotion(name, label, Motion(name, rot, pos, 30.0, offsets)))
    return out


def bundled_characters(split: str) -> list[Path]:
    from ..demo import CHARACTERS

    files = sorted(CHARACTERS.glob("*.glb"))
    if split == "all":
        return files
    return [f for f in files if json.loads(f.with_suffix(".json").read_text()).get("split") == split]


PROTOCOL_KEYS = ("windows", "pairs_per_window", "frame_step", "pairs", "motions", "performer")


def merge_results(results: dict, earlier: dict) -> dict:
    """``results`` with the methods of ``earlier`` added (those of ``results`` win), when both
    used the same protocol (windows, pairs, frame step, motions); raises ValueError otherwise."""
    for key in PROTOCOL_KEYS:
        if key in results and key in earlier and results[key] != earlier[key]:
            raise ValueError(f"the two runs differ in '{key}'; merge only runs of one protocol")
    merged = dict(results)
    methods = dict(earlier.get("methods", {}))
    methods.update(results["methods"])
    merged["methods"] = methods
    if "traces" in earlier or "traces" in results:
        merged["traces"] = {**earlier.get("traces", {}), **results.get("traces", {})}
    merged["wall_seconds"] = results.get("wall_seconds", 0.0) + earlier.get("wall_seconds", 0.0)
    return merged


def _merge_only(args) -> int:
    """``--methods none --merge A B ...``: one table from runs of the same protocol (the first
    run's protocol and traces win on ties), without evaluating anything."""
    if not args.merge:
        print("error: --methods none needs --merge with at least one results.json", file=sys.stderr)
        return 1
    try:
        first = json.loads(Path(args.merge[0]).read_text())
    except (OSError, ValueError) as exc:
        print(f"error: --merge: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 1
    results = _merged(first, args.merge[1:])
    if results is None:
        return 1
    _write_tables(results, args.out)
    print(report.table(results))
    print(f"wrote {args.out / 'results.json'}, results.md and plots (merged {len(args.merge)} runs)")
    return 0


def _merged(results: dict, paths) -> dict | None:
    """``results`` with the methods of the runs in ``paths`` added (:func:`merge_results`); None
    after printing one error line when a file is unreadable or of another protocol."""
    try:
        for earlier in paths:
            results = merge_results(results, json.loads(Path(earlier).read_text()))
    except (OSError, ValueError) as exc:
        print(f"error: --merge: {str(exc).splitlines()[0]}", file=sys.stderr)
        return None
    return results


def _write_tables(results: dict, out: Path) -> None:
    runner.write_json(results, out)
    (out / "results.md").write_text(report.markdown(results))
    report.plots(results, out)


def _set_threads(threads: int) -> None:
    import importlib.util

    if importlib.util.find_spec("torch") is not None:
        import torch

        torch.set_num_threads(max(1, int(threads)))


def main(argv=None) -> int:
    from ..dataset import bandai

    ap = argparse.ArgumentParser(prog="r2et bench", description="Benchmark retargeting methods (Table 1 measures).")
    ap.add_argument("--motions", type=Path, nargs="+", help="motion files (.bvh/.fbx/.glb/.blend)")
    ap.add_argument("--characters", type=Path, nargs="+", help="character files with skinned meshes")
    ap.add_argument("--split", choices=("val", "train"), help="use the cached dataset split's motions instead of files")
    ap.add_argument("--character-split", choices=("val", "train", "all"), default="val",
                    help="bundled characters to use with --split (default: the unseen validation cast)")
    ap.add_argument("--cache", type=Path, default=bandai.default_cache())
    ap.add_argument("--pairs", default="all", help="'all' ordered pairs A≠B, or a JSON file [[A, B], ...]")
    ap.add_argument("--methods", default=DEFAULT_METHODS, help=f"comma-separated (default {DEFAULT_METHODS})")
    ap.add_argument("--max-windows", type=int, default=None,
                    help=f"evaluate at most N windows, evenly spread (default: all; with --split {VAL_PROTOCOL['max_windows']})")
    ap.add_argument("--pairs-per-window", type=int, default=None,
                    help=f"N pairs per window, cycling through the pairs (default: all; with --split {VAL_PROTOCOL['pairs_per_window']})")
    ap.add_argument("--frame-step", type=int, default=None,
                    help=f"mesh measures on every N-th frame (default 2; with --split {VAL_PROTOCOL['frame_step']})")
    ap.add_argument("--weights", type=Path, default=None,
                    help="R²ET weights (.pt, or .npz for numpy) for r2et, r2et_wo_gw, r2et_wo_w (default: models/)")
    ap.add_argument("--merge", type=Path, nargs="+", default=None,
                    help="results.json of earlier runs with the same protocol: their methods join this table"
                         " (with --methods none: only merge them, e.g. runs of single methods made in parallel)")
    ap.add_argument("--performer", choices=runner.PERFORMERS, default="mesh",
                    help="what the methods get of the performer: its body ('mesh', default) or, like a BVH"
                         " source, its skeleton only ('skeleton'); the measures always use its body")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    ap.add_argument("--no-render", action="store_true", help="skip the rendered contact sheet")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    if args.methods.strip() == "none":
        return _merge_only(args)
    try:
        _set_threads(args.threads)
        runner.register_tool_methods()
        if args.weights is not None:
            from ..core import methods as methods_mod

            methods_mod.set_backend("auto", args.weights)
        if args.split:
            motions = load_cached_motions(args.cache, args.split)
            char_files = args.characters or bundled_characters(args.character_split)
        else:
            if not args.motions or not args.characters:
                ap.error("give --motions and --characters, or --split")
            motions = load_file_motions(args.motions)
            char_files = args.characters
        characters = load_file_characters(char_files)
        pairs = None if args.pairs == "all" else [tuple(p) for p in json.loads(Path(args.pairs).read_text())]
        proto = VAL_PROTOCOL if args.split else {"max_windows": None, "pairs_per_window": None, "frame_step": 2}
        pick = lambda name: getattr(args, name) if getattr(args, name) is not None else proto[name]  # noqa: E731
        results = runner.evaluate(motions, characters, [m.strip() for m in args.methods.split(",") if m.strip()],
                                  pairs=pairs, frame_step=pick("frame_step"), max_windows=pick("max_windows"),
                                  pairs_per_window=pick("pairs_per_window"), progress=not args.quiet,
                                  performer=args.performer)
    except Exception as exc:
        print(f"error: {str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__}", file=sys.stderr)
        return 1
    results["wall_seconds"] = time.perf_counter() - t0
    if args.weights is not None:
        results["weights"] = str(args.weights)
    if args.merge is not None:
        results = _merged(results, args.merge)
        if results is None:
            return 1
    _write_tables(results, args.out)
    if not args.no_render:
        from .render import render_trace_sheet

        try:
            render_trace_sheet(results, characters, motions, args.out)
        except Exception as exc:  # the numbers stand without the picture
            print(f"warning: contact sheet not rendered: {str(exc).splitlines()[0]}", file=sys.stderr)
    print(report.table(results))
    print(f"wrote {args.out / 'results.json'}, results.md and plots in {results['wall_seconds']:.0f} s")
    return 0
