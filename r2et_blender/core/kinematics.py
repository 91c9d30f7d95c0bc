"""Forward kinematics on quaternion skeletons (numpy, vectorised over leading dimensions).

Conventions (see :mod:`r2et_blender.core.skeleton` and :mod:`r2et_blender.core.quaternion`):

- Quaternions ``(w, x, y, z)``, Hamilton product, active rotations of column vectors.
- ``offsets[..., j, :]`` is joint ``j``'s rest offset from its parent, expressed in the parent's
  rest frame, which in the rest pose is world-aligned; ``offsets[..., 0, :]`` is the root's
  rest position.
- A joint's world rotation is its parent's world rotation times its local rotation:
  ``world[j] = world[parent] ⊗ local[j]``; ``positions[j] = positions[parent] +
  rotate(world[parent], offsets[j])``.
- ``parents`` lists each joint's parent index, ``-1`` for the root (joint 0); parents precede
  their children.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from . import quaternion as quat
from .skeleton import PARENTS

__all__ = ["forward_kinematics", "world_from_local", "local_from_world", "rest_positions"]


def _check_parents(parents: Sequence[int], num_joints: int) -> np.ndarray:
    par = np.asarray(parents, dtype=np.int64)
    if par.ndim != 1 or len(par) != num_joints:
        raise ValueError(f"parents has {len(par)} entries but the arrays have {num_joints} joints")
    if num_joints == 0:
        raise ValueError("a skeleton needs at least one joint")
    if par[0] != -1:
        raise ValueError("joint 0 must be the root (parent -1)")
    idx = np.arange(num_joints)
    bad = (par[1:] < 0) | (par[1:] >= idx[1:])
    if np.any(bad):
        j = int(np.flatnonzero(bad)[0]) + 1
        raise ValueError(f"joint {j} has parent {int(par[j])}: parents must precede their children")
    return par


def forward_kinematics(local_rotations, offsets, parents: Sequence[int] = PARENTS, root_position=None):
    """World rotations and joint positions of a pose.

    Args:
        local_rotations: ``(..., J, 4)`` local joint rotations (unit quaternions).
        offsets: ``(..., J, 3)`` rest offsets (see module docstring); its leading dims broadcast
            with those of ``local_rotations`` (e.g. ``(J, 3)`` with ``(T, J, 4)``).
        parents: length-``J`` parent indices (default: the canonical 22-joint skeleton).
        root_position: optional ``(..., 3)`` world position of the root; when ``None`` the root
            sits at ``offsets[..., 0, :]``.

    Returns:
        ``(world_rotations, positions)`` of shapes ``(..., J, 4)`` and ``(..., J, 3)``, where
        ``...`` is the broadcast of all inputs' leading dims.
    """
    local = quat._float(local_rotations)
    offs = np.asarray(offsets)
    arrays = [local, offs] if root_position is None else [local, offs, np.asarray(root_position)]
    dtype = np.result_type(*[a.dtype for a in arrays])
    if not np.issubdtype(dtype, np.floating):
        dtype = np.float64
    local = local.astype(dtype, copy=False)
    offs = offs.astype(dtype, copy=False)
    if local.ndim < 2 or local.shape[-1] != 4:
        raise ValueError(f"local_rotations must have shape (..., J, 4), got {local.shape}")
    if offs.ndim < 2 or offs.shape[-1] != 3:
        raise ValueError(f"offsets must have shape (..., J, 3), got {offs.shape}")
    num_joints = local.shape[-2]
    if offs.shape[-2] != num_joints:
        raise ValueError(f"offsets has {offs.shape[-2]} joints, local_rotations {num_joints}")
    par = _check_parents(parents, num_joints)

    lead_shapes = [local.shape[:-2], offs.shape[:-2]]
    if root_position is not None:
        root = np.asarray(root_position).astype(dtype, copy=False)
        if root.ndim < 1 or root.shape[-1] != 3:
            raise ValueError(f"root_position must have shape (..., 3), got {root.shape}")
        lead_shapes.append(root.shape[:-1])
    else:
        root = offs[..., 0, :]
    lead = np.broadcast_shapes(*lead_shapes)

    world = np.empty(lead + (num_joints, 4), dtype=dtype)
    pos = np.empty(lead + (num_joints, 3), dtype=dtype)
    world[..., 0, :] = local[..., 0, :]
    pos[..., 0, :] = root
    for js in _levels(par):  # all joints of a depth at once
        p = par[js]
        world[..., js, :] = quat.multiply(world[..., p, :], local[..., js, :])
        pos[..., js, :] = pos[..., p, :] + quat.rotate(world[..., p, :], offs[..., js, :])
    return world, pos


def _levels(par: np.ndarray) -> list[np.ndarray]:
    """Joints other than the root grouped by depth (parents' groups first)."""
    depth = np.zeros(len(par), dtype=np.int64)
    for j in range(1, len(par)):
        depth[j] = depth[par[j]] + 1
    return [np.flatnonzero(depth == level) for level in range(1, int(depth.max()) + 1)]


def world_from_local(local_rotations, parents: Sequence[int] = PARENTS) -> np.ndarray:
    """World rotations ``(..., J, 4)`` of local rotations ``(..., J, 4)``: the rotation part of
    :func:`forward_kinematics` alone (no positions), the inverse of :func:`local_from_world`."""
    local = quat._float(local_rotations)
    if local.ndim < 2 or local.shape[-1] != 4:
        raise ValueError(f"local_rotations must have shape (..., J, 4), got {local.shape}")
    par = _check_parents(parents, local.shape[-2])
    world = local.copy()
    for js in _levels(par):
        world[..., js, :] = quat.multiply(world[..., par[js], :], local[..., js, :])
    return world


def local_from_world(world_rotations, parents: Sequence[int] = PARENTS) -> np.ndarray:
    """Local rotations ``(..., J, 4)`` from world rotations ``(..., J, 4)``.

    ``local[j] = world[parent]⁻¹ ⊗ world[j]`` and ``local[root] = world[root]``: the inverse of the
    rotation part of :func:`forward_kinematics`.
    """
    world = quat._float(world_rotations)
    if world.ndim < 2 or world.shape[-1] != 4:
        raise ValueError(f"world_rotations must have shape (..., J, 4), got {world.shape}")
    par = _check_parents(parents, world.shape[-2])
    parent_world = world[..., np.maximum(par, 0), :]
    local = quat.multiply(quat.inverse(parent_world), world)
    local[..., 0, :] = world[..., 0, :]
    return local


def rest_positions(offsets, parents: Sequence[int] = PARENTS) -> np.ndarray:
    """Joint positions ``(..., J, 3)`` of the rest pose (identity local rotations).

    ``offsets``: ``(..., J, 3)``; each position is the sum of the offsets along the chain from
    the root (whose offset is its rest position).
    """
    offs = quat._float(offsets)
    if offs.ndim < 2 or offs.shape[-1] != 3:
        raise ValueError(f"offsets must have shape (..., J, 3), got {offs.shape}")
    par = _check_parents(parents, offs.shape[-2])
    pos = np.empty_like(offs)
    pos[..., 0, :] = offs[..., 0, :]
    for j in range(1, offs.shape[-2]):
        pos[..., j, :] = pos[..., par[j], :] + offs[..., j, :]
    return pos
