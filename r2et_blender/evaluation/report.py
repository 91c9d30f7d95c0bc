"""Benchmark outputs: ``results.md`` (a Table-1-style table per split) and plots."""
from __future__ import annotations

from pathlib import Path

COLUMNS = [
    ("Pen. %", "penetration_pct", "{:.2f}"),
    ("Contact cm", "contact_cm", "{:.2f}"),
    ("Kept %", "contact_kept_pct", "{:.0f}"),
    ("Sem. ×1000", "semantic_x1000", "{:.3f}"),
    ("MSE", "mse", "{:.3f}"),
    ("Local MSE", "local_mse", "{:.3f}"),
    ("Jitter ×Copy", "jitter_vs_copy", "{:.2f}"),
    ("Foot skate cm/f", "foot_skate_cm_per_frame", "{:.2f}"),
    ("FPS", "fps", "{:.0f}"),
]


def _fmt(value, pattern: str) -> str:
    return "–" if value is None else pattern.format(value)


def table(results: dict, group: str = "all") -> str:
    lines = ["| Method | " + " | ".join(c[0] for c in COLUMNS) + " |",
             "|---|" + "---:|" * len(COLUMNS)]
    for method, groups in results["methods"].items():
        if group not in groups:
            continue
        row = groups[group]
        lines.append(f"| {method} | " + " | ".join(_fmt(row.get(k), p) for _, k, p in COLUMNS) + " |")
    return "\n".join(lines)


def limb_table(results: dict, group: str = "all") -> str:
    limbs = None
    lines = []
    for method, groups in results["methods"].items():
        by = groups.get(group, {}).get("penetration_by_limb_pct", {})
        if limbs is None:
            limbs = list(by)
            lines = ["| Method | " + " | ".join(limbs) + " |", "|---|" + "---:|" * len(limbs)]
        lines.append(f"| {method} | " + " | ".join(f"{by[k]:.2f}" for k in limbs) + " |")
    return "\n".join(lines)


def markdown(results: dict) -> str:
    first = next(iter(results["methods"].values()))
    groups = [g for g in first if not g.startswith("pair ")]
    out = ["# Benchmark results", "",
           f"{len(results['motions'])} motions, {results['windows']} windows of 120 frames, "
           f"{len(results['pairs'])} ordered character pairs ({results.get('pairs_per_window', len(results['pairs']))} per window); "
           f"mesh measures every {results['frame_step']} frames.",
           "", "Penetration: share of limb vertices inside the posed torso+head (winding number), seams excluded. "
           "Contact: mean distance (cm) of B's hand to its body over the frames where A's hand touches A's body; "
           "Kept: share of those within 2 cm. Semantic: row-normalised joint-distance matrices, squared L2 ×1000. "
           "MSE: squared joint error against Copy (cm²) / height (cm). Jitter: acceleration relative to Copy.", ""]
    for g in groups:
        out += [f"## {g}", "", table(results, g), "", "Penetration per limb (%):", "", limb_table(results, g), ""]
    return "\n".join(out)


def plots(results: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    paths = []
    methods = list(results["methods"])
    limbs = list(next(iter(results["methods"].values()))["all"]["penetration_by_limb_pct"])
    fig, ax = plt.subplots(figsize=(7, 3.5))
    width = 0.8 / max(len(methods), 1)
    for i, m in enumerate(methods):
        vals = [results["methods"][m]["all"]["penetration_by_limb_pct"][k] for k in limbs]
        ax.bar(np.arange(len(limbs)) + i * width, vals, width, label=m)
    ax.set_xticks(np.arange(len(limbs)) + 0.4 - width / 2, [k.replace("_", " ") for k in limbs])
    ax.set_ylabel("penetrating vertices (%)")
    ax.set_title("Penetration per limb")
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "penetration_by_limb.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)

    traces = results.get("traces", {})
    if traces:
        fig, ax = plt.subplots(figsize=(7, 3.5))
        first = next(iter(traces.values()))
        ax.plot(np.array(first["source_left_hand_height_m"]) * 100, "k--", label="source (A)")
        for m, tr in traces.items():
            ax.plot(np.array(tr["left_hand_height_m"]) * 100, label=m)
        for f in first["contact_frames"]:
            ax.axvline(f, color="0.85", lw=3, zorder=0)
        ax.set_xlabel("frame")
        ax.set_ylabel("left hand height (cm)")
        ax.set_title(f"{first['window']}: {first['pair'][0]} → {first['pair'][1]}\n(grey: A's hand on its body)",
                     fontsize=9)
        ax.legend(fontsize=8)
        fig.tight_layout()
        paths.append(out / "left_hand_height.png")
        fig.savefig(paths[-1], dpi=120)
        plt.close(fig)
    return paths
