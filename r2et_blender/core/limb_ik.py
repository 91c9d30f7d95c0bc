"""Closed-form two-bone IK on the canonical skeleton, for any chain of three joints (upper arm,
forearm, hand; thigh, shin, foot).

The chain's end reaches a target: the middle joint (elbow, knee) stays in the plane of the chain's
root, the target and a hint (default: where the pose had the middle joint, so the limb bends to
the side it bent), the two bone lengths are kept, and a target out of reach is approached along
the line to it. The end joint keeps its world orientation (its local rotation absorbs the change),
so whatever hangs below it (the hand's contact point, the toes) moves with it rigidly.

Frames and units: local rotations (T, 22, 4) (w, x, y, z), targets and hints (T, 3) in the pose's
world frame with the root at the origin; any length unit. numpy only.
"""
from __future__ import annotations

import numpy as np

from . import kinematics
from . import quaternion as Q
from . import skeleton

__all__ = ["two_bone_ik"]


def two_bone_ik(q, offsets, chain: tuple[int, int, int], end_target, hint=None, bend=None) -> np.ndarray:
    """``q`` (T, 22, 4) with the chain's first two joints turned so that its end joint reaches
    ``end_target`` (T, 3). ``chain``: (upper, middle, end) joint indices, each the parent of the
    next. ``hint`` (T, 3): a point the middle joint should bend towards (default: the pose's middle
    joint). ``bend`` (T, 3) or (3,): the direction to bend to where the hint lies on the line from
    the chain's root to the target (a straight limb); default −Y, or +Z for a target straight
    above or below."""
    q = np.array(q, dtype=np.float64)
    up, mid, end = chain
    world, pos = kinematics.forward_kinematics(q, offsets, root_position=np.zeros((len(q), 3)))
    s, e, w = pos[:, up], pos[:, mid], pos[:, end]
    a = np.linalg.norm(e - s, axis=-1)
    b = np.linalg.norm(w - e, axis=-1)
    to = np.asarray(end_target, dtype=np.float64) - s
    dist = np.linalg.norm(to, axis=-1)
    u = to / np.maximum(dist, 1e-9)[:, None]
    d = np.clip(dist, np.abs(a - b) + 1e-6, a + b - 1e-6)
    h = (e if hint is None else np.asarray(hint, dtype=np.float64)) - s
    v = h - (h * u).sum(-1, keepdims=True) * u
    bad = np.linalg.norm(v, axis=-1) < 1e-6
    if bad.any():
        if bend is None:
            alt = np.where(np.abs(u[:, 1:2]) > 0.9, np.array([0.0, 0.0, 1.0]), np.array([0.0, -1.0, 0.0]))
        else:
            alt = np.broadcast_to(np.asarray(bend, dtype=np.float64), u.shape)
        v = np.where(bad[:, None], alt - (alt * u).sum(-1, keepdims=True) * u, v)
    v = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)
    x = (a ** 2 - b ** 2 + d ** 2) / (2.0 * d)
    r = np.sqrt(np.maximum(a ** 2 - x ** 2, 0.0))
    e_new = s + x[:, None] * u + r[:, None] * v
    w_new = s + d[:, None] * u
    d1 = Q.between_vectors(e - s, e_new - s)
    up_world = Q.multiply(d1, world[:, up])
    d2 = Q.between_vectors(Q.rotate(d1, w - e), w_new - e_new)
    mid_world = Q.multiply(d2, Q.multiply(d1, world[:, mid]))
    parent = world[:, skeleton.PARENTS[up]]
    q[:, up] = Q.normalize(Q.multiply(Q.inverse(parent), up_world))
    q[:, mid] = Q.normalize(Q.multiply(Q.inverse(up_world), mid_world))
    q[:, end] = Q.normalize(Q.multiply(Q.inverse(mid_world), world[:, end]))
    return q
