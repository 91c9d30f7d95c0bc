"""The canonical 22-joint humanoid (the R²ET / Mixamo joint set).

This module is the single definition of the joints used everywhere in the project.

Conventions (canonical frame):
- Y-up, the character faces +Z, its left side is +X (right-handed).
- Units are metres.
- Rest pose is a T-pose in which every joint's local frame is world-aligned, so identity local
  rotations reproduce the T-pose.
"""
from __future__ import annotations

import numpy as np

JOINTS: tuple[str, ...] = (
    "Hips", "Spine", "Spine1", "Spine2", "Neck", "Head",
    "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase",
    "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase",
    "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
    "RightShoulder", "RightArm", "RightForeArm", "RightHand",
)
"""Joint names in network order (index = position in this tuple)."""

PARENTS: tuple[int, ...] = (-1, 0, 1, 2, 3, 4, 0, 6, 7, 8, 0, 10, 11, 12, 3, 14, 15, 16, 3, 18, 19, 20)
"""Parent index of each joint (-1 for the root)."""

NUM_JOINTS = len(JOINTS)
JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(JOINTS)}

OPTIONAL_JOINTS: frozenset[str] = frozenset(
    {"Spine1", "Spine2", "Neck", "LeftShoulder", "RightShoulder", "LeftToeBase", "RightToeBase"}
)
"""Joints a rig may lack; they are synthesised (identity local rotation). Spine2 is optional for
rigs whose spine is one bone between the hips and the neck (physics humanoids, some game rigs):
that bone is Spine and carries the whole spine's rotation."""

REQUIRED_JOINTS: tuple[str, ...] = tuple(j for j in JOINTS if j not in OPTIONAL_JOINTS)

# Limb groups (indices). The shape-aware module adjusts these joints only.
LIMB_JOINTS: dict[str, tuple[int, ...]] = {
    "left_arm": (14, 15, 16),
    "right_arm": (18, 19, 20),
    "left_leg": (6, 7),
    "right_leg": (10, 11),
}
LIMB_NAMES: tuple[str, ...] = tuple(LIMB_JOINTS)
"""The four limbs in their one order (left arm, right arm, left leg, right leg): the shape
module's MLPs, the repulsive loss terms and the balance panel all go through them in it."""
SHAPE_JOINTS: tuple[int, ...] = tuple(sorted(i for g in LIMB_JOINTS.values() for i in g))

# Vertex sets by dominant 22-joint weight (reference §1).
VERTEX_SETS: dict[str, tuple[int, ...]] = {
    "body": (0, 1, 2, 3),
    "head": (5,),
    "left_arm": (15, 16, 17),
    "right_arm": (19, 20, 21),
    "left_leg": (6, 7, 8, 9),
    "right_leg": (10, 11, 12, 13),
    "hands": (17, 21),
}

SPINE_CHAIN: tuple[int, ...] = (0, 1, 2, 3, 4, 5)
HEIGHT_JOINTS: tuple[int, ...] = (1, 2, 3, 4, 5, 7, 8, 9)
"""Joints whose offset lengths sum to the reference height (Hips→Head chain + left leg)."""

# The primary child of each joint: the joint its bone points at (-1 for leaves).
PRIMARY_CHILD: tuple[int, ...] = (1, 2, 3, 4, 5, -1, 7, 8, 9, -1, 11, 12, 13, -1, 15, 16, 17, -1, 19, 20, 21, -1)

# Segments (parent joint, child joint) whose world directions a copy must reproduce.
LIMB_SEGMENTS: dict[str, tuple[int, int]] = {
    "LeftShoulder": (14, 15), "LeftArm": (15, 16), "LeftForeArm": (16, 17),
    "RightShoulder": (18, 19), "RightArm": (19, 20), "RightForeArm": (20, 21),
    "LeftUpLeg": (6, 7), "LeftLeg": (7, 8),
    "RightUpLeg": (10, 11), "RightLeg": (11, 12),
}
SPINE_SEGMENTS: dict[str, tuple[int, int]] = {
    "Hips": (0, 1), "Spine": (1, 3), "Spine2": (3, 4), "Neck": (4, 5),
}

MIRROR: tuple[int, ...] = tuple(
    JOINT_INDEX[n.replace("Left", "#").replace("Right", "Left").replace("#", "Right")] for n in JOINTS
)
"""Index of each joint's mirror partner (left ↔ right; centre joints map to themselves)."""


def children(index: int) -> tuple[int, ...]:
    """Indices of the joints whose parent is ``index``."""
    return tuple(i for i, p in enumerate(PARENTS) if p == index)


def height(offsets: np.ndarray) -> np.ndarray:
    """Reference height: summed lengths of the Hips→Head chain and the left leg.

    ``offsets``: (..., 22, 3) rest offsets (each joint relative to its parent, T-pose), any unit.
    Returns (...,) in the same unit.
    """
    offsets = np.asarray(offsets)
    return np.linalg.norm(offsets[..., HEIGHT_JOINTS, :], axis=-1).sum(axis=-1)
