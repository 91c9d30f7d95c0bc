"""Extra per-joint inputs of the skeleton-aware module ΔF_s (this project's addition; the
reference feeds it the source rotations and the two skeletons only).

With only the local rotations as input, ΔF_s has to work out from scratch where every joint ends
up on both skeletons before it can tell which joint distances the Copy distorts; the trained cpu
networks never learned that (semantic error −3 % against Copy on the validation split, −7..−11 %
on training pairs, where a per-clip optimisation of the same objective reaches −61 %). These
inputs hand it, in one pass and without any iteration, what it needs:

- ``torque`` (3 per joint): the gradient of the semantic loss (:func:`semantic_loss`, the
  training's L_sem and the benchmark's measure) of the Copy on the target skeleton with respect to
  a small residual rotation composed on the right of that joint, as a rotation vector in the
  joint's own frame, i.e. exactly the space of the residual the module outputs. It is
  ``R_jᵀ Σ_{k ∈ desc(j)} (p_k − p_j) × ∂L/∂p_k`` (a rotation at j moves its descendants only).
  Dimensionless (the loss is scale-invariant); multiplied by :data:`TORQUE_SCALE`.
- ``position`` (3 per joint): the Copy's joint position on the target, root-centred, in the
  root's frame, divided by the target skeleton's size (sum of its bone lengths) and multiplied by
  :data:`POSITION_SCALE`.

The scales bring both to a standard deviation near 1 on training pairs (measured: torque 0.9,
position 0.7). Positions in the
canonical frame (Y up, metres); rotations local, T-pose relative, ``(w, x, y, z)``. The numpy
and torch versions compute the same numbers (tests compare them, and the torque against autograd).
"""
from __future__ import annotations

import numpy as np

from . import kinematics
from . import quaternion as Q
from . import skeleton

__all__ = ["NUM_INPUTS", "TORQUE_SCALE", "POSITION_SCALE", "descendants", "semantic_matrix",
           "semantic_loss", "position_gradient", "semantic_inputs", "semantic_inputs_torch"]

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


def semantic_matrix(pos: np.ndarray) -> np.ndarray:
    """(..., J, J) pairwise joint distances of (..., J, 3) positions, each row divided by its sum
    (in the positions' dtype; square roots of the summed squared coordinate differences, several
    times faster than np.linalg.norm on the do-no-harm checks' many trials)."""
    x, y, z = pos[..., 0], pos[..., 1], pos[..., 2]
    dx = x[..., :, None] - x[..., None, :]
    dy = y[..., :, None] - y[..., None, :]
    dz = z[..., :, None] - z[..., None, :]
    d = np.sqrt(dx * dx + dy * dy + dz * dz)
    return d / np.maximum(d.sum(-1, keepdims=True), 1e-12)


def semantic_loss(pos: np.ndarray, pos_src: np.ndarray) -> np.ndarray:
    """(...,) per pose: squared L2 norm of the difference of the two semantic matrices."""
    return ((semantic_matrix(pos) - semantic_matrix(pos_src)) ** 2).sum((-1, -2))


def position_gradient(pos: np.ndarray, pos_src: np.ndarray) -> np.ndarray:
    """(..., J, 3) ∂ semantic_loss(pos, pos_src) / ∂pos (analytic).

    With d_ik = |p_i − p_k|, r_i = Σ_k d_ik, S_ik = d_ik / r_i and E = 2 (S − S_src):
    ∂L/∂d_ik (as an entry of row i) = (E_ik − Σ_m E_im S_im) / r_i; d_ik and d_ki are the same
    distance, so ∂L/∂p_i = Σ_k (G_ik + G_ki) (p_i − p_k) / d_ik."""
    diff = pos[..., :, None, :] - pos[..., None, :, :]
    d = np.sqrt(np.einsum("...k,...k->...", diff, diff))  # (no np.linalg.norm: several times slower here)
    r = np.maximum(d.sum(-1, keepdims=True), 1e-12)
    s = d / r
    e = 2.0 * (s - semantic_matrix(pos_src))
    g = (e - (e * s).sum(-1, keepdims=True)) / r
    h = g + np.swapaxes(g, -1, -2)
    return np.einsum("...ik,...ikc->...ic", h / np.maximum(d, 1e-12), diff)  # Σ_k h_ik (p_i − p_k) / d_ik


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


def semantic_inputs_torch(q, offsets_src, offsets_tgt):
    """:func:`semantic_inputs` for torch tensors: q (B, T, J, 4), offsets (B, J, 3) → (B, T, J, 6)
    (no gradient is kept: the inputs depend on the data only)."""
    import torch

    from .torch_ops import forward_kinematics, qrot

    with torch.no_grad():
        offs_a = offsets_src[:, None].to(q.dtype)
        offs_b = offsets_tgt[:, None].to(q.dtype)
        zero = q.new_zeros(q.shape[:-2] + (3,))
        _, pos_a = forward_kinematics(q, offs_a, root=zero)
        world, pos_b = forward_kinematics(q, offs_b, root=zero)

        d_a = (pos_a[..., :, None, :] - pos_a[..., None, :, :]).norm(dim=-1)
        diff = pos_b[..., :, None, :] - pos_b[..., None, :, :]
        d = diff.norm(dim=-1)
        r = d.sum(-1, keepdim=True).clamp_min(1e-12)
        s = d / r
        e = 2.0 * (s - d_a / d_a.sum(-1, keepdim=True).clamp_min(1e-12))
        g = (e - (e * s).sum(-1, keepdim=True)) / r
        h = g + g.transpose(-1, -2)
        grad = (h[..., None] * diff / d.clamp_min(1e-12)[..., None]).sum(-2)
        desc = torch.as_tensor(_DESC, dtype=q.dtype, device=q.device)
        torque_w = desc @ torch.cross(pos_b, grad, dim=-1) - torch.cross(pos_b, desc @ grad, dim=-1)
        conj = world * torch.tensor([1.0, -1.0, -1.0, -1.0], dtype=q.dtype, device=q.device)
        torque = qrot(conj, torque_w)
        rel = qrot(conj[..., :1, :], pos_b)
        size = offs_b[..., 1:, :].norm(dim=-1).sum(-1)[..., None, None]
        return torch.cat((TORQUE_SCALE * torque, POSITION_SCALE * rel / size), dim=-1)
