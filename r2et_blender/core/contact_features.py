"""Per-frame contact features: where the hands and forearms are relative to the body (numpy).

This project's addition to the shape-aware module and the balancing gate (the reference feeds
them φ_A, φ_B and q^γ only). From the rotations alone an MLP cannot tell a hand that rests on
the belly in the source from one that sinks into a bulkier target's belly, so training either
left every arm where it was or pushed every arm out (see ``docs/r2et-reference.md`` and the README's
"Where training stands"). With these inputs both networks see, per frame:

- for the target's left/right hand and left/right forearm (under the pose they correct, q^γ):
  the signed distance of the region's nearest point to the body (negative inside), and the
  outward normal of the body there;
- for the source's hands (under the source motion on the source's own body): the same signed
  distance, which says whether the performer's hand touches its body;
- a flag, 1 when the source's body is known (0: a motion without a performer mesh, e.g. a BVH;
  then the source distances are 0 and the networks fall back to what they learnt for that case).

Geometry (one :class:`ContactGeometry` per character, built once from its T-pose mesh):
``POINTS_PER_REGION`` vertices per region (farthest-point sampled from the vertices whose
dominant joint is the region's joint) and coarse convex hulls of the body parts of
:data:`.body.BODY_PARTS` (the hull of ``HULL_POINTS`` farthest-point samples of the vertices on
each part's full hull, so the per-frame cost stays small). The signed distance of a point to a part is the
largest plane distance over the part hull's faces (exact inside, a lower bound of the distance
outside); to the body, the smallest over the parts.

Frames and units: the canonical frame (Y-up, front +Z, left +X), metres. The root sits at the
origin (features are translation invariant). Distances are divided by the character's height,
multiplied by :data:`DISTANCE_SCALE` and clipped to [−1, 1] (±17 cm on a 1.7 m character).

:func:`features` here is the definition used at inference; the training code has a torch twin
(:mod:`r2et_blender.training.contact`) that the tests hold to this one.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from . import body, kinematics, prep_cache
from . import quaternion as Q
from . import skeleton

__all__ = ["REGIONS", "REGION_JOINTS", "SOURCE_REGIONS", "NUM_FEATURES", "POINTS_PER_REGION", "HULL_POINTS",
           "DISTANCE_SCALE", "ContactGeometry", "geometry", "farthest_points", "region_distances", "point_distances",
           "features", "absent", "assemble"]

REGIONS: tuple[str, ...] = ("left_hand", "right_hand", "left_forearm", "right_forearm")
REGION_JOINTS: tuple[int, ...] = tuple(skeleton.JOINT_INDEX[n] for n in
                                       ("LeftHand", "RightHand", "LeftForeArm", "RightForeArm"))
SOURCE_REGIONS = 2
"""The source contributes its first two regions (the hands)."""
NUM_FEATURES = len(REGIONS) * 4 + SOURCE_REGIONS + 1
"""Per frame: 4 target distances, 4 × 3 normals, 2 source distances, 1 source flag (19)."""
POINTS_PER_REGION = 16
HULL_POINTS = 48
DISTANCE_SCALE = 10.0
_PAD_OFFSET = -1.0e3  # padded planes: normal 0, offset −1000 m, never the largest
_CHUNK_POSES = 256  # poses per pass (keeps the per-part plane distances cache-sized)


def farthest_points(points, count: int, tie: float = 1e-3) -> np.ndarray:
    """Indices of ``count`` farthest-point samples of ``points`` (n, 3), starting from the point
    farthest from their centroid (deterministic); all indices when there are at most ``count``.

    Ties are broken by the point itself, not by float noise: each pick is among the points whose
    distance is within ``tie`` (the points' units; a millimetre of the body-normalised
    form by default) of the largest, the one farthest out sideways (largest |x|), then highest
    (y), then frontmost (z), then the lowest index. On a regular mesh (a limb's rings of
    vertices) many distances tie exactly, and the float noise of the same mesh exported in other
    units (a few micrometres: centimetres, an object scale of 1000) otherwise chose other
    vertices among them: samples centimetres apart, a result that depended on the character's
    units. In the canonical frame (x to the left) the rule is the same for a left limb and its
    mirror image, so a symmetric body gets mirrored samples."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = len(p)
    if n <= count:
        return np.arange(n)
    keys = np.stack([np.abs(p[:, 0]), p[:, 1], p[:, 2]], axis=-1)
    first = _pick(((p - p.mean(axis=0)) ** 2).sum(axis=1), keys, tie)
    chosen = [first]
    d = ((p - p[first]) ** 2).sum(axis=1)
    for _ in range(count - 1):
        nxt = _pick(d, keys, tie)
        chosen.append(nxt)
        d = np.minimum(d, ((p - p[nxt]) ** 2).sum(axis=1))
    return np.asarray(chosen, dtype=np.int64)


def _pick(d2: np.ndarray, keys: np.ndarray, tie: float) -> int:
    """The point whose distance (``d2``: squared) is within ``tie`` of the largest, ties broken by
    ``keys`` (n, 3) in turn (largest first, within ``tie``), then by the lowest index."""
    top = float(np.sqrt(max(float(d2.max()), 0.0)))
    cand = np.flatnonzero(d2 >= max(top - tie, 0.0) ** 2)
    for k in range(keys.shape[1]):
        if len(cand) == 1:
            break
        col = keys[cand, k]
        cand = cand[col >= col.max() - tie]
    return int(cand[0])


_ON_HULL = 1e-4
"""How near (metres of the body-normalised form) its full hull's surface a part's vertex must be
to be a candidate vertex of the coarse hull (:func:`_build_geometry`)."""


@dataclass
class ContactGeometry:
    """What :func:`features` needs of a character (canonical T-pose frame, metres)."""

    offsets: np.ndarray
    """(22, 3) the skeleton's rest offsets."""
    height: float
    tpose_positions: np.ndarray
    """(22, 3) T-pose joint positions (skinning and the parts' frames)."""
    points: np.ndarray
    """(R, K, 3) T-pose positions of the region sample points (R = len(REGIONS))."""
    point_weights: np.ndarray
    """(R, K, 22) their skinning weights."""
    point_valid: np.ndarray
    """(R, K) bool: real samples (a region with fewer vertices than K repeats none)."""
    part_joints: np.ndarray
    """(P,) int64 joint of each body part hull."""
    normals: np.ndarray
    """(P, F, 3) outward unit normals of the hull faces (padded with zeros)."""
    plane_offsets: np.ndarray
    """(P, F) plane offsets: a point x is inside part p iff n·x + o <= 0 for all its faces."""
    hulls: list = field(default_factory=list)
    """The coarse part hulls (:class:`.body.PartMesh`) the planes come from."""
    planes: np.ndarray = field(init=False, repr=False)
    """(P, 4, F) float32 plane equations [n; o] of the faces, for homogeneous points."""
    face_planes: np.ndarray = field(init=False, repr=False)
    """(P, F, 4) the same, one face per row (contiguous: the left factor of the plane products)."""

    def __post_init__(self) -> None:
        planes = np.concatenate([self.normals.transpose(0, 2, 1), self.plane_offsets[:, None, :]], axis=1)
        self.planes = np.ascontiguousarray(planes, dtype=np.float32)
        self.face_planes = np.ascontiguousarray(planes.transpose(0, 2, 1), dtype=np.float32)

    @property
    def num_parts(self) -> int:
        return int(len(self.part_joints))


def geometry(offsets, vertices, weights) -> ContactGeometry:
    """The :class:`ContactGeometry` of a character: ``offsets`` (22, 3), T-pose ``vertices``
    (V, 3) and skinning ``weights`` (V, 22) in the canonical frame. Kept on disk between runs,
    keyed by the content of the three (:mod:`.prep_cache`; the mesh's faces do not enter it)."""
    offsets = np.asarray(offsets, dtype=np.float64)
    v = np.asarray(vertices, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    return prep_cache.cached("contact", (offsets, v, w), lambda: _build_geometry(offsets, v, w),
                             _to_arrays, _from_arrays)


_HULL_FIELDS = ("vertices", "faces", "normals", "offsets")


def _to_arrays(geo: ContactGeometry) -> dict[str, np.ndarray]:
    out = {"offsets": geo.offsets, "height": np.float64(geo.height), "tpose_positions": geo.tpose_positions,
           "points": geo.points, "point_weights": geo.point_weights, "point_valid": geo.point_valid,
           "part_joints": geo.part_joints, "normals": geo.normals, "plane_offsets": geo.plane_offsets}
    for f in _HULL_FIELDS:  # the hulls, concatenated, with their lengths
        parts = [getattr(h, f) for h in geo.hulls]
        out[f"hull_{f}"] = np.concatenate(parts) if parts else np.zeros((0,))
        out[f"hull_{f}_counts"] = np.array([len(a) for a in parts], dtype=np.int64)
    return out


def _from_arrays(a: dict[str, np.ndarray]) -> ContactGeometry:
    pieces = {f: np.split(a[f"hull_{f}"], np.cumsum(a[f"hull_{f}_counts"])[:-1]) if len(a[f"hull_{f}_counts"])
              else [] for f in _HULL_FIELDS}
    hulls = [body.PartMesh(int(j), *(pieces[f][i] for f in _HULL_FIELDS)) for i, j in enumerate(a["part_joints"])]
    geo = ContactGeometry(a["offsets"], float(a["height"]), a["tpose_positions"], a["points"], a["point_weights"],
                          a["point_valid"].astype(bool), a["part_joints"].astype(np.int64), a["normals"],
                          a["plane_offsets"], hulls)
    if geo.points.shape[:2] != geo.point_valid.shape or geo.normals.shape[:2] != geo.plane_offsets.shape \
            or len(hulls) != geo.num_parts:
        raise ValueError("inconsistent cached contact geometry")
    return geo


def _build_geometry(offsets: np.ndarray, v: np.ndarray, w: np.ndarray) -> ContactGeometry:
    dom = body.dominant_joint(w)
    k = POINTS_PER_REGION
    pts = np.zeros((len(REGIONS), k, 3))
    pw = np.zeros((len(REGIONS), k, skeleton.NUM_JOINTS))
    valid = np.zeros((len(REGIONS), k), dtype=bool)
    for r, j in enumerate(REGION_JOINTS):
        idx = np.flatnonzero(dom == j)
        pick = idx[farthest_points(v[idx], k)] if len(idx) else idx
        pts[r, :len(pick)] = v[pick]
        pw[r, :len(pick)] = w[pick]
        valid[r, :len(pick)] = True
    hulls = []
    for name in body.BODY_PARTS:
        # the samples are drawn, in the mesh's order, from the part's vertices within
        # ``_ON_HULL`` of its full hull's surface, not from the hull's own vertices: which
        # vertices of a flat side are hull vertices changes with float noise (the same mesh in
        # centimetres), which vertices lie on the side does not
        j = skeleton.JOINT_INDEX[name]
        part = v[dom == j]
        full = body.part_mesh(part, j)
        if full is None:
            continue
        on_hull = part[body.max_plane_distance(part, full) >= -_ON_HULL]
        coarse = body.part_mesh(on_hull[farthest_points(on_hull, HULL_POINTS)], j)
        if coarse is not None:
            hulls.append(coarse)
    faces = max([len(h.normals) for h in hulls], default=1)
    normals = np.zeros((len(hulls), faces, 3))
    plane = np.full((len(hulls), faces), _PAD_OFFSET)
    for p, h in enumerate(hulls):
        normals[p, :len(h.normals)] = h.normals
        plane[p, :len(h.offsets)] = h.offsets
    return ContactGeometry(offsets, float(skeleton.height(offsets)), kinematics.rest_positions(offsets),
                           pts, pw, valid, np.asarray([h.joint for h in hulls], dtype=np.int64), normals, plane,
                           hulls)


def region_distances(geo: ContactGeometry, rotations, regions=None) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance (metres, negative inside) of each region's nearest sample point to the
    body and the body's outward normal there (world frame), for local ``rotations`` (..., 22, 4)
    on ``geo``'s skeleton with the root at the origin: ((..., R), (..., R, 3)). A region without
    samples, or a character without body parts, gives +inf and a zero normal. ``regions``: only
    the first that many of :data:`REGIONS`, or only those indices of it, in that order (the same
    values, less work: the body parts are torso and head, so a region's distance depends on its
    own limb's pose only)."""
    if regions is not None:
        pick = list(range(min(int(regions), len(geo.points)))) if isinstance(regions, (int, np.integer)) \
            else [int(r) for r in regions]
        if pick != list(range(len(geo.points))):
            geo = replace(geo, points=geo.points[pick], point_weights=geo.point_weights[pick],
                          point_valid=geo.point_valid[pick])
    q = np.asarray(rotations, dtype=np.float64)
    lead = q.shape[:-2]
    r_count, k = geo.points.shape[:2]
    if geo.num_parts == 0 or not geo.point_valid.any():
        return np.full(lead + (r_count,), np.inf), np.zeros(lead + (r_count, 3))
    flat = int(np.prod(lead, dtype=np.int64))
    q = q.reshape(flat, skeleton.NUM_JOINTS, 4)
    dist = np.empty((flat, r_count))
    normal = np.empty((flat, r_count, 3))
    for start in range(0, flat, _CHUNK_POSES):
        sl = slice(start, start + _CHUNK_POSES)
        dist[sl], normal[sl] = _region_distances(geo, q[sl])
    return dist.reshape(lead + (r_count,)), normal.reshape(lead + (r_count, 3))


def _posed_point_distances(geo: ContactGeometry, q: np.ndarray):
    """For (L, 22, 4) poses: the joints' world rotation matrices (L, 22, 3, 3) and positions
    (L, 22, 3), the posed sample points (L, N, 3), each point's signed distance to the body
    (L, N; +inf for invalid samples) and its nearest part (L, N) int."""
    flat = len(q)
    r_count, k = geo.points.shape[:2]
    world, pos = kinematics.forward_kinematics(q, geo.offsets, root_position=np.zeros((flat, 3)))
    rot = Q.to_matrix(world)                                                    # (L, 22, 3, 3)
    trans = pos - (rot @ geo.tpose_positions[..., None])[..., 0]               # (L, 22, 3)
    wts = geo.point_weights.reshape(r_count * k, -1)                           # (N, 22)
    affine = np.concatenate([rot.reshape(flat, -1, 9), trans], axis=-1)        # (L, 22, 12)
    blended = wts @ affine                                                     # (L, N, 12)
    pts = geo.points.reshape(-1, 3)
    x = (blended[..., :9].reshape(flat, -1, 3, 3) @ pts[..., None])[..., 0] + blended[..., 9:]   # (L, N, 3)
    # per part: the points in the part's T-pose frame, x_T = R_jᵀ (x − P_j) + P^T_j (row vectors:
    # (x − P_j) R_j), and the largest plane distance over its faces; the body = the nearest part
    d = np.full((flat, r_count * k), np.inf)
    part = np.zeros((flat, r_count * k), dtype=np.int64)
    planes = geo.face_planes
    for p, j in enumerate(geo.part_joints):
        xt = ((x - pos[:, j, None, :]) @ rot[:, j] + geo.tpose_positions[j]).reshape(-1, 3)
        xh = np.empty((4, len(xt)), dtype=np.float32)  # homogeneous columns, float32: one product per part
        xh[:3] = xt.T
        xh[3] = 1.0
        # (F, 4) @ (4, N), then the maximum over the faces' rows: vectorised along N (twice as fast
        # as the largest entry of each point's row, and the same numbers)
        sp = (planes[p] @ xh).max(axis=0).reshape(flat, -1).astype(np.float64)
        closer = sp < d
        d = np.where(closer, sp, d)
        part = np.where(closer, p, part)
    d = np.where(geo.point_valid.reshape(-1), d, np.inf)
    return rot, pos, x, d, part


def _region_distances(geo: ContactGeometry, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`region_distances` of (L, 22, 4) poses: (L, R), (L, R, 3)."""
    flat = len(q)
    r_count, k = geo.points.shape[:2]
    rot, pos, x, d, part = _posed_point_distances(geo, q)
    d = d.reshape(flat, r_count, k)
    near = d.argmin(axis=-1)                                                   # (L, R)
    dist = np.take_along_axis(d, near[..., None], axis=-1)[..., 0]
    # the outward normal at each region's nearest point: its nearest part's most distant face plane
    li = np.arange(flat)[:, None]
    n_idx = np.arange(r_count) * k + near                                      # (L, R) point index
    p_star = part[li, n_idx]                                                   # (L, R)
    j_star = geo.part_joints[p_star]
    r_part = rot[li, j_star]                                                   # (L, R, 3, 3)
    xt = ((x[li, n_idx] - pos[li, j_star])[..., None, :] @ r_part)[..., 0, :] + geo.tpose_positions[j_star]
    s = np.einsum("lra,lrfa->lrf", xt, geo.normals[p_star]) + geo.plane_offsets[p_star]
    n_local = np.take_along_axis(geo.normals[p_star], s.argmax(axis=-1)[..., None, None], axis=-2)[..., 0, :]
    normal = (r_part @ n_local[..., None])[..., 0]
    normal = np.where(np.isfinite(dist)[..., None], normal, 0.0)
    return dist, normal


def point_distances(geo: ContactGeometry, rotations) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every sample point's signed distance to the body (metres, negative inside), its posed
    position and the index of its nearest body part (into :attr:`ContactGeometry.part_joints`),
    for local ``rotations`` (L, 22, 4) with the root at the origin: ((L, R, K), (L, R, K, 3),
    (L, R, K) int); invalid samples are +inf. :func:`region_distances` keeps the nearest point of
    each region only; the push-out (:mod:`.push_out`) needs them all."""
    q = np.asarray(rotations, dtype=np.float64).reshape(-1, skeleton.NUM_JOINTS, 4)
    flat = len(q)
    r_count, k = geo.points.shape[:2]
    if geo.num_parts == 0:
        return (np.full((flat, r_count, k), np.inf), np.zeros((flat, r_count, k, 3)),
                np.zeros((flat, r_count, k), dtype=np.int64))
    _rot, _pos, x, d, part = _posed_point_distances(geo, q)
    return d.reshape(flat, r_count, k), x.reshape(flat, r_count, k, 3), part.reshape(flat, r_count, k)


def _scaled(dist: np.ndarray, height: float) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return np.clip(np.nan_to_num(dist / height * DISTANCE_SCALE, posinf=1.0, neginf=-1.0), -1.0, 1.0)


def assemble(target_dist, target_normal, target_height: float, source_dist=None, source_height: float = 1.0) -> np.ndarray:
    """The feature vector (..., :data:`NUM_FEATURES`) from region distances and normals (see the
    module docstring); ``source_dist`` (..., R) or None (unknown source body)."""
    td = _scaled(np.asarray(target_dist, dtype=np.float64), target_height)
    tn = np.asarray(target_normal, dtype=np.float64)
    lead = td.shape[:-1]
    if source_dist is None:
        sd = np.zeros(lead + (SOURCE_REGIONS,))
        flag = np.zeros(lead + (1,))
    else:
        sd = _scaled(np.asarray(source_dist, dtype=np.float64)[..., :SOURCE_REGIONS], source_height)
        flag = np.ones(lead + (1,))
    return np.concatenate([td, tn.reshape(lead + (-1,)), sd, flag], axis=-1)


def features(target: ContactGeometry, q_target, source: ContactGeometry | None = None, q_source=None) -> np.ndarray:
    """Contact features (..., :data:`NUM_FEATURES`) of target rotations ``q_target`` (..., 22, 4)
    and, when the source's geometry is known, of the source's own rotations ``q_source``
    (same shape) on it."""
    td, tn = region_distances(target, q_target)
    sd = None
    if source is not None and q_source is not None:
        sd = region_distances(source, q_source, SOURCE_REGIONS)[0]
    return assemble(td, tn, target.height, sd, source.height if source is not None else 1.0)


def absent(lead: tuple[int, ...]) -> np.ndarray:
    """Features of a target without body geometry: every region far (+1), no normals, unknown
    source."""
    out = np.zeros(tuple(lead) + (NUM_FEATURES,))
    out[..., :len(REGIONS)] = 1.0
    return out
