"""Measures of what a retarget changes where Copy was right: the torso's and head's orientation
and the feet's hold on the floor (the do-no-harm figures of the benchmark).

Why apart from :mod:`.metrics`: those measure what a method is for (penetration, contact,
semantics); these measure what it must leave alone, against Copy on the same target.

Frames and units: canonical frame (Y up), metres in, degrees and centimetres out. numpy only.
"""
from __future__ import annotations

import numpy as np

from . import kinematics
from . import quaternion as Q
from . import skeleton

__all__ = ["TORSO_JOINTS", "torso_change_deg", "below_floor_cm"]

TORSO_JOINTS: tuple[int, ...] = tuple(skeleton.JOINT_INDEX[n] for n in ("Spine", "Spine1", "Spine2", "Neck", "Head"))


def torso_change_deg(rotations: np.ndarray, rotations_copy: np.ndarray) -> np.ndarray:
    """(T,) per frame, the mean over the spine, neck and head joints of the angle (degrees)
    between their world orientations under ``rotations`` and under Copy's (both (T, 22, 4)
    local, on the same skeleton; the skeleton does not matter: world orientations depend on the
    rotations only)."""
    world = kinematics.forward_kinematics(rotations, np.zeros((skeleton.NUM_JOINTS, 3)))[0]
    world_copy = kinematics.forward_kinematics(rotations_copy, np.zeros((skeleton.NUM_JOINTS, 3)))[0]
    ang = Q.angle_between(world[:, list(TORSO_JOINTS)], world_copy[:, list(TORSO_JOINTS)])
    return np.degrees(ang).mean(axis=-1)


def below_floor_cm(posed_vertices: np.ndarray, floor_y: float) -> np.ndarray:
    """(T,) how far (cm) the lowest vertex of each posed mesh (T, V, 3) lies below ``floor_y``
    (metres; 0 where it is on or above it)."""
    low = np.asarray(posed_vertices, dtype=np.float64)[..., 1].min(axis=-1)
    return 100.0 * np.maximum(0.0, float(floor_y) - low)
