"""The push-out: the least rotation of an arm's chain that takes its hand and forearm out of the
target's body, on every frame where they are inside it. With the do-no-harm checks it replaces
the shape-aware module's arm correction (``push_out=False`` on a method, or ``-m r2et_no_push``,
keeps that correction instead).

Why: the shape-aware limb networks move an arm out of a bulkier body the way they learned, often
much farther than the arm was inside (on the validation split's bows, where the hands hang in
front of a bulky target's belly, that cost most of the full model's semantic error; the figures
are in ``docs/training.md``), and they learned it on one studio's motions. How deep the arm is,
and which way is out, is known on each frame of any motion and any body; the least rotation that
removes the depth keeps the pose's joint distances, its meaning, closest to the pose it corrects.
It acts on q^{γ+φ} only (:func:`..r2et.inference.retarget`), so the balance sliders still go
from the skeleton-aware pose to the corrected one.

What it does, per frame and arm (the hand and forearm regions of :mod:`.contact_features`, on
the target's coarse body hulls):

- constraints d_p ≥ ``margin`` for every sample point p of the arm's two regions, d_p the
  point's signed distance to the body (negative inside, :func:`.contact_features.point_distances`);
- the way out of each point: across the axis of the body part it is in (away from the part's
  joint along the plane normal to its up direction). The torso's parts are stacked along one
  axis, so a point that leaves one part this way does not enter the next; the nearest face's
  normal did, and swung the arm back and forth between parts;
- a damped least-squares (Gauss–Newton) step on the arm's chain (clavicle, upper arm, forearm:
  :data:`.skeleton.LIMB_JOINTS`): Δθ = (Jᵀ J + λ I)⁻¹ Jᵀ e, with e_p = ``margin`` − d_p for the
  violated constraints (0 for the others) and J_p the derivative of the point's displacement
  along its way out with respect to a residual rotation vector of each joint
  (:func:`.contact_pull.distance_jacobian`), lengthened by :data:`OVER_RELAXATION`, each
  joint's angle capped at ``max_angle``; up to
  ``iterations`` times, the distances measured anew, until no point is more than ``tolerance``
  short of the margin (all points, not each region's deepest: the deepest changes as the arm
  turns);
- the rotation the push added is smoothed over time (σ = ``smoothing_frames``) so that an arm
  eases out of the body and back;
- the upper arm (:mod:`.arm_samples`): its samples, moved by the clavicle and the upper arm only,
  must be no deeper in the body's side than Copy has them (``upper_reference``: the guarantee
  that no arm ends deeper in the body than Copy had it, for the upper arm as well), and where
  only the upper arm is inside, the wrist is held where it was (``keep_hands``), so the elbow and
  the shoulder take the arm out rather than a swing of the whole arm. Taking them all the way
  out, or to half of Copy's depth, cost more of the motion's meaning than it gained (the figures
  are in ``docs/training.md``).

Where the performer's hands touch each other (a clap, folded arms), the push solves both arms
as one system that also keeps the wrists' offset from each other (``together``), and
:func:`hold_together` then moves the two hands as one, by a shared displacement from where they
were before the contact step, with the wrists as far apart as the performer's (:func:`wrist_gap`,
scaled to the target: where q^γ had a clap apart the hold closes it), so the push does not pull
them apart; the contact step gives way there (``carry_claps`` of the method; ``r2et_no_claps``
turns all three off).
Where the performer's hand touches its body the contact step (:mod:`.contact_step`) has already
put the target's hand on the body's surface; the push then only keeps it from sinking deeper
than the margin.

Frames and units: local rotations (T, 22, 4) (w, x, y, z) of the canonical skeleton (Y up), root
at the origin; distances in reference metres of the body-normalised form (:mod:`.canonical`),
so the result does not depend on the character's place, facing or units. numpy only.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import contact_features as CF
from . import kinematics
from . import quaternion as Q
from . import skeleton, temporal
from .contact_pull import distance_jacobian

__all__ = ["PushReport", "ARMS", "DEFAULT_MARGIN_M", "UPPER_MARGIN_M", "UPPER_SHARE", "KEEP_HANDS", "HOLD_WEIGHT", "SMOOTHING_S", "HOLD_TOLERANCE_M", "push_out", "hold_together", "wrist_gap",
           "summary"]

ARMS: tuple[tuple[str, tuple[int, int]], ...] = (
    ("left_arm", (CF.REGIONS.index("left_hand"), CF.REGIONS.index("left_forearm"))),
    ("right_arm", (CF.REGIONS.index("right_hand"), CF.REGIONS.index("right_forearm"))),
)
"""Each arm's limb (of :data:`.skeleton.LIMB_JOINTS`) and its two regions of :data:`.contact_features.REGIONS`."""
DEFAULT_MARGIN_M = 0.005
"""How far outside the coarse hulls (reference metres) the push takes a region: a little, so that
the smoothing over time and the blend with q^γ leave it near the surface rather than inside."""
SMOOTHING_S = 0.1
"""σ (seconds) of the Gaussian that eases the push over time (:func:`push_out` takes frames)."""
_WRISTS = (skeleton.JOINT_INDEX["LeftHand"], skeleton.JOINT_INDEX["RightHand"])
UPPER_MARGIN_M = 0.0
"""How far outside the hulls the push takes the upper arms' samples (:func:`push_out`'s
``upper``): to the surface, no farther: an upper arm rests against the side of a bulky body."""
HOLD_WEIGHT = 3.0
"""The weight (per metre, against 1 for a constraint) with which :func:`push_out`'s ``together``
keeps the wrists' offset from each other on clap frames."""
KEEP_HANDS = 1.0
"""The push-out's ``keep_hands`` weight in :func:`..r2et.inference.retarget`: keeping a hand
1 cm from where it was weighs as much as 1 cm of a sample point's depth, so an upper arm comes
out of the body's side by the elbow and the shoulder more than by swinging the hand away (on the
validation benchmark: contact error 0.52× Copy's against 0.74× with the hand free, claps kept
86 % against 84 %)."""
UPPER_SHARE = 1.0
"""The share of Copy's depth that :func:`..r2et.inference.retarget` lets the push-out leave an
upper arm in the body's side: 1, no deeper than Copy had it (less cost the motion's joint
distances more than the penetration it removed: ``docs/training.md``)."""
DEFAULT_SMOOTHING_FRAMES = 1.5
"""σ (frames) when :func:`push_out` is called without one; :func:`..r2et.inference.retarget`
passes :data:`SMOOTHING_S` at the motion's rate."""
OVER_RELAXATION = 1.3
"""Each Gauss–Newton step is taken this much longer than its linear estimate: the hulls' distance
grows slower than linearly as an arm turns out of a rounded body, so plain steps took about twice
the work (1,000 validation frames onto the obese body), for 4 % less rotation."""


@dataclass
class PushReport:
    """What the push-out did: ``pushed`` (T, 2) bool, the frames where it moved the left and
    right arm; ``depth_m`` (T, 2) how deep (metres) the arm's deeper region was before it."""

    pushed: np.ndarray
    depth_m: np.ndarray

    @property
    def frames_pushed(self) -> int:
        return int(self.pushed.any(axis=-1).sum())


def push_out(geo: CF.ContactGeometry | None, q, active=None, *, margin: float = DEFAULT_MARGIN_M,
             iterations: int = 20, damping: float = 1e-3, max_angle: float = 0.3, tolerance: float = 0.002,
             smoothing_frames: float = DEFAULT_SMOOTHING_FRAMES, upper: CF.ContactGeometry | None = None,
             upper_margin: float = UPPER_MARGIN_M, upper_reference=None,
             upper_share: float = 1.0, keep_hands: float = 0.0, together=None,
             hold_weight: float = HOLD_WEIGHT) -> tuple[np.ndarray, PushReport]:
    """``q`` (T, 22, 4) with each arm whose hand or forearm lies inside the target's body rotated
    out of it by the least rotation of its chain (module docstring). ``geo``: the target's contact
    geometry (None: unchanged); ``active`` (T, 2) bool: the frames and arms the push may move
    (None: all); ``upper``: the upper arms' samples (:func:`.arm_samples.upper_arm_geometry`;
    None: hands and forearms only), which must stay ``upper_margin`` outside the body (moved by
    the clavicle and the upper arm only: the forearm does not carry them) or, with
    ``upper_reference`` (T, 2, K) (each sample's distance in a reference pose, e.g. Copy's), no
    deeper than ``upper_share`` of the reference's depth. ``keep_hands``: the weight (against
    1 for a constraint, per metre) of keeping each wrist where it was, so that among the
    rotations that take an arm out the push prefers those that leave the hand in place (the
    elbow swung out, the shoulder raised) over turning the whole arm (only on the frames where
    the arm's hand and forearm are out: one inside must move). ``together`` (T,) in [0, 1]: where
    the performer's hands touch each other, both arms are solved as one system that also keeps
    the wrists' offset from each other (weight ``hold_weight`` × together per metre), so a clap
    in front of a bulky body comes out of it together. Returns (rotations, report); the input is
    not modified."""
    q = np.array(q, dtype=np.float64)
    t = q.shape[0]
    none = PushReport(np.zeros((t, 2), dtype=bool), np.zeros((t, 2)))
    if geo is None or t == 0 or geo.num_parts == 0:
        return q, none
    allowed = np.ones((t, 2), dtype=bool) if active is None else np.asarray(active, dtype=bool)
    dist = CF.region_distances(geo, q)[0]
    inside = np.stack([np.minimum(dist[:, a], dist[:, b]) for _, (a, b) in ARMS], axis=-1)
    short = inside - margin                                            # (T, 2) < 0: a constraint violated
    if upper is not None:
        want_upper = np.full((t, 2, upper.points.shape[1]), float(upper_margin))
        if upper_reference is not None:
            ref = np.asarray(upper_reference, dtype=np.float64)
            want_upper = np.minimum(want_upper, np.where(np.isfinite(ref), float(upper_share) * ref, upper_margin))
        du = CF.point_distances(upper, q)[0]
        short = np.minimum(short, np.where(np.isfinite(du), du - want_upper, np.inf).min(axis=-1))
    need = allowed & (short < 0)
    if together is not None:   # a clap: where one arm must move, both may (the other follows)
        need |= allowed & ((np.asarray(together) > 0) & need.any(axis=-1))[:, None]
    depth = np.where(need, np.maximum(-inside, 0.0), 0.0)
    rows = np.flatnonzero(need.any(axis=-1))
    if not len(rows):
        return q, none
    before = q[rows].copy()
    cur = before.copy()
    zero = np.zeros((len(rows), 3))
    wrists0 = kinematics.forward_kinematics(before, geo.offsets, root_position=zero)[1][:, list(_WRISTS)]
    open_ = np.ones(len(rows), dtype=bool)
    held = np.zeros(len(rows)) if together is None else \
        np.clip(np.asarray(together, dtype=np.float64), 0.0, 1.0)[rows] * float(hold_weight)
    for _ in range(max(0, int(iterations))):
        sub = np.flatnonzero(open_)          # the frames with a region still inside
        if not len(sub):
            break
        c = cur[sub]
        d, point, part = CF.point_distances(geo, c)                                     # (S, R, K), …
        measured = [(d, point, part)]
        if upper is not None:
            measured.append(CF.point_distances(upper, c))                                 # (S, 2, K), …
        world, pos = kinematics.forward_kinematics(c, geo.offsets, root_position=zero[sub])
        limits = [_arm_errors(k, geo, upper, measured, need[rows[sub], k], margin,
                              None if upper is None else want_upper[rows[sub], k], tolerance)
                  for k in range(len(ARMS))]
        bad = np.stack([lim[3] for lim in limits], axis=-1)                               # (S, 2)
        pair = (held[sub] > 0) & bad.any(axis=-1)       # clap frames: both arms solved as one
        steps, systems = [], []
        for k, (pts, pj, err, _bad, carried) in enumerate(limits):
            step = np.zeros((len(sub), 3 * len(skeleton.LIMB_JOINTS[ARMS[k][0]])))
            sel = np.flatnonzero(bad[:, k] | pair)       # the frames this arm moves on
            steps.append(step)
            if not len(sel):
                systems.append(None)
                continue
            jac, jw, wrist = _arm_jacobians(k, world[sel], pos[sel], pts[sel], pj[sel], err[sel], carried)
            systems.append((sel, jac, err[sel], jw, wrist))
            e = err[sel]
            if keep_hands > 0:   # rows that keep the wrist where it was: μ J_w Δθ = μ (x₀ − x),
                # where only the upper arm is inside (a hand or forearm inside must move)
                free = ~(e[:, :2 * CF.POINTS_PER_REGION] > 0).any(axis=-1) & ~pair[sel]    # (n,)
                mu = keep_hands * free[:, None]
                jac = np.concatenate([jac, mu[..., None] * jw], axis=1)
                e = np.concatenate([e, mu * (wrists0[sub[sel], k] - wrist)], axis=-1)
            step[sel] = _solve(jac, e, damping)
        if pair.any():   # one system of 18 rotations, the wrists' offset from each other kept
            at = np.flatnonzero(pair)
            (sl, jl, el, jwl, xl), (sr, jr, er, jwr, xr) = systems
            il, ir = np.searchsorted(sl, at), np.searchsorted(sr, at)   # the pair frames in each arm's rows
            jl, el, jwl, xl = jl[il], el[il], jwl[il], xl[il]
            jr, er, jwr, xr = jr[ir], er[ir], jwr[ir], xr[ir]
            mu = held[sub][at, None, None]
            jac = np.concatenate([np.concatenate([jl, np.zeros_like(jl)], axis=-1),
                                  np.concatenate([np.zeros_like(jr), jr], axis=-1),
                                  mu * np.concatenate([jwl, -jwr], axis=-1)], axis=1)
            gap0 = wrists0[sub[at], 0] - wrists0[sub[at], 1]
            err = np.concatenate([el, er, mu[..., 0] * (gap0 - (xl - xr))], axis=-1)
            both = _solve(jac, err, damping)
            steps[0][at], steps[1][at] = both[:, :9], both[:, 9:]
        for k, (limb, _regions) in enumerate(ARMS):
            joints = list(skeleton.LIMB_JOINTS[limb])
            move = bad[:, k] | pair
            step = steps[k].reshape(len(sub), len(joints), 3) * move[:, None, None] * OVER_RELAXATION
            ang = np.minimum(np.linalg.norm(step, axis=-1), max_angle)
            c[:, joints] = Q.normalize(Q.multiply(c[:, joints], Q.from_axis_angle(step, ang)))
        cur[sub] = c
        open_[sub] = bad.any(axis=-1)
    added = np.tile(Q.identity((1, skeleton.NUM_JOINTS)), (t, 1, 1))
    added[rows] = Q.standardize(Q.multiply(Q.inverse(before), cur))
    if smoothing_frames > 0 and t > 2:
        added = temporal.smooth_rotations(added, smoothing_frames)
    out = q.copy()
    arms = [j for limb, _ in ARMS for j in skeleton.LIMB_JOINTS[limb]]
    out[:, arms] = Q.normalize(Q.multiply(q[:, arms], added[:, arms]))
    return out, PushReport(need, depth)


def _arm_errors(k: int, geo, upper, measured, need, margin: float, want_upper, tolerance: float):
    """The constraints of arm ``k`` on S frames: the sample points (S, N, 3) (the hand's and the
    forearm's, then the upper arm's with ``upper``), their parts' joints (S, N), e (S, N), bad
    (S,) and which of the arm's joints move each point (N, 3). e_p = want_p − d_p where a point
    is short of its target distance (0 elsewhere, and on frames the arm need not move); bad: a
    point more than ``tolerance`` short."""
    limb, regions = ARMS[k]
    joints = list(skeleton.LIMB_JOINTS[limb])
    d, point, part = measured[0]
    s = len(d)
    dr = d[:, list(regions)].reshape(s, -1)                                        # (S, 2K)
    pts = point[:, list(regions)].reshape(s, -1, 3)                                # (S, 2K, 3)
    pj = geo.part_joints[part[:, list(regions)].reshape(s, -1)]                    # each point's part joint
    want = np.full(dr.shape, margin)
    carried = np.ones((dr.shape[-1], len(joints)))
    if upper is not None:   # the upper arm's samples: the forearm does not move them
        du, pu, partu = measured[1]
        dr = np.concatenate([dr, du[:, k]], axis=-1)
        pts = np.concatenate([pts, pu[:, k]], axis=1)
        pj = np.concatenate([pj, upper.part_joints[partu[:, k]]], axis=-1)
        want = np.concatenate([want, want_upper], axis=-1)
        carried = np.concatenate([carried, np.tile([1.0, 1.0, 0.0], (du.shape[-1], 1))])
    err = np.where(need[:, None] & np.isfinite(dr) & (dr < want), want - dr, 0.0)
    return pts, pj, err, (err > tolerance).any(axis=-1), carried


def _arm_jacobians(k: int, world, pos, pts, pj, err, carried):
    """For the n frames given (their world rotations (n, 22, 4) and positions (n, 22, 3)), arm
    ``k``'s constraint Jacobian (n, N, 9) (zero rows where e_p = 0), its wrist's Jacobian
    (n, 3, 9) and the wrist's position (n, 3)."""
    joints = list(skeleton.LIMB_JOINTS[ARMS[k][0]])
    n = len(pts)
    li = np.arange(n)[:, None]
    # the way out: away from the part's own axis (its joint's up direction), across it; the same
    # for every part of the torso, so a point leaving one part does not enter the next
    # (following the nearest face's normal did, and swung the arm back and forth)
    axis = Q.rotate(world[li, pj], np.array([0.0, 1.0, 0.0]))                      # (n, N, 3)
    r = pts - pos[li, pj]
    across = r - (r * axis).sum(-1, keepdims=True) * axis
    out_dir = across / np.maximum(np.linalg.norm(across, axis=-1, keepdims=True), 1e-9)
    jac = distance_jacobian(world[:, None, joints], pos[:, None, joints], pts, out_dir)   # (n, N, 3, 3)
    jac = (jac * carried[:, :, None]).reshape(n, pts.shape[1], -1) * (err != 0)[..., None]
    wrist = pos[:, _WRISTS[k]]
    # the wrist's x, y and z as three "distances" along the axes
    jw = distance_jacobian(world[:, None, joints], pos[:, None, joints], np.repeat(wrist[:, None], 3, axis=1),
                           np.broadcast_to(np.eye(3), (n, 3, 3))).reshape(n, 3, -1)          # (n, 3, 9)
    return jac, jw, wrist


def _solve(jac: np.ndarray, err: np.ndarray, damping: float) -> np.ndarray:
    """Damped least squares (Jᵀ J + λ I)⁻¹ Jᵀ e per frame: (S, M)."""
    jt = np.swapaxes(jac, -1, -2)
    return np.linalg.solve(jt @ jac + damping * np.eye(jac.shape[-1]), (jt @ err[..., None]))[..., 0]


HOLD_TOLERANCE_M = 0.01
"""How much deeper (reference metres of the body-normalised form, like every length here) than
the push-out left it the clap hold may take a hand into the body before it lets go on that frame
(:func:`hold_together` with ``geo``)."""


TOUCH_ITERATIONS = 3
"""Steps of :func:`hold_together`'s ``touch`` move (each measures the hands' distance anew)."""


def hold_together(q_before, q_after, offsets, weight, smoothing_frames: float = 0.0,
                  geo: CF.ContactGeometry | None = None, tolerance: float = HOLD_TOLERANCE_M,
                  gap=None, touch=None) -> np.ndarray:
    """:func:`_hold` (below), and with the target's contact geometry ``geo`` guarded: on frames
    where the held pose takes a hand more than ``tolerance`` deeper into the body than ``q_after``
    has it (the shared displacement carries one hand the way the other moved), the hold lets go,
    eased over time (σ = ``smoothing_frames``). Only the hands are checked: a forearm may rest on
    the body, as folded arms do. ``gap`` (T, 3): the left wrist's offset from the right one that
    the held hands take (the performer's, scaled to the target; None: ``q_before``'s). ``touch``
    (T,) in [0, 1], with ``geo``: where the performer's clasped hands also touch its body (hands
    on the belly), the held hands move together, by that weight, along the body's normal until
    the nearer one rests on the target's body (the contact step gives way on clap frames; this is
    its move for two hands as one)."""
    held = _hold(q_before, q_after, offsets, weight, smoothing_frames, gap)
    if geo is None or geo.num_parts == 0:
        return held
    hands = slice(0, 2)
    rows = np.flatnonzero(np.asarray(weight, dtype=np.float64) > 0)   # elsewhere held is q_after
    shift = None
    if touch is not None and len(rows):
        tw = np.clip(np.asarray(touch, dtype=np.float64), 0.0, 1.0)
        sel = rows[tw[rows] > 0]
        shift = np.zeros((len(held), 3))
        i = np.arange(len(sel))
        for _ in range(TOUCH_ITERATIONS if len(sel) else 0):   # the nearest face's plane changes as they move
            d, n = CF.region_distances(geo, held[sel], 2)                              # (n, 2), (n, 2, 3)
            near = d.argmin(axis=-1)
            dc = d[i, near]
            dc = np.where(np.isfinite(dc), dc, 0.0)
            shift[sel] -= (tw[sel] * dc)[:, None] * n[i, near]
            if smoothing_frames > 0 and len(held) > 2:   # eased over time, as the hold is
                shift = temporal.smooth(shift, smoothing_frames)
            held = _hold(q_before, q_after, offsets, weight, smoothing_frames, gap, shift)
    deeper = np.zeros(len(held), dtype=bool)
    if len(rows):
        deeper[rows] = (CF.region_distances(geo, held[rows])[0][:, hands]
                        < np.minimum(CF.region_distances(geo, np.asarray(q_after)[rows])[0][:, hands], 0.0)
                        - tolerance).any(axis=-1)
    if not deeper.any():
        return held
    # eased: the smoothed share of such frames, tripled (a lone frame keeps part of the hold)
    spread = temporal.smooth(deeper.astype(np.float64), smoothing_frames) * 3.0 if smoothing_frames > 0 \
        else deeper.astype(np.float64)
    keep = 1.0 - np.clip(spread, 0.0, 1.0)
    return _hold(q_before, q_after, offsets, np.asarray(weight, dtype=np.float64) * keep, smoothing_frames, gap, shift)


def _hold(q_before, q_after, offsets, weight, smoothing_frames: float = 0.0, gap=None, shift=None) -> np.ndarray:
    """``q_after`` (T, 22, 4), the push-out of ``q_before``, with the two hands moved as one where
    ``weight`` (T,) in [0, 1] > 0 (the performer claps): both wrists displaced by one shared
    displacement, reached by two-bone IK of each arm (the elbow kept on the side the push put
    it), the hands keeping their world orientation of ``q_before``; blended with ``q_after`` by
    the weight. So a clap the push would pull apart (each hand out of the body its own way) moves
    out of the body together. The shared displacement is the two hands' displacements weighted
    by the fourth power of their lengths (close to the larger one, without jumping from one hand
    to the other), smoothed over time (σ = ``smoothing_frames``). With ``gap`` (T, 3) the two
    wrists are placed that far apart (left minus right) around their displaced midpoint instead:
    the performer's hands touch, so the target's do, even where ``q_before`` had them apart.
    ``shift`` (T, 3): a further displacement of both wrists."""
    from .limb_ik import two_bone_ik

    q_after = np.array(q_after, dtype=np.float64)
    w = np.clip(np.asarray(weight, dtype=np.float64), 0.0, 1.0)
    rows = np.flatnonzero(w > 0)
    if not len(rows):
        return q_after
    t = len(q_after)
    zero = np.zeros((t, 3))
    world_b, pos_b = kinematics.forward_kinematics(np.asarray(q_before, np.float64), offsets, root_position=zero)
    pos_a = kinematics.forward_kinematics(q_after, offsets, root_position=zero)[1]
    wrists = list(_WRISTS)
    disp = pos_a[:, wrists] - pos_b[:, wrists]                                        # (T, 2, 3)
    share = np.sum(disp ** 2, axis=-1) ** 2
    common = (share[..., None] * disp).sum(axis=1) / np.maximum(share.sum(axis=1), 1e-30)[:, None]
    if smoothing_frames > 0 and t > 2:
        common = temporal.smooth(common, smoothing_frames)
    q = q_after[rows].copy()
    sub = np.zeros((len(rows), 3))
    goal = pos_b[rows][:, wrists] + common[rows, None]                                  # (n, 2, 3)
    if gap is not None:
        mid = goal.mean(axis=1)
        half = 0.5 * np.asarray(gap, dtype=np.float64)[rows]
        goal = np.stack([mid + half, mid - half], axis=1)
    if shift is not None:
        goal = goal + np.asarray(shift, dtype=np.float64)[rows, None]
    for k, wrist in enumerate(_WRISTS):
        fore = skeleton.PARENTS[wrist]
        upper = skeleton.PARENTS[fore]
        q = two_bone_ik(q, offsets, (upper, fore, wrist), goal[:, k], hint=pos_a[rows, fore])
        world_q = kinematics.forward_kinematics(q, offsets, root_position=sub)[0]
        q[:, wrist] = Q.normalize(Q.multiply(Q.inverse(world_q[:, fore]), world_b[rows, wrist]))
    out = q_after.copy()
    out[rows] = Q.nlerp(q_after[rows], q, w[rows][:, None, None])
    return out


def wrist_gap(q, offsets) -> np.ndarray:
    """(T, 3) the left wrist's position minus the right one's, root at the origin, for local
    rotations ``q`` (T, 22, 4) on the skeleton ``offsets`` (its units)."""
    q = np.asarray(q, dtype=np.float64)
    pos = kinematics.forward_kinematics(q, offsets, root_position=np.zeros((len(q), 3)))[1]
    return pos[:, _WRISTS[0]] - pos[:, _WRISTS[1]]


def summary(pushed) -> str:
    """One line for the user about a result's ``push_out`` frames (T, 2) bool: on how many frames
    each arm was taken out of the body; empty when it did nothing (or did not run)."""
    if pushed is None:
        return ""
    pushed = np.asarray(pushed)
    names = ("left arm", "right arm")
    parts = [f"{names[k]} on {int(pushed[:, k].sum())} of {len(pushed)} frames"
             for k in range(pushed.shape[1]) if pushed[:, k].any()]
    return f"push-out took the arms out of the body: {', '.join(parts)}" if parts else ""
