"""Differentiable torch counterparts of the core geometry: quaternions, forward kinematics,
linear blend skinning from the T-pose, and sampling of the body distance fields
(:mod:`r2et_blender.core.body`).

Conventions are those of :mod:`r2et_blender.core.quaternion` and
:mod:`r2et_blender.core.kinematics`: quaternions ``(w, x, y, z)`` in the last axis, Hamilton
product (:func:`.torch_quaternion.multiply` ``(a, b)`` applies ``b`` first), active rotations of column vectors; canonical
frame (Y-up, front +Z, left +X), metres. World rotations are T-pose relative (identity = the
T-pose), so a joint's world rotation is also its rotation relative to the T-pose.

Everything is batched over arbitrary leading dimensions (frames, batch × time, ...): there is
no loop over frames, only over the 22 joints in forward kinematics. Import this module only
where torch is available.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F

from ..core import skeleton
from . import torch_quaternion as TQ

__all__ = [
    "forward_kinematics",
    "skin",
    "active_joints",
    "FieldSampler",
]

_FAR = 1.0e4
"""Outside distance (metres) used for points outside a part's grid box."""



def _broadcast_shapes(*shapes) -> torch.Size:
    """``torch.broadcast_shapes`` without its first-call cost: that imports torch's symbolic
    shape machinery (sympy), a second or more of every process's start."""
    return torch.Size(np.broadcast_shapes(*(tuple(s) for s in shapes)))

def _tensor(x, dtype, device) -> torch.Tensor:
    return torch.as_tensor(x if torch.is_tensor(x) else np.asarray(x), dtype=dtype, device=device)


def _like(x, ref: torch.Tensor) -> torch.Tensor:
    """``x`` as a tensor with ``ref``'s floating dtype and device."""
    return _tensor(x, ref.dtype, ref.device)


# ----------------------------------------------------------------------------- kinematics


def forward_kinematics(local: torch.Tensor, offsets: torch.Tensor, root: torch.Tensor | None = None,
                       parents: Sequence[int] = skeleton.PARENTS) -> tuple[torch.Tensor, torch.Tensor]:
    """World rotations ``(..., J, 4)`` and joint positions ``(..., J, 3)`` of a pose, as
    :func:`core.kinematics.forward_kinematics`.

    ``local``: ``(..., J, 4)`` local rotations; ``offsets``: ``(..., J, 3)`` rest offsets (entry 0:
    the root's rest position); ``root``: optional ``(..., 3)`` root position (default
    ``offsets[..., 0, :]``). Leading dims broadcast. Differentiable; loops over joints only.
    """
    offsets = _like(offsets, local)
    root = offsets[..., 0, :] if root is None else _like(root, local)
    lead = _broadcast_shapes(local.shape[:-2], offsets.shape[:-2], root.shape[:-1])
    num = local.shape[-2]
    if offsets.shape[-2] != num or len(parents) != num:
        raise ValueError(f"local has {num} joints, offsets {offsets.shape[-2]}, parents {len(parents)}")
    world = [local[..., 0, :].expand(lead + (4,))]
    pos = [root.expand(lead + (3,))]
    for j in range(1, num):
        p = parents[j]
        world.append(TQ.multiply(world[p], local[..., j, :]))
        pos.append(pos[p] + TQ.rotate(world[p], offsets[..., j, :]))
    return torch.stack(world, dim=-2), torch.stack(pos, dim=-2)


# ----------------------------------------------------------------------------- skinning


def active_joints(weights) -> torch.Tensor:
    """(J',) long: the joints with any non-zero weight in ``weights`` (V, 22)."""
    w = torch.as_tensor(weights)
    return torch.nonzero(w.abs().sum(0) > 0).reshape(-1)


def skin(vertices_T, weights, tpose_positions, world_rot: torch.Tensor, positions: torch.Tensor,
         joints=None, vertex_indices=None) -> torch.Tensor:
    """Linear blend skinning from the T-pose: ``x = Σ_j w_j (R_j (v − P^T_j) + P_j)``.

    Args:
        vertices_T: (V, 3) T-pose vertices; weights: (V, 22) skinning weights (rows are used as
            given, normally summing to 1); tpose_positions: (22, 3) T-pose joint positions.
            numpy arrays or tensors; converted to ``world_rot``'s dtype and device.
        world_rot: (..., 22, 4) world rotations (T-pose relative) from :func:`forward_kinematics`.
        positions: (..., 22, 3) joint positions.
        joints: optional joint indices to blend (default: those with any weight in the used
            rows); pass them to avoid a device sync per call.
        vertex_indices: optional index array selecting a vertex subset (e.g. limb vertices)
            before anything is computed.

    Returns:
        (..., V', 3) skinned vertices. The per-joint transforms are blended first (one matrix
        product of the weights with the J' affine transforms), then applied.
    """
    ref = world_rot
    verts = _like(vertices_T, ref)
    w = _like(weights, ref)
    if vertex_indices is not None:
        idx = _tensor(vertex_indices, torch.long, ref.device)
        verts, w = verts[idx], w[idx]
    j = active_joints(w) if joints is None else _tensor(joints, torch.long, ref.device)
    tpose = _like(tpose_positions, ref)[j]
    rot = TQ.to_matrix(world_rot[..., j, :])                       # (..., J', 3, 3)
    trans = positions[..., j, :] - (rot @ tpose[..., None])[..., 0]  # (..., J', 3)
    affine = torch.cat((rot.flatten(-2), trans), dim=-1)              # (..., J', 12)
    blended = w[:, j] @ affine                                       # (..., V', 12)
    mat = blended[..., :9].unflatten(-1, (3, 3))
    return (mat @ verts[..., None])[..., 0] + blended[..., 9:]


# ----------------------------------------------------------------------------- field sampling


class FieldSampler(torch.nn.Module):
    """Differentiable sampling of :class:`core.body.BodyFields` at posed points.

    A posed point ``x`` is brought into part p's T-pose frame, ``x_T = R_j⁻¹ (x − P_j) + P^T_j``
    (j = the part's joint, ``R_j``/``P_j`` its posed world rotation and position), and the part's
    grid is sampled trilinearly there with ``grid_sample`` (``align_corners=True``: the grids'
    first and last nodes lie on the box faces, see :mod:`core.body`). All parts, frames and
    points go through one ``grid_sample`` call. Gradients flow to the points, rotations and
    positions.

    ``fields``: a :class:`core.body.BodyFields` or its :func:`core.body.save` dict. The grids
    are buffers (``.to(device)`` moves them); they are cast to the points' dtype.
    """

    def __init__(self, fields, dtype: torch.dtype = torch.float32, device=None):
        super().__init__()
        if not hasattr(fields, "joints"):
            from ..core.body import load
            fields = load(fields)  # a dict of arrays from body.save / np.load
        kw = dict(dtype=dtype, device=device)
        self.truncation = float(fields.truncation)
        self.resolution = int(fields.resolution)
        res = self.resolution
        self.register_buffer("joints", torch.as_tensor(fields.joints, dtype=torch.long, device=device))
        self.register_buffer("tpose", torch.as_tensor(fields.tpose_positions, **kw))
        for kind in ("inside", "outside"):
            grid = np.asarray(getattr(fields, kind)).reshape(-1, res, res, res)
            # grid[p, i, j, k] (x, y, z) → (P, 1, D=z, H=y, W=x) as grid_sample expects
            g = torch.as_tensor(np.ascontiguousarray(grid.transpose(0, 3, 2, 1)), **kw)[:, None]
            origin = torch.as_tensor(getattr(fields, f"{kind}_origin"), **kw).reshape(-1, 3)
            extent = torch.as_tensor(getattr(fields, f"{kind}_voxel"), **kw).reshape(-1, 3) * (res - 1)
            self.register_buffer(f"{kind}_grid", g)
            self.register_buffer(f"{kind}_origin", origin)
            self.register_buffer(f"{kind}_scale", 2.0 / extent)

    @property
    def num_parts(self) -> int:
        return int(self.joints.numel())

    def local_points(self, points: torch.Tensor, world_rot: torch.Tensor,
                     positions: torch.Tensor) -> torch.Tensor:
        """(P, ..., N, 3) the points in each part's T-pose frame."""
        rot = TQ.to_matrix(world_rot[..., self.joints, :])           # (..., P, 3, 3)
        pj = positions[..., self.joints, :]                             # (..., P, 3)
        y = points[..., None, :, :] - pj[..., :, None, :]               # (..., P, N, 3)
        # row-vector form of R⁻¹ y = Rᵀ y is y R
        xt = y @ rot + self.tpose.to(points.dtype)[:, None, :]
        return xt.movedim(-3, 0)

    def _sample(self, kind: str, xt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Sampled values and in-box mask, both (P, M), for local points (P, ..., N, 3)."""
        dtype = xt.dtype
        grid = getattr(self, f"{kind}_grid").to(dtype)
        origin = getattr(self, f"{kind}_origin").to(dtype)
        scale = getattr(self, f"{kind}_scale").to(dtype)
        p = xt.shape[0]
        flat = xt.reshape(p, -1, 3)
        u = (flat - origin[:, None, :]) * scale[:, None, :] - 1.0
        vals = F.grid_sample(grid, u.reshape(p, -1, 1, 1, 3), mode="bilinear",
                             padding_mode="zeros", align_corners=True)
        inbox = (u.abs() <= 1.0).all(-1)
        return vals.reshape(p, -1), inbox

    def _empty(self, points, world_rot, positions) -> torch.Tensor:
        lead = _broadcast_shapes(points.shape[:-2], world_rot.shape[:-2], positions.shape[:-2])
        return points.new_zeros(lead + points.shape[-2:-1])

    def inside(self, points: torch.Tensor, world_rot: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
        """(..., N) repulsive term: max over parts of the inside distance (metres; 0 outside
        every part). ``points`` (..., N, 3), ``world_rot`` (..., 22, 4), ``positions``
        (..., 22, 3); leading dims broadcast."""
        if self.num_parts == 0:
            return self._empty(points, world_rot, positions)
        xt = self.local_points(points, world_rot, positions)
        vals, _ = self._sample("inside", xt)
        return vals.amax(0).reshape(xt.shape[1:-1])

    def outside(self, points: torch.Tensor, world_rot: torch.Tensor, positions: torch.Tensor,
                truncate: bool = True) -> torch.Tensor:
        """(..., N) attractive term: distance to the nearest part (metres; 0 inside a part).

        With ``truncate`` (default) the result is 0 where that distance is at least
        ``truncation`` or the point is outside every part's grid box (far points exert no pull).
        Without it, the raw minimum over parts is returned: exact up to about ``truncation``,
        clamped near ``truncation`` + one voxel diagonal, and a large value (10 km) outside
        every box."""
        if self.num_parts == 0:
            return self._empty(points, world_rot, positions)
        xt = self.local_points(points, world_rot, positions)
        vals, inbox = self._sample("outside", xt)
        vals = torch.where(inbox, vals, torch.full_like(vals, _FAR))
        d = vals.amin(0).reshape(xt.shape[1:-1])
        if truncate:
            d = torch.where(d < self.truncation, d, torch.zeros_like(d))
        return d
