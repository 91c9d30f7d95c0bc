"""The torch twins of the networks' extra inputs: :func:`semantic_inputs_torch` of
:func:`..core.semantic_inputs.semantic_inputs` (ΔF_s) and :func:`pull_inputs_torch` of
:func:`..core.contact_pull.pull_inputs` (ΔF_g and F_w). The numpy functions are the definitions;
these compute the same numbers on tensors, without gradient (tests compare them).
"""
from __future__ import annotations

import torch

from ..core.contact_pull import _JOINTS, _NR, _REGION_ENDS, NUM_INPUTS, PULL_SCALE
from ..core.semantic_inputs import _DESC, POSITION_SCALE, TORQUE_SCALE
from .torch_ops import forward_kinematics
from . import torch_quaternion as TQ

__all__ = ["semantic_inputs_torch", "pull_inputs_torch"]


def semantic_inputs_torch(q, offsets_src, offsets_tgt):
    """:func:`semantic_inputs` for torch tensors: q (B, T, J, 4), offsets (B, J, 3) → (B, T, J, 6)
    (no gradient is kept: the inputs depend on the data only)."""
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
        torque = TQ.rotate(conj, torque_w)
        rel = TQ.rotate(conj[..., :1, :], pos_b)
        size = offs_b[..., 1:, :].norm(dim=-1).sum(-1)[..., None, None]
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
