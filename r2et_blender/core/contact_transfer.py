"""Contacts carried to the target (issue #15): each self-contact the performer makes
(:mod:`.self_contacts`) lands where the performer made it, on the target's body, by a closed-form
two-bone IK of the arm blended with the pose by the contact's eased weight.

Per frame and arm, the wrist target of each contact kind:

- hand on the torso or head: the corresponding point of the target's part hull
  (:func:`.self_contacts.surface_point` at the performer's part-normalised height and angle),
  stood off the surface by the performer's own clearance there, in the target's posed part frame;
  the target hand's sample point that faces the surface (the one farthest along −normal) is put
  on it, so the wrist target is the wrist + (landing point − that point);
- forearm on the torso (folded arms): the same with the forearm's sample points; the elbow is
  moved along with the wrist (the forearm is carried, not swung);
- hand on hand: each wrist where the performer's is relative to the chest (Spine2's frame),
  scaled by the target's height; both pushed out of the target's body, along the surface
  normal, when a hand's sample point would end inside a part hull.

The kinds' targets (and elbow hints) are averaged by their weights; the arm (upper arm and
forearm; the clavicle stays) reaches the target in closed form: the elbow in the plane of the
shoulder, the target and the elbow the pose had (so it stays on the side where the network put
it), the limb lengths kept, an unreachable target approached along the line to it. The hand keeps
its world orientation (its local rotation absorbs the arm's change), so the hand's contact point
moves with the wrist. The result is nlerp(pose, IK pose, s) per arm joint, s the summed contact
weight: contacts start and end as smoothly as the weights (eased in :mod:`.self_contacts`).

This is the alternative of the nearest-surface contact step (:mod:`.contact_step`), which moves
a touching hand to the *nearest* surface of the target and knows nothing of hand–hand contacts.

Frames and units: local rotations (T, 22, 4) (w, x, y, z) of the canonical skeleton, root at the
origin; metres. numpy only.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import contact_features as CF
from . import kinematics, limb_ik
from . import quaternion as Q
from . import self_contacts as SC
from . import skeleton

__all__ = ["TransferReport", "ARMS", "SMOOTHING_S", "two_bone_ik", "landing_points", "wrist_targets",
           "transfer", "carry", "summary"]

J = skeleton.JOINT_INDEX
ARMS: tuple[tuple[int, int, int, int], ...] = (
    (J["LeftShoulder"], J["LeftArm"], J["LeftForeArm"], J["LeftHand"]),
    (J["RightShoulder"], J["RightArm"], J["RightForeArm"], J["RightHand"]),
)
"""(clavicle, upper arm, forearm, hand) joints of the left and right arm."""
SMOOTHING_S = 0.1
"""σ (seconds) of the easing of the contact weights at inference (3 frames at 30 fps)."""


@dataclass
class TransferReport:
    """``weight`` (T, 2): the summed contact weight each arm was moved with; ``moved_m`` (T, 2):
    how far (metres) each wrist moved."""

    weight: np.ndarray
    moved_m: np.ndarray

    @property
    def frames_moved(self) -> int:
        return int((self.weight > 0).any(axis=-1).sum())


def two_bone_ik(q, offsets, arm: int, wrist_target, elbow_hint=None) -> np.ndarray:
    """``q`` (T, 22, 4) with arm ``arm``'s (0 left, 1 right) upper arm and forearm turned so its
    wrist reaches ``wrist_target`` (T, 3) (root at the origin), the elbow in the plane of the
    shoulder, the target and ``elbow_hint`` (T, 3; default the pose's elbow), the hand's world
    orientation kept (:func:`.limb_ik.two_bone_ik`)."""
    return limb_ik.two_bone_ik(q, offsets, ARMS[arm][1:], wrist_target, elbow_hint)


def _to_world(xt, world, pos, tpose_positions, joints) -> np.ndarray:
    """T-pose-frame points (T, 3) of per-frame joints (T,) to the posed world: R_j (x − P^T_j) + P_j."""
    rows = np.arange(len(xt))
    rot = Q.to_matrix(world[rows, joints])
    return (rot @ (xt - tpose_positions[joints])[..., None])[..., 0] + pos[rows, joints]


def landing_points(geo: CF.ContactGeometry, loc: SC.Location, arm: int, world, pos) -> tuple[np.ndarray, np.ndarray]:
    """The target's landing point (T, 3) (world, root at the origin) of each frame's body
    location ``loc`` of ``arm`` and the surface's outward normal there (T, 3); NaN where the
    target lacks the part or the arm has no location."""
    t = len(world)
    out = np.full((t, 3), np.nan)
    normal = np.full((t, 3), np.nan)
    joints = loc.joint[:, arm]
    for j in np.unique(joints[joints >= 0]):
        rows = np.flatnonzero(joints == j)
        sp, n = SC.surface_point(geo, int(j), loc.height[rows, arm], loc.angle[rows, arm])
        if np.isnan(sp).any():
            continue
        jj = np.full(len(rows), int(j))
        rot = Q.to_matrix(world[rows, jj])
        normal[rows] = (rot @ n[..., None])[..., 0]
        out[rows] = _to_world(sp, world[rows], pos[rows], geo.tpose_positions, jj) \
            + normal[rows] * loc.clearance[rows, arm][:, None]
    return out, normal


def _facing_point(x_region: np.ndarray, valid: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """(T, 3) the sample point of a region (T, K, 3) farthest along −normal (T, 3)."""
    score = np.where(valid[None], -(x_region * normal[:, None]).sum(-1), -np.inf)
    return x_region[np.arange(len(x_region)), score.argmax(axis=-1)]


def _nearest_surface(geo: CF.ContactGeometry, points, world, pos) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance (T,) of points (T, 3) to the nearest part hull and its outward normal (T, 3)."""
    best = np.full(len(points), np.inf)
    normal = np.zeros((len(points), 3))
    for p, j in enumerate(geo.part_joints):
        xt = SC.part_frame_points(points[:, None], world, pos, geo.tpose_positions, int(j))[:, 0]
        s = xt @ geo.normals[p].T + geo.plane_offsets[p]
        face = s.argmax(axis=-1)
        d = s[np.arange(len(points)), face]
        n = (Q.to_matrix(world[:, j]) @ geo.normals[p][face][..., None])[..., 0]
        closer = d < best
        best = np.where(closer, d, best)
        normal = np.where(closer[:, None], n, normal)
    return best, normal


def wrist_targets(geo: CF.ContactGeometry, q, contacts: SC.SelfContacts) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per frame and arm: the wrist target (T, 2, 3), the elbow hint (T, 2, 3) and the summed
    contact weight (T, 2) of ``contacts`` carried onto the target pose ``q`` (T, 22, 4)."""
    x, world, pos = SC.posed_points(geo, q)
    t = len(q)
    wrists = pos[:, list(SC.WRISTS)]
    elbows = pos[:, [ARMS[0][2], ARMS[1][2]]]
    targets = np.zeros((t, 2, 3))
    hints = np.zeros((t, 2, 3))
    total = np.zeros((t, 2))
    # hand on hand: the wrists where the performer's are in the chest frame, scaled to the target
    chest = Q.to_matrix(world[:, SC.CHEST])
    clap = (chest[:, None] @ (contacts.wrists_chest * geo.height)[..., None])[..., 0] + pos[:, SC.CHEST, None]
    # pushed out of the body: the hands keep their world orientation, so their points at the
    # targets are the pose's points moved with the wrists; the deepest is brought to the surface
    for _ in range(2):
        hands = x[:, :2] + (clap - wrists)[:, :, None]                          # (T, 2, K, 3)
        pts = hands.reshape(t, -1, 3)
        d = np.where(geo.point_valid[:2].reshape(-1), SC.part_distances(geo, pts, world, pos).min(axis=-1), np.inf)
        deepest = d.argmin(axis=-1)
        depth, n = _nearest_surface(geo, pts[np.arange(t), deepest], world, pos)
        push = np.clip(-depth, 0.0, None)
        clap = clap + (np.where(np.isfinite(push), push, 0.0)[:, None] * n)[:, None]
    for arm in range(2):
        parts = [(contacts.weight[:, arm, 0], clap[:, arm], elbows[:, arm])]
        for kind, loc, region in ((1, contacts.hand, arm), (2, contacts.forearm, 2 + arm)):
            land, normal = landing_points(geo, loc, arm, world, pos)
            ok = np.isfinite(land).all(axis=-1)
            shift = np.zeros((t, 3))
            if ok.any():
                point = _facing_point(x[ok, region], geo.point_valid[region], normal[ok])
                shift[ok] = land[ok] - point
            parts.append((np.where(ok, contacts.weight[:, arm, kind], 0.0), wrists[:, arm] + shift,
                          elbows[:, arm] + shift))
        s = sum(p[0] for p in parts)
        total[:, arm] = np.clip(s, 0.0, 1.0)
        safe = np.where(s > 0, s, 1.0)[:, None]
        targets[:, arm] = sum(p[0][:, None] * p[1] for p in parts) / safe
        hints[:, arm] = sum(p[0][:, None] * p[2] for p in parts) / safe
    return targets, hints, total


def _rows(contacts: SC.SelfContacts, rows) -> SC.SelfContacts:
    fields = SC.Location.__dataclass_fields__
    return SC.SelfContacts(contacts.weight[rows], contacts.kind[rows],
                           SC.Location(*(getattr(contacts.hand, f)[rows] for f in fields)),
                           SC.Location(*(getattr(contacts.forearm, f)[rows] for f in fields)),
                           contacts.wrists_chest[rows])


def transfer(geo: CF.ContactGeometry | None, q, contacts: SC.SelfContacts | None,
             iterations: int = 3) -> tuple[np.ndarray, TransferReport]:
    """``q`` (T, 22, 4) with the performer's ``contacts`` carried onto the target's body ``geo``
    (module docstring), the wrist targets refined ``iterations`` times. Returns (rotations,
    report); the input is not modified; nothing changes without a target body or without the
    performer's contacts."""
    q = np.array(q, dtype=np.float64)
    t = len(q)
    none = TransferReport(np.zeros((t, 2)), np.zeros((t, 2)))
    if geo is None or contacts is None or t == 0 or geo.num_parts == 0 or not geo.point_valid[:2].any():
        return q, none
    if contacts.num_frames != t:
        raise ValueError(f"contact transfer: contacts of {contacts.num_frames} frames for a pose of {t}")
    rows = np.flatnonzero((contacts.weight.sum(axis=-1) > 0).any(axis=-1))
    if not len(rows):
        return q, none
    sub = _rows(contacts, rows)
    base = q[rows]
    targets, hints, weight = wrist_targets(geo, base, sub)
    out = base.copy()
    for arm in range(2):
        moving = weight[:, arm] > 0
        if not moving.any():
            continue
        solved = two_bone_ik(base[moving], geo.offsets, arm, targets[moving, arm], hints[moving, arm])
        for _ in range(iterations):
            # the wrist target's miss, measured on the solved pose, added to it (a fixed-point
            # iteration: a forearm's contact point does not move rigidly with the wrist)
            again, _h, _w = wrist_targets(geo, solved, _rows(sub, moving))
            wrist = kinematics.forward_kinematics(solved, geo.offsets, root_position=np.zeros((len(solved), 3)))[1]
            targets[moving, arm] += again[:, arm] - wrist[:, SC.WRISTS[arm]]
            solved = two_bone_ik(base[moving], geo.offsets, arm, targets[moving, arm], hints[moving, arm])
        joints = list(ARMS[arm][1:])
        out[np.ix_(np.flatnonzero(moving), joints)] = Q.nlerp(out[moving][:, joints], solved[:, joints],
                                                               weight[moving, arm][:, None, None])
    result = q.copy()
    result[rows] = out
    full = np.zeros((t, 2))
    full[rows] = weight
    moved = np.zeros((t, 2))
    root = np.zeros((len(rows), 3))
    p_in = kinematics.forward_kinematics(base, geo.offsets, root_position=root)[1][:, list(SC.WRISTS)]
    p_out = kinematics.forward_kinematics(out, geo.offsets, root_position=root)[1][:, list(SC.WRISTS)]
    moved[rows] = np.linalg.norm(p_out - p_in, axis=-1)
    return result, TransferReport(full, moved)


def carry(geo: CF.ContactGeometry | None, q_sem, q_shape, contacts: SC.SelfContacts | None
          ) -> tuple[np.ndarray, np.ndarray, TransferReport]:
    """The contacts carried onto both poses the balance blend mixes (R²ET's q^γ and q^{γ+φ}):
    q^{γ+φ} by :func:`transfer`, and q^γ's arm joints (clavicle to hand) moved to the carried
    q^{γ+φ}'s by the same contact weight, so that any blend of the two lands the contact as
    the carried pose does (two separately solved arms, blended, would miss it). Returns
    (q^γ, q^{γ+φ}, the report of :func:`transfer`)."""
    q_shape, report = transfer(geo, q_shape, contacts)
    q_sem = np.array(q_sem, dtype=np.float64)
    for arm in range(2):
        rows = np.flatnonzero(report.weight[:, arm] > 0)
        if len(rows):
            joints = list(ARMS[arm])
            q_sem[np.ix_(rows, joints)] = Q.nlerp(q_sem[np.ix_(rows, joints)], q_shape[np.ix_(rows, joints)],
                                                  report.weight[rows, arm][:, None, None])
    return q_sem, q_shape, report


def summary(report: TransferReport | None) -> str:
    """One line for the user: on how many frames each hand was carried to its contact."""
    if report is None or not report.frames_moved:
        return ""
    names = ("left arm", "right arm")
    parts = [f"{names[k]} on {int((report.weight[:, k] > 0).sum())} of {len(report.weight)} frames"
             for k in range(2) if (report.weight[:, k] > 0).any()]
    return f"contact transfer carried the performer's contacts: {', '.join(parts)}"
