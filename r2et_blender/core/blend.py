"""Blending the two R²ET outputs per joint (the balancing weights), in numpy only.

Used by the model (training and inference) and by the add-on, which re-blends cached
intermediates when the animator moves a slider, without torch and without running the networks.
Quaternions (w, x, y, z); 22 canonical joints.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from . import skeleton
from .errors import R2ETError
from .types import RetargetResult

NUM_JOINTS = skeleton.NUM_JOINTS

BLEND_MODES = ("learned", "fixed")


def _per_joint(value, default, name: str, kind) -> list:
    """None | scalar | sequence of 22 | {joint name or index: value} → list of 22 values."""
    out = [default] * NUM_JOINTS
    if value is None:
        return out
    if isinstance(value, (str, int, float, np.floating, np.integer)) and not isinstance(value, bool):
        return [kind(value)] * NUM_JOINTS
    if isinstance(value, Mapping):
        for key, v in value.items():
            if isinstance(key, str):
                if key not in skeleton.JOINT_INDEX:
                    raise R2ETError(f"{name}: unknown joint '{key}'")
                idx = skeleton.JOINT_INDEX[key]
            else:
                idx = int(key)
                if not 0 <= idx < NUM_JOINTS:
                    raise R2ETError(f"{name}: joint index {idx} out of range")
            out[idx] = kind(v)
        return out
    seq = list(np.asarray(value).tolist()) if isinstance(value, np.ndarray) else list(value)
    if len(seq) != NUM_JOINTS:
        raise R2ETError(f"{name} needs {NUM_JOINTS} values, got {len(seq)}")
    return [kind(v) for v in seq]


def blend_coefficients(joint_weights=None, joint_modes=None) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint user weights (22,) float64 and the ``fixed`` mask (22,) bool.

    ``joint_weights`` and ``joint_modes`` each accept None, one value for every joint, a sequence
    of 22 values, or a mapping from joint name (or index) to value; unnamed joints get weight 1
    and mode ``learned``.
    """
    weights = np.asarray(_per_joint(joint_weights, 1.0, "joint_weights", float), dtype=np.float64)
    modes = _per_joint(joint_modes, "learned", "joint_modes", str)
    bad = sorted({m for m in modes if m not in BLEND_MODES})
    if bad:
        raise R2ETError(f"unknown blend mode(s) {', '.join(bad)}; use {' or '.join(BLEND_MODES)}")
    return weights, np.array([m == "fixed" for m in modes])


def blend_factors(w, strength: float = 0.8, joint_weights=None, joint_modes=None) -> np.ndarray:
    """Interpolation factors t (…, 22) in [0, 1] from gate weights w (…, 22) (numpy only)."""
    weights, fixed = blend_coefficients(joint_weights, joint_modes)
    w = np.asarray(w, dtype=np.float64)
    return np.where(fixed, np.clip(weights, 0.0, 1.0), np.clip(float(strength) * weights * w, 0.0, 1.0))


def blend_numpy(q_sem, q_shape, w, strength: float = 0.8, joint_weights=None, joint_modes=None) -> np.ndarray:
    """Final rotations (…, 22, 4): per joint, ``q_shape`` is put in ``q_sem``'s hemisphere, the two
    are interpolated with factor t (:func:`blend_factors`: k·gain·w for ``learned`` joints, the
    user weight for ``fixed`` ones) and the result is renormalised (nlerp). Pure numpy (float64),
    so cached intermediates can be re-blended without torch and without running the networks.
    """
    a = np.asarray(q_sem, dtype=np.float64)
    b = np.asarray(q_shape, dtype=np.float64)
    t = blend_factors(w, strength, joint_weights, joint_modes)[..., None]
    b = np.where(np.sum(a * b, axis=-1, keepdims=True) < 0, -b, b)
    q = (1.0 - t) * a + t * b
    return q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)


def reblend(info: Mapping[str, Any] | RetargetResult, strength: float | None = None, joint_weights=None,
            joint_modes=None) -> np.ndarray:
    """New final rotations (T, 22, 4) from an R²ET result's cached intermediates (its ``info``),
    without torch. ``strength`` defaults to the one the result was made with."""
    if isinstance(info, RetargetResult):
        info = info.info
    try:
        q_sem, q_shape, w = info["q_sem"], info["q_shape"], info["w"]
    except KeyError:
        raise R2ETError("this result holds no R²ET intermediates to re-blend") from None
    k = info.get("strength", 0.8) if strength is None else strength
    return blend_numpy(q_sem, q_shape, w, k, joint_weights, joint_modes)
