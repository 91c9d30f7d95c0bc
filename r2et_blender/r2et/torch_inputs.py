"""The torch twins of the networks' extra inputs: :func:`semantic_inputs_torch` of
:func:`..core.semantic_inputs.semantic_inputs` (ΔF_s) and :func:`pull_inputs_torch` of
:func:`..core.contact_pull.pull_inputs` (ΔF_g and F_w). The numpy functions are the definitions;
these compute the same numbers on tensors, without gradient (tests compare them).
"""
from __future__ import annotations

import numpy as np
import torch

from ..core import skeleton
from ..core.contact_pull import _JOINTS, _NR, _REGION_ENDS, NUM_INPUTS, PULL_SCALE
from ..core.semantic_inputs import _DESC, POSITION_SCALE, TORQUE_SCALE
from .torch_ops import forward_kinematics
from . import torch_quaternion as TQ

__all__ = ["semantic_inputs_torch", "pull_inputs_torch"]


def _world_and_positions(q, offsets):
    """World rotations (..., J, 4) of local ``q`` (..., J, 4) and the joint positions
    (S, ..., J, 3), root at the origin, for each of the S skeletons ``offsets`` (S, ..., J, 3)
    (broadcast against q's leading dims): the rotations a depth level of the hierarchy at a time
    (9 products instead of 21), then every offset rotated by its parent's world rotation in one
    call and summed along each joint's chain by one product with the ancestor matrix. The same
    numbers as :func:`.torch_ops.forward_kinematics` up to float rounding, without its
    per-joint calls (no gradient needed here)."""
    world = q.clone()
    for joints, parents in _LEVELS:
        world[..., joints, :] = TQ.multiply(world[..., parents, :], q[..., joints, :])
    moved = TQ.rotate(world[..., _PARENTS_1, :], offsets[..., 1:, :])           # (S, ..., J-1, 3)
    return world, _left(_CHAIN, moved)


def _left(matrix: np.ndarray, x: torch.Tensor) -> torch.Tensor:
    """``matrix @ x`` for a constant (J, K) matrix and x (..., K, 3), as one matrix product
    (a broadcast ``@`` runs one small product per pose)."""
    m = torch.as_tensor(matrix, dtype=x.dtype, device=x.device)
    return torch.einsum("jk,...kc->...jc", m, x)


def _levels():
    depth = [0] * len(skeleton.PARENTS)
    for j in range(1, len(skeleton.PARENTS)):
        depth[j] = depth[skeleton.PARENTS[j]] + 1
    return [(torch.tensor([j for j in range(len(depth)) if depth[j] == d]),
             torch.tensor([skeleton.PARENTS[j] for j in range(len(depth)) if depth[j] == d]))
            for d in range(1, max(depth) + 1)]


_LEVELS = _levels()
_PARENTS_1 = torch.tensor(skeleton.PARENTS[1:])
_CHAIN = (_DESC.T + np.eye(len(skeleton.PARENTS)))[:, 1:]
"""(J, J-1): entry [j, k-1] = 1 when joint k (k ≥ 1) is j or one of j's ancestors."""


def semantic_inputs_torch(q, offsets_src, offsets_tgt):
    """:func:`semantic_inputs` for torch tensors: q (B, T, J, 4), offsets (B, J, 3) → (B, T, J, 6)
    (no gradient is kept: the inputs depend on the data only). The position gradient is
    Σ_k c_ik (p_i − p_k) = p_i Σ_k c_ik − (c p)_i with c = h / d (zero diagonal), which needs no
    (…, J, J, 3) difference tensor."""
    with torch.no_grad():
        offs = torch.stack((offsets_src, offsets_tgt))[:, :, None].to(q.dtype)      # (2, B, 1, J, 3)
        world, (pos_a, pos_b) = _world_and_positions(q, offs)
        d_a = torch.cdist(pos_a, pos_a)
        d = torch.cdist(pos_b, pos_b)
        r = d.sum(-1, keepdim=True).clamp_min(1e-12)
        s = d / r
        e = 2.0 * (s - d_a / d_a.sum(-1, keepdim=True).clamp_min(1e-12))
        g = (e - (e * s).sum(-1, keepdim=True)) / r
        h = g + g.transpose(-1, -2)
        c = (h / d.clamp_min(1e-12)).masked_fill_(torch.eye(d.shape[-1], dtype=torch.bool, device=q.device), 0.0)
        grad = pos_b * c.sum(-1, keepdim=True) - c @ pos_b
        torque_w = _left(_DESC, torch.cross(pos_b, grad, dim=-1)) - torch.cross(pos_b, _left(_DESC, grad), dim=-1)
        conj = world * torch.tensor([1.0, -1.0, -1.0, -1.0], dtype=q.dtype, device=q.device)
        torque = TQ.rotate(conj, torque_w)
        rel = TQ.rotate(conj[..., :1, :], pos_b)
        size = offs[1, ..., 1:, :].norm(dim=-1).sum(-1)[..., None, None]
        return torch.cat((TORQUE_SCALE * torque, POSITION_SCALE * rel / size), dim=-1)


def pull_inputs_torch(q, offsets, features):
    """:func:`pull_inputs` for torch tensors: q (B, T, 22, 4), offsets (B, 22, 3), features
    (B, T, NUM_FEATURES) → (B, T, NUM_INPUTS), no gradient."""
    with torch.no_grad():
        offs = offsets[:, None].to(q.dtype)
        feats = features.to(q.dtype)
        world, pos = forward_kinematics(q, offs, root=q.new_zeros(q.shape[:-2] + (3,)))
        ends = torch.as_tensor(_REGION_ENDS, device=q.device)
        joints = torch.as_tensor(_JOINTS, device=q.device)
        dist = feats[..., :_NR]
        normal = feats[..., _NR:4 * _NR].unflatten(-1, (_NR, 3))
        x = 0.5 * (pos[..., ends[:, 0], :] + pos[..., ends[:, 1], :])
        lever = torch.cross(x[..., None, :] - pos[..., joints, :], normal[..., None, :].expand(*normal.shape[:-1], 3, 3),
                            dim=-1)
        conj = world[..., joints, :] * torch.tensor([1.0, -1.0, -1.0, -1.0], dtype=q.dtype, device=q.device)
        size = offs[..., 1:, :].norm(dim=-1).sum(-1)[..., None, None, None]
        jac = TQ.rotate(conj, lever) * (PULL_SCALE / size)
        both = torch.cat((jac, jac * dist[..., None, None]), dim=-1)
        return both.reshape(*q.shape[:-2], NUM_INPUTS)
