"""The contact step: a closed-form correction, after the shape-aware module, that rests the
target's hands on its body on the frames where the performer's hands touch the performer's body
(this project's addition, on by default; ``contact_step=False`` on a method, or the
``r2et_no_step`` method, turns it off).

Why: the limb networks learned where a touching hand should go from the training motions, and
that mapping did not carry over to the other capture session of the validation split (measured
with ``perf/r2et_probe.py``; the figures are in ``docs/training.md``). What the networks are asked
to do there is geometric and known per frame: the performer's hand touches its body, so the
target's hand should touch the target's body. This step does that directly, one pass, no
per-clip optimisation.

What it does, per frame and hand (the hand regions of :mod:`.contact_features`, on the coarse
body hulls of the target's and the performer's meshes):

- a weight s: 1 where the performer's hand lies within ``touch`` (2 cm, the benchmark's touching
  threshold) of the performer's body, falling linearly to 0 at 2 × ``touch``, smoothed over time
  (σ = ``smoothing_frames``);
- the error e = s · (d − ``target``), d the target hand's signed distance to the target's body;
- a damped Gauss–Newton step on the arm's three joints (clavicle, upper arm, forearm), the
  minimum-norm rotation that moves the hand along the body's normal by −e to first order:
  Δθ = −e · J / (|J|² + ``damping``), with J the derivative of d with respect to a residual
  rotation vector of each joint composed on the right (:func:`.contact_pull.distance_jacobian`),
  each joint's Δθ capped at ``max_angle``; repeated ``iterations`` times (the distance and J
  measured anew each time);
- the rotation the step added (q_shape⁻¹ · q_stepped per joint) is smoothed over time with the
  same σ, so that a hand eases onto the body and off it;
- where the performer's hands also touch each other (``claps``), s is scaled by one minus the
  clap's weight: the push-out and the clap hold move such hands as one (:mod:`.push_out`).

Only frames with s > 0 are computed. A performer without a mesh (a BVH motion) gets a body
fitted to its skeleton (:mod:`.performer_body`, in :func:`..r2et.inference.retarget`); with no
performer body at all the contact is unknown and nothing changes; a target without body geometry
is left as it is too. Without the push-out the contact guard (:mod:`.contact_guard`) runs after
the step and checks it together with the networks' correction; with it (the default) the step
runs after the guard, and the push-out takes out a forearm that a hand rested on the body brings
in (the guard had eased such steps back; the figures are in ``docs/training.md``).

Frames and units: local rotations (T, 22, 4) (w, x, y, z) of the canonical skeleton (Y up),
root at the origin (only the pose relative to the root matters); distances in metres. numpy only.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import contact_features as CF
from . import kinematics
from . import quaternion as Q
from . import skeleton, temporal
from .contact_pull import distance_jacobian

__all__ = ["StepReport", "HAND_LIMBS", "DEFAULT_TOUCH_M", "contact_weight", "contact_step", "summary"]

HAND_LIMBS: tuple[str, ...] = ("left_arm", "right_arm")
"""The limb (of :data:`.skeleton.LIMB_JOINTS`) that moves each hand region (REGIONS[0], REGIONS[1])."""
_WRISTS = (skeleton.JOINT_INDEX["LeftHand"], skeleton.JOINT_INDEX["RightHand"])
DEFAULT_TOUCH_M = 0.02
"""A performer's hand within this distance (metres) of its body touches it (the benchmark's threshold)."""
DEFAULT_SMOOTHING_FRAMES = 1.5


@dataclass
class StepReport:
    """What the step did: ``weight`` (T, 2) the contact weight s of the left and right hand
    (0 = untouched), ``moved_m`` (T, 2) how far (metres) the step moved each wrist."""

    weight: np.ndarray
    moved_m: np.ndarray

    @property
    def frames_stepped(self) -> int:
        return int((self.weight > 0).any(axis=-1).sum())


def contact_weight(source_dist, touch: float = DEFAULT_TOUCH_M,
                   smoothing_frames: float = DEFAULT_SMOOTHING_FRAMES) -> np.ndarray:
    """(T, 2) s in [0, 1] from the performer's hands' signed distances (T, 2) to its body
    (metres): 1 within ``touch``, 0 beyond 2 × ``touch``, linear between, smoothed over time."""
    d = np.asarray(source_dist, dtype=np.float64)
    s = np.clip((2.0 * touch - np.where(np.isfinite(d), d, np.inf)) / touch, 0.0, 1.0)
    if smoothing_frames > 0 and len(s) > 2:
        s = np.clip(temporal.smooth(s, smoothing_frames), 0.0, 1.0)
        s = np.where(s < 1e-6, 0.0, s)
    return s


def contact_step(geo: CF.ContactGeometry | None, q_shape, source_dist, *, touch: float = DEFAULT_TOUCH_M,
                 target: float = 0.0, iterations: int = 2, damping: float = 0.01, max_angle: float = 0.3,
                 smoothing_frames: float = DEFAULT_SMOOTHING_FRAMES, claps=None) -> tuple[np.ndarray, StepReport]:
    """``q_shape`` (T, 22, 4) with each hand moved onto the target's body where the performer's
    hand touches the performer's body (module docstring). ``geo``: the target's contact geometry;
    ``source_dist``: (T, 2) the performer's hands' signed distances to its body (metres), None
    when unknown; ``claps`` (T,) in [0, 1], where the performer's hands touch each other: the
    step gives way there by that weight (each hand moved to the body on its own pulled a clap in
    front of the belly apart; the push-out and the clap hold move such hands as one). Returns
    (rotations, report); the input is not modified."""
    q = np.array(q_shape, dtype=np.float64)
    t = q.shape[0]
    none = StepReport(np.zeros((t, 2)), np.zeros((t, 2)))
    if geo is None or source_dist is None or t == 0 or geo.num_parts == 0 or not geo.point_valid[:2].any():
        return q, none
    src = np.asarray(source_dist, dtype=np.float64)
    if src.shape != (t, 2):
        raise ValueError(f"contact_step: source distances of shape {src.shape}, expected ({t}, 2)")
    weight = contact_weight(src, touch, smoothing_frames)
    if claps is not None:
        weight = weight * (1.0 - np.clip(np.asarray(claps, dtype=np.float64), 0.0, 1.0))[:, None]
    rows = np.flatnonzero((weight > 0).any(axis=-1))
    if not len(rows):
        return q, none
    before = q[rows].copy()
    cur = before.copy()
    s = weight[rows]
    zero = np.zeros((len(rows), 3))
    for _ in range(max(0, int(iterations))):
        dist, normal = CF.region_distances(geo, cur, 2)
        world, pos = kinematics.forward_kinematics(cur, geo.offsets, root_position=zero)
        for r, limb in enumerate(HAND_LIMBS):
            joints = np.asarray(skeleton.LIMB_JOINTS[limb])
            jac = distance_jacobian(world[:, joints], pos[:, joints], pos[:, _WRISTS[r]], normal[:, r])   # (F, 3, 3)
            err = np.where(np.isfinite(dist[:, r]), s[:, r] * (dist[:, r] - target), 0.0)
            step = -(err / ((jac ** 2).sum(axis=(1, 2)) + damping))[:, None, None] * jac
            ang = np.linalg.norm(step, axis=-1, keepdims=True)
            ang = np.minimum(ang, max_angle)   # the rotation vector's direction, its angle capped
            cur[:, joints] = Q.normalize(Q.multiply(cur[:, joints], Q.from_axis_angle(step, ang[..., 0])))
    added = np.tile(Q.identity((1, skeleton.NUM_JOINTS)), (t, 1, 1))
    added[rows] = Q.standardize(Q.multiply(Q.inverse(before), cur))
    if smoothing_frames > 0 and t > 2:
        added = temporal.smooth_rotations(added, smoothing_frames)
    out = q.copy()   # only the arm joints' rotations on the frames the (smoothed) step reaches change
    arms = np.asarray([j for limb in HAND_LIMBS for j in skeleton.LIMB_JOINTS[limb]])
    changed = np.flatnonzero((np.abs(added[:, arms, 1:]) > 0).any(axis=(-1, -2)))
    out[np.ix_(changed, arms)] = Q.normalize(Q.multiply(q[np.ix_(changed, arms)], added[np.ix_(changed, arms)]))
    moved = np.zeros((t, 2))
    if len(changed):
        root = np.zeros((len(changed), 3))
        p_in = kinematics.forward_kinematics(q[changed], geo.offsets, root_position=root)[1]
        p_out = kinematics.forward_kinematics(out[changed], geo.offsets, root_position=root)[1]
        moved[changed] = np.linalg.norm(p_out[:, list(_WRISTS)] - p_in[:, list(_WRISTS)], axis=-1)
    return out, StepReport(weight, moved)


def summary(weight) -> str:
    """One line for the user about a result's ``contact_step`` weights (T, 2): on how many
    frames each hand was rested on the body; empty when the step did nothing (or did not run)."""
    if weight is None:
        return ""
    weight = np.asarray(weight)
    names = ("left hand", "right hand")
    parts = [f"{names[k]} on {int((weight[:, k] > 0).sum())} of {len(weight)} frames"
             for k in range(weight.shape[1]) if (weight[:, k] > 0).any()]
    return f"contact step rested the hands on the body: {', '.join(parts)}" if parts else ""
