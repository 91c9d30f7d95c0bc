"""The semantic refinement of the arms: a closed-form step, after the skeleton-aware module and its
check, that turns each arm's chain (clavicle, upper arm, forearm) so that the pose's normalised
joint distances come nearer the performer's.

Why: the skeleton-aware module is there to keep the motion's meaning, measured by the semantic
loss (:func:`.semantic_inputs.semantic_loss`: the row-normalised 22 × 22 joint distance matrices
of the target's pose and the performer's, compared). The trained networks remove only a small
part of it on the validation split, and scaling their residual up gained little (the figures are
in ``docs/training.md``), while one full Gauss–Newton step on the loss itself, per frame, removed
about a third of Copy's on twenty validation windows with 5° of arm rotation; the step here is
damped and keeps the hands' heights, and removes less (the figures are in ``docs/training.md``),
but it does not lower a waving hand. The arms only: the
spine, neck and head keep Copy's directions (the do-no-harm checks), and the legs carry the feet,
which the foot plant keeps on the floor.

What it does, per frame and arm:

- r = S(pose) − S_performer (484 entries), S the row-normalised distance matrix
  (:func:`.semantic_inputs.semantic_matrix`) of the target's joints, root at the origin;
- J_r its derivative with respect to a residual rotation vector of each of the arm's three joints,
  composed on the right (analytic, :func:`_jacobian`; a test checks it against forward
  differences);
- Δθ = −(J_rᵀ J_r + λ I + μ² h hᵀ)⁻¹ J_rᵀ r (λ = :data:`DAMPING`; h the derivative of the
  wrist's height over the skeleton's height, μ = :data:`KEEP_HEIGHT`: the hand moves sideways and
  the elbow turns, the hand's height stays to first order), each joint's angle capped at
  ``max_angle``; ``iterations`` times, the arms one after the other;
- kept only on the frames where the loss went down (:func:`refine_arms` measures it), and the
  rotation it added smoothed over time (σ = ``smoothing_frames``) so the arms do not jitter;
- not where the performer's hand touches its body or its other hand (``weight``, from
  :func:`..r2et.inference.retarget`): there the contact is the meaning, and the contact step, the
  push-out and the clap hold place the hands.

Invariant by construction: S is the same for any place, facing and uniform scale of either
skeleton. Local rotations (T, 22, 4) (w, x, y, z) of the canonical skeleton. numpy only.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kinematics
from . import quaternion as Q
from . import skeleton, temporal
from .semantic_inputs import descendants, pairwise_distances, semantic_matrix

__all__ = ["ARM_LIMBS", "DAMPING", "KEEP_HEIGHT", "SMOOTHING_S", "FITTED_TOUCH_M", "RefineReport",
           "performer_matrices", "untouched_weight", "refine_arms"]

ARM_LIMBS: tuple[str, ...] = ("left_arm", "right_arm")
_WRISTS = {"left_arm": skeleton.JOINT_INDEX["LeftHand"], "right_arm": skeleton.JOINT_INDEX["RightHand"]}
KEEP_HEIGHT = 10.0
"""The weight (per skeleton height) of keeping each wrist's height in the step, so that it moves
the hands sideways and the elbows rather than up or down (a waving hand stays at the face)."""
DAMPING = 1e-2
"""λ of the step: it keeps the step to a share of the full Gauss–Newton step. Without the height
term, on the validation benchmark, 1e-3 gave 1.056× Copy's jitter, 3e-3 1.053× and 1e-2 1.050×
at about the same semantic error (``docs/training.md``)."""


SMOOTHING_S = 0.1
"""σ (seconds) of the Gaussian that eases the refinement over time in
:func:`..r2et.inference.retarget`."""
FITTED_TOUCH_M = 0.06
"""With a performer body fitted to a skeleton (a BVH), whose girth is a guess: a hand this close
(metres) to it may touch the real body, and the refinement leaves its arm (fully within this,
none beyond twice it). With 2 cm, as for a real body, the validation benchmark's contact error
with skeleton performers was 1.39× Copy's; with 6 cm 1.35× (``docs/training.md``)."""


def untouched_weight(source_dist, claps=None, fitted: bool = False) -> np.ndarray | None:
    """(T, 2) how much of the refinement each arm takes: none where the performer's hand touches
    its body (``source_dist`` (T, 2), the hands' distances to it, metres, through
    :func:`.contact_step.contact_weight`; with a ``fitted`` body within :data:`FITTED_TOUCH_M`)
    or its other hand (``claps`` (T,) in [0, 1]), all elsewhere; None (all) without a performer
    body."""
    if source_dist is None:
        return None
    from .contact_step import DEFAULT_TOUCH_M, contact_weight

    touch = contact_weight(source_dist, touch=FITTED_TOUCH_M if fitted else DEFAULT_TOUCH_M)
    if claps is not None:
        touch = np.maximum(touch, np.asarray(claps, dtype=np.float64)[:, None])
    return 1.0 - np.clip(touch, 0.0, 1.0)


@dataclass
class RefineReport:
    """What the refinement did: ``loss_before`` and ``loss_after`` (T,) the semantic loss per
    frame, ``kept`` (T,) bool the frames where the step was kept."""

    loss_before: np.ndarray
    loss_after: np.ndarray
    kept: np.ndarray


def performer_matrices(rotations, offsets) -> np.ndarray:
    """(T, 22, 22) the performer's row-normalised joint distance matrices: ``rotations``
    (T, 22, 4) played on its skeleton ``offsets`` (22, 3), root at the origin."""
    q = np.asarray(rotations, dtype=np.float64)
    pos = kinematics.forward_kinematics(q, np.asarray(offsets, dtype=np.float64),
                                        root_position=np.zeros(q.shape[:-2] + (3,)))[1]
    return semantic_matrix(pos)


def _matrices(q: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    return performer_matrices(q, offsets).reshape(len(q), -1)


_DESC = descendants()


def _jacobian(q: np.ndarray, offsets: np.ndarray, joints: list[int],
              wrist: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(flattened matrices (n, 484), their derivative (n, 3·len(joints), 484), and with ``wrist``
    the derivative of that joint's height (n, 3·len(joints))) of poses ``q``
    (n, 22, 4) with respect to a residual rotation vector of each of ``joints``, composed on the
    right. Analytic: such a rotation of joint j about its local axis a turns j's descendants k
    about p_j by the world axis ω = R_j a, dp_k = ω × (p_k − p_j); with d_ik = |p_i − p_k|,
    u_ik their unit direction, r_i = Σ_k d_ik: dd_ik = u_ik · (dp_i − dp_k) and
    dS_ik = (dd_ik − S_ik Σ_k dd_ik) / r_i."""
    n = len(q)
    world, pos = kinematics.forward_kinematics(q, offsets, root_position=np.zeros((n, 3)))
    d = pairwise_distances(pos)                                                  # (n, 22, 22)
    r = np.maximum(d.sum(-1), 1e-12)                                             # (n, 22)
    s = d / r[..., None]
    cols, heights = [], []
    for j in joints:
        moved = np.flatnonzero(_DESC[j] > 0)                                     # j's descendants m
        lever = pos[:, moved] - pos[:, j, None, :]                               # (n, M, 3)
        diff = pos[:, moved, None, :] - pos[:, None, :, :]                       # (n, M, 22, 3)
        u_m = diff / np.maximum(d[:, moved], 1e-12)[..., None]
        # the three local axes at once: ω_a = R_j e_a, the columns of j's world rotation matrix
        omega = np.swapaxes(Q.to_matrix(world[:, j]), -1, -2)                    # (n, 3 axes, 3)
        dp = np.cross(omega[:, :, None, :], lever[:, None])                      # (n, 3, M, 3)
        if wrist is not None:
            heights.append(np.cross(omega, (pos[:, wrist] - pos[:, j])[:, None])[..., 1])   # (n, 3)
        # only rows and columns of moved joints change (symmetric: u_km = −u_mk)
        row = np.einsum("nmkc,namc->namk", u_m, dp)                              # (n, 3, M, 22)
        dd = np.zeros((n, 3, s.shape[1], s.shape[2]))
        dd[:, :, moved, :] += row
        dd[:, :, :, moved] += np.swapaxes(row, -1, -2)
        cols.append(((dd - s[:, None] * dd.sum(-1, keepdims=True)) / r[:, None, :, None]).reshape(n, 3, -1))
    jac = np.concatenate(cols, axis=1)                                           # (n, 3·J, 484)
    return s.reshape(n, -1), jac, (np.concatenate(heights, axis=1) if wrist is not None else None)


def refine_arms(q, offsets, target_matrices, *, weight=None, iterations: int = 1, damping: float = DAMPING,
                keep_height: float = KEEP_HEIGHT,
                max_angle: float = 0.3, smoothing_frames: float = 0.0) -> tuple[np.ndarray, RefineReport]:
    """``q`` (T, 22, 4) with each arm's chain turned so that the pose's row-normalised joint
    distances on ``offsets`` (22, 3) come nearer ``target_matrices`` (T, 22, 22) (the
    performer's, :func:`performer_matrices`), by damped Gauss–Newton steps (module docstring).
    Only the six arm joints change, only on frames where the loss falls; ``keep_height``: μ of the
    wrists' heights (0: free). ``weight`` (T, 2) in
    [0, 1] (None: 1): how much of the smoothed step each arm takes (the left arm, then the right).
    Returns (rotations, report); the input is not modified."""
    q = np.array(q, dtype=np.float64)
    offsets = np.asarray(offsets, dtype=np.float64)
    t = q.shape[0]
    if t == 0:
        empty = np.zeros(0)
        return q, RefineReport(empty, empty, np.zeros(0, dtype=bool))
    target = np.asarray(target_matrices, dtype=np.float64).reshape(t, -1)
    before = _matrices(q, offsets)
    loss0 = ((before - target) ** 2).sum(-1)
    size = float(skeleton.height(offsets))
    cur = q.copy()
    for _ in range(max(0, int(iterations))):
        for limb in ARM_LIMBS:
            joints = list(skeleton.LIMB_JOINTS[limb])
            base, jac, height = _jacobian(cur, offsets, joints, _WRISTS[limb])      # (T, 484), (T, 9, 484), (T, 9)
            normal = jac @ np.swapaxes(jac, -1, -2) + damping * np.eye(jac.shape[1])
            if keep_height > 0:   # the wrist's height kept to first order (row μ ∂y/∂θ Δθ = 0)
                height = height / size   # in the skeleton's heights: no unit in it
                normal = normal + keep_height ** 2 * height[:, :, None] * height[:, None, :]
            step = -np.linalg.solve(normal, jac @ (base - target)[..., None])[..., 0]
            step = step.reshape(t, len(joints), 3)
            angle = np.minimum(np.linalg.norm(step, axis=-1), max_angle)
            cur[:, joints] = Q.normalize(Q.multiply(cur[:, joints], Q.from_axis_angle(step, angle)))
    loss1 = ((_matrices(cur, offsets) - target) ** 2).sum(-1)
    kept = loss1 < loss0
    arms = [j for limb in ARM_LIMBS for j in skeleton.LIMB_JOINTS[limb]]
    added = np.tile(Q.identity((1, skeleton.NUM_JOINTS)), (t, 1, 1))
    added[kept] = Q.standardize(Q.multiply(Q.inverse(q[kept]), cur[kept]))
    if smoothing_frames > 0 and t > 2:
        added = temporal.smooth_rotations(added, smoothing_frames)
    out = q.copy()
    if weight is not None:
        w = np.clip(np.asarray(weight, dtype=np.float64), 0.0, 1.0)
        for k, limb in enumerate(ARM_LIMBS):
            joints = list(skeleton.LIMB_JOINTS[limb])
            share = np.broadcast_to(w[:, k, None, None], (t, len(joints), 1))
            added[:, joints] = Q.nlerp(Q.identity((t, len(joints))), added[:, joints], share)
    out[:, arms] = Q.normalize(Q.multiply(q[:, arms], added[:, arms]))
    loss_out = ((_matrices(out, offsets) - target) ** 2).sum(-1)
    return out, RefineReport(loss0, loss_out, kept)
