"""Quaternions in torch, the twin of :mod:`r2et_blender.core.quaternion`: the same names
(``multiply``, ``rotate``, ``normalize``, ``inverse``, ``to_matrix``), the same conventions
(``(w, x, y, z)`` in the last axis, Hamilton product, ``multiply(a, b)`` applies ``b`` first,
active rotations of column vectors), batched over any leading dimensions and differentiable.
Call them qualified (``torch_quaternion.multiply``) so that a reader sees which twin runs.
"""
from __future__ import annotations

import torch

__all__ = ["multiply", "rotate", "normalize", "inverse", "to_matrix"]


def multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``a ⊗ b`` of ``(..., 4)`` quaternions (leading dims broadcast)."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ),
        dim=-1,
    )


def rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate ``(..., 3)`` vectors by ``(..., 4)`` quaternions (broadcast): ``q v q⁻¹``, so a
    non-unit ``q`` rotates without scaling (like :func:`core.quaternion.rotate`)."""
    w = q[..., :1]
    u = q[..., 1:]
    uu = (u * u).sum(-1, keepdim=True)
    n2 = (w * w + uu).clamp_min(1e-30)
    u, v = torch.broadcast_tensors(u, v)
    return ((w * w - uu) * v + 2 * (u * v).sum(-1, keepdim=True) * u + 2 * w * torch.cross(u, v, dim=-1)) / n2


def normalize(q: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """``q / |q|`` over the last axis (norms below ``eps`` divide by ``eps``)."""
    return q / q.norm(dim=-1, keepdim=True).clamp_min(eps)


def inverse(q: torch.Tensor) -> torch.Tensor:
    """Multiplicative inverse ``q* / |q|²``."""
    conj = q * q.new_tensor([1.0, -1.0, -1.0, -1.0])
    return conj / (q * q).sum(-1, keepdim=True).clamp_min(1e-30)


def to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``(..., 3, 3)`` of ``(..., 4)`` quaternions (normalised internally);
    ``to_matrix(q) @ v == rotate(q, v)`` for column vectors."""
    w, x, y, z = q.unbind(-1)
    s = 2.0 / (w * w + x * x + y * y + z * z).clamp_min(1e-30)
    xx, yy, zz = s * x * x, s * y * y, s * z * z
    xy, xz, yz = s * x * y, s * x * z, s * y * z
    wx, wy, wz = s * w * x, s * w * y, s * w * z
    m = torch.stack(
        (
            1 - yy - zz, xy - wz, xz + wy,
            xy + wz, 1 - xx - zz, yz - wx,
            xz - wy, yz + wx, 1 - xx - yy,
        ),
        dim=-1,
    )
    return m.reshape(q.shape[:-1] + (3, 3))
