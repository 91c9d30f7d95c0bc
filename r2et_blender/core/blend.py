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
from .types import RetargetResult, Rig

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
    return _nlerp(q_sem, q_shape, blend_factors(w, strength, joint_weights, joint_modes))


def _nlerp(q_sem, q_shape, t) -> np.ndarray:
    """Per joint: ``q_shape`` put in ``q_sem``'s hemisphere, interpolated with factor ``t`` (…, 22),
    renormalised (float64)."""
    a = np.asarray(q_sem, dtype=np.float64)
    b = np.asarray(q_shape, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)[..., None]
    b = np.where(np.sum(a * b, axis=-1, keepdims=True) < 0, -b, b)
    q = (1.0 - t) * a + t * b
    return q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)


def reblend(info: Mapping[str, Any] | RetargetResult, strength: float | None = None, joint_weights=None,
            joint_modes=None) -> np.ndarray:
    """New final rotations (T, 22, 4) from an R²ET result's cached intermediates (its ``info``),
    without torch. ``strength`` defaults to the one the result was made with."""
    q_sem, q_shape, w, k = _intermediates(info, strength)
    return blend_numpy(q_sem, q_shape, w, k, joint_weights, joint_modes)


def _intermediates(info, strength):
    """(q_sem, q_shape, w, strength) of an R²ET result or its ``info``; ``strength`` None = the
    run's own."""
    if isinstance(info, RetargetResult):
        info = info.info
    try:
        q_sem, q_shape, w = info["q_sem"], info["q_shape"], info["w"]
    except KeyError:
        raise R2ETError("this result holds no R²ET intermediates to re-blend") from None
    return q_sem, q_shape, w, (info.get("strength", 0.8) if strength is None else strength)


# ============================================================================ per-frame settings

BALANCE_JOINTS: tuple[int, ...] = skeleton.SHAPE_JOINTS
"""The joints a re-blend can change: the ones the shape module moves (elsewhere ``q_shape`` is
``q_sem``, so no weight has any effect there)."""


def _frames_array(value, num_frames: int, name: str) -> np.ndarray | None:
    """A per-frame (T, 22) array, or None when ``value`` is a static setting."""
    if not isinstance(value, np.ndarray) or value.ndim != 2:
        return None
    if value.shape != (num_frames, NUM_JOINTS):
        raise R2ETError(f"{name} per frame must be ({num_frames}, {NUM_JOINTS}), got {value.shape}")
    return value


def per_frame_coefficients(num_frames: int, strength=0.8, joint_weights=None, joint_modes=None
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Blend settings that may change over time, as arrays: ``(k (T, 1), weights (T, 22),
    fixed (T, 22) bool)``.

    ``strength``: one value or one per frame (T,). ``joint_weights``: anything
    :func:`blend_coefficients` accepts, or an array (T, 22). ``joint_modes``: anything
    :func:`blend_coefficients` accepts, a bool array (22,) or (T, 22) (True = ``fixed``), or a
    string array (T, 22) of modes.
    """
    t = int(num_frames)
    k = np.asarray(strength, dtype=np.float64)
    if k.ndim == 0:
        k = np.full(t, float(k))
    if k.shape != (t,):
        raise R2ETError(f"strength per frame must be ({t},), got {k.shape}")
    weights = _frames_array(joint_weights, t, "joint_weights")
    if weights is None:
        weights = np.broadcast_to(blend_coefficients(joint_weights, None)[0], (t, NUM_JOINTS))
    weights = np.asarray(weights, dtype=np.float64)
    if isinstance(joint_modes, np.ndarray) and joint_modes.dtype == bool:
        if joint_modes.shape not in ((NUM_JOINTS,), (t, NUM_JOINTS)):
            raise R2ETError(f"joint_modes as flags must be ({NUM_JOINTS},) or ({t}, {NUM_JOINTS}), "
                            f"got {joint_modes.shape}")
        fixed = joint_modes
    else:
        modes = _frames_array(joint_modes, t, "joint_modes")
        if modes is None:
            fixed = blend_coefficients(None, joint_modes)[1]
        else:
            bad = sorted({str(m) for m in np.unique(modes)} - set(BLEND_MODES))
            if bad:
                raise R2ETError(f"unknown blend mode(s) {', '.join(bad)}; use {' or '.join(BLEND_MODES)}")
            fixed = modes == "fixed"
    return k[:, None], weights, np.broadcast_to(np.asarray(fixed, dtype=bool), (t, NUM_JOINTS))


def blend_factors_per_frame(w, strength=0.8, joint_weights=None, joint_modes=None) -> np.ndarray:
    """:func:`blend_factors` with settings that may change per frame (see
    :func:`per_frame_coefficients`). ``w``: (T, 22) gate weights. Returns t (T, 22) in [0, 1]."""
    w = np.asarray(w, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] != NUM_JOINTS:
        raise R2ETError(f"w must be (T, {NUM_JOINTS}), got {w.shape}")
    k, weights, fixed = per_frame_coefficients(w.shape[0], strength, joint_weights, joint_modes)
    return np.where(fixed, np.clip(weights, 0.0, 1.0), np.clip(k * weights * w, 0.0, 1.0))


def blend_numpy_per_frame(q_sem, q_shape, w, strength=0.8, joint_weights=None, joint_modes=None) -> np.ndarray:
    """:func:`blend_numpy` over a clip (T, 22, 4) with blend settings that may change per frame
    (animated sliders): ``strength`` (T,), ``joint_weights`` (T, 22), ``joint_modes`` (T, 22) (see
    :func:`per_frame_coefficients`); static settings give exactly :func:`blend_numpy`'s result."""
    return _nlerp(q_sem, q_shape, blend_factors_per_frame(w, strength, joint_weights, joint_modes))


def blend_joints_per_frame(q_sem, q_shape, w, strength, joint_weights, joint_modes, joints) -> np.ndarray:
    """:func:`blend_numpy_per_frame` for the joints ``joints`` (n,) alone: (T, n, 4), the same
    values as the full blend's columns (the blend is per joint)."""
    w = np.asarray(w, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] != NUM_JOINTS:
        raise R2ETError(f"w must be (T, {NUM_JOINTS}), got {w.shape}")
    k, weights, fixed = per_frame_coefficients(w.shape[0], strength, joint_weights, joint_modes)
    weights = weights[:, joints]
    f = np.where(fixed[:, joints], np.clip(weights, 0.0, 1.0), np.clip(k * weights * w[:, joints], 0.0, 1.0))
    return _nlerp(np.asarray(q_sem)[:, joints], np.asarray(q_shape)[:, joints], f)


def reblend_per_frame(info: Mapping[str, Any] | RetargetResult, strength=None, joint_weights=None,
                      joint_modes=None) -> np.ndarray:
    """:func:`reblend` with settings that may change per frame (see :func:`per_frame_coefficients`)."""
    q_sem, q_shape, w, k = _intermediates(info, strength)
    return blend_numpy_per_frame(q_sem, q_shape, w, k, joint_weights, joint_modes)


def balance_weights(gain, fixed_weight, fixed) -> np.ndarray:
    """The one per-joint weight :func:`blend_factors` takes, from the balance panel's two
    sliders: ``fixed_weight`` where the joint's mode is ``fixed``, its ``gain`` where it is
    ``learned``. Broadcasts (e.g. (T, 22) arrays)."""
    return np.where(np.asarray(fixed, dtype=bool), np.asarray(fixed_weight, dtype=np.float64),
                    np.asarray(gain, dtype=np.float64))


# ============================================================================ written results


def _canonical_ancestors(j: int) -> set[int]:
    out = set()
    while j >= 0:
        out.add(j)
        j = skeleton.PARENTS[j]
    return out


def bones_moved_by(rig: Rig, joints=BALANCE_JOINTS) -> list[int]:
    """Bones of ``rig`` whose rotation keys (as the key writer writes them,
    :func:`.rig.pose_from_result`) change when the rotations of ``joints`` change: the bones
    mapped to those joints; a mapped bone whose rig parent is its canonical parent's bone (or
    a chain of unmapped bones below it) depends on its own joint only, plus the joints its rig
    lacks between it and that parent (e.g. a missing shoulder). A mapped bone under another
    mapped ancestor than its canonical parent depends on both chains. Indices, ascending."""
    joints = set(int(j) for j in joints)
    bone_joint = {int(b): j for j, b in enumerate(rig.joint_bones) if b >= 0}
    present = np.asarray(rig.joint_bones) >= 0
    out = []
    for b, j in sorted(bone_joint.items()):
        a = int(rig.parents[b])
        while a >= 0 and a not in bone_joint:
            a = int(rig.parents[a])
        ja = bone_joint.get(a, -1)
        deps, p = {j}, skeleton.PARENTS[j]
        while p >= 0 and not present[p]:
            deps.add(p)
            p = skeleton.PARENTS[p]
        if p != ja:  # the rig's hierarchy differs from the canonical one here
            deps |= _canonical_ancestors(j) | (_canonical_ancestors(ja) if ja >= 0 else set())
        if deps & joints:
            out.append(b)
    return out


def bone_closure(rig: Rig, bones) -> list[int]:
    """``bones``, every ancestor of theirs and the hips' bone with its ancestors (what
    :func:`.rig.pose_from_result` needs to pose them), ascending (parents before children)."""
    keep: set[int] = set()
    start = [int(b) for b in bones]
    if rig.joint_bones[0] >= 0:
        start.append(int(rig.joint_bones[0]))
    for b in start:
        while b >= 0 and b not in keep:
            keep.add(b)
            b = int(rig.parents[b])
    return sorted(keep)


def sub_rig(rig: Rig, bones) -> Rig:
    """The part of ``rig`` made of ``bones`` (closed under parents, see :func:`bone_closure`),
    re-indexed in the given (ascending) order; joints mapped elsewhere become absent (-1). Posing
    it with :func:`.rig.pose_from_result` gives these bones exactly the rotations the full rig
    gives them, at a fraction of the cost."""
    keep = [int(b) for b in bones]
    index = {b: i for i, b in enumerate(keep)}
    parents = [index.get(int(rig.parents[b]), -1) for b in keep]
    if any(p < 0 <= rig.parents[b] for b, p in zip(keep, parents)):
        raise R2ETError("sub_rig needs the bones' parents too (see bone_closure)")
    pick = np.asarray(keep, dtype=np.int64)
    names = [rig.bone_names[b] for b in keep]
    return Rig(
        name=rig.name, bone_names=names, parents=np.asarray(parents, dtype=np.int64),
        rest_rotations=rig.rest_rotations[pick], rest_heads=rig.rest_heads[pick],
        rest_matrices=rig.rest_matrices[pick], world_from_armature=rig.world_from_armature,
        joint_bones=np.array([index.get(int(b), -1) for b in rig.joint_bones], dtype=np.int64),
        alignment=rig.alignment[pick], tpose_offsets=rig.tpose_offsets,
        connected=None if rig.connected is None else np.asarray(rig.connected)[pick],
        tpose_positions=rig.tpose_positions,
        mapping={k: v for k, v in rig.mapping.items() if v in names},
        preset=rig.preset, reference=rig.reference,
    )
