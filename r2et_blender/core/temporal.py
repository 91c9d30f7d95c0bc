"""Zero-phase Gaussian smoothing over time (axis 0), numpy only.

Used on R²ET's residual rotations and gate weights at inference (:mod:`.r2et_inference`): the
networks act on every frame independently, so small frame-to-frame wobbles of their residuals
show up as jitter that Copy does not have. Smoothing the residuals (not the motion itself) keeps
the source's own motion detail. Written here rather than taken from scipy because Blender ships
numpy only and the add-on must run in a stock Blender.
"""
from __future__ import annotations

import numpy as np

from . import quaternion as Q

__all__ = ["gaussian_kernel", "smooth", "smooth_rotations", "ease_scales"]


def gaussian_kernel(sigma_frames: float) -> np.ndarray:
    """Normalised Gaussian taps (odd length, ±3σ); ``[1.0]`` for σ ≤ 0."""
    if not sigma_frames > 0:
        return np.ones(1)
    r = max(1, int(np.ceil(3.0 * sigma_frames)))
    x = np.arange(-r, r + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma_frames) ** 2)
    return k / k.sum()


def smooth(x, sigma_frames: float) -> np.ndarray:
    """Gaussian-smoothed copy of ``x`` (T, ...) along axis 0 (reflected at the ends, so a
    constant signal stays constant and the first/last frames are not pulled towards zero)."""
    x = np.asarray(x, dtype=np.float64)
    k = gaussian_kernel(sigma_frames)
    t = x.shape[0]
    if len(k) == 1 or t < 2:
        return x.copy()
    r = len(k) // 2
    idx = np.arange(-r, t + r)
    # reflect without repeating the edge sample; fold repeatedly for very short clips
    period = 2 * (t - 1)
    idx = np.abs(np.mod(idx, period))
    idx = np.where(idx >= t, period - idx, idx)
    padded = x[idx]
    out = np.zeros_like(x)
    for i, w in enumerate(k):
        out += w * padded[i:i + t]
    return out


def smooth_rotations(q, sigma_frames: float) -> np.ndarray:
    """Smoothed unit quaternions (T, ..., 4) (w, x, y, z): made sign-continuous over time, averaged
    with Gaussian weights and renormalised (a good approximation of the rotation mean for the
    small frame-to-frame changes this is used on)."""
    q = Q.make_continuous(np.asarray(q, dtype=np.float64), axis=0)
    return Q.normalize(smooth(q, sigma_frames))


def ease_scales(scale, spread_frames: int) -> np.ndarray:
    """Per-frame scales in [0, 1] (T, ...) eased over time, never above what a frame itself
    chose: the minimum over ±``spread_frames`` frames, then a Gaussian of σ = spread / 2 (capped
    by each frame's own scale), so a correction scaled back on one frame fades out and in over
    its neighbours instead of popping. Values within 1e-9 of 1 become exactly 1 (untouched frames
    stay untouched)."""
    scale = np.asarray(scale, dtype=np.float64)
    if spread_frames <= 0 or len(scale) < 2:
        return scale.copy()
    pad = np.pad(scale, [(spread_frames, spread_frames)] + [(0, 0)] * (scale.ndim - 1), mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(pad, 2 * spread_frames + 1, axis=0)
    out = np.minimum(np.clip(smooth(windows.min(axis=-1), spread_frames / 2.0), 0.0, 1.0), scale)
    return np.where(out > 1.0 - 1e-9, 1.0, out)
