"""A deliberately broken method for checking the benchmark: Copy with both upper arms pushed
30° towards the torso (about the forward axis, in the chest's frame). Not offered to users."""
from __future__ import annotations

import numpy as np

from ..core import quaternion as Q
from ..core import skeleton as S
from ..core.methods import Copy
from ..core.types import Character, Motion, RetargetResult


class ArmsIntoBody:
    name = "arms_in"
    label = "Copy, arms 30° in"
    description = "sanity check: Copy with the upper arms rotated 30° into the torso"

    def __init__(self, degrees: float = 30.0):
        self.degrees = degrees

    def retarget(self, motion: Motion, character: Character) -> RetargetResult:
        res = Copy().retarget(motion, character)
        forward = np.array([0.0, 0.0, 1.0])
        for joint, sign in (("LeftArm", -1.0), ("RightArm", 1.0)):
            j = S.JOINT_INDEX[joint]
            push = Q.from_axis_angle(forward, sign * np.radians(self.degrees))
            res.rotations[:, j] = Q.multiply(push, res.rotations[:, j])
        res.method = self.name
        return res
