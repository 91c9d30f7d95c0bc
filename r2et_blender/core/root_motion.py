"""Root motion in the character's facing frame (reference §1).

The facing direction is the horizontal part of (shoulder vector + hip vector) × up, smoothed over
time; the root (hips) rotation is stored relative to it and the global motion as
``v = (vx, vy, vz, ω_y)``: the root's velocity expressed in the current facing frame
(metres/frame) and the facing's yaw velocity (radians/frame). Canonical frame: Y-up, front +Z,
left +X. Frame t's velocity is the step from frame t to t+1; the last frame repeats the one
before it, so arrays keep T rows.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kinematics
from . import quaternion as Q
from . import skeleton as S

J = S.JOINT_INDEX
_UP = np.array([0.0, 1.0, 0.0])


def _gaussian_smooth(x: np.ndarray, sigma: float) -> np.ndarray:
    """Smooth along axis 0 with a Gaussian (edges padded by repetition)."""
    if sigma <= 0 or len(x) < 2:
        return x
    radius = int(np.ceil(3 * sigma))
    k = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    k /= k.sum()
    padded = np.concatenate([np.repeat(x[:1], radius, 0), x, np.repeat(x[-1:], radius, 0)])
    out = np.empty_like(x)
    for c in range(x.shape[1]):
        out[:, c] = np.convolve(padded[:, c], k, mode="valid")
    return out


def facing_yaw(positions: np.ndarray, sigma: float = 2.0) -> np.ndarray:
    """Yaw (radians about +Y, 0 = facing +Z) of the facing direction per frame.

    ``positions``: (T, 22, 3) world joint positions. Returns (T,), continuous (unwrapped).
    """
    lateral = (positions[:, J["LeftShoulder"]] - positions[:, J["RightShoulder"]]
               + positions[:, J["LeftUpLeg"]] - positions[:, J["RightUpLeg"]])
    forward = np.cross(lateral, _UP)
    forward[:, 1] = 0.0
    forward = _gaussian_smooth(forward, sigma)
    return np.unwrap(np.arctan2(forward[:, 0], forward[:, 2]))


def yaw_quaternion(yaw: np.ndarray) -> np.ndarray:
    """(..., 4) rotation by ``yaw`` about +Y."""
    yaw = np.asarray(yaw, dtype=np.float64)
    return Q.from_axis_angle(np.broadcast_to(_UP, yaw.shape + (3,)), yaw)


@dataclass
class FacingMotion:
    """A motion split into facing-relative rotations and root velocities (dataset form)."""

    rotations: np.ndarray
    """(T, 22, 4): like Motion.rotations, but the root rotation is relative to the facing frame."""
    velocity: np.ndarray
    """(T, 4): (vx, vy, vz) root velocity in the facing frame (m/frame), ω_y (rad/frame)."""
    start_position: np.ndarray
    """(3,) root position at frame 0 (world)."""
    start_yaw: float


def to_facing(rotations: np.ndarray, root_positions: np.ndarray, offsets: np.ndarray,
              sigma: float = 2.0) -> FacingMotion:
    """Split a motion (canonical local rotations, root positions, skeleton offsets)."""
    positions = kinematics.forward_kinematics(rotations, offsets, root_position=root_positions)[1]
    yaw = facing_yaw(positions, sigma)
    inv = yaw_quaternion(-yaw)
    rot = rotations.copy()
    rot[:, 0] = Q.multiply(inv, rotations[:, 0])
    step = np.diff(root_positions, axis=0)
    if len(step) == 0:
        step = np.zeros((1, 3))
    step = np.concatenate([step, step[-1:]])
    vel = Q.rotate(inv, step)
    dyaw = np.diff(yaw)
    dyaw = np.concatenate([dyaw, dyaw[-1:]]) if len(dyaw) else np.zeros(1)
    return FacingMotion(rot, np.concatenate([vel, dyaw[:, None]], axis=1), root_positions[0].copy(), float(yaw[0]))


def from_facing(motion: FacingMotion) -> tuple[np.ndarray, np.ndarray]:
    """Integrate a :class:`FacingMotion` back to (rotations with world root, root positions)."""
    t = motion.rotations.shape[0]
    yaw = motion.start_yaw + np.concatenate([[0.0], np.cumsum(motion.velocity[:-1, 3])])
    q = yaw_quaternion(yaw)
    rot = motion.rotations.copy()
    rot[:, 0] = Q.multiply(q, motion.rotations[:, 0])
    world_step = Q.rotate(q, motion.velocity[:, :3])
    pos = motion.start_position + np.concatenate([np.zeros((1, 3)), np.cumsum(world_step[:-1], axis=0)])
    return rot, pos[:t]


def facing_relative(rotations: np.ndarray, root_positions: np.ndarray, offsets: np.ndarray,
                    sigma: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """The network's input form of a motion: the root rotation relative to the facing frame (as
    in the training data). Returns (rotations with facing-relative root, (T, 4) facing yaw
    quaternions); :func:`with_facing` puts the yaw back on a result."""
    positions = kinematics.forward_kinematics(rotations, offsets, root_position=root_positions)[1]
    yaw = yaw_quaternion(facing_yaw(positions, sigma))
    out = np.array(rotations, dtype=np.float64, copy=True)
    out[:, 0] = Q.multiply(Q.inverse(yaw), out[:, 0])
    return out, yaw


def with_facing(rotations: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Inverse of :func:`facing_relative` on (T, 22, 4) rotations (residuals compose on the
    right, so the yaw simply goes back on the left of the root)."""
    out = np.array(rotations, dtype=np.float64, copy=True)
    out[:, 0] = Q.multiply(yaw, out[:, 0])
    return out


def scaled_root_trajectory(motion, character, scale: float) -> np.ndarray:
    """Root trajectory of B: A's displacement from its reference hips position, times ``scale``,
    added to B's own reference hips position (so B's root keeps its own height and place).

    This is the integral of the reference's root velocity ``v_B = v_A · scale`` started at B's
    own root. Returns (T, 3), canonical frame, metres.
    """
    return character.offsets[0] + scale * (motion.root_positions - motion.offsets[0])
