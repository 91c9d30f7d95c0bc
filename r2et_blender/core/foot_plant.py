"""Foot planting: where the performer's foot is planted, the target's toe stays where it is.

Why: the target's root follows the performer's, scaled by the height ratio (the only choice
that keeps the root trajectory exact), but its legs are not the performer's legs scaled, so a
foot that stands still under the performer slides under the target (Copy's foot skate). The
do-no-harm checks keep Copy's legs on planted frames (:func:`.residual_checks.planted_feet`),
which keeps Copy's sole heights but also its skate. This pass removes the slide.

What it does, per foot, on each run of frames where the performer's foot is planted (at least
:data:`MIN_FRAMES`): the toe's horizontal position is held at its mean over the run (its height
is left as it was, so the sole stays on the floor where Copy had it), by moving the ankle by the
same horizontal offset with the thigh and shin in closed form (:func:`.limb_ik.two_bone_ik`:
the knee in the plane it bent in, bent forward when the leg is straight; the foot keeps its world
orientation, so the toe moves with the ankle). A target out of the leg's reach is approached
along the line to it.

Between runs the offset (held position − the pose's own toe) goes linearly from its value at
the end of one run to its value at the start of the next, so the slide Copy had during the stance
is made up during the swing, spread over all of it; before the first run and after the last, or
across a gap longer than twice :data:`EASE_S`, it eases to zero over :data:`EASE_S`. The mean
position as the held one halves the largest offset (against holding where the toe landed).

Applied to both of R²ET's intermediates (q^γ and q^{γ+φ}) with one held position, so every blend
of them (the gate, the balance sliders) keeps it.

Frames and units: local rotations (T, 22, 4) (w, x, y, z) of the canonical skeleton (Y up),
root positions (T, 3), lengths in the body-normalised form of :mod:`.canonical` (reference
metres), time in frames. numpy only.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kinematics, limb_ik
from . import quaternion as Q
from . import skeleton, temporal

__all__ = ["LEGS", "EASE_S", "SMOOTH_S", "MIN_FRAMES", "PlantReport", "runs", "held_positions", "plant_feet", "summary"]

J = skeleton.JOINT_INDEX
LEGS: tuple[tuple[int, int, int, int], ...] = (
    (J["LeftUpLeg"], J["LeftLeg"], J["LeftFoot"], J["LeftToeBase"]),
    (J["RightUpLeg"], J["RightLeg"], J["RightFoot"], J["RightToeBase"]),
)
"""(thigh, shin, foot, toe) joints of the left and right leg."""
EASE_S = 0.3
"""Seconds over which a hold's offset eases in before a planted run and out after it, where no
other run is near (a third of a walking stride)."""
SMOOTH_S = 0.15
"""σ (seconds) of a Gaussian over the offsets, which rounds the corners where a hold begins
and ends (the toe slows into the hold instead of stopping dead)."""
MIN_FRAMES = 2
"""Shorter planted runs are left alone (a single slow frame is no stance)."""
_FORWARD = np.array([0.0, 0.0, 1.0])


@dataclass
class PlantReport:
    """``weight`` (T, 2): how much of the hold each foot got per frame (1 on planted runs, easing
    to 0 around them); ``shift`` (T, 2): how far (reference metres) the hold moved each toe."""

    weight: np.ndarray
    shift: np.ndarray


def runs(mask) -> list[tuple[int, int]]:
    """[start, stop) of each run of True in the 1-D ``mask``."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[0::2], edges[1::2])]


def held_positions(xz: np.ndarray, planted, ease_frames: int, smooth_frames: float = 0.0,
                   min_frames: int = MIN_FRAMES) -> tuple[np.ndarray, np.ndarray]:
    """The held horizontal toe positions (T, 2) and the hold's weight (T,) for one foot: ``xz``
    (T, 2) the pose's own toe positions, ``planted`` (T,) the performer's planted frames,
    ``ease_frames`` :data:`EASE_S` in frames, ``smooth_frames`` :data:`SMOOTH_S` in frames (0:
    none). Weight 1 on the runs; off them how far the offset
    still is from zero, as a share of the nearer run's (module docstring)."""
    xz = np.asarray(xz, dtype=np.float64)
    t = len(xz)
    offset = np.zeros((t, 2))
    weight = np.zeros(t)
    ease = max(1, int(ease_frames))
    kept = [(a, b) for a, b in runs(planted) if b - a >= min_frames]
    for a, b in kept:
        offset[a:b] = xz[a:b].mean(axis=0) - xz[a:b]
        weight[a:b] = 1.0
    for i, (a, b) in enumerate(kept):
        nxt = kept[i + 1][0] if i + 1 < len(kept) else None
        if nxt is not None and nxt - b <= 2 * ease:          # bridge the gap to the next run
            k = np.arange(1, nxt - b + 1)[:, None] / (nxt - b + 1.0)
            offset[b:nxt] = (1 - k) * offset[b - 1] + k * offset[nxt]
            weight[b:nxt] = np.maximum(1 - k, k)[:, 0]
            continue
        stop = min(t, b + ease)                               # ease out after the run
        k = np.arange(1, stop - b + 1)[:, None] / (ease + 1.0)
        offset[b:stop] = (1 - k) * offset[b - 1]
        weight[b:stop] = 1 - k[:, 0]
    for i, (a, b) in enumerate(kept):
        prev = kept[i - 1][1] if i > 0 else None
        if prev is not None and a - prev <= 2 * ease:
            continue                                          # bridged above
        start = max(0, a - ease)                              # ease in before the run
        k = (a - np.arange(start, a))[:, None] / (ease + 1.0)
        offset[start:a] = (1 - k) * offset[a]
        weight[start:a] = np.maximum(weight[start:a], 1 - k[:, 0])
    if smooth_frames > 0 and kept:
        offset = temporal.smooth(offset, smooth_frames)
    return xz + offset, weight


def plant_feet(poses, offsets, root, planted, fps: float, reference=None) -> tuple[list, PlantReport]:
    """``poses`` (a list of (T, 22, 4) local rotations) with each planted foot held (module
    docstring). The held positions come from ``reference`` (default the first pose: the result
    that is shown), ``root`` (T, 3) is the root trajectory of all of them, ``planted`` (T, 2) the
    performer's planted feet, ``fps`` the frame rate. Returns the new poses and a
    :class:`PlantReport`."""
    offsets = np.asarray(offsets, dtype=np.float64)
    root = np.asarray(root, dtype=np.float64)
    ref = np.asarray(poses[0] if reference is None else reference, dtype=np.float64)
    t = len(ref)
    outs = [np.array(p, dtype=np.float64) for p in poses]
    weight, shift = np.zeros((t, 2)), np.zeros((t, 2))
    if t == 0 or planted is None:
        return outs, PlantReport(weight, shift)
    ref_pos = kinematics.forward_kinematics(ref, offsets, root_position=root)[1]
    # once per pose: holding one leg moves neither the other leg nor the hips
    posed = [kinematics.forward_kinematics(p, offsets, root_position=root) for p in outs]
    for k, (thigh, shin, foot, toe) in enumerate(LEGS):
        held, w = held_positions(ref_pos[:, toe][:, [0, 2]], np.asarray(planted)[:, k], round(EASE_S * float(fps)),
                                 SMOOTH_S * float(fps))
        weight[:, k] = w
        rows = np.flatnonzero((w > 0) | np.any(held != ref_pos[:, toe][:, [0, 2]], axis=-1))  # the rounding reaches further
        if not rows.size:
            continue
        shift[rows, k] = np.linalg.norm(held[rows] - ref_pos[rows][:, toe][:, [0, 2]], axis=-1)
        for i, pose in enumerate(outs):
            world, pos = posed[i][0][rows], posed[i][1][rows]
            delta = np.zeros((len(rows), 3))
            delta[:, [0, 2]] = held[rows] - pos[:, toe][:, [0, 2]]
            ankle = pos[:, foot] + delta - root[rows]
            bend = Q.rotate(world[:, 0], _FORWARD)  # the hips' forward: knees bend that way
            outs[i][rows] = limb_ik.two_bone_ik(pose[rows], offsets, (thigh, shin, foot), ankle, bend=bend)
    return outs, PlantReport(weight, shift)


def summary(weight) -> str:
    """One line for the user about ``info["foot_plant"]`` (T, 2); empty without holds."""
    if weight is None:
        return ""
    w = np.asarray(weight)
    if not (w >= 1.0).any():
        return ""
    return (f"foot plant held the planted feet in place: left on {int((w[:, 0] >= 1.0).sum())}, right on "
            f"{int((w[:, 1] >= 1.0).sum())} of {len(w)} frames")
