"""Write the model card (``models/README.md``) from a weights file and a benchmark run.

``python -m r2et_blender.training.model_card --weights models/r2et_cpu.pt --bench out/bench_val/results.json``

Every figure in the card is read from those two files.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROWS = [
    ("copy", "Copy"), ("copy_raw_root", "Copy†"), ("optim", "optim (per clip)"),
    ("r2et_wo_gw", "R²ET w/oGW"), ("r2et_wo_w", "R²ET w/oW"), ("r2et_no_guard", "R²ET w/o contact guard"),
    ("r2et_no_step", "R²ET w/o contact step"), ("r2et_no_checks", "R²ET w/o checks"),
    ("r2et_no_push", "R²ET w/o push-out"), ("r2et_no_fit", "R²ET w/o fitted performer"),
    ("r2et_no_claps", "R²ET w/o clap hold"), ("r2et_no_upper", "R²ET w/o upper-arm push"),
    ("r2et_no_refine", "R²ET w/o semantic refinement"),
    ("r2et", "R²ET (full)"),
]


def _f(v, pattern):
    return "–" if v is None else pattern.format(v)


def bench_table(results: dict, group: str = "all") -> str:
    lines = ["| Method | Pen. % | Contact cm | Kept % | Claps kept % | Sem. ×1000 | MSE | Local MSE | Jitter ×Copy | FPS |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for key, label in ROWS:
        row = results["methods"].get(key, {}).get(group)
        if row is None:
            continue
        claps = row.get("self_contact", {}).get("hand_hand", {}).get("kept_pct")
        lines.append(f"| {label} | {_f(row['penetration_pct'], '{:.2f}')} | {_f(row['contact_cm'], '{:.2f}')} | "
                     f"{_f(row['contact_kept_pct'], '{:.0f}')} | {_f(claps, '{:.0f}')} | {_f(row['semantic_x1000'], '{:.3f}')} | "
                     f"{_f(row['mse'], '{:.3f}')} | {_f(row['local_mse'], '{:.3f}')} | "
                     f"{_f(row['jitter_vs_copy'], '{:.2f}')} | {_f(row['fps'], '{:,.0f}')} |")
    return "\n".join(lines)


def harm_table(results: dict, group: str = "all") -> str:
    """Do-no-harm measures against Copy (issue: never worse than Copy): the median change of the
    spine, neck and head directions, the mesh's depth below its floor and the foot skate."""
    lines = ["| Method | Torso/neck/head Δ° (median) | Below floor cm (Copy) | Foot skate cm/f (Copy) |",
             "|---|---:|---:|---:|"]
    for key, label in ROWS:
        row = results["methods"].get(key, {}).get(group)
        if row is None or "below_floor_cm" not in row:
            continue
        lines.append(f"| {label} | {_f(row.get('torso_change_median_deg'), '{:.2f}')} | "
                     f"{_f(row['below_floor_cm'], '{:.2f}')} ({_f(row.get('below_floor_copy_cm'), '{:.2f}')}) | "
                     f"{_f(row['foot_skate_cm_per_frame'], '{:.3f}')} ({_f(row.get('foot_skate_copy_cm_per_frame'), '{:.3f}')}) |")
    return "\n".join(lines)


def _ratio(row: dict, copy: dict, key: str) -> str:
    a, b = row.get(key), copy.get(key)
    return "–" if a is None or not b else f"{a / b:.2f}×"


def group_table(results: dict, method: str = "r2et", prefix: str = "action ") -> str:
    """``method`` against Copy on each group whose name starts with ``prefix`` (the benchmark's
    action groups, or ``pair `` for character pairs): penetration, contact and semantic error as
    ratios to Copy's on the same windows."""
    rows = results["methods"].get(method, {})
    copy = results["methods"].get("copy", {})
    lines = [f"| {prefix.strip().capitalize()} | Frames | Pen. % (Copy) | Pen. ×Copy | Contact ×Copy | Sem. ×Copy |",
             "|---|---:|---:|---:|---:|---:|"]
    for group in sorted(g for g in rows if g.startswith(prefix)):
        r, c = rows[group], copy.get(group, {})
        lines.append(f"| {group[len(prefix):]} | {r.get('frames', '–')} | "
                     f"{_f(r['penetration_pct'], '{:.2f}')} ({_f(c.get('penetration_pct'), '{:.2f}')}) | "
                     f"{_ratio(r, c, 'penetration_pct')} | {_ratio(r, c, 'contact_cm')} | {_ratio(r, c, 'semantic_x1000')} |")
    return "\n".join(lines)


MOTIONS = (
    "Trained on `dataset-2` of the Bandai Namco Research Motion Dataset (one capture studio, its "
    "performers and skeleton: locomotion, gestures and everyday actions in several styles). Validated "
    "on `dataset-1-subset` of the same archive: other clips and performers, but the same studio and "
    "skeleton, so the validation figures do not show how the networks carry over to other capture labs; "
    "no action group was held out in training. At inference the do-no-harm checks "
    "(`core/residual_checks.py`) keep a correction only where a frame gives a reason for it, which is "
    "what protects motions unlike these."
)


def _stage_seconds(stage_seconds: dict, n: int) -> float:
    """A stage's seconds from the trainer's ``stage_seconds`` (keys ``stage1``; older ``1``)."""
    for key in (f"stage{n}", str(n), n):
        if key in stage_seconds:
            return float(stage_seconds[key])
    return 0.0


def card(meta: dict, config: dict, results: dict | None, weights: Path, note: str | None = None,
         skeleton: dict | None = None) -> str:
    td = meta.get("training_data", {})
    minutes = meta.get("training_seconds", 0) / 60
    stage = meta.get("stage_seconds", {})
    out = [
        f"# {meta.get('name', 'R²ET')} — model card", "",
        f"`{weights.name}` (PyTorch, {weights.stat().st_size / 1e6:.1f} MB) and `{weights.with_suffix('.npz').name}` "
        "(the same weights as numpy arrays, for Blender without torch).", "",
        "## Licence", "",
        "**Non-commercial use only.** These weights were trained on the Bandai Namco Research Motion Dataset "
        "(© 2022 Bandai Namco Research Inc., CC BY-NC 4.0) and inherit its non-commercial restriction "
        "(attribution: Bandai Namco Research Inc.). The bundled characters used for training are CC0-1.0, and so is "
        "`performer_bodies.npz` beside the weights: the templates of the body fitted to a performer without a mesh "
        "(the cast's average man and woman, `python -m r2et_blender.assets.performer_templates`).", "",
        "## Training", "",
        f"- Data: {td.get('clips', '?')} clips, {td.get('frames', '?'):,} frames at 30 fps, "
        f"{td.get('windows', '?'):,} windows of 60 frames (`dataset-2`), played on the training characters "
        f"{', '.join(td.get('characters', []))}.",
        f"- Preset `{meta.get('train_config', {}).get('preset', '?')}`; model widths in the config below; "
        f"{meta.get('steps', '?')} steps in stages {', '.join(map(str, meta.get('stages', [])))}.",
        f"- Training time: {minutes:.1f} min on this project's 2-core CPU machine "
        f"(stage 1 {_stage_seconds(stage, 1) / 60:.1f} min, stage 2 {_stage_seconds(stage, 2) / 60:.1f} min, "
        f"{meta.get('torch_threads', '?')} torch threads, torch {meta.get('torch', '?')}).",
        f"- Commit: `{meta.get('git_commit', '?')}`, {meta.get('date', '')}.",
        "- Reproduce: `python -m r2et_blender dataset`, then "
        f"`python -m r2et_blender train --preset {meta.get('train_config', {}).get('preset', 'cpu')} --out runs/r2et_cpu` "
        "(seeded; `--resume` continues an interrupted run).", "",
    ]
    if note:
        out[-1:-1] = [f"- Provenance: {note}"]
    if results is not None:
        out += ["## Validation benchmark", "",
                f"Unseen characters × unseen motions: {results['windows']} windows of 120 frames from `dataset-1-subset`, "
                f"{len(results['pairs'])} ordered pairs of the validation cast ({results.get('pairs_per_window')} per window), "
                f"mesh measures every {results['frame_step']} frames (`python -m r2et_blender bench --split val`).", "",
                bench_table(results), "",
                "### Do no harm (against Copy on the same windows)", "", harm_table(results), "",
                "### Each action group of the validation motions (full R²ET)", "", group_table(results), ""]
    if skeleton is not None:
        out += ["### The performer as a skeleton only (as from a BVH file)", "",
                "The same protocol with the methods given the performer's skeleton without its mesh "
                "(`bench --split val --performer skeleton`): R²ET fits a body to it "
                "(`core/performer_body.py`) to find its contacts; the measures still use the performer's "
                "real body, whose girth a skeleton does not tell.", "",
                bench_table(skeleton), "", group_table(skeleton), ""]
    out += ["## Motion distributions", "", MOTIONS, ""]
    out += ["## Config", "", "```json", json.dumps(config, indent=1), "```", ""]
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, required=True)
    ap.add_argument("--bench", type=Path, default=None)
    ap.add_argument("--bench-skeleton", type=Path, default=None,
                    help="results.json of the same benchmark with --performer skeleton")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--note", default=None, help="a provenance line for the card (how these weights were made)")
    args = ap.parse_args(argv)
    from ..r2et.model_io import load_model

    model, config, meta = load_model(args.weights)
    results = json.loads(args.bench.read_text()) if args.bench else None
    skeleton = json.loads(args.bench_skeleton.read_text()) if args.bench_skeleton else None
    text = card(meta, config.to_dict() if hasattr(config, "to_dict") else dict(config), results, args.weights,
                args.note, skeleton)
    out = args.out or args.weights.parent / "README.md"
    out.write_text(text)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
