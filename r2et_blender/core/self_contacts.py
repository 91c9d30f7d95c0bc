"""Self-contacts found on the performer: per frame, which hand (or forearm) touches what, and
*where* on the body, in a form that can be carried to another body (issue #15).

Contact types (:data:`TYPES`), per frame:

- ``hand_hand``: the two hands' sample points come within :data:`HAND_HAND_TOUCH_M` of each other
  (a clap, hands clasped); located by each wrist's position in the chest's (Spine2) frame,
  divided by the performer's height;
- ``hand_head`` / ``hand_torso``: a hand's sample points within :data:`BODY_TOUCH_M` of the head /
  a torso part (Hips, Spine, Spine1, Spine2) hull;
- ``forearm_torso``: a forearm's sample points within :data:`BODY_TOUCH_M` of a torso part hull,
  the forearm across the body (:data:`FOREARM_ACROSS_DEG`; folded arms).

Where on the body (:class:`Location`): the body part (the joint of its hull) and a
part-normalised cylindrical coordinate in that part's T-pose frame: ``height`` in [0, 1] along
the part's vertical extent (0 = its lowest hull point, 1 = its highest) and ``angle`` (radians)
around its vertical axis through the centre of its horizontal bounds (0 = straight ahead, +Z;
π/2 = the character's left, +X). Vertical axis and cylinder suit the torso parts and the head,
whose T-pose frames are world-aligned (the canonical T-pose). The same two numbers name the
corresponding point on any body that has the part (:func:`surface_point`), whatever its
topology, so no vertex correspondence is needed.

The geometry is the contact geometry of :mod:`.contact_features` (its hand and forearm sample
points, skinned, and its coarse convex part hulls): distances are to those hulls, the same
surface the contact step and guard work on. Contacts found are eased in time (each kind's
contact frames dilated by 2σ and smoothed with :func:`.temporal.smooth`, σ =
``smoothing_frames``: 1 on every touching frame), so a carried contact starts and ends smoothly; frames that the easing reaches but the detection does not take
the location of the nearest frame that touches.

Frames and units: local rotations (T, 22, 4) (w, x, y, z) of the canonical skeleton (Y up, front
+Z, left +X), root at the origin; metres and radians. numpy only.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import contact_features as CF
from . import kinematics
from . import quaternion as Q
from . import skeleton, temporal

__all__ = ["TYPES", "HAND_HAND_TOUCH_M", "BODY_TOUCH_M", "CHEST", "HEAD", "TORSO_JOINTS", "Location",
           "SelfContacts", "posed_points", "part_frame_points", "part_distances", "hand_gap", "locate",
           "surface_point", "find", "clap_weight"]

TYPES: tuple[str, ...] = ("hand_hand", "hand_torso", "hand_head", "forearm_torso")
HAND_HAND_TOUCH_M = 0.03
"""Hands whose sample points come this close (metres) touch each other (the benchmark's 3 cm)."""
BODY_TOUCH_M = 0.02
"""A hand or forearm this close (metres) to a body part hull touches it (the benchmark's 2 cm)."""
CHEST = skeleton.JOINT_INDEX["Spine2"]
HEAD = skeleton.JOINT_INDEX["Head"]
TORSO_JOINTS: tuple[int, ...] = tuple(skeleton.JOINT_INDEX[n] for n in ("Hips", "Spine", "Spine1", "Spine2"))
WRISTS: tuple[int, int] = (skeleton.JOINT_INDEX["LeftHand"], skeleton.JOINT_INDEX["RightHand"])
ELBOWS: tuple[int, int] = (skeleton.JOINT_INDEX["LeftForeArm"], skeleton.JOINT_INDEX["RightForeArm"])
FOREARM_ACROSS_DEG = 50.0
"""A forearm–torso contact counts only with the forearm at least this far (degrees) from the
chest's vertical axis: folded arms; a hanging forearm that rests on a bulky belly is no contact
the motion means (carrying it onto a thin target bent the arms inwards and doubled the semantic
error in the contact bench)."""
DEFAULT_SMOOTHING_FRAMES = 3.0
"""σ (frames) of the easing of the contact weights (0.1 s at 30 fps)."""


@dataclass
class Location:
    """A point on a body part, part-normalised (module docstring): ``joint`` (…,) int (−1 = none),
    ``height`` (…,) in [0, 1], ``angle`` (…,) radians, ``clearance`` (…,) metres the touching
    point stood off the surface (≥ 0)."""

    joint: np.ndarray
    height: np.ndarray
    angle: np.ndarray
    clearance: np.ndarray


@dataclass
class SelfContacts:
    """The performer's contacts of one clip (T frames).

    ``weight`` (T, 2, 3): eased contact weight in [0, 1] of the left / right arm for the kinds
    (hand_hand, hand_body, forearm_torso): 1 on the frames of that kind, easing to 0 over about
    2σ frames around them, where eased kinds overlap the higher priority (in that order) kept; ``kind`` (T, 2) int: the raw (not eased) kind of each arm per frame (−1 none,
    0 hand_hand, 1 hand_torso, 2 hand_head, 3 forearm_torso: indices into :data:`TYPES`);
    ``hand`` / ``forearm``: :class:`Location` (T, 2) of each hand's / forearm's body contact (held
    from the nearest touching frame where the easing reaches beyond it); ``wrists_chest`` (T, 2, 3):
    each wrist in the chest's frame divided by the performer's height (the hand–hand location)."""

    weight: np.ndarray
    kind: np.ndarray
    hand: Location
    forearm: Location
    wrists_chest: np.ndarray

    @property
    def num_frames(self) -> int:
        return int(self.kind.shape[0])

    def frames(self, contact_type: str) -> np.ndarray:
        """(T, 2) bool: each arm's raw contact of ``contact_type`` (hand_hand: both arms alike)."""
        return self.kind == TYPES.index(contact_type)


def posed_points(geo: CF.ContactGeometry, rotations) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World positions (T, R, K, 3) of the region sample points (linear blend skinning), the
    world rotations (T, 22, 4) and joint positions (T, 22, 3) of ``rotations`` (T, 22, 4), root
    at the origin."""
    q = np.asarray(rotations, dtype=np.float64)
    world, pos = kinematics.forward_kinematics(q, geo.offsets, root_position=np.zeros((len(q), 3)))
    rot = Q.to_matrix(world)
    trans = pos - (rot @ geo.tpose_positions[..., None])[..., 0]
    r, k = geo.points.shape[:2]
    affine = np.concatenate([rot.reshape(len(q), -1, 9), trans], axis=-1)        # (T, 22, 12)
    blended = geo.point_weights.reshape(r * k, -1) @ affine                       # (T, N, 12)
    x = (blended[..., :9].reshape(len(q), -1, 3, 3) @ geo.points.reshape(-1, 3)[..., None])[..., 0] + blended[..., 9:]
    return x.reshape(len(q), r, k, 3), world, pos


def part_frame_points(x, world, pos, tpose_positions, joint: int) -> np.ndarray:
    """Points ``x`` (T, ..., 3) in joint ``joint``'s T-pose frame: R_jᵀ (x − P_j) + P^T_j."""
    rot = Q.to_matrix(world[:, joint])                                            # (T, 3, 3)
    lead = x.shape[1:-1]
    flat = (x - pos[:, joint].reshape((-1,) + (1,) * len(lead) + (3,))).reshape(len(x), -1, 3)
    return (flat @ rot).reshape(x.shape) + tpose_positions[joint]


def part_distances(geo: CF.ContactGeometry, x, world, pos) -> np.ndarray:
    """Signed distances (T, ..., P) of points ``x`` (T, ..., 3) to each part hull of ``geo``
    (largest plane distance: exact inside, a lower bound outside)."""
    out = []
    for p, j in enumerate(geo.part_joints):
        xt = part_frame_points(x, world, pos, geo.tpose_positions, int(j))
        out.append((xt @ geo.normals[p].T + geo.plane_offsets[p]).max(axis=-1))
    return np.stack(out, axis=-1) if out else np.full(x.shape[:-1] + (0,), np.inf)


def hand_gap(x) -> np.ndarray:
    """(T,) smallest distance (metres) between the left and right hands' sample points, ``x``
    the posed points (T, R, K, 3) of :func:`posed_points`."""
    d = np.linalg.norm(x[:, 0, :, None, :] - x[:, 1, None, :, :], axis=-1)
    return d.reshape(len(x), -1).min(axis=-1)


def _cylinder(hull) -> tuple[float, float, float, float]:
    lo, hi = hull.bounds
    return float(lo[1]), float(hi[1]), float(0.5 * (lo[0] + hi[0])), float(0.5 * (lo[2] + hi[2]))


def locate(geo: CF.ContactGeometry, part: int, xt) -> tuple[np.ndarray, np.ndarray]:
    """(height, angle) of T-pose-frame points ``xt`` (..., 3) on part index ``part`` of ``geo``."""
    y0, y1, cx, cz = _cylinder(geo.hulls[part])
    xt = np.asarray(xt, dtype=np.float64)
    height = np.clip((xt[..., 1] - y0) / max(y1 - y0, 1e-9), 0.0, 1.0)
    return height, np.arctan2(xt[..., 0] - cx, xt[..., 2] - cz)


def surface_point(geo: CF.ContactGeometry, joint: int, height, angle) -> tuple[np.ndarray, np.ndarray]:
    """The point (..., 3) on ``geo``'s hull of the part of ``joint`` at a part-normalised
    (``height``, ``angle``) and the hull's outward normal there (T-pose frame of the part): the
    ray from the part's axis at that height, outwards at that angle, where it leaves the hull.
    NaN where ``geo`` has no hull of that part."""
    height, angle = np.broadcast_arrays(np.asarray(height, dtype=np.float64), np.asarray(angle, dtype=np.float64))
    hit = np.flatnonzero(geo.part_joints == joint)
    if not len(hit):
        nan = np.full(height.shape + (3,), np.nan)
        return nan, nan
    p = int(hit[0])
    hull = geo.hulls[p]
    y0, y1, cx, cz = _cylinder(hull)
    # heights kept off the part's very ends, where the axis leaves the hull's interior
    h = np.clip(height, 0.05, 0.95)
    origin = np.stack([np.full(h.shape, cx), y0 + h * (y1 - y0), np.full(h.shape, cz)], axis=-1)
    direction = np.stack([np.sin(angle), np.zeros(h.shape), np.cos(angle)], axis=-1)
    n, o = hull.normals, hull.offsets
    along = direction @ n.T                                                       # (..., F)
    gap = -(origin @ n.T + o)                                                     # ≥ 0 inside
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(along > 1e-9, gap / along, np.inf)
    face = t.argmin(axis=-1)
    t_min = np.take_along_axis(t, face[..., None], axis=-1)[..., 0]
    return origin + np.maximum(t_min, 0.0)[..., None] * direction, n[face]


def _nearest_touching(mask: np.ndarray) -> np.ndarray:
    """(T,) index of the nearest frame where ``mask`` (T,) holds (−1 when it never does)."""
    idx = np.flatnonzero(mask)
    if not len(idx):
        return np.full(len(mask), -1)
    t = np.arange(len(mask))
    pos = np.clip(np.searchsorted(idx, t), 0, len(idx) - 1)
    left = idx[np.maximum(pos - 1, 0)]
    right = idx[pos]
    return np.where(np.abs(t - left) <= np.abs(right - t), left, right)


def _ease(indicator: np.ndarray, smoothing_frames: float) -> np.ndarray:
    """(T, ...) 0/1 contact frames → weights: 1 on them, easing to 0 over about 2σ frames
    before and after (the frames dilated by 2σ, then smoothed with σ)."""
    if smoothing_frames <= 0 or len(indicator) < 3:
        return indicator.copy()
    reach = int(np.ceil(2.0 * smoothing_frames))
    pad = np.pad(indicator, [(reach, reach)] + [(0, 0)] * (indicator.ndim - 1))
    dilated = np.lib.stride_tricks.sliding_window_view(pad, 2 * reach + 1, axis=0).max(axis=-1)
    s = np.maximum(np.clip(temporal.smooth(dilated, smoothing_frames), 0.0, 1.0), indicator)
    return np.where(s < 1e-2, 0.0, np.where(s > 1.0 - 1e-2, 1.0, s))


def _body_location(geo, x, world, pos, region: int, parts: np.ndarray):
    """Per frame: distance (T,), the touching part index (T,), height, angle, clearance of the
    region's sample point nearest to the parts ``parts`` (indices into geo's hulls)."""
    d = part_distances(geo, x[:, region], world, pos)[..., parts]                 # (T, K, P')
    d = np.where(geo.point_valid[region][None, :, None], d, np.inf)
    t = len(x)
    flat = d.reshape(t, -1).argmin(axis=-1)
    k, pp = np.unravel_index(flat, d.shape[1:])
    dist = d[np.arange(t), k, pp]
    part = parts[pp]
    height = np.zeros(t)
    angle = np.zeros(t)
    for p in np.unique(part):
        rows = np.flatnonzero(part == p)
        j = int(geo.part_joints[p])
        xt = part_frame_points(x[rows, region, k[rows]][:, None], world[rows], pos[rows], geo.tpose_positions, j)[:, 0]
        height[rows], angle[rows] = locate(geo, int(p), xt)
    return dist, part, height, angle, np.clip(dist, 0.0, None)


def find(geo: CF.ContactGeometry | None, rotations, *, smoothing_frames: float = DEFAULT_SMOOTHING_FRAMES,
         hand_touch: float = HAND_HAND_TOUCH_M, body_touch: float = BODY_TOUCH_M) -> SelfContacts | None:
    """The performer's self-contacts (:class:`SelfContacts`) under its local ``rotations``
    (T, 22, 4) on its contact geometry ``geo``; None without geometry (no performer body)."""
    q = np.asarray(rotations, dtype=np.float64)
    if geo is None or geo.num_parts == 0 or not geo.point_valid.all(axis=1)[:4].any() or not len(q):
        return None
    t = len(q)
    x, world, pos = posed_points(geo, q)
    torso = np.flatnonzero(np.isin(geo.part_joints, TORSO_JOINTS))
    body = np.arange(geo.num_parts)
    gap = hand_gap(x)
    raw = np.full((t, 2), -1)
    locs = {"hand": [], "forearm": []}
    clap = gap < hand_touch
    raw[clap] = 0
    for arm in range(2):
        dist, part, height, angle, clear = _body_location(geo, x, world, pos, arm, body)
        touching = dist < body_touch
        kind = np.where(geo.part_joints[part] == HEAD, TYPES.index("hand_head"), TYPES.index("hand_torso"))
        raw[:, arm] = np.where(clap, raw[:, arm], np.where(touching, kind, -1))
        locs["hand"].append(_held(geo.part_joints[part], height, angle, clear, touching))
        if len(torso):
            fd, fpart, fh, fa, fc = _body_location(geo, x, world, pos, 2 + arm, torso)
        else:
            fd = np.full(t, np.inf)
            fpart, fh, fa, fc = np.zeros(t, dtype=np.int64), np.zeros(t), np.zeros(t), np.zeros(t)
        # folded arms, not a hanging forearm resting on a bulky belly: the forearm across the body
        # (its direction at least :data:`FOREARM_ACROSS_DEG` from the chest's vertical)
        bone = pos[:, WRISTS[arm]] - pos[:, ELBOWS[arm]]
        up = Q.rotate(world[:, CHEST], np.array([0.0, 1.0, 0.0]))
        cos = np.abs((bone * up).sum(-1)) / np.maximum(np.linalg.norm(bone, axis=-1), 1e-9)
        f_touch = (fd < body_touch) & (cos < np.cos(np.radians(FOREARM_ACROSS_DEG)))
        raw[:, arm] = np.where(raw[:, arm] >= 0, raw[:, arm], np.where(f_touch, TYPES.index("forearm_torso"), -1))
        locs["forearm"].append(_held(geo.part_joints[fpart] if len(torso) else fpart, fh, fa, fc, f_touch))
    # each kind's raw (prioritised) contact, eased: 1 on its frames, fading out over ±2σ around them
    kinds = (raw[..., None] == np.array([0, 1, 2, 3])).astype(np.float64)
    onehot = np.stack([kinds[..., 0], kinds[..., 1] + kinds[..., 2], kinds[..., 3]], axis=-1)
    weight = np.stack([_ease(onehot[..., c], smoothing_frames) for c in range(3)], axis=-1)
    # where eased contacts overlap, the higher priority wins (hand_hand, hand on body, forearm)
    weight[..., 1] = np.minimum(weight[..., 1], 1.0 - weight[..., 0])
    weight[..., 2] = np.minimum(weight[..., 2], 1.0 - weight[..., 0] - weight[..., 1])
    weight = np.clip(weight, 0.0, 1.0)
    hand = Location(*(np.stack([getattr(l, f) for l in locs["hand"]], axis=1) for f in Location.__dataclass_fields__))
    forearm = Location(*(np.stack([getattr(l, f) for l in locs["forearm"]], axis=1) for f in Location.__dataclass_fields__))
    chest_rot = Q.to_matrix(world[:, CHEST])
    wrists = ((pos[:, list(WRISTS)] - pos[:, CHEST, None]) @ chest_rot) / geo.height   # R_cᵀ (w − P_c) / height
    return SelfContacts(weight, raw, hand, forearm, wrists)


def clap_weight(geo: CF.ContactGeometry | None, rotations, *, smoothing_frames: float = DEFAULT_SMOOTHING_FRAMES,
                hand_touch: float = HAND_HAND_TOUCH_M) -> np.ndarray | None:
    """(T,) the eased weight of the performer's hand–hand contacts, as :func:`find` gives it
    (``weight[:, arm, 0]``, both arms alike), without measuring the hands against the body (most
    of :func:`find`'s time). None without geometry or without a clap."""
    q = np.asarray(rotations, dtype=np.float64)
    if geo is None or geo.num_parts == 0 or not geo.point_valid.all(axis=1)[:2].all() or not len(q):
        return None
    clap = hand_gap(posed_points(geo, q)[0]) < hand_touch
    return _ease(clap.astype(np.float64), smoothing_frames) if clap.any() else None


def _held(joint, height, angle, clear, touching) -> Location:
    """The location of each frame's nearest touching frame (joint −1 where none touches)."""
    src = _nearest_touching(touching)
    ok = src >= 0
    s = np.maximum(src, 0)
    return Location(np.where(ok, np.asarray(joint)[s], -1), height[s], angle[s], clear[s])
