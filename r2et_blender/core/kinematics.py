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

__all__ = ["forward_kinematics", "world_from_local", "repose_subtree", "subtree", "local_from_world", "rest_positions"]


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
    local = np.broadcast_to(local, lead + local.shape[-2:])
    root = np.broadcast_to(root, lead + (3,))
    world, pos = _forward_components(local, offs, par, root, lead)
    return world, pos


def world_from_local(local_rotations, parents: Sequence[int] = PARENTS) -> np.ndarray:
    """World rotations ``(..., J, 4)`` of local rotations ``(..., J, 4)``: the rotation part of
    :func:`forward_kinematics` alone (no positions), the inverse of :func:`local_from_world`."""
    local = quat._float(local_rotations)
    if local.ndim < 2 or local.shape[-1] != 4:
        raise ValueError(f"local_rotations must have shape (..., J, 4), got {local.shape}")
    par = _check_parents(parents, local.shape[-2])
    lead = local.shape[:-2]
    q = _planes(local, int(np.prod(lead, dtype=np.int64)))
    world = np.empty_like(q)
    world[:, 0] = q[:, 0]
    for j in range(1, local.shape[-2]):
        _compose(world, q, j, par[j])
    return _rows(world, lead)


def _planes(x: np.ndarray, m: int) -> np.ndarray:
    """(..., J, C) rows → (C, J, M) component planes (contiguous)."""
    return np.ascontiguousarray(x.reshape(m, x.shape[-2], x.shape[-1]).transpose(2, 1, 0))


def _rows(x: np.ndarray, lead: tuple[int, ...]) -> np.ndarray:
    """(C, J, M) component planes → (..., J, C) rows (contiguous)."""
    return np.ascontiguousarray(x.transpose(2, 1, 0)).reshape(lead + x.shape[1::-1])


def _offset_planes(offs: np.ndarray, lead: tuple[int, ...], m: int) -> np.ndarray:
    """Offsets as (J, 3, 1) (one skeleton) or (J, 3, M) (per pose), for :func:`_repose`."""
    if offs.ndim == 2:
        return offs[:, :, None]
    return np.ascontiguousarray(np.broadcast_to(offs, lead + offs.shape[-2:]).reshape(m, offs.shape[-2], 3)
                                .transpose(1, 2, 0))


def _forward_components(local: np.ndarray, offs: np.ndarray, par: np.ndarray, root: np.ndarray,
                        lead: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """:func:`forward_kinematics` on component planes (see :func:`_repose`)."""
    num_joints = local.shape[-2]
    m = int(np.prod(lead, dtype=np.int64))
    q = _planes(local, m)
    world = np.empty((4, num_joints, m), dtype=local.dtype)
    pos = np.empty((3, num_joints, m), dtype=local.dtype)
    world[:, 0] = q[:, 0]
    pos[:, 0] = root.reshape(m, 3).T
    _repose(q, _offset_planes(offs, lead, m), par, world, pos, range(1, num_joints))
    return _rows(world, lead), _rows(pos, lead)


def _compose(world: np.ndarray, q: np.ndarray, j: int, p: int):
    """``world[:, j] = world[:, p] ⊗ q[:, j]`` on component planes (the formula of
    :func:`.quaternion.multiply`); returns the parent's four component rows."""
    aw, ax, ay, az = world[0, p], world[1, p], world[2, p], world[3, p]
    bw, bx, by, bz = q[0, j], q[1, j], q[2, j], q[3, j]
    world[0, j] = aw * bw - ax * bx - ay * by - az * bz
    world[1, j] = aw * bx + ax * bw + ay * bz - az * by
    world[2, j] = aw * by - ax * bz + ay * bw + az * bx
    world[3, j] = aw * bz + ax * by - ay * bx + az * bw
    return aw, ax, ay, az


def _repose(q: np.ndarray, o: np.ndarray, par: np.ndarray, world: np.ndarray, pos: np.ndarray, joints) -> None:
    """World rotations and positions of ``joints`` (in order) from their parents', in place.

    Every array is laid out (component, joint, pose), so each joint's step is a few dozen
    whole-row operations instead of dozens of small calls on interleaved (..., 4) rows (about 20×
    faster on the do-no-harm checks' thousands of poses); the formulas are those of
    :func:`.quaternion.multiply` and :func:`.quaternion.rotate`, term for term."""
    tiny = world.dtype.type(np.finfo(world.dtype).tiny * 1e3)
    for j in joints:
        p = par[j]
        aw, ax, ay, az = _compose(world, q, j, p)
        # rotate(world[p], offset): ((w² − u·u) v + 2 (u·v) u + 2 w (u × v)) / |q|²
        vx, vy, vz = o[j, 0], o[j, 1], o[j, 2]
        uu = ax * ax + ay * ay + az * az
        n2 = np.maximum(aw * aw + uu, tiny)
        a = aw * aw - uu
        b = 2 * (ax * vx + ay * vy + az * vz)
        c = 2 * aw
        pos[0, j] = pos[0, p] + (a * vx + b * ax + c * (ay * vz - az * vy)) / n2
        pos[1, j] = pos[1, p] + (a * vy + b * ay + c * (az * vx - ax * vz)) / n2
        pos[2, j] = pos[2, p] + (a * vz + b * az + c * (ax * vy - ay * vx)) / n2


def subtree(joints, parents: Sequence[int] = PARENTS) -> tuple[int, ...]:
    """``joints`` and all their descendants, in skeleton order (parents before children)."""
    par = np.asarray(parents)
    inside = np.zeros(len(par), dtype=bool)
    inside[list(joints)] = True
    for j in range(1, len(par)):
        inside[j] |= inside[par[j]]
    return tuple(int(j) for j in np.flatnonzero(inside))


def repose_subtree(world_rotations, positions, local_rotations, offsets, joints,
                   parents: Sequence[int] = PARENTS) -> tuple[np.ndarray, np.ndarray]:
    """:func:`forward_kinematics` of a pose that differs from a known one only in the local
    rotations of ``joints``: the world rotations and positions of ``joints`` and their
    descendants are recomputed from ``local_rotations`` (..., J, 4), the others are taken from
    ``world_rotations`` (..., J, 4) and ``positions`` (..., J, 3) (leading dims broadcast, e.g. a
    base (T, J, ·) against trials (S, T, J, 4)). ``offsets``: (J, 3). Used where many variants of
    one limb are tried: only the limb's chain is walked."""
    if 0 in {int(j) for j in joints}:
        raise ValueError("repose_subtree re-poses limbs, not the root (use forward_kinematics)")
    local = quat._float(local_rotations)
    offs = np.asarray(offsets, dtype=local.dtype)
    if offs.ndim != 2:
        raise ValueError(f"offsets must have shape (J, 3), got {offs.shape}")
    par = _check_parents(parents, local.shape[-2])
    lead = np.broadcast_shapes(local.shape[:-2], np.shape(world_rotations)[:-2], np.shape(positions)[:-2])
    m = int(np.prod(lead, dtype=np.int64))
    world = _planes(np.broadcast_to(np.asarray(world_rotations, dtype=local.dtype), lead + local.shape[-2:]), m)
    pos = _planes(np.broadcast_to(np.asarray(positions, dtype=local.dtype), lead + (local.shape[-2], 3)), m)
    q = _planes(np.broadcast_to(local, lead + local.shape[-2:]), m)
    _repose(q, offs[:, :, None], par, world, pos, [j for j in subtree(joints, par) if j > 0])
    return _rows(world, lead), _rows(pos, lead)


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
