"""Do no harm: R²ET's residuals are kept on a frame only where that frame gives a reason for them.

Why: the networks correct every frame, also where Copy is already right, and on motions unlike
their training data (other capture labs, other styles) those corrections can damage the motion:
a waving hand dropped from the face to the chest, the head bent down, pointed feet that sink
below the floor. Whether a correction is needed is known on each frame, so it is checked there.

- **Skeleton residual** (q^γ = Copy · Δ_s), per frame and joint group (:data:`GROUPS`): the
  group's residual is scaled by s ∈ :data:`SCALES`, chosen by the semantic loss (the training's
  L_sem: row-normalised joint distances of the performer's pose against the target's,
  :func:`.semantic_inputs.semantic_loss`); a group keeps a residual only where it lowers that
  loss by more than :data:`MIN_GAIN` of the Copy's (a measured semantic reason; the torso by
  more than its :data:`GROUP_MIN_GAIN`), else it keeps Copy. Where a foot of the performer is
  planted (:func:`planted_feet`), its leg and the root keep Copy, so the foot stays where Copy
  puts it on the floor (and :mod:`.foot_plant` then holds it there, without Copy's slide).
- **Shape residual** (q^{γ+φ} = q^γ · Δ_g), per frame and limb: an arm keeps its residual only
  where the arm is near or inside the target's body under Copy or q^γ (:data:`NEAR_BODY_M`), or
  the performer's hand touches its own body; a leg only where its foot is not planted. With the
  push-out (:mod:`.push_out`, the default) the arms keep none of it: the push-out takes them
  out of the body by the least rotation instead.

Every scale is eased over time (:func:`.temporal.ease_scales`) so corrections fade in and out.

Frames and units: local rotations (T, 22, 4) (w, x, y, z), T-pose relative, facing-relative
root; lengths in the body-normalised form of :mod:`.canonical` (reference metres), time in
frames. numpy only.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kinematics
from . import quaternion as Q
from . import skeleton, temporal
from .semantic_inputs import pairwise_distances, semantic_matrix

__all__ = ["GROUPS", "SCALES", "MIN_GAIN", "GROUP_MIN_GAIN", "NEAR_BODY_M", "planted_feet", "select_skeleton_residual",
           "shape_reason", "scale_residual", "SkeletonChoice", "summary"]

J = skeleton.JOINT_INDEX
GROUPS: dict[str, tuple[int, ...]] = {
    "left_arm": (15, 16, 17),
    "right_arm": (19, 20, 21),
    "left_shoulder": (14,),
    "right_shoulder": (18,),
    "torso": (1, 2, 3, 4, 5),
    "left_leg": (6, 7, 8, 9),
    "right_leg": (10, 11, 12, 13),
    "root": (0,),
}
"""The joint groups whose skeleton residual is kept or dropped together, in the order they are
decided (arms first: they carry most of a pose's meaning)."""
SCALES: tuple[float, ...] = (1.0, 0.75, 0.5, 0.25, 0.0)
MIN_GAIN = 0.02
"""A residual must lower the frame's semantic loss by more than this share of the Copy's."""
GROUP_MIN_GAIN: dict[str, float] = {"torso": 0.10}
"""Groups that need a larger reason than :data:`MIN_GAIN` (share of Copy's loss). The spine, neck
and head carry a character's attitude (where it looks, how it stands): a small semantic gain
does not justify turning them away from the performer's, so the torso keeps Copy unless its
residual lowers the frame's loss by a tenth of Copy's."""
KEEP_GAIN = 0.75
"""Of the scales that lower the loss, the smallest that keeps this share of the best gain."""
NEAR_BODY_M = 0.0
"""An arm whose hand or forearm comes this close (reference metres) to the body's coarse hulls
may need the shape correction: 0, inside only (a margin of 5 cm changed none of the validation
probe's figures by more than 1 %)."""
TOUCH_M = 0.04
"""A performer's hand this close to its body (reference metres) is a contact the shape
correction may serve (twice the contact step's touching distance, where its weight reaches 0)."""
FOOT_HEIGHT_M = 0.05
"""A foot joint within this height (reference metres) of the clip's lowest foot height ..."""
FOOT_SPEED_M_S = 0.6
"""... and moving slower than this (reference metres per second) is planted."""
SPREAD_FRAMES = 3
_FEET = ((J["LeftFoot"], J["LeftToeBase"]), (J["RightFoot"], J["RightToeBase"]))
_LEG_GROUPS = ("left_leg", "right_leg")


def planted_feet(positions: np.ndarray, fps: float) -> np.ndarray:
    """(T, 2) bool: the left and right foot of a motion planted on its floor, from its world joint
    positions (T, 22, 3) (reference metres, Y up): the foot's or the toe's joint within
    :data:`FOOT_HEIGHT_M` of the lowest height either reaches in the clip and slower than
    :data:`FOOT_SPEED_M_S` (horizontal)."""
    pos = np.asarray(positions, dtype=np.float64)
    t = len(pos)
    out = np.zeros((t, 2), dtype=bool)
    if t == 0:
        return out
    floor = pos[:, [j for f in _FEET for j in f], 1].min()
    for k, joints in enumerate(_FEET):
        for j in joints:
            low = pos[:, j, 1] <= floor + FOOT_HEIGHT_M
            if t > 1:
                step = np.linalg.norm(np.diff(pos[:, j, [0, 2]], axis=0), axis=-1) * float(fps)
                speed = np.concatenate([step[:1], np.minimum(step[1:], step[:-1]), step[-1:]]) if t > 2 \
                    else np.repeat(step, 2)
            else:
                speed = np.zeros(1)
            out[:, k] |= low & (speed < FOOT_SPEED_M_S)
    return out


def scale_residual(base: np.ndarray, q: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """base · nlerp(1, base⁻¹ q, scale) per frame and joint: ``base``, ``q`` (T, 22, 4),
    ``scale`` (T, 22); scale 1 gives ``q``, 0 gives ``base``."""
    res = Q.standardize(Q.multiply(Q.inverse(base), q))
    return Q.normalize(Q.multiply(base, Q.nlerp(Q.identity(res.shape[:-1]), res, scale[..., None])))


def _joint_scale(group_scale: np.ndarray) -> np.ndarray:
    """(T, G) per-group scales → (T, 22) per joint."""
    out = np.ones((group_scale.shape[0], skeleton.NUM_JOINTS))
    for g, joints in enumerate(GROUPS.values()):
        out[:, list(joints)] = group_scale[:, g:g + 1]
    return out


@dataclass
class SkeletonChoice:
    """What :func:`select_skeleton_residual` kept: ``scale`` (T, G) per group of :data:`GROUPS`
    (1 = the network's residual, 0 = Copy), the semantic loss per frame of Copy and of the
    result."""

    scale: np.ndarray
    loss_copy: np.ndarray
    loss: np.ndarray

    def frames_kept(self, group: str) -> int:
        return int((self.scale[:, list(GROUPS).index(group)] > 0).sum())


class _SemanticTrials:
    """The semantic loss (:func:`.semantic_inputs.semantic_loss`: Σ_ik (d_ik / r_i − S_ik)², with
    r_i = Σ_k d_ik) of a pose on the target skeleton against the performer's semantic matrix S,
    and of trial poses that change one joint group's local rotations.

    Why incremental: a group's rotations move only its descendants C; of the 22 × 22 distances
    only those to C change, and each row's sum changes by theirs. So a trial costs O(22·|C|) per
    frame instead of a forward kinematics and a whole matrix: with the rows outside C written as
    A_i / r_i'² − 2 B_i / r_i' + Σ_k∉C S_ik² (A_i = Σ_k∉C d_ik², B_i = Σ_k∉C d_ik S_ik, fixed for
    the group's trials) and the rows of C from their new distances. Positions in float32 (the
    trials decide between shares whose losses differ by at least :data:`MIN_GAIN` of Copy's, far
    above its rounding), sums in float64."""

    def __init__(self, pos_src: np.ndarray, offsets: np.ndarray, q: np.ndarray):
        self.s_src = semantic_matrix(np.asarray(pos_src, dtype=np.float32))    # (T, J, J)
        self.s_sq = (self.s_src ** 2).sum(-1, dtype=np.float64)                 # (T, J)
        self.offsets = np.asarray(offsets, dtype=np.float32)
        self.rebase(q)

    def rebase(self, q: np.ndarray) -> None:
        """The base pose: local rotations (T, J, 4)."""
        self.q = np.asarray(q, dtype=np.float32)
        t = len(self.q)
        self.world, self.pos = kinematics.forward_kinematics(self.q, self.offsets,
                                                             root_position=np.zeros((t, 3), np.float32))
        self.dist = pairwise_distances(self.pos)                                # (T, J, J)

    def loss(self) -> np.ndarray:
        """(T,) the base pose's loss."""
        r = np.maximum(self.dist.sum(-1, keepdims=True), 1e-12)
        return ((self.dist / r - self.s_src) ** 2).sum((-1, -2), dtype=np.float64)

    def trials(self, joints: tuple[int, ...], q_joints: np.ndarray) -> np.ndarray:
        """(S, T) the loss of S trial poses: the base with the local rotations of ``joints``
        replaced by ``q_joints`` (S, T, len(joints), 4)."""
        tree = kinematics.subtree(joints)
        moved = [j for j in tree if skeleton.PARENTS[j] in tree]
        rest = [j for j in range(skeleton.NUM_JOINTS) if j not in moved]
        q = np.repeat(self.q[None], len(q_joints), axis=0)
        q[:, :, list(joints)] = q_joints
        pos = kinematics.repose_subtree(self.world, self.pos, q, self.offsets, joints)[1]
        new = pairwise_distances(pos, moved)                                    # (S, T, J, C)
        old = self.dist[:, :, moved]                                            # (T, J, C)
        s_c = self.s_src[:, :, moved]
        # rows outside C: the sums over k ∉ C of d², d·S and S² (fixed), the new row sums
        a = (self.dist ** 2).sum(-1, dtype=np.float64) - (old ** 2).sum(-1, dtype=np.float64)
        b = (self.dist * self.s_src).sum(-1, dtype=np.float64) - (old * s_c).sum(-1, dtype=np.float64)
        c = self.s_sq - (s_c ** 2).sum(-1, dtype=np.float64)
        r = (self.dist.sum(-1, dtype=np.float64) - old.sum(-1, dtype=np.float64)) + new.sum(-1, dtype=np.float64)
        r = np.maximum(r[..., rest], 1e-12)                                     # (S, T, R)
        new_r = new[:, :, rest]
        changed = ((new_r / r[..., None].astype(np.float32) - s_c[:, rest]) ** 2).sum(-1, dtype=np.float64)
        rows_rest = a[:, rest] / r ** 2 - 2.0 * b[:, rest] / r + c[:, rest] + changed
        # rows of C: all their distances are new
        new_t = np.swapaxes(new, -1, -2)                                        # (S, T, C, J)
        r_c = np.maximum(new_t.sum(-1, keepdims=True), 1e-12)
        rows_c = ((new_t / r_c - self.s_src[:, moved]) ** 2).sum((-1, -2), dtype=np.float64)
        return rows_rest.sum(-1) + rows_c


def select_skeleton_residual(q_copy, q_sem, offsets_src, offsets_tgt, planted=None,
                             spread_frames: int = SPREAD_FRAMES) -> tuple[np.ndarray, SkeletonChoice]:
    """The skeleton-aware pose with each group's residual kept only where it lowers the semantic
    loss (module docstring). ``q_copy`` (T, 22, 4) the source rotations (the Copy), ``q_sem`` the
    network's q^γ, offsets of the performer and the target (22, 3), ``planted`` (T, 2) bool or
    None. Returns (q^γ checked, choice)."""
    q_copy = np.asarray(q_copy, dtype=np.float64)
    q_sem = np.asarray(q_sem, dtype=np.float64)
    t = q_copy.shape[0]
    groups = list(GROUPS)
    scale = np.ones((t, len(groups)))
    if t == 0:
        return q_sem.copy(), SkeletonChoice(scale, np.zeros(0), np.zeros(0))
    zero = np.zeros((t, 3))
    pos_src = kinematics.forward_kinematics(q_copy, offsets_src, root_position=zero)[1]
    q_copy32 = q_copy.astype(np.float32)
    res32 = Q.standardize(Q.multiply(Q.inverse(q_copy), q_sem)).astype(np.float32)

    def posed(joints, share: np.ndarray) -> np.ndarray:
        """(..., T, len(joints), 4) Copy · nlerp(1, Δ_s, share) of ``joints``, ``share`` (..., T)."""
        w = share[..., None, None].astype(np.float32)
        part = w * res32[:, list(joints)]                   # nlerp(1, Δ_s, share), Δ_s with w ≥ 0
        part[..., 0] += 1.0 - w[..., 0]
        return Q.multiply(q_copy32[:, list(joints)], Q.normalize(part))

    forced = np.zeros((t, len(groups)), dtype=bool)
    if planted is not None:
        planted = np.asarray(planted, dtype=bool)
        for k, name in enumerate(_LEG_GROUPS):
            forced[:, groups.index(name)] = planted[:, k]
        forced[:, groups.index("root")] = planted.any(axis=-1)
    scale[forced] = 0.0
    trials_of = _SemanticTrials(pos_src, offsets_tgt, q_copy32)
    loss_copy = trials_of.loss()
    # the root's residual turns the whole body rigidly, which no joint distance sees: it never
    # lowers the semantic loss, so the root keeps Copy (no trials needed)
    scale[:, groups.index("root")] = 0.0
    base = q_copy32.copy()
    for g, name in enumerate(groups):        # the undecided groups keep their whole residual
        if name != "root":
            joints = list(GROUPS[name])
            base[:, joints] = posed(joints, np.where(forced[:, g], 0.0, 1.0))
    trials_of.rebase(base)
    shares = np.asarray(SCALES)[:, None]
    for g, name in enumerate(groups):
        if name == "root":
            continue
        joints = GROUPS[name]
        # the base holds this group's whole residual (share 1; 0 where forced, as every trial)
        trials = np.empty((t, len(SCALES)))
        trials[:, SCALES.index(1.0)] = trials_of.loss()
        others = [k for k, s in enumerate(SCALES) if s != 1.0]
        share = np.where(forced[None, :, g], 0.0, shares[others])                # (S − 1, T)
        trials[:, others] = trials_of.trials(joints, posed(joints, share)).T
        none = trials[:, SCALES.index(0.0)]
        gain = none - trials.min(axis=-1)
        # the smallest share that keeps KEEP_GAIN of the best gain: move as little as needed
        enough = none[:, None] - trials >= KEEP_GAIN * gain[:, None] - 1e-15
        smallest = np.where(enough, np.asarray(SCALES)[None, :], np.inf).min(axis=-1)
        chosen = np.where(gain > GROUP_MIN_GAIN.get(name, MIN_GAIN) * loss_copy, smallest, 0.0)
        scale[:, g] = np.where(forced[:, g], 0.0, chosen)
        base[:, list(joints)] = posed(joints, scale[:, g])
        trials_of.rebase(base)
    scale = temporal.ease_scales(scale, spread_frames) if t > 1 else scale
    q = scale_residual(q_copy, q_sem, _joint_scale(scale))
    trials_of.rebase(q)
    return q, SkeletonChoice(scale, loss_copy, trials_of.loss())


def shape_reason(dist_copy, dist_sem, source_dist, planted, spread_frames: int = SPREAD_FRAMES,
                 arms: bool = True) -> np.ndarray:
    """(T, 22) the share of the shape residual each joint keeps: for the arms' joints, 1 where the
    arm's hand or forearm lies within :data:`NEAR_BODY_M` of the body under Copy or q^γ
    (``dist_copy``, ``dist_sem``: (T, 4) region distances of :mod:`.contact_features`), or where
    the performer's hand touches its body (``source_dist`` (T, 2), None when unknown); for the
    legs' joints, 1 where the foot is not planted (``planted`` (T, 2) or None); eased over time.
    Other joints: 1 (the shape module does not move them). ``arms=False``: the arms keep none of
    it (the push-out, :mod:`.push_out`, takes them out of the body instead)."""
    from .contact_guard import ARM_REGIONS

    d_copy = np.asarray(dist_copy, dtype=np.float64)
    d_sem = np.asarray(dist_sem, dtype=np.float64)
    t = d_copy.shape[0]
    limbs = {}
    for k, (limb, regions) in enumerate(ARM_REGIONS.items()):
        near = (np.minimum(d_copy[:, list(regions)], d_sem[:, list(regions)]) < NEAR_BODY_M).any(axis=-1)
        if source_dist is not None:
            near |= np.asarray(source_dist, dtype=np.float64)[:, k] < TOUCH_M
        limbs[limb] = near.astype(np.float64) if arms else np.zeros(t)
    for k, limb in enumerate(("left_leg", "right_leg")):
        limbs[limb] = np.ones(t) if planted is None else 1.0 - np.asarray(planted, dtype=np.float64)[:, k]
    out = np.ones((t, skeleton.NUM_JOINTS))
    for limb, value in limbs.items():
        if t < 2:
            eased = value
        elif limb in ARM_REGIONS:   # a reason reaches over its neighbours (grown, then eased)
            eased = 1.0 - temporal.ease_scales(1.0 - value, spread_frames)
        else:                       # a planted foot's Copy reaches over its neighbours
            eased = temporal.ease_scales(value, spread_frames)
        out[:, list(skeleton.LIMB_JOINTS[limb])] = eased[:, None]
    return out


def summary(skeleton_scale, copy_guard_scale=None, planted=None) -> str:
    """One line for the user about a result's checks (``info["skeleton_scale"]`` (T, G),
    ``info["copy_guard_scale"]`` (T, 2), ``info["planted"]`` (T, 2)): on how many frames each
    group kept the skeleton-aware correction, on how many a foot was planted, and on how many the
    Copy guard eased an arm; empty when the checks did not run."""
    if skeleton_scale is None:
        return ""
    scale = np.asarray(skeleton_scale)
    t = len(scale)
    kept = ", ".join(f"{name.replace('_', ' ')} {int((scale[:, g] > 0).sum())}" for g, name in enumerate(GROUPS))
    line = f"semantic check kept the skeleton correction on (frames of {t}): {kept}"
    if planted is not None and np.asarray(planted).any():
        p = np.asarray(planted)
        line += f"; feet planted (legs as Copy): left {int(p[:, 0].sum())}, right {int(p[:, 1].sum())}"
    if copy_guard_scale is not None:
        g = np.asarray(copy_guard_scale)
        eased = [f"{limb.replace('_', ' ')} on {int((g[:, k] < 1.0).sum())}" for k, limb in
                 enumerate(("left_arm", "right_arm")) if (g[:, k] < 1.0).any()]
        if eased:
            line += f"; no arm deeper than Copy: eased {', '.join(eased)} frames"
    return line


MINIMAL_SCALES: tuple[float, ...] = (0.25, 0.5, 0.75)
"""The shares of an arm's shape residual tried, smallest first, by :func:`minimal_shape`."""
MINIMAL_TOLERANCE_M = 0.005


def minimal_shape(geo, q_sem: np.ndarray, q_shape: np.ndarray, spread_frames: int = SPREAD_FRAMES,
                  source_dist=None):
    """``q_shape`` with each arm's shape residual scaled down to the smallest share of
    :data:`MINIMAL_SCALES` that takes the arm's hand and forearm as far out of the body as the
    whole residual does, up to the body's surface (each region's signed distance at least
    min(d_full, 0) − :data:`MINIMAL_TOLERANCE_M`): the correction moves the arm only as far as it
    needs to, which keeps the pose's joint distances (its meaning) closer to the performer's.
    Only frames where the residual moves an arm are tried, and not those where the performer's
    hand touches its body (``source_dist`` (T, 2) within :data:`TOUCH_M`; None: unknown): there
    where the hand goes is the motion's meaning, which the networks and the contact step serve.
    The shares are eased over time.
    ``geo``: the target's :class:`.contact_features.ContactGeometry` (None: unchanged).
    Returns (q_shape, (T, 2) share kept per arm)."""
    from . import contact_features as CF
    from .contact_guard import ARM_REGIONS, arm_trials, with_arm_scale

    q_sem = np.asarray(q_sem, dtype=np.float64)
    q_shape = np.asarray(q_shape, dtype=np.float64)
    t = q_sem.shape[0]
    share = np.ones((t, len(ARM_REGIONS)))
    if geo is None or t == 0 or geo.num_parts == 0:
        return q_shape, share
    arms = [list(skeleton.LIMB_JOINTS[limb]) for limb in ARM_REGIONS]
    moved = np.stack([Q.angle_between(q_sem[:, j], q_shape[:, j]).max(axis=-1) > 1e-4 for j in arms], axis=-1)
    if source_dist is not None:
        moved &= ~(np.asarray(source_dist, dtype=np.float64) < TOUCH_M)
    frames = np.flatnonzero(moved.any(axis=-1))
    if not len(frames):
        return q_shape, share
    residual = Q.standardize(Q.multiply(Q.inverse(q_sem[frames]), q_shape[frames]))
    d_full = CF.region_distances(geo, q_shape[frames])[0]
    need = np.minimum(d_full, 0.0) - MINIMAL_TOLERANCE_M
    open_ = moved[frames].copy()
    kept = np.ones(open_.shape)
    for s in MINIMAL_SCALES:
        for k, (rows, d) in arm_trials(geo, q_sem[frames], residual, open_, s):
            ok = (d >= need[rows][:, list(ARM_REGIONS.values())[k]]).all(axis=-1)
            kept[rows[ok], k] = s
            open_[rows[ok], k] = False
    share[frames] = kept
    share = 1.0 - temporal.ease_scales(1.0 - share, spread_frames) if t > 1 else share  # never below a frame's need
    return with_arm_scale(q_sem, Q.standardize(Q.multiply(Q.inverse(q_sem), q_shape)), share), share
