"""Animation curves evaluated in bulk, as Blender evaluates an F-curve's keyframes (bpy-free).

The scene reader samples a source action here instead of changing the scene frame once per
frame (a frame change re-evaluates the whole dependency graph, ~1.5 ms each): the keyframes
of every curve are passed as flat arrays and all (curve, time) pairs are evaluated at once.

Covered, like Blender's ``fcurve_eval_keyframes``: constant extrapolation before the first and
after the last key; a time within :data:`EXACT_FRAMES` of a key gives that key's value; between
keys the interpolation of the segment's left key: ``CONSTANT`` (the left value), ``LINEAR``,
``BEZIER`` (handles clamped to the segment as ``BKE_fcurve_correct_bezpart`` does, the cubic in
time solved for the curve parameter, then the cubic in value). Anything else (other
interpolations, easing, modifiers, cycles, linear extrapolation) is the caller's to detect and
leave to Blender. Times are in frames; values in the curve's units.

Written here rather than taken from a library: no shipped module (numpy, mathutils) evaluates
Blender's keyframe segments, and scipy's piecewise polynomials are neither shipped with Blender
nor parameterised by Blender's handles.
"""
from __future__ import annotations

import numpy as np

CONSTANT, LINEAR, BEZIER = 0, 1, 2
"""Indices of Blender's keyframe ``interpolation`` enum that :func:`evaluate` handles."""

EXACT_FRAMES = 1e-4
"""A time this close to a key (frames) takes the key's value (the threshold of the binary search in Blender's
keyframe evaluation)."""


def supported(interpolation: np.ndarray, counts: np.ndarray | None = None) -> bool:
    """Whether every segment (each key but a curve's last, whose interpolation is unused) is one
    that :func:`evaluate` handles; ``counts``: keys per curve of the concatenated
    ``interpolation`` (default: one curve)."""
    ipo = np.asarray(interpolation)
    counts = np.array([len(ipo)]) if counts is None else np.asarray(counts)
    seg = np.ones(len(ipo), dtype=bool)
    seg[np.cumsum(counts)[counts > 0] - 1] = False
    return bool(np.all(((ipo == CONSTANT) | (ipo == LINEAR) | (ipo == BEZIER)) | ~seg))


def evaluate(counts: np.ndarray, co: np.ndarray, times: np.ndarray, interpolation: np.ndarray | None = None,
             left: np.ndarray | None = None, right: np.ndarray | None = None) -> np.ndarray:
    """Values ``(C, T)`` of C curves at T times.

    ``counts``: (C,) keys per curve (each ≥ 1); ``co``: (K, 2) key (frame, value), the curves'
    keys concatenated, each curve's frames ascending; ``interpolation``: (K,) per key (default
    all ``LINEAR``); ``left`` / ``right``: (K, 2) the keys' handles, needed only where a segment
    is ``BEZIER``; ``times``: (T,) frames.
    """
    counts = np.asarray(counts, dtype=np.int64)
    co = np.asarray(co, dtype=np.float64).reshape(-1, 2)
    times = np.asarray(times, dtype=np.float64)
    c, t = len(counts), len(times)
    if c == 0:
        return np.zeros((0, t))
    if np.any(counts < 1) or counts.sum() != len(co):
        raise ValueError("every curve needs at least one key and counts must add up to the keys given")
    x, y = co[:, 0], co[:, 1]
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    last = start + counts - 1
    # One sorted axis for all curves: curve i's frames shifted by i · span, so a single
    # searchsorted finds every (curve, time) segment.
    lo = min(x.min(), times.min()) if t else x.min()
    span = max(x.max(), times.max() if t else x.max()) - lo + 1.0
    shift = np.repeat(np.arange(c) * span, counts)
    key_axis = (x - lo) + shift
    query = (times[None, :] - lo) + (np.arange(c) * span)[:, None]
    nxt = np.searchsorted(key_axis, query, side="right")  # first key after the time
    nxt = np.minimum(np.maximum(nxt, start[:, None] + 1), last[:, None])  # a segment inside the curve
    prv = np.maximum(nxt - 1, start[:, None])  # one-key curves: prv == nxt
    tt = np.broadcast_to(times[None, :], (c, t))
    x0, x1, y0, y1 = x[prv], x[nxt], y[prv], y[nxt]
    ipo = np.full(len(co), LINEAR, dtype=np.int64) if interpolation is None else np.asarray(interpolation)
    seg = ipo[prv]
    out = y0.copy()  # CONSTANT segments, zero-length segments
    dur = x1 - x0
    lin = (seg == LINEAR) & (dur > 0)
    frac = np.divide(tt - x0, dur, out=np.zeros_like(tt), where=dur > 0)
    out[lin] = (y0 + frac * (y1 - y0))[lin]
    bez = (seg == BEZIER) & (dur > 0)
    if bez.any():
        if left is None or right is None:
            raise ValueError("bezier segments need the keys' handles")
        left = np.asarray(left, dtype=np.float64).reshape(-1, 2)
        right = np.asarray(right, dtype=np.float64).reshape(-1, 2)
        out[bez] = _bezier(x0[bez], y0[bez], right[prv[bez]], left[nxt[bez]], x1[bez], y1[bez], tt[bez])
    # Outside the keys: the end values (constant extrapolation); near a key: the key's value.
    first_x, last_x = x[start][:, None], x[last][:, None]
    out = np.where(tt <= first_x, y[start][:, None], out)
    out = np.where(tt >= last_x, y[last][:, None], out)
    near_prev = np.abs(tt - x0) <= EXACT_FRAMES
    near_next = np.abs(tt - x1) <= EXACT_FRAMES
    out = np.where(near_next, y1, out)
    return np.where(near_prev, y0, out)


def _bezier(x0, y0, h0, h1, x1, y1, t_query, iterations: int = 60) -> np.ndarray:
    """One bezier segment per element: keys (x0, y0), (x1, y1), the left key's right handle
    ``h0`` and the right key's left handle ``h1`` ((N, 2) each), evaluated at ``t_query``."""
    h0x, h0y, h1x, h1y = h0[:, 0].copy(), h0[:, 1].copy(), h1[:, 0].copy(), h1[:, 1].copy()
    length = x1 - x0
    # BKE_fcurve_correct_bezpart: a handle longer (in time) than the segment is scaled back to
    # the segment's length, so the curve cannot loop back in time.
    for hx, hy, kx, ky in ((h0x, h0y, x0, y0), (h1x, h1y, x1, y1)):
        reach = np.abs(kx - hx)
        over = reach > length
        fac = np.divide(length, reach, out=np.ones_like(reach), where=over)
        hx[over] = (kx - fac * (kx - hx))[over]
        hy[over] = (ky - fac * (ky - hy))[over]
    # x(u) = a u³ + b u² + c u + x0 on u ∈ [0, 1], monotone after the correction: the u with
    # x(u) = t_query by Newton steps kept inside a shrinking bracket (bisection when a step leaves it).
    a = x1 - x0 + 3.0 * (h0x - h1x)
    b = 3.0 * (x0 - 2.0 * h0x + h1x)
    c = 3.0 * (h0x - x0)
    target = t_query - x0
    u = np.clip(target / length, 0.0, 1.0)
    lo, hi = np.zeros_like(u), np.ones_like(u)
    tol = 1e-9 * np.maximum(length, 1.0)
    for _ in range(iterations):
        f = ((a * u + b) * u + c) * u - target
        if np.all(np.abs(f) <= tol):
            break
        lo = np.where(f < 0, u, lo)
        hi = np.where(f > 0, u, hi)
        d = (3.0 * a * u + 2.0 * b) * u + c
        step = np.divide(f, d, out=np.full_like(f, np.inf), where=d != 0)
        new = u - step
        u = np.where((new > lo) & (new < hi), new, 0.5 * (lo + hi))
    s = 1.0 - u
    return s ** 3 * y0 + 3.0 * s * s * u * h0y + 3.0 * s * u * u * h1y + u ** 3 * y1
