"""Armature-space bone matrices from bone channels, as Blender poses an armature that has no
constraints (bpy-free).

Per bone, Blender builds a channel matrix ``T(location) · R(rotation) · S(scale)`` (a connected
bone ignores its location, ``BKE_pchan_to_mat4``) and, with the usual inheritance (rotation,
full scale, local location), its pose matrix is
``pose[b] = pose[parent] · rest[parent]⁻¹ · rest[b] · channel[b]`` (a root: ``rest[b] ·
channel[b]``), where ``rest`` is ``bone.matrix_local``. The scene reader checks that the rig
uses nothing else before trusting this. Units: the armature's, radians.
"""
from __future__ import annotations

import numpy as np

from . import quaternion as Q

ROTATION_MODES = ("QUATERNION", "AXIS_ANGLE") + Q.EULER_ORDERS
"""Blender's rotation modes; a rotation channel holds 4 values (w, x, y, z / angle, x, y, z) or
3 Euler angles (X, Y, Z) in the first 3 of 4 slots."""


def rotation_matrices(rotation: np.ndarray, mode: str) -> np.ndarray:
    """(..., 3, 3) rotation matrices of (..., 4) rotation channels in ``mode`` (see
    :data:`ROTATION_MODES`). Quaternions and axes are normalised first, as Blender does; a zero
    axis is no rotation."""
    rotation = np.asarray(rotation, dtype=np.float64)
    if mode == "QUATERNION":
        return Q.to_matrix(rotation)
    if mode == "AXIS_ANGLE":
        axis = rotation[..., 1:]
        norm = np.linalg.norm(axis, axis=-1)
        angle = np.where(norm > 0, rotation[..., 0], 0.0)
        return Q.to_matrix(Q.from_axis_angle(np.where(norm[..., None] > 0, axis, [1.0, 0.0, 0.0]), angle))
    if mode in Q.EULER_ORDERS:
        return Q.euler_to_matrix(rotation[..., :3], mode)
    raise ValueError(f"unknown rotation mode {mode!r}; expected one of {ROTATION_MODES}")


def channel_matrices(location: np.ndarray, rotation: np.ndarray, scale: np.ndarray, mode: str) -> np.ndarray:
    """(..., 4, 4) matrices ``T(location) · R(rotation) · S(scale)``; ``location``, ``scale``:
    (..., 3); ``rotation``: (..., 4) in ``mode``."""
    r = rotation_matrices(rotation, mode) * np.asarray(scale, dtype=np.float64)[..., None, :]
    out = np.zeros(r.shape[:-2] + (4, 4))
    out[..., :3, :3] = r
    out[..., :3, 3] = location
    out[..., 3, 3] = 1.0
    return out


def pose_matrices(rest: np.ndarray, parents, connected, location: np.ndarray, rotation: np.ndarray,
                  scale: np.ndarray, modes) -> np.ndarray:
    """(T, B, 4, 4) armature-space pose matrices (Blender's ``pose_bone.matrix``).

    ``rest``: (B, 4, 4) ``bone.matrix_local``; ``parents``: (B,) parent index, parents first,
    -1 for roots; ``connected``: (B,) bool; ``location``, ``scale``: (T, B, 3); ``rotation``:
    (T, B, 4); ``modes``: (B,) rotation modes.
    """
    rest = np.asarray(rest, dtype=np.float64)
    connected = np.asarray(connected, dtype=bool)
    t, nb = np.shape(location)[:2]
    # Bone-major (B, T, ...) so that each bone's frames are contiguous for the matrix products.
    location = np.array(np.swapaxes(location, 0, 1), dtype=np.float64)
    location[connected] = 0.0  # a connected bone ignores its location
    rotation, scale = np.swapaxes(rotation, 0, 1), np.swapaxes(scale, 0, 1)
    channel = np.empty((nb, t, 4, 4))
    modes = np.asarray(modes)
    for mode in set(modes.tolist()):  # one batch per rotation mode
        sel = np.flatnonzero(modes == mode)
        channel[sel] = channel_matrices(location[sel], rotation[sel], scale[sel], mode)
    pose = np.empty_like(channel)
    for b, p in enumerate(parents):
        if p >= b:
            raise ValueError("bones must be listed parents first")
        if p < 0:
            pose[b] = rest[b] @ channel[b]
        else:  # pose[p] · (rest[p]⁻¹ · rest[b]) · channel[b]
            pose[b] = (pose[p] @ np.linalg.solve(rest[p], rest[b])) @ channel[b]
    return np.swapaxes(pose, 0, 1)
