"""Rest-pose alignment: re-express any reference pose (T-pose, A-pose, a standing frame of a
motion whose rest is a straight line) relative to the canonical T-pose.

For every joint j the result holds E_j, the world rotation that takes the joint from the
reference pose to the canonical T-pose, and the T-pose offsets that follow from it. The canonical
T-pose (canonical frame: Y-up, front +Z, left +X; metres):

- spine chain (Hips→Spine→…→Neck→Head) points straight up (+Y), hips line along +X;
- legs (UpLeg→Leg→Foot) point straight down (−Y);
- arms (Shoulder→Arm→ForeArm→Hand→fingers) point sideways, left +X and right −X, palms down;
- feet and toes point forward (+Z), keeping the rig's own pitch of the foot, so a foot that
  rests flat on the floor stays flat.

Swing is fixed by the bone's direction (towards its main child), twist by a second direction
where the rig carries one: hips from the legs, chest from the shoulders, feet from the knees
(the toes give the foot's direction), hands from the fingers. Without one, twist is inherited
from the parent (minimal swing).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import quaternion as Q
from . import skeleton as S

_UP = np.array([0.0, 1.0, 0.0])
_DOWN = -_UP
_LEFT = np.array([1.0, 0.0, 0.0])
_FORWARD = np.array([0.0, 0.0, 1.0])

J = S.JOINT_INDEX

TPOSE_DIRECTIONS = np.zeros((S.NUM_JOINTS, 3))
"""Canonical T-pose direction of each joint's bone (towards its main child or end point).
Feet and toes get their pitch from the rig (see :func:`align_to_tpose`)."""
for _name in ("Hips", "Spine", "Spine1", "Spine2", "Neck", "Head"):
    TPOSE_DIRECTIONS[J[_name]] = _UP
for _side, _sign in (("Left", 1.0), ("Right", -1.0)):
    for _part in ("UpLeg", "Leg"):
        TPOSE_DIRECTIONS[J[_side + _part]] = _DOWN
    for _part in ("Foot", "ToeBase"):
        TPOSE_DIRECTIONS[J[_side + _part]] = _FORWARD
    for _part in ("Shoulder", "Arm", "ForeArm", "Hand"):
        TPOSE_DIRECTIONS[J[_side + _part]] = _sign * _LEFT

_FOOT_JOINTS = {J["LeftFoot"], J["RightFoot"], J["LeftToeBase"], J["RightToeBase"]}
# Joints whose deviation from the T-pose tells whether a pose is a usable standing reference.
_STANDING_CHECK = [J[n] for n in ("Spine", "Spine1", "Spine2", "Neck",
                                  "LeftUpLeg", "LeftLeg", "RightUpLeg", "RightLeg")]
MAX_STANDING_SWING_DEG = 60.0
"""Largest swing of the hips (from upright), the spine and the thighs in a standing reference."""
_KNEES = [J["LeftLeg"], J["RightLeg"]]
MAX_KNEE_BEND_DEG = 120.0
"""Largest knee bend (shin against thigh) in a standing reference: a frame of a walk or a run
bends the knee up to about 75°, which still defines the T-pose (it is straightened); a squat
(about 140°) does not."""


@dataclass
class TPoseAlignment:
    """Result of :func:`align_to_tpose` (canonical frame, metres)."""

    joint_alignment: np.ndarray
    """(22, 4) world rotation E_j taking joint j from the reference pose to the T-pose
    (joints the rig lacks get their parent's)."""
    tpose_offsets: np.ndarray
    """(22, 3) T-pose offsets; entry 0 is the hips' reference position."""
    tpose_positions: np.ndarray
    """(22, 3) T-pose joint positions (hips kept at its reference position)."""
    reference_positions: np.ndarray
    """(22, 3) reference joint positions, missing joints synthesised."""
    swing_degrees: np.ndarray
    """(22,) how far each bone had to swing relative to its parent (the hips: from upright)."""

    def standing_score(self) -> float:
        """Largest swing (degrees) of the spine and legs: 0 for a perfect standing T-pose."""
        return float(np.max(self.swing_degrees[[0, *_STANDING_CHECK]]))

    def is_standing_reference(self) -> bool:
        """True when the reference looks like a standing humanoid (spine up, thighs down, knees
        bent less than :data:`MAX_KNEE_BEND_DEG`)."""
        return not self.standing_problem()

    def standing_problem(self) -> str:
        """Why the reference is no standing humanoid ("" when it is): the joint furthest beyond
        its limit and its angle, e.g. "LeftLeg bent 150° (at most 120°)"."""
        worst, excess = "", 0.0
        for j in [0, *_STANDING_CHECK]:
            limit = MAX_KNEE_BEND_DEG if j in _KNEES else MAX_STANDING_SWING_DEG
            over = self.swing_degrees[j] - limit
            if over > excess:
                what = "tilted" if j == 0 else "bent" if j in _KNEES else "swung"
                worst, excess = f"{S.JOINTS[j]} {what} {self.swing_degrees[j]:.0f}° (at most {limit:.0f}°)", over
        return worst


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 1e-9 else np.zeros(3)


def synthesize_missing(positions: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Fill positions of optional joints the rig lacks (reference §1: identity rotations).

    Spine2 (a one-bone spine) two thirds of the way from Spine to the neck (or the head), Spine1
    halfway between Spine and Spine2, Neck halfway between Spine2 and Head, a shoulder halfway
    between Spine2 and its arm, a toe ahead of its foot.
    """
    p = np.array(positions, dtype=np.float64)
    present = np.asarray(present, dtype=bool)
    missing_required = [S.JOINTS[i] for i in range(S.NUM_JOINTS) if not present[i] and S.JOINTS[i] not in S.OPTIONAL_JOINTS]
    if missing_required:
        raise ValueError(f"required joints missing: {', '.join(missing_required)}")
    if not present[J["Spine2"]]:
        top = p[J["Neck"]] if present[J["Neck"]] else p[J["Head"]]
        p[J["Spine2"]] = p[J["Spine"]] + (2.0 / 3.0) * (top - p[J["Spine"]])
    if not present[J["Spine1"]]:
        p[J["Spine1"]] = 0.5 * (p[J["Spine"]] + p[J["Spine2"]])
    if not present[J["Neck"]]:
        p[J["Neck"]] = 0.5 * (p[J["Spine2"]] + p[J["Head"]])
    lateral = _unit((p[J["LeftUpLeg"]] - p[J["RightUpLeg"]]) * np.array([1.0, 0.0, 1.0]))
    forward = _unit(np.cross(lateral, _UP))
    for side in ("Left", "Right"):
        if not present[J[side + "Shoulder"]]:
            p[J[side + "Shoulder"]] = 0.5 * (p[J["Spine2"]] + p[J[side + "Arm"]])
        if not present[J[side + "ToeBase"]]:
            shin = np.linalg.norm(p[J[side + "Foot"]] - p[J[side + "Leg"]])
            p[J[side + "ToeBase"]] = p[J[side + "Foot"]] + 0.25 * shin * _unit(forward - 0.45 * _UP)
    return p


def align_to_tpose(
    positions: np.ndarray,
    present: np.ndarray,
    *,
    end_points: dict[int, np.ndarray] | None = None,
    side_vectors: dict[int, np.ndarray] | None = None,
) -> TPoseAlignment:
    """Compute the reference→T-pose alignment of a rig.

    ``positions``: (22, 3) joint positions of the reference pose, canonical world frame (rows of
    missing joints are ignored). ``present``: (22,) bool. ``end_points``: optional positions the
    leaf joints point at (Head: head top, Hand: base of the middle finger, ToeBase: toe tip).
    ``side_vectors``: optional extra twist hints, e.g. for a hand the vector from the pinky to
    the index finger (it becomes the T-pose forward, +Z).
    """
    end_points = dict(end_points or {})
    side_vectors = dict(side_vectors or {})
    p = synthesize_missing(positions, present)
    n = S.NUM_JOINTS
    E = Q.identity((n,))
    swing = np.zeros(n)

    # Hips: up from the spine, twist from the legs.
    hips_up = p[J["Spine"]] - p[J["Hips"]]
    hips_side = p[J["LeftUpLeg"]] - p[J["RightUpLeg"]]
    E[0] = Q.align_frames(hips_up, hips_side, _UP, _LEFT)
    swing[0] = np.degrees(np.arccos(np.clip(_unit(hips_up) @ _UP, -1.0, 1.0)))

    chest_side = (p[J["LeftShoulder"]] - p[J["RightShoulder"]]) if (present[J["LeftShoulder"]] and present[J["RightShoulder"]]) \
        else (p[J["LeftArm"]] - p[J["RightArm"]])
    secondary: dict[int, tuple[np.ndarray, np.ndarray]] = {J["Spine2"]: (chest_side, _LEFT)}
    for side in ("Left", "Right"):
        foot = J[side + "Foot"]
        secondary[foot] = (p[J[side + "Leg"]] - p[foot], _UP)
        hand = J[side + "Hand"]
        if hand in side_vectors:
            secondary[hand] = (np.asarray(side_vectors[hand], dtype=np.float64), _FORWARD)

    for j in range(1, n):
        parent = S.PARENTS[j]
        child = S.PRIMARY_CHILD[j]
        if child >= 0:
            u = p[child] - p[j]
        elif j in end_points:
            u = np.asarray(end_points[j], dtype=np.float64) - p[j]
        else:
            E[j] = E[parent]
            continue
        if np.linalg.norm(u) < 1e-9:
            E[j] = E[parent]
            continue
        propagated = Q.rotate(E[parent], u)
        target = TPOSE_DIRECTIONS[j]
        if j in _FOOT_JOINTS:
            # Forward, with the rig's own pitch (a flat foot stays flat).
            d = _unit(propagated)
            horizontal = np.hypot(d[0], d[2])
            target = _unit(np.array([0.0, d[1], horizontal])) if horizontal > 0.2 else _unit(np.array([0.0, -0.45, 1.0]))
        swing[j] = np.degrees(np.arccos(np.clip(_unit(propagated) @ target, -1.0, 1.0)))
        if j in secondary:
            v, v_target = secondary[j]
            E[j] = Q.align_frames(u, v, target, v_target)
        else:
            E[j] = Q.multiply(Q.between_vectors(propagated, target), E[parent])

    tpose = np.zeros_like(p)
    tpose[0] = p[0]
    offsets = np.zeros_like(p)
    offsets[0] = p[0]
    for j in range(1, n):
        parent = S.PARENTS[j]
        offsets[j] = Q.rotate(E[parent], p[j] - p[parent])
        tpose[j] = tpose[parent] + offsets[j]
    return TPoseAlignment(
        joint_alignment=Q.normalize(E),
        tpose_offsets=offsets,
        tpose_positions=tpose,
        reference_positions=p,
        swing_degrees=swing,
    )
