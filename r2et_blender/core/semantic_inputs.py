"""Extra per-joint inputs of the skeleton-aware module ΔF_s (this project's addition; the
reference feeds it the source rotations and the two skeletons only).

With only the local rotations as input, ΔF_s has to work out from scratch where every joint ends
up on both skeletons before it can tell which joint distances the Copy distorts; the trained cpu
networks never learned that (the figures: ``docs/training.md``). These inputs hand it, in one
pass and without any iteration, what it needs:

- ``torque`` (3 per joint): the gradient of the semantic loss (:func:`semantic_loss`, the
  training's L_sem and the benchmark's measure) of the Copy on the target skeleton with respect to
  a small residual rotation composed on the right of that joint, as a rotation vector in the
  joint's own frame, i.e. exactly the space of the residual the module outputs. It is
  ``R_jᵀ Σ_{k ∈ desc(j)} (p_k − p_j) × ∂L/∂p_k`` (a rotation at j moves its descendants only).
  Dimensionless (the loss is scale-invariant); multiplied by :data:`TORQUE_SCALE`.
- ``position`` (3 per joint): the Copy's joint position on the target, root-centred, in the
  root's frame, divided by the target skeleton's size (sum of its bone lengths) and multiplied by
  :data:`POSITION_SCALE`.

The scales bring both to a standard deviation near 1 on training pairs. Positions in the
canonical frame (Y up, metres); rotations local, T-pose relative, ``(w, x, y, z)``. The numpy
and torch (:func:`..r2et.torch_inputs.semantic_inputs_torch`) versions compute the same numbers (tests compare them, and the torque against autograd).
"""
from __future__ import annotations

import numpy as np

from . import kinematics
from . import quaternion as Q
from . import skeleton

__all__ = ["NUM_INPUTS", "TORQUE_SCALE", "POSITION_SCALE", "descendants", "pairwise_distances", "semantic_matrix",
           "semantic_loss", "position_gradient", "semantic_inputs"]

NUM_INPUTS = 6
"""Per-joint width: torque (3) then position (3)."""
TORQUE_SCALE = 1500.0
POSITION_SCALE = 10.0


def descendants(parents=skeleton.PARENTS) -> np.ndarray:
    """(J, J) float: entry [j, k] = 1 when k is a strict descendant of j."""
    n = len(parents)
    m = np.zeros((n, n))
    for k in range(1, n):
        p = parents[k]
        while p >= 0:
            m[p, k] = 1.0
            p = parents[p]
    return m


_DESC = descendants()


def pairwise_distances(pos: np.ndarray, joints=None) -> np.ndarray:
    """(..., J, C) distances of every joint to ``joints`` (None: all, (..., J, J)) of (..., J, 3)
    positions, in their dtype: square roots of the summed squared coordinate differences, several
    times faster than np.linalg.norm on the do-no-harm checks' many trials."""
    other = pos if joints is None else pos[..., list(joints), :]
    d2 = sum((pos[..., :, None, k] - other[..., None, :, k]) ** 2 for k in range(3))
    return np.sqrt(d2)


def semantic_matrix(pos: np.ndarray) -> np.ndarray:
    """(..., J, J) pairwise joint distances of (..., J, 3) positions, each row divided by its sum
    (in the positions' dtype)."""
    d = pairwise_distances(pos)
    return d / np.maximum(d.sum(-1, keepdims=True), 1e-12)


def semantic_loss(pos: np.ndarray, pos_src: np.ndarray) -> np.ndarray:
    """(...,) per pose: squared L2 norm of the difference of the two semantic matrices."""
    return ((semantic_matrix(pos) - semantic_matrix(pos_src)) ** 2).sum((-1, -2))


def position_gradient(pos: np.ndarray, pos_src: np.ndarray) -> np.ndarray:
    """(..., J, 3) ∂ semantic_loss(pos, pos_src) / ∂pos (analytic).

    With d_ik = |p_i − p_k|, r_i = Σ_k d_ik, S_ik = d_ik / r_i and E = 2 (S − S_src):
    ∂L/∂d_ik (as an entry of row i) = (E_ik − Σ_m E_im S_im) / r_i; d_ik and d_ki are the same
    distance, so ∂L/∂p_i = Σ_k (G_ik + G_ki) (p_i − p_k) / d_ik."""
    d = pairwise_distances(pos)
    r = np.maximum(d.sum(-1, keepdims=True), 1e-12)
    s = d / r
    e = 2.0 * (s - semantic_matrix(pos_src))
    g = (e - (e * s).sum(-1, keepdims=True)) / r
    h = g + np.swapaxes(g, -1, -2)
    # Σ_k c_ik (p_i − p_k) = p_i Σ_k c_ik − (c p)_i with c = h / d (its diagonal 0, where p_i − p_i
    # is): no (..., J, J, 3) difference tensor
    c = h / np.maximum(d, 1e-12)
    idx = np.arange(c.shape[-1])
    c[..., idx, idx] = 0.0
    return pos * c.sum(-1, keepdims=True) - c @ pos


def _size(offsets: np.ndarray) -> np.ndarray:
    return np.linalg.norm(offsets[..., 1:, :], axis=-1).sum(-1)


def semantic_inputs(q: np.ndarray, offsets_src: np.ndarray, offsets_tgt: np.ndarray) -> np.ndarray:
    """(..., J, 6) inputs of ΔF_s for local rotations q (..., J, 4) played on the source skeleton
    (the reference) and copied onto the target skeleton; offsets (..., J, 3) broadcast against
    q's leading dims without the frame axis, e.g. q (B, T, J, 4) with offsets (B, 1, J, 3)."""
    q = np.asarray(q, np.float64)
    offs_a, offs_b = np.asarray(offsets_src, np.float64), np.asarray(offsets_tgt, np.float64)
    zero = np.zeros(q.shape[:-2] + (3,))
    _, pos_a = kinematics.forward_kinematics(q, offs_a, root_position=zero)
    world, pos_b = kinematics.forward_kinematics(q, offs_b, root_position=zero)
    grad = position_gradient(pos_b, pos_a)
    cross = np.cross(pos_b, grad)
    torque_w = _DESC @ cross - np.cross(pos_b, _DESC @ grad)
    torque = Q.rotate(Q.conjugate(world), torque_w)
    rel = Q.rotate(Q.conjugate(world[..., :1, :]), pos_b)
    size = _size(np.broadcast_to(offs_b, q.shape[:-1] + (3,)))[..., None, None]
    return np.concatenate((TORQUE_SCALE * torque, POSITION_SCALE * rel / size), axis=-1)
