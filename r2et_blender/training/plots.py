"""Loss curves of a training run (matplotlib, Agg backend: no display needed)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["plot_curves"]

_PANELS = (
    ("stage 1", 1, ("total", "adv", "rec", "rot", "sem")),
    ("stage 1 discriminator", 1, ("d_loss", "d_real", "d_fake")),
    ("stage 2", 2, ("total", "adv", "cons", "rot", "reg")),
    ("stage 2 shape terms", 2, ("R_left_arm", "R_right_arm", "R_left_leg", "R_right_leg", "attract")),
)


def _smooth(y: np.ndarray, n: int) -> np.ndarray:
    if n <= 1 or len(y) < n:
        return y
    k = np.ones(n) / n
    pad = np.concatenate([np.full(n - 1, y[0]), y])
    return np.convolve(pad, k, mode="valid")


def plot_curves(rows, path) -> Path:
    """Plot the logged rows (dicts of the CSV columns) to ``path`` (PNG); returns the path."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    path = Path(path)
    fig, axes = plt.subplots(2, 2, figsize=(12, 8))
    for ax, (title, stage, keys) in zip(axes.ravel(), _PANELS):
        sel = [r for r in rows if int(float(r["stage"])) == stage]
        ax.set_title(title)
        ax.set_xlabel("step")
        if not sel:
            ax.text(0.5, 0.5, "not run yet", ha="center", va="center", transform=ax.transAxes)
            continue
        x = np.array([int(float(r["step"])) for r in sel])
        positive = True
        for k in keys:
            vals = [r.get(k, "") for r in sel]
            if any(v in ("", None) for v in vals):
                continue
            y = np.array([float(v) for v in vals])
            if not np.isfinite(y).any():
                continue
            ax.plot(x, _smooth(y, max(1, len(y) // 100)), label=k, lw=1)
            positive &= bool(np.all(y[np.isfinite(y)] >= 0))
        if positive and "discriminator" not in title:
            ax.set_yscale("symlog", linthresh=1e-4)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    tmp.replace(path)
    return path
