"""The project's own demo motion, authored by code: a walk with arm swing, clapping, arms
folded and hands on the belly — poses in which the arms meet the body, so that a plain rotation
copy onto a bulkier character shows the problems R²ET addresses.

Poses are written as world bone directions in the canonical frame (Y-up, front +Z, left +X) and
turned into T-pose-relative local rotations by minimal swings; key poses are blended with
hemisphere-aligned nlerp and a smoothstep. 30 fps, about 9 s. No motion capture is involved.
"""
from __future__ import annotations

import numpy as np

from . import quaternion as Q
from . import skeleton as S
from .tpose import TPOSE_DIRECTIONS
from .types import Motion

J = S.JOINT_INDEX
FPS = 30.0

# Left-side bone directions per key pose (the right side mirrors x → -x).
_ARM_POSES: dict[str, dict[str, tuple[float, float, float]]] = {
    "neutral": {"LeftArm": (0.22, -0.97, 0.02), "LeftForeArm": (0.18, -0.96, 0.2), "LeftHand": (0.15, -0.95, 0.25)},
    "clap_open": {"LeftArm": (0.55, -0.3, 0.78), "LeftForeArm": (0.25, 0.05, 1.0), "LeftHand": (0.2, 0.05, 1.0)},
    "clap_closed": {"LeftArm": (0.28, -0.3, 0.91), "LeftForeArm": (-0.62, 0.08, 0.78), "LeftHand": (-0.72, 0.1, 0.68)},
    "folded": {"LeftArm": (0.3, -0.86, 0.42), "LeftForeArm": (-0.95, 0.12, 0.3), "LeftHand": (-1.0, 0.05, 0.05)},
    "belly": {"LeftArm": (0.34, -0.9, 0.26), "LeftForeArm": (-0.5, -0.35, 0.8), "LeftHand": (-0.8, -0.3, 0.5)},
}


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _mirror(v) -> tuple[float, float, float]:
    return (-v[0], v[1], v[2])


def pose_from_directions(directions: dict[str, tuple[float, float, float]],
                         root_yaw: float = 0.0, spine_pitch: float = 0.0) -> np.ndarray:
    """Local rotations (22, 4) that point the named joints' bones along world ``directions``
    (minimal swing from the T-pose); other joints keep identity, the spine is pitched forward by
    ``spine_pitch`` radians spread over its joints, the root yawed by ``root_yaw``."""
    world = Q.identity((S.NUM_JOINTS,))
    world[0] = Q.from_axis_angle(np.array([0.0, 1.0, 0.0]), root_yaw)
    local = Q.identity((S.NUM_JOINTS,))
    local[0] = world[0]
    for j in range(1, S.NUM_JOINTS):
        parent = S.PARENTS[j]
        name = S.JOINTS[j]
        if name in directions:
            want = Q.rotate(world[0], _unit(directions[name]))
            world[j] = Q.between_vectors(TPOSE_DIRECTIONS[j], want)
            local[j] = Q.multiply(Q.inverse(world[parent]), world[j])
        else:
            if name in ("Spine", "Spine1", "Spine2"):
                local[j] = Q.from_axis_angle(np.array([1.0, 0.0, 0.0]), spine_pitch / 3)
            world[j] = Q.multiply(world[parent], local[j])
    return local


def _arm_pose(name: str) -> dict[str, tuple[float, float, float]]:
    left = _ARM_POSES[name]
    out = dict(left)
    for k, v in left.items():
        out[k.replace("Left", "Right")] = _mirror(v)
    return out


def _walk_pose(phase: float) -> dict[str, tuple[float, float, float]]:
    """Bone directions of a walk cycle at ``phase`` (radians)."""
    out = {}
    for side, sign, arm_sign in (("Left", 1.0, -1.0), ("Right", -1.0, 1.0)):
        p = phase if side == "Left" else phase + np.pi
        swing = np.radians(25) * np.sin(p)            # thigh swing, forward positive
        knee = np.radians(35) * max(0.0, np.sin(p + 1.2)) + np.radians(5)
        out[side + "UpLeg"] = (0.0, -np.cos(swing), np.sin(swing))
        out[side + "Leg"] = (0.0, -np.cos(swing - knee), np.sin(swing - knee))
        arm = np.radians(20) * np.sin(p + np.pi)      # arms swing against the legs
        x = 0.2 * sign
        out[side + "Arm"] = (x, -np.cos(arm), np.sin(arm))
        out[side + "ForeArm"] = (x * 0.8, -np.cos(arm + np.radians(15)), np.sin(arm + np.radians(15)))
        out[side + "Hand"] = out[side + "ForeArm"]
        _ = arm_sign
    return out


def _smooth(t: np.ndarray) -> np.ndarray:
    return t * t * (3 - 2 * t)


def demo_motion(offsets: np.ndarray, name: str = "r2et_demo") -> Motion:
    """The demo motion on a skeleton with T-pose ``offsets`` (22, 3), metres (entry 0: the
    standing hips position). The root walks forward (+Z) during the walk, then stays."""
    offsets = np.asarray(offsets, dtype=np.float64)
    keys: list[tuple[float, np.ndarray]] = []  # (time s, local rotations)
    t = 0.0
    keys.append((t, pose_from_directions(_arm_pose("neutral"))))
    t += 0.5
    walk_start, steps = t, 24
    cycle = 1.2
    for k in range(steps + 1):
        phase = 2 * np.pi * k / (steps / 2)
        keys.append((walk_start + k * (2 * cycle / steps), pose_from_directions(_walk_pose(phase))))
    t = walk_start + 2 * cycle
    walk_end = t
    t += 0.5
    keys.append((t, pose_from_directions(_arm_pose("neutral"))))
    for _ in range(3):
        t += 0.45
        keys.append((t, pose_from_directions(_arm_pose("clap_open"))))
        t += 0.3
        keys.append((t, pose_from_directions(_arm_pose("clap_closed"))))
    for pose, hold in (("folded", 1.5), ("belly", 1.5)):
        t += 0.8
        keys.append((t, pose_from_directions(_arm_pose(pose), spine_pitch=np.radians(4))))
        t += hold
        keys.append((t, pose_from_directions(_arm_pose(pose), spine_pitch=np.radians(4))))
    t += 0.8
    keys.append((t, pose_from_directions(_arm_pose("neutral"))))
    t += 0.5
    keys.append((t, pose_from_directions(_arm_pose("neutral"))))

    times = np.array([k[0] for k in keys])
    poses = np.stack([k[1] for k in keys])
    frames = np.arange(int(round(times[-1] * FPS)) + 1) / FPS
    seg = np.clip(np.searchsorted(times, frames, side="right") - 1, 0, len(times) - 2)
    u = (frames - times[seg]) / (times[seg + 1] - times[seg])
    walking = (frames > walk_start) & (frames < walk_end)
    w = np.where(walking, u, _smooth(u))  # walk keys are dense: linear keeps the gait even
    rotations = Q.nlerp(poses[seg], poses[seg + 1], w[:, None, None])

    height = S.height(offsets)
    root = np.repeat(offsets[0][None], len(frames), axis=0)
    speed = 0.55 * height  # m/s
    progress = np.clip(frames - walk_start, 0.0, walk_end - walk_start)
    root[:, 2] += speed * progress
    bob = np.where(walking, 0.012 * height * np.cos(4 * np.pi * (frames - walk_start) / cycle), 0.0)
    root[:, 1] += bob - np.where(walking, 0.012 * height, 0.0)
    return Motion(name=name, rotations=Q.normalize(rotations), root_positions=root, fps=FPS,
                  offsets=offsets.copy(), frame_start=1.0)


DEMO_SEGMENTS = {"walk": (0.5, 2.9), "clap": (3.4, 5.65), "folded": (6.45, 7.95), "belly": (8.75, 10.25)}
"""Approximate time ranges (s) of the demo's parts, for picking contact-sheet frames."""
