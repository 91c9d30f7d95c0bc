"""The contact guard: a check that R²ET's shape correction never buries an arm deeper in the
target's body than the semantic pose q^γ had it.

Why: the shape-aware limb networks learned from the training motions where hands touch the body,
almost always in front (folded arms, hands on the belly). On a contact they rarely saw, such as a
hand resting on the lower back, they can move the hand the way they learned, forward, which is
into the back (``benchmarks/arm_penetration.py``: the validation clip ``bye_old`` performed by
``stocky_man`` had 63–77 % of the left arm's vertices inside each of the six targets' bodies;
Copy has 0–3 % on four of them). The networks cannot be asked on every user file whether they
generalised; this check can.

What it does, per frame and per arm (the hand and forearm regions of
:mod:`.contact_features`, measured on the target's coarse body hulls):

- depth_r(q) = min(0, signed distance of region r to the body); negative means inside;
- an arm fails where one of its two regions ends deeper than min(depth_r(q^γ) − tolerance,
  −rest_r): the correction may take a region no more than 0.5 cm (:data:`DEFAULT_TOLERANCE_M`)
  deeper than q^γ had it, except that a hand may always come to rest up to 3 cm inside the
  hulls (:data:`DEFAULT_REST_M`; 0 for the forearm);
- a failing arm's shape residual Δ_g (q^{γ+φ} = q^γ · Δ_g on the arm joints) is scaled down,
  Δ_g → nlerp(1, Δ_g, s), trying s in :data:`SCALES` and keeping the largest that passes
  (s = 0 is q^γ itself and always passes);
- the per-frame scales are spread over neighbouring frames (a minimum over ±``spread`` frames,
  then a Gaussian of σ = spread / 2) so that the limb eases in and out instead of popping.

Corrections that push an arm out of the body, or bring a hand onto it from outside, pass
unchanged. Legs are not checked (their residuals stay as the network made them).

Frames and units: local rotations (T, 22, 4) (w, x, y, z) of the canonical skeleton, root at the
origin (only the pose relative to the root matters); distances in metres. numpy only.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import contact_features as CF
from . import quaternion as Q
from . import skeleton, temporal

__all__ = ["GuardReport", "ARM_REGIONS", "SCALES", "allowed_depth", "arm_chain_joints", "moved_arms", "arm_trials", "guard_shape", "summary"]

ARM_REGIONS: dict[str, tuple[int, ...]] = {
    "left_arm": (CF.REGIONS.index("left_hand"), CF.REGIONS.index("left_forearm")),
    "right_arm": (CF.REGIONS.index("right_hand"), CF.REGIONS.index("right_forearm")),
}
"""Indices into :data:`.contact_features.REGIONS` of the regions each arm's residual moves."""

SCALES: tuple[float, ...] = (0.75, 0.5, 0.25, 0.0)
"""The residual scales tried on a frame that fails, largest first."""

DEFAULT_TOLERANCE_M = 0.005
"""How much deeper (metres) than under q^γ the correction may take a hand or a forearm."""
DEFAULT_REST_M: tuple[float, float] = (0.03, 0.0)
"""How deep (metres) a hand and a forearm may lie inside the coarse hulls whatever q^γ did: a
hand that rests on the body lies a little inside them (the limb networks were trained to put a
touching hand's nearest vertex on the surface); a forearm inside the body means the arm goes
through it. Chosen on the training split (``benchmarks/guard_tolerance.py --split train``): the
tightest setting whose contact error stayed within 5 % of the unguarded networks'."""
DEFAULT_SPREAD_FRAMES = 3


@dataclass
class GuardReport:
    """What the guard did: ``scale`` (T, 2) the residual scale kept per frame for the left and
    right arm (1 = untouched), ``frames_checked`` the frames whose arms were re-posed."""

    scale: np.ndarray
    frames_checked: int

    @property
    def frames_scaled(self) -> int:
        return int((self.scale < 1.0).any(axis=-1).sum())


def _failing(dist: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    """(…, 2) bool: an arm fails where any of its regions lies deeper than ``allowed`` (…, 4)."""
    below = np.minimum(dist, 0.0) < allowed
    return np.stack([below[..., list(r)].any(axis=-1) for r in ARM_REGIONS.values()], axis=-1)


def allowed_depth(dist_sem: np.ndarray, tolerance: float = DEFAULT_TOLERANCE_M,
                  rest=DEFAULT_REST_M) -> np.ndarray:
    """(…, 4) the deepest signed distance (metres) each region may have after the correction:
    min(min(0, d_γ) − tolerance, −rest), with rest = (hand, forearm)."""
    rest_r = np.array([rest[0] if name.endswith("hand") else rest[1] for name in CF.REGIONS], dtype=np.float64)
    return np.minimum(np.minimum(dist_sem, 0.0) - float(tolerance), -rest_r)


def with_arm_scale(q_sem: np.ndarray, residual: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """q^γ · nlerp(1, Δ_g, s) per frame and arm: ``residual`` (T, 22, 4), ``scale`` (T, 2)."""
    s = np.ones(q_sem.shape[:2])
    for k, limb in enumerate(ARM_REGIONS):
        s[:, list(skeleton.LIMB_JOINTS[limb])] = scale[:, k:k + 1]
    ident = Q.identity(residual.shape[:-1])
    return Q.normalize(Q.multiply(q_sem, Q.nlerp(ident, residual, s[..., None])))


def arm_chain_joints(geo: CF.ContactGeometry) -> list[list[int]]:
    """Per arm of :data:`ARM_REGIONS`, the joints whose rotations move its regions relative to
    the body parts: those skinning the regions' sample points and the body parts' joints, with
    all their ancestors."""
    out = []
    for regions in ARM_REGIONS.values():
        used = set(np.flatnonzero((geo.point_weights[list(regions)] > 0).any(axis=(0, 1))).tolist())
        used |= set(int(j) for j in geo.part_joints)
        chain = set()
        for j in used:
            while j >= 0 and j not in chain:
                chain.add(j)
                j = skeleton.PARENTS[j]
        out.append(sorted(chain))
    return out


def moved_arms(geo: CF.ContactGeometry, q_a: np.ndarray, q_b: np.ndarray, atol_rad: float = 1e-6) -> np.ndarray:
    """(T, 2) bool: the frames where poses ``q_a`` and ``q_b`` (T, 22, 4) differ by more than
    ``atol_rad`` in a joint of :func:`arm_chain_joints` (elsewhere the arm's region distances are
    the same)."""
    angle = Q.angle_between(q_a, q_b)                                        # (T, 22)
    return np.stack([(angle[:, joints] > atol_rad).any(axis=-1) for joints in arm_chain_joints(geo)], axis=-1)


def arm_trials(geo: CF.ContactGeometry, q_sem: np.ndarray, residual: np.ndarray, open_: np.ndarray, share: float):
    """Per arm k, the frames ``rows`` where ``open_`` (T, 2) is set and the distances (len(rows),
    2) of the arm's two regions (:data:`ARM_REGIONS`) with its residual scaled to ``share``
    (q^γ · nlerp(1, Δ_g, share)); only the arm's own regions are measured (the body parts are
    torso and head, so one arm's pose does not change the other's distances). Yields (k, (rows, d))."""
    for k, regions in enumerate(ARM_REGIONS.values()):
        rows = np.flatnonzero(open_[:, k])
        if len(rows):
            trial = np.ones((len(rows), len(ARM_REGIONS)))
            trial[:, k] = share
            q_try = with_arm_scale(q_sem[rows], residual[rows], trial)
            yield k, (rows, CF.region_distances(geo, q_try, regions)[0])


def guard_shape(geo: CF.ContactGeometry | None, q_sem, q_shape, *, dist_sem=None,
                tolerance: float = DEFAULT_TOLERANCE_M, rest=DEFAULT_REST_M,
                spread_frames: int = DEFAULT_SPREAD_FRAMES) -> tuple[np.ndarray, GuardReport]:
    """``q_shape`` with each arm's shape residual scaled down where it buries the arm deeper than
    ``q_sem`` did (module docstring). ``geo``: the target's contact geometry (None: nothing to
    check, ``q_shape`` is returned as is); ``dist_sem``: the regions' distances under ``q_sem``
    when already known ((T, 4) metres). Returns (q_shape, report)."""
    q_sem = np.asarray(q_sem, dtype=np.float64)
    q_shape = np.asarray(q_shape, dtype=np.float64)
    t = q_sem.shape[0]
    scale = np.ones((t, len(ARM_REGIONS)))
    if geo is None or t == 0 or geo.num_parts == 0:
        return q_shape, GuardReport(scale, 0)
    if dist_sem is None:
        dist_sem = CF.region_distances(geo, q_sem)[0]
    allowed = allowed_depth(dist_sem, tolerance, rest)                      # (T, 4) per region
    # an arm whose regions' pose is q^γ's passes: only frames where the correction moved
    # something that moves the arm's regions are measured
    failing = np.zeros((t, len(ARM_REGIONS)), dtype=bool)
    moved = moved_arms(geo, q_sem, q_shape)
    rows = np.flatnonzero(moved.any(axis=-1))
    if len(rows):
        failing[rows] = _failing(CF.region_distances(geo, q_shape[rows])[0], allowed[rows]) & moved[rows]
    frames = np.flatnonzero(failing.any(axis=-1))
    if not len(frames):
        return q_shape, GuardReport(scale, 0)
    residual = Q.standardize(Q.multiply(Q.inverse(q_sem[frames]), q_shape[frames]))
    open_ = failing[frames].copy()                      # (F, 2) arms still to resolve
    kept = np.ones(open_.shape)
    for s in SCALES:
        if not open_.any():
            break
        if s == 0.0:    # q^γ itself: always passes, nothing to measure
            kept[open_] = 0.0
            break
        for k, (rows, d) in arm_trials(geo, q_sem[frames], residual, open_, s):
            ok = (np.minimum(d, 0.0) >= allowed[frames[rows]][:, list(ARM_REGIONS.values())[k]]).all(axis=-1)
            kept[rows[ok], k] = s
            open_[rows[ok], k] = False
    scale[frames] = kept
    if t > 1:
        scale = temporal.ease_scales(scale, spread_frames)
    out = q_shape.copy()
    for k, limb in enumerate(ARM_REGIONS):  # only the scaled arms' joints change
        rows = np.flatnonzero(scale[:, k] < 1.0)
        if len(rows):
            joints = list(skeleton.LIMB_JOINTS[limb])
            qs, qg = q_sem[rows][:, joints], q_shape[rows][:, joints]
            res = Q.standardize(Q.multiply(Q.inverse(qs), qg))
            s_k = np.broadcast_to(scale[rows, k][:, None, None], res.shape[:-1] + (1,))
            out[np.ix_(rows, joints)] = Q.normalize(Q.multiply(qs, Q.nlerp(Q.identity(res.shape[:-1]), res, s_k)))
    return out, GuardReport(scale, int(len(frames)))


def summary(scale) -> str:
    """One line for the user about a result's ``guard_scale`` (T, 2): on how many frames the
    guard scaled back each arm's shape correction; empty when it did nothing (or did not run)."""
    if scale is None:
        return ""
    scale = np.asarray(scale)
    counts = [(limb.replace("_", " "), int((scale[:, k] < 1.0).sum())) for k, limb in enumerate(ARM_REGIONS)]
    parts = [f"{name} on {n} of {len(scale)} frames" for name, n in counts if n]
    return f"contact guard eased the shape correction: {', '.join(parts)}" if parts else ""
