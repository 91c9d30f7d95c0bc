"""Typed data at the seams of the pipeline: :class:`Rig`, :class:`Motion`, :class:`Character`,
:class:`RetargetResult`.

Frame and units (everything in this module):
- canonical world frame: Y-up, the character's front is +Z, its left is +X (right-handed);
  Blender's world (Z-up, front -Y) maps to it by x→x, z→y, -y→z (see :data:`CANONICAL_FROM_BLENDER`);
- metres; time in frames at ``fps`` frames per second;
- quaternions are (w, x, y, z) unit quaternions, Hamilton product;
- "T-pose relative": a rotation is the change of a bone's world orientation from the canonical
  T-pose, so identity rotations on every joint reproduce the T-pose.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import kinematics, skeleton

CANONICAL_FROM_BLENDER = np.array(
    [[1.0, 0.0, 0.0, 0.0],
     [0.0, 0.0, 1.0, 0.0],
     [0.0, -1.0, 0.0, 0.0],
     [0.0, 0.0, 0.0, 1.0]]
)
"""4×4 matrix taking Blender world coordinates (Z-up, front -Y) to canonical ones (Y-up, front +Z)."""


@dataclass
class Rig:
    """A bpy-free description of an armature's bones, enough to read and write its poses.

    All bones of the armature are listed, parents before children.
    """

    name: str
    bone_names: list[str]
    parents: np.ndarray
    """(B,) int, index of each bone's parent, -1 for roots."""
    rest_rotations: np.ndarray
    """(B, 4) rest orientation of each bone in the canonical world frame (object transform applied)."""
    rest_heads: np.ndarray
    """(B, 3) rest head position of each bone, canonical world frame, metres."""
    rest_matrices: np.ndarray
    """(B, 4, 4) Blender ``bone.matrix_local`` (armature space, armature units), for key writing."""
    world_from_armature: np.ndarray
    """(4, 4) canonical world from armature space (object matrix, incl. scale, then axis swap)."""
    joint_bones: np.ndarray
    """(22,) int, bone index mapped to each canonical joint, -1 where the rig lacks the joint."""
    alignment: np.ndarray
    """(B, 4) rest→T-pose world rotation D of each bone (unmapped bones inherit their mapped
    ancestor's, identity above the hips): a bone's T-pose-relative world rotation is
    ``G = R_pose · R_rest⁻¹ · D⁻¹``."""
    tpose_offsets: np.ndarray
    """(22, 3) canonical T-pose offsets (joint relative to its parent; entry 0 = the hips'
    reference position in the world), metres."""
    connected: np.ndarray | None = None
    """(B,) bool: bones attached to their parent's tail (Blender ``use_connect``): they cannot
    translate, so root motion goes to the nearest unconnected ancestor."""
    tpose_positions: np.ndarray = field(default_factory=lambda: np.zeros((skeleton.NUM_JOINTS, 3)))
    """(22, 3) canonical T-pose joint positions (hips at its reference position), metres."""
    mapping: dict[str, str] = field(default_factory=dict)
    """Canonical joint name → bone name."""
    preset: str | None = None
    reference: str = "rest"
    """Which pose defined the T-pose alignment: "rest", "pose" (current pose) or "frame N"."""

    @property
    def present(self) -> np.ndarray:
        """(22,) bool: joints that exist in the rig."""
        return self.joint_bones >= 0

    @property
    def height(self) -> float:
        return float(skeleton.height(self.tpose_offsets))

    def bone_index(self, name: str) -> int:
        return self.bone_names.index(name)


@dataclass
class Motion:
    """An animation expressed on the canonical skeleton.

    ``rotations[:, j]`` is joint j's local rotation relative to its canonical parent, T-pose
    relative; the root's (j = 0) is its world rotation. ``root_positions`` is the hips joint's
    world position per frame (canonical frame, metres).
    """

    name: str
    rotations: np.ndarray
    """(T, 22, 4)"""
    root_positions: np.ndarray
    """(T, 3)"""
    fps: float
    offsets: np.ndarray
    """(22, 3) the performer's T-pose offsets (entry 0: reference hips position)."""
    extra_rotations: dict[str, np.ndarray] = field(default_factory=dict)
    """Bones outside the 22 (fingers, ...): name → (T, 4) rotation relative to the parent bone,
    T-pose relative (both frames aligned like the nearest mapped ancestor)."""
    frame_start: float = 1.0
    """Scene frame of the first sample in the source file."""
    source: "Character | None" = None
    """The character performing the motion, when known (its body: φ_A for R²ET, contacts)."""

    def __post_init__(self) -> None:
        self.rotations = np.asarray(self.rotations, dtype=np.float64)
        self.root_positions = np.asarray(self.root_positions, dtype=np.float64)
        self.offsets = np.asarray(self.offsets, dtype=np.float64)
        t = self.rotations.shape[0]
        if self.rotations.shape != (t, skeleton.NUM_JOINTS, 4) or self.root_positions.shape != (t, 3):
            raise ValueError(
                f"Motion arrays have shapes {self.rotations.shape} and {self.root_positions.shape};"
                f" expected (T, 22, 4) and (T, 3)"
            )

    @property
    def num_frames(self) -> int:
        return int(self.rotations.shape[0])

    @property
    def height(self) -> float:
        return float(skeleton.height(self.offsets))

    def positions(self) -> np.ndarray:
        """(T, 22, 3) world joint positions by forward kinematics on the performer's skeleton."""
        return kinematics.forward_kinematics(self.rotations, self.offsets, root_position=self.root_positions)[1]


@dataclass
class Character:
    """A target: canonical skeleton plus its skinned body in the T-pose.

    Mesh arrays are optional (a bare skeleton is a valid target for Copy).
    """

    name: str
    offsets: np.ndarray
    """(22, 3) canonical T-pose offsets (entry 0: reference hips position in the world), metres."""
    present: np.ndarray
    """(22,) bool: joints the rig really has."""
    vertices: np.ndarray | None = None
    """(V, 3) float32, T-pose vertices in the canonical world frame, metres."""
    faces: np.ndarray | None = None
    """(F, 3) int32 triangles."""
    weights: np.ndarray | None = None
    """(V, 22) float32 skinning weights merged onto the 22 joints (rows sum to 1)."""
    rig: Rig | None = None
    """How to write poses back to the Blender armature (None for pure-data characters)."""

    @property
    def height(self) -> float:
        return float(skeleton.height(self.offsets))

    @property
    def has_mesh(self) -> bool:
        return self.vertices is not None and self.faces is not None and self.weights is not None


@dataclass
class RetargetResult:
    """A method's output for one character: canonical local rotations and root trajectory."""

    method: str
    rotations: np.ndarray
    """(T, 22, 4) local rotations, T-pose relative, like :attr:`Motion.rotations`."""
    root_positions: np.ndarray
    """(T, 3) hips world position, canonical frame, metres."""
    fps: float
    extra_rotations: dict[str, np.ndarray] = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    """Method-specific extras (e.g. learned balancing weights), for reports and the UI."""

    @property
    def num_frames(self) -> int:
        return int(self.rotations.shape[0])
