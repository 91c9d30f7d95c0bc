"""Per-character body geometry: dominant joints, vertex sets, shape descriptor φ and the body
distance fields of the shape-aware losses (reference §1, §3, §4).

Frame and units: the canonical frame (Y-up, front +Z, left +X), metres, T-pose.

Body distance fields (reference §4, this project's design)
---------------------------------------------------------
The torso is close to rigid per spine joint, so the fields are built once per character, in the
T-pose, one pair per body part (:data:`BODY_PARTS`: Hips, Spine, Spine1, Spine2, Head):

- the *part mesh* is the convex hull of the T-pose vertices whose dominant joint is the part's
  joint (:class:`PartMesh`);
- ``inside`` (repulsive) holds, on a regular grid, the distance to the part surface for points
  inside the hull and 0 outside;
- ``outside`` (attractive) holds the distance to the part surface for points outside the hull and
  0 inside. Distances are exact up to ``outside_cap = truncation + one voxel diagonal`` and
  clamped to ``outside_cap`` beyond it, so that trilinear interpolation is accurate for every
  point closer than ``truncation``. The *sampled* attractive term is zeroed beyond ``truncation``
  (far points exert no pull; reference §3 "truncated to zero beyond about 20 cm"); that step is
  done by the sampler (:class:`r2et_blender.r2et.torch_ops.FieldSampler`), not stored in the grid.

Each grid lives in its joint's T-pose frame. That frame is world-aligned and translated by the
joint's T-pose position, so grid origins and hull vertices are stored in canonical T-pose
*world* coordinates; a posed point ``x`` is brought into the frame by
``x_T = R_j⁻¹ (x − P_j) + P^T_j`` (``R_j``, ``P_j``: the joint's posed world rotation relative to
the T-pose and position; ``P^T_j``: its T-pose position).

Grid layout: ``grid[p, i, j, k]`` is the value at ``origin[p] + (i, j, k) * voxel[p]`` (x, y, z
order), ``i, j, k`` in ``0 .. resolution - 1``; the first and last nodes lie exactly on the box
faces (this is ``align_corners=True`` in torch's ``grid_sample``). The inside grid's box is the
part's bounding box plus one voxel; the outside grid's box is the bounding box plus
``truncation`` plus one voxel, so every point within ``truncation`` of the part is in it. The two
boxes differ, so the repulsive field gets the finer voxels.

This module is numpy-only (no torch, no bpy, no scipy: Blender ships none of them). The hulls are the
project's own quickhull (:mod:`.convex_hull`); :func:`outside_distance` uses scipy's k-d tree as an
optional accelerator when it is installed (training tools) and a numpy search otherwise.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import skeleton
from .convex_hull import HullError, convex_hull

__all__ = [
    "BODY_PARTS",
    "BODY_PART_JOINTS",
    "PartMesh",
    "BodyFields",
    "dominant_joint",
    "vertex_sets",
    "shape_descriptor",
    "part_mesh",
    "max_plane_distance",
    "part_meshes",
    "exact_inside_distance",
    "exact_outside_distance",
    "outside_distance",
    "build_body_fields",
    "save",
    "load",
]

BODY_PARTS: tuple[str, ...] = ("Hips", "Spine", "Spine1", "Spine2", "Head")
"""The body parts that get distance fields (torso joints and head)."""
BODY_PART_JOINTS: tuple[int, ...] = tuple(skeleton.JOINT_INDEX[n] for n in BODY_PARTS)
"""Their joint indices: (0, 1, 2, 3, 5)."""

FORMAT_VERSION = 1
_CHUNK_ELEMENTS = 1 << 20  # pairs (point, facet) per chunk in the brute-force loops


# ----------------------------------------------------------------------------- vertex sets, φ


def dominant_joint(weights) -> np.ndarray:
    """(V,) int: index of each vertex's largest 22-joint weight; -1 where a row has no positive
    weight. ``weights``: (V, 22)."""
    w = np.asarray(weights)
    if w.ndim != 2 or w.shape[1] != skeleton.NUM_JOINTS:
        raise ValueError(f"weights must have shape (V, {skeleton.NUM_JOINTS}), got {w.shape}")
    dom = np.argmax(w, axis=1).astype(np.int64)
    if len(w):
        dom[w.max(axis=1) <= 0] = -1
    return dom


def vertex_sets(weights) -> dict[str, np.ndarray]:
    """Vertex index arrays (sorted, int64) of each :data:`skeleton.VERTEX_SETS` set, by dominant
    joint. ``weights``: (V, 22)."""
    dom = dominant_joint(weights)
    return {name: np.flatnonzero(np.isin(dom, joints)) for name, joints in skeleton.VERTEX_SETS.items()}


def shape_descriptor(vertices, weights) -> np.ndarray:
    """Shape input φ (22, 3) (reference §1).

    For each joint, the extent (dx, dy, dz) of the axis-aligned bounding box of the T-pose
    vertices whose dominant weight is that joint, divided per axis by the extent of the whole
    mesh; zeros for a joint without vertices (and on an axis where the whole mesh is flat).
    """
    v = np.asarray(vertices, dtype=np.float64)
    dom = dominant_joint(weights)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) != len(dom):
        raise ValueError(f"vertices must have shape ({len(dom)}, 3), got {v.shape}")
    phi = np.zeros((skeleton.NUM_JOINTS, 3))
    if len(v) == 0:
        return phi
    total = v.max(axis=0) - v.min(axis=0)
    scale = np.divide(1.0, total, out=np.zeros(3), where=total > 0)
    for j in range(skeleton.NUM_JOINTS):
        sel = v[dom == j]
        if len(sel):
            phi[j] = (sel.max(axis=0) - sel.min(axis=0)) * scale
    return phi


# ----------------------------------------------------------------------------- part meshes


@dataclass
class PartMesh:
    """A closed convex part mesh in the T-pose frame (canonical world coordinates, metres)."""

    joint: int
    vertices: np.ndarray
    """(H, 3) float64 hull vertices."""
    faces: np.ndarray
    """(T, 3) int64 triangles into ``vertices``, counter-clockwise seen from outside."""
    normals: np.ndarray
    """(T, 3) float64 outward unit normals of the triangles."""
    offsets: np.ndarray
    """(T,) float64; a point x is inside iff ``normals @ x + offsets <= 0`` for every triangle."""

    @property
    def name(self) -> str:
        return skeleton.JOINTS[self.joint]

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.vertices.min(axis=0), self.vertices.max(axis=0)

    def triangles(self) -> np.ndarray:
        """(T, 3, 3) triangle corner coordinates."""
        return self.vertices[self.faces]


def part_mesh(points, joint: int = -1) -> PartMesh | None:
    """Convex hull of ``points`` (n, 3) as a :class:`PartMesh`; None for fewer than 4 points or a
    flat (zero-volume, at most 1e-12 m³) point set.

    The hull is the project's own numpy quickhull (:func:`.convex_hull.convex_hull`: Blender
    ships no scipy), which gives the same vertices and planes as scipy's Qhull; each triangle's
    plane (unit outward normal and offset) is exactly what the inside distance needs.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) < 4:
        return None
    try:
        hull = convex_hull(pts)
    except HullError:
        return None  # flat or otherwise degenerate
    if not hull.volume > 1e-12:
        return None
    used = np.sort(hull.vertices)   # in the input's order, whatever order the hull found them in
    remap = np.full(len(pts), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return PartMesh(int(joint), pts[used], remap[hull.faces], np.ascontiguousarray(hull.normals),
                    np.ascontiguousarray(hull.offsets))


def part_meshes(vertices, weights, parts: tuple[str, ...] = BODY_PARTS) -> list[PartMesh]:
    """The part meshes of :data:`BODY_PARTS` (hulls of the T-pose vertices dominantly weighted to
    each part's joint); parts with fewer than 4 vertices, or flat ones, are skipped."""
    v = np.asarray(vertices, dtype=np.float64)
    dom = dominant_joint(weights)
    out = []
    for name in parts:
        j = skeleton.JOINT_INDEX[name]
        mesh = part_mesh(v[dom == j], j)
        if mesh is not None:
            out.append(mesh)
    return out


# ----------------------------------------------------------------------------- exact distances


def _max_plane(points: np.ndarray, normals: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(N,) max over facets of the signed plane distance ``n·x + d`` (≤ 0 inside a convex hull)."""
    n = len(points)
    out = np.empty(n)
    if n == 0:
        return out
    # Homogeneous coordinates make each chunk one matrix product; chunks stay cache-sized.
    planes = np.concatenate([normals.T, offsets[None]], axis=0)
    step = max(1, (1 << 18) // max(1, len(normals)))
    xh = np.empty((min(step, n), 4))
    xh[:, 3] = 1.0
    for s in range(0, n, step):
        m = min(step, n - s)
        xh[:m, :3] = points[s:s + m]
        out[s:s + m] = (xh[:m] @ planes).max(axis=1)
    return out


def max_plane_distance(points, part: PartMesh) -> np.ndarray:
    """(N,) the largest signed plane distance of ``points`` (N, 3) over ``part``'s facets: minus
    the distance to the surface inside, a lower bound of the distance outside."""
    return _max_plane(np.asarray(points, dtype=np.float64).reshape(-1, 3), part.normals, part.offsets)


def exact_inside_distance(points, part: PartMesh) -> np.ndarray:
    """(N,) distance from ``points`` (N, 3) to the surface of the convex ``part`` for points
    inside it, 0 outside.

    Exact: inside a convex polytope the nearest boundary point lies on the facet plane nearest to
    the point (its foot is in the polytope), so the distance is the minimum over the facet planes.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return np.maximum(0.0, -_max_plane(pts, part.normals, part.offsets))


def _closest_on_triangles(p, a, ab, ac, e_len2):
    """Closest points on triangles (a, a+ab, a+ac) to points p; all (M, 3) (pairs), ``e_len2``
    (M, 3) squared lengths of the edges ab, bc, ca. Exact: the plane projection where it falls in
    the triangle, else the nearest of the three edge segments (which include the corners)."""
    ap = p - a
    d00 = np.einsum("ij,ij->i", ab, ab)
    d01 = np.einsum("ij,ij->i", ab, ac)
    d11 = np.einsum("ij,ij->i", ac, ac)
    d20 = np.einsum("ij,ij->i", ap, ab)
    d21 = np.einsum("ij,ij->i", ap, ac)
    den = d00 * d11 - d01 * d01
    ok = den > 1e-14 * d00 * d11
    inv = np.divide(1.0, den, out=np.zeros_like(den), where=ok)
    v = (d11 * d20 - d01 * d21) * inv
    w = (d00 * d21 - d01 * d20) * inv
    inside = ok & (v >= 0) & (w >= 0) & (v + w <= 1)
    best = a + v[:, None] * ab + w[:, None] * ac
    best_d2 = np.where(inside, np.einsum("ij,ij->i", p - best, p - best), np.inf)
    starts = (a, a + ab, a + ac)
    edges = (ab, ac - ab, -ac)
    for k in range(3):
        s, e = starts[k], edges[k]
        t = np.einsum("ij,ij->i", p - s, e)
        t = np.clip(np.divide(t, e_len2[:, k], out=np.zeros_like(t), where=e_len2[:, k] > 0), 0.0, 1.0)
        q = s + t[:, None] * e
        d2 = np.einsum("ij,ij->i", p - q, p - q)
        take = d2 < best_d2
        best = np.where(take[:, None], q, best)
        best_d2 = np.where(take, d2, best_d2)
    return best, best_d2


class _Triangles:
    """Per-triangle data for the point-triangle distance kernels."""

    def __init__(self, tri: np.ndarray):
        self.a = np.ascontiguousarray(tri[:, 0])
        self.ab = tri[:, 1] - tri[:, 0]
        self.ac = tri[:, 2] - tri[:, 0]
        bc = tri[:, 2] - tri[:, 1]
        self.e_len2 = np.stack(
            [np.einsum("ij,ij->i", e, e) for e in (self.ab, bc, self.ac)], axis=1
        )
        self.centres = tri.mean(axis=1)
        self.radius = np.sqrt(((tri - self.centres[:, None]) ** 2).sum(-1).max(axis=1))

    def __len__(self) -> int:
        return len(self.a)

    def closest(self, p: np.ndarray, idx: np.ndarray):
        """Closest points and squared distances for pairs (p[m], triangle idx[m])."""
        return _closest_on_triangles(p, self.a[idx], self.ab[idx], self.ac[idx], self.e_len2[idx])


def _brute_force_surface_distance(points: np.ndarray, tris: _Triangles) -> np.ndarray:
    """(N,) exact distance to the union of all triangles, chunked over (point, triangle) pairs."""
    n, t = len(points), len(tris)
    out = np.empty(n)
    step = max(1, _CHUNK_ELEMENTS // 8 // max(1, t))
    tri_idx = np.arange(t)
    for s in range(0, n, step):
        chunk = points[s:s + step]
        p = np.repeat(chunk, t, axis=0)
        idx = np.tile(tri_idx, len(chunk))
        _, d2 = tris.closest(p, idx)
        out[s:s + step] = np.sqrt(d2.reshape(len(chunk), t).min(axis=1))
    return out


def exact_outside_distance(points, part: PartMesh) -> np.ndarray:
    """(N,) distance from ``points`` (N, 3) to the convex ``part`` for points outside it, 0 inside.

    Reference implementation: exact point-to-triangle distance, minimum over every hull triangle
    (vectorised and chunked, no loop over points). See :func:`outside_distance` for the fast one.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(len(pts))
    outside = _max_plane(pts, part.normals, part.offsets) > 0
    if np.any(outside):
        out[outside] = _brute_force_surface_distance(pts[outside], _Triangles(part.triangles()))
    return out


def _subdivide(tri: np.ndarray, max_radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Split triangles (T, 3, 3) into four (edge midpoints) until each triangle's bounding radius
    about its centroid is at most ``max_radius``. The union of the triangles is unchanged, so
    distances to it are too. Returns the triangles and the index of the input triangle each came
    from."""
    origin = np.arange(len(tri))
    done, done_origin = [], []
    for _ in range(32):
        c = tri.mean(axis=1)
        r = np.sqrt(((tri - c[:, None]) ** 2).sum(-1).max(axis=1))
        big = r > max_radius
        done.append(tri[~big])
        done_origin.append(origin[~big])
        tri, origin = tri[big], origin[big]
        if not len(tri):
            break
        a, b, cc = tri[:, 0], tri[:, 1], tri[:, 2]
        mab, mbc, mca = (a + b) / 2, (b + cc) / 2, (cc + a) / 2
        tri = np.concatenate([
            np.stack([a, mab, mca], 1), np.stack([mab, b, mbc], 1),
            np.stack([mca, mbc, cc], 1), np.stack([mab, mbc, mca], 1),
        ])
        origin = np.tile(origin, 4)
    done.append(tri)
    done_origin.append(origin)
    return np.concatenate(done), np.concatenate(done_origin)


def _vertex_neighbours(faces: np.ndarray, num_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Hull vertex graph along the triangle edges in CSR form: (indptr (H + 1,), neighbours)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.unique(np.concatenate([e, e[:, ::-1]]), axis=0)  # sorted by the first column
    deg = np.bincount(e[:, 0], minlength=num_vertices)
    return np.concatenate([[0], np.cumsum(deg)]), np.ascontiguousarray(e[:, 1])


def _support(u: np.ndarray, start: np.ndarray, verts: np.ndarray, graph) -> np.ndarray:
    """(n,) support function max_v u·v of the hull for directions u (n, 3), by hill climbing on
    the hull's vertex graph (CSR ``graph``) from the vertices ``start`` (n,), all points at once.
    Exact: a vertex of a convex polytope whose edge neighbours do not increase a linear function
    maximises it over the whole polytope (the polytope near the vertex is the cone spanned by
    those edges)."""
    indptr, nbrs = graph
    cur = start.copy()
    val = np.einsum("ij,ij->i", u, verts[cur])
    active = np.arange(len(u))
    tol = 1e-13 * max(1.0, float(np.abs(verts).max(initial=0.0)))
    while len(active):
        ca = cur[active]
        cnt = indptr[ca + 1] - indptr[ca]  # every hull vertex has at least 3 neighbours
        seg = np.cumsum(cnt) - cnt
        flat = np.repeat(indptr[ca] - seg, cnt) + np.arange(int(cnt.sum()))
        nb = nbrs[flat]
        d = np.einsum("ij,ij->i", verts[nb], np.repeat(u[active], cnt, axis=0))
        best = np.maximum.reduceat(d, seg)
        move = best > val[active] + tol
        # the first neighbour attaining the maximum in each moving segment
        hit = np.flatnonzero(d == np.repeat(np.where(move, best, np.inf), cnt))
        owner = np.searchsorted(seg, hit, side="right") - 1
        owner, first = np.unique(owner, return_index=True)
        moved = active[owner]
        cur[moved] = nb[hit[first]]
        val[moved] = best[owner]
        active = moved
    return val


def _nearest_numpy(centres: np.ndarray, x: np.ndarray, k: int) -> np.ndarray:
    """(m, k) indices of the ``k`` nearest ``centres`` (C, 3) to each point ``x`` (m, 3), in no
    particular order: squared distances by one matrix product per chunk, then a partial sort."""
    c2 = np.einsum("ij,ij->i", centres, centres)
    out = np.empty((len(x), k), dtype=np.int64)
    step = max(1, _CHUNK_ELEMENTS // max(1, len(centres)))
    for s in range(0, len(x), step):
        xs = x[s:s + step]
        d2 = c2[None, :] - 2.0 * (xs @ centres.T)  # + |x|² is the same for every centre
        out[s:s + step] = np.argpartition(d2, k - 1, axis=1)[:, :k]
    return out


def _nearest_finder(centres: np.ndarray):
    """``nearest(x, k) -> (m, k)`` candidate indices: scipy's k-d tree when installed (faster on
    large grids), else :func:`_nearest_numpy`."""
    try:
        from scipy.spatial import cKDTree
    except ImportError:
        return lambda x, k: _nearest_numpy(centres, x, k)
    tree = cKDTree(centres)
    return lambda x, k: tree.query(x, k=k)[1].reshape(len(x), k)


def outside_distance(points, part: PartMesh, cap: float = np.inf, max_radius: float | None = None,
                     tol: float = 1e-9) -> np.ndarray:
    """Fast exact distance from ``points`` (N, 3) to the convex ``part`` (0 inside), with results
    beyond ``cap`` clamped to ``cap``.

    Candidates are the K nearest triangles by centroid (a k-d tree over the hull triangles,
    subdivided so that none is larger than ``max_radius``); the best candidate's distance U and
    closest point c are then certified by convexity: with u = (x − c) / U, the support plane
    gives the lower bound L = u·x − max_v u·v ≤ distance ≤ U, and L = U exactly when c is the
    nearest point of the hull (u is then in c's normal cone). Points not certified
    (L < U − tol) are retried with 4× more candidates, ending in brute force over all triangles,
    so the result is always exact (to ``tol``). No loop over points. The candidates come from
    scipy's ``cKDTree`` when scipy is installed, else from :func:`_nearest_numpy`; the result is
    the same either way (certified), only the time differs.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = len(pts)
    out = np.zeros(n)
    if n == 0:
        return out
    lo, hi = part.bounds
    box_d = np.linalg.norm(np.maximum(np.maximum(lo - pts, pts - hi), 0.0), axis=1)
    todo = np.flatnonzero(box_d < cap)  # the box distance is a lower bound
    out[box_d >= cap] = cap
    near_box = todo[box_d[todo] <= 0.0]
    if len(near_box):  # only points in the bounding box can be inside
        inside = _max_plane(pts[near_box], part.normals, part.offsets) <= 0
        todo = np.setdiff1d(todo, near_box[inside], assume_unique=True)
    if len(todo) == 0:
        return out
    if max_radius is None:
        max_radius = 0.1 * float(np.max(hi - lo))
    tri, tri_face = _subdivide(part.triangles(), max_radius)
    tris = _Triangles(tri)
    nearest = _nearest_finder(tris.centres)
    graph = _vertex_neighbours(part.faces, len(part.vertices))
    k = 8
    while len(todo):
        x = pts[todo]
        if k >= len(tris):
            out[todo] = np.minimum(_brute_force_surface_distance(x, tris), cap)
            break
        idx = nearest(x, k)
        c, d2 = tris.closest(np.repeat(x, k, axis=0), idx.reshape(-1))
        d2 = d2.reshape(-1, k)
        rows = np.arange(len(x))
        arg = np.argmin(d2, axis=1)
        best = np.sqrt(d2[rows, arg])
        c = c.reshape(-1, k, 3)[rows, arg]
        u = (x - c) / np.maximum(best, 1e-300)[:, None]
        start = part.faces[tri_face[idx[rows, arg]], 0]
        lower = np.einsum("ij,ij->i", u, x) - _support(u, start, part.vertices, graph)
        ok = (lower >= best - tol) | (best <= tol) | (lower >= cap)
        out[todo[ok]] = np.minimum(best[ok], cap)
        todo = todo[~ok]
        k *= 4
    return out


def _inside_grid(origin: np.ndarray, voxel: np.ndarray, res: int, mesh: PartMesh,
                 block: int = 4) -> np.ndarray:
    """(R, R, R) exact inside distances at the grid nodes (:func:`exact_inside_distance`).

    Nodes are grouped in blocks of ``block``³; the max plane distance S is 1-Lipschitz, so a
    block whose centre has S greater than the block's half-diagonal lies wholly outside the hull
    (value 0) and is skipped."""
    nb = -(-res // block)
    starts = np.arange(nb) * block
    stops = np.minimum(starts + block, res) - 1
    centre_idx, half_idx = (starts + stops) / 2, (stops - starts) / 2
    axes = [origin[a] + voxel[a] * centre_idx for a in range(3)]
    cg = np.stack([c.reshape(-1) for c in np.meshgrid(*axes, indexing="ij")], axis=1)
    hg = np.stack([c.reshape(-1) for c in np.meshgrid(*[voxel[a] * half_idx for a in range(3)],
                                                         indexing="ij")], axis=1)
    maybe = (_max_plane(cg, mesh.normals, mesh.offsets) <= np.linalg.norm(hg, axis=1)).reshape(nb, nb, nb)
    b = np.arange(res) // block
    node_mask = maybe[b[:, None, None], b[None, :, None], b[None, None, :]].reshape(-1)
    out = np.zeros(res ** 3)
    nodes = _grid_nodes(origin, voxel, res)[node_mask]
    out[node_mask] = np.maximum(0.0, -_max_plane(nodes, mesh.normals, mesh.offsets))
    return out.reshape(res, res, res)


# ----------------------------------------------------------------------------- fields


@dataclass
class BodyFields:
    """Repulsive (inside) and attractive (outside) distance grids of a character's body parts.

    P parts share one ``resolution`` R. Coordinates: canonical T-pose world frame, metres (see the
    module docstring for the grid layout and the posed → T-pose transform).
    """

    joints: np.ndarray
    """(P,) int64 joint index of each part."""
    tpose_positions: np.ndarray
    """(P, 3) T-pose position P^T_j of each part's joint."""
    resolution: int
    truncation: float
    """Attractive term is zero for points farther than this from every part (metres)."""
    inside: np.ndarray
    """(P, R, R, R) float32: distance to the part surface inside the hull, 0 outside."""
    inside_origin: np.ndarray
    """(P, 3) position of node (0, 0, 0) of the inside grid."""
    inside_voxel: np.ndarray
    """(P, 3) node spacing of the inside grid along x, y, z."""
    outside: np.ndarray
    """(P, R, R, R) float32: distance to the part outside the hull (clamped to ``outside_cap``),
    0 inside."""
    outside_origin: np.ndarray
    outside_voxel: np.ndarray
    outside_cap: np.ndarray
    """(P,) clamp value of the outside grid: truncation + one voxel diagonal."""
    meshes: list[PartMesh] = field(default_factory=list)
    """The part meshes (convex hulls), one per part."""

    @property
    def num_parts(self) -> int:
        return int(len(self.joints))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(skeleton.JOINTS[j] for j in self.joints)

    def box(self, kind: str = "inside") -> tuple[np.ndarray, np.ndarray]:
        """(P, 3) lower and upper corners of the ``"inside"`` or ``"outside"`` grids' boxes."""
        origin, voxel = (self.inside_origin, self.inside_voxel) if kind == "inside" else (
            self.outside_origin, self.outside_voxel)
        return origin, origin + voxel * (self.resolution - 1)

    def select(self, parts) -> "BodyFields":
        """The fields of a subset of parts, given by joint names or joint indices."""
        keep = []
        for p in parts:
            j = skeleton.JOINT_INDEX[p] if isinstance(p, str) else int(p)
            hits = np.flatnonzero(self.joints == j)
            if not len(hits):
                raise KeyError(f"no field for joint {p!r}")
            keep.append(int(hits[0]))
        k = np.asarray(keep, dtype=np.int64)
        return BodyFields(
            self.joints[k], self.tpose_positions[k], self.resolution, self.truncation,
            self.inside[k], self.inside_origin[k], self.inside_voxel[k],
            self.outside[k], self.outside_origin[k], self.outside_voxel[k], self.outside_cap[k],
            [self.meshes[i] for i in keep] if self.meshes else [],
        )

    def save(self) -> dict[str, np.ndarray]:
        """Same as the module's :func:`save`."""
        return save(self)

    @classmethod
    def load(cls, arrays) -> "BodyFields":
        """Same as the module's :func:`load`."""
        return load(arrays)


def _grid_nodes(origin: np.ndarray, voxel: np.ndarray, res: int) -> np.ndarray:
    """(R³, 3) node coordinates in C order of (i, j, k)."""
    axes = [origin[a] + voxel[a] * np.arange(res) for a in range(3)]
    g = np.meshgrid(*axes, indexing="ij")
    return np.stack([c.reshape(-1) for c in g], axis=1)


def _character_arrays(character_like, faces, weights, tpose_positions):
    if hasattr(character_like, "vertices") and hasattr(character_like, "weights"):
        c = character_like
        vertices, weights = c.vertices, c.weights
        faces = getattr(c, "faces", faces)
        tp = getattr(c, "tpose_positions", None)
        if tp is None and getattr(c, "rig", None) is not None:
            tp = c.rig.tpose_positions
        if tp is None:
            from .kinematics import rest_positions
            tp = rest_positions(c.offsets)
        tpose_positions = tp if tpose_positions is None else tpose_positions
    else:
        vertices = character_like
    if weights is None or tpose_positions is None:
        raise ValueError("build_body_fields needs vertices, weights and tpose_positions")
    return (np.asarray(vertices, dtype=np.float64), faces, np.asarray(weights),
            np.asarray(tpose_positions, dtype=np.float64))


def build_body_fields(character_like, faces=None, weights=None, tpose_positions=None, *,
                      resolution: int = 32, truncation: float = 0.2,
                      parts: tuple[str, ...] = BODY_PARTS) -> BodyFields:
    """Build the body distance fields of a character (once, in the T-pose).

    Args:
        character_like: (V, 3) T-pose vertices, or an object with ``vertices``, ``weights`` and
            ``tpose_positions`` (or ``rig.tpose_positions`` or ``offsets``), e.g. a
            :class:`~r2et_blender.core.types.Character`; then the other arrays may be omitted.
        faces: (F, 3) triangles; accepted for symmetry with the character data but unused: the
            part meshes are convex hulls of vertex sets.
        weights: (V, 22) skinning weights on the canonical joints.
        tpose_positions: (22, 3) T-pose joint positions.
        resolution: grid nodes per axis (R); at least 8.
        truncation: attractive-field truncation distance (metres).
        parts: body part joint names (default :data:`BODY_PARTS`).
    """
    vertices, faces, weights, tpose = _character_arrays(character_like, faces, weights, tpose_positions)
    res = int(resolution)
    if res < 8:
        raise ValueError(f"resolution must be at least 8, got {resolution}")
    if not truncation > 0:
        raise ValueError(f"truncation must be positive, got {truncation}")
    if tpose.shape != (skeleton.NUM_JOINTS, 3):
        raise ValueError(f"tpose_positions must have shape (22, 3), got {tpose.shape}")
    meshes = part_meshes(vertices, weights, parts)
    p_count = len(meshes)
    inside = np.zeros((p_count, res, res, res), dtype=np.float32)
    outside = np.zeros((p_count, res, res, res), dtype=np.float32)
    in_origin, in_voxel = np.zeros((p_count, 3)), np.zeros((p_count, 3))
    out_origin, out_voxel = np.zeros((p_count, 3)), np.zeros((p_count, 3))
    caps = np.zeros(p_count)
    for p, mesh in enumerate(meshes):
        lo, hi = mesh.bounds
        ext = hi - lo
        # Box = bounds + margin m with m = one voxel (inside) or truncation + one voxel (outside):
        # voxel v = (ext + 2 m) / (R - 1), m = t + v  =>  v = (ext + 2 t) / (R - 3).
        v_in = ext / (res - 3)
        in_voxel[p], in_origin[p] = v_in, lo - v_in
        inside[p] = _inside_grid(in_origin[p], v_in, res, mesh)
        v_out = (ext + 2 * truncation) / (res - 3)
        out_voxel[p], out_origin[p] = v_out, lo - truncation - v_out
        caps[p] = truncation + float(np.linalg.norm(v_out))
        nodes = _grid_nodes(out_origin[p], v_out, res)
        outside[p] = outside_distance(nodes, mesh, cap=caps[p],
                                      max_radius=2 * float(v_out.min())).reshape(res, res, res)
    return BodyFields(
        joints=np.array([m.joint for m in meshes], dtype=np.int64),
        tpose_positions=tpose[[m.joint for m in meshes]].reshape(p_count, 3),
        resolution=res, truncation=float(truncation),
        inside=inside, inside_origin=in_origin, inside_voxel=in_voxel,
        outside=outside, outside_origin=out_origin, outside_voxel=out_voxel, outside_cap=caps,
        meshes=meshes,
    )


# ----------------------------------------------------------------------------- save / load


def save(fields: BodyFields) -> dict[str, np.ndarray]:
    """The fields as a flat dict of arrays (``np.savez(path, **save(fields))``); hull meshes are
    concatenated with per-part counts."""
    m = fields.meshes
    return {
        "format_version": np.array(FORMAT_VERSION),
        "joints": fields.joints.astype(np.int64),
        "tpose_positions": fields.tpose_positions,
        "resolution": np.array(fields.resolution),
        "truncation": np.array(fields.truncation),
        "inside": fields.inside.astype(np.float32),
        "inside_origin": fields.inside_origin,
        "inside_voxel": fields.inside_voxel,
        "outside": fields.outside.astype(np.float32),
        "outside_origin": fields.outside_origin,
        "outside_voxel": fields.outside_voxel,
        "outside_cap": fields.outside_cap,
        "hull_vertex_counts": np.array([len(x.vertices) for x in m], dtype=np.int64),
        "hull_face_counts": np.array([len(x.faces) for x in m], dtype=np.int64),
        "hull_vertices": np.concatenate([x.vertices for x in m]) if m else np.zeros((0, 3)),
        "hull_faces": np.concatenate([x.faces for x in m]) if m else np.zeros((0, 3), np.int64),
        "hull_normals": np.concatenate([x.normals for x in m]) if m else np.zeros((0, 3)),
        "hull_offsets": np.concatenate([x.offsets for x in m]) if m else np.zeros(0),
    }


def load(arrays) -> BodyFields:
    """Inverse of :func:`save` (accepts a dict or an ``np.load`` result)."""
    a = {k: np.asarray(arrays[k]) for k in arrays.keys()}
    version = int(a.get("format_version", np.array(FORMAT_VERSION)))
    if version != FORMAT_VERSION:
        raise ValueError(f"unsupported body field format {version} (expected {FORMAT_VERSION})")
    joints = a["joints"].astype(np.int64)
    meshes = []
    vc, fc = a["hull_vertex_counts"], a["hull_face_counts"]
    vs, fs = np.concatenate([[0], np.cumsum(vc)]), np.concatenate([[0], np.cumsum(fc)])
    for p, j in enumerate(joints):
        meshes.append(PartMesh(
            int(j), a["hull_vertices"][vs[p]:vs[p + 1]].astype(np.float64),
            a["hull_faces"][fs[p]:fs[p + 1]].astype(np.int64),
            a["hull_normals"][fs[p]:fs[p + 1]].astype(np.float64),
            a["hull_offsets"][fs[p]:fs[p + 1]].astype(np.float64),
        ))
    return BodyFields(
        joints=joints, tpose_positions=a["tpose_positions"].astype(np.float64),
        resolution=int(a["resolution"]), truncation=float(a["truncation"]),
        inside=a["inside"].astype(np.float32), inside_origin=a["inside_origin"].astype(np.float64),
        inside_voxel=a["inside_voxel"].astype(np.float64),
        outside=a["outside"].astype(np.float32), outside_origin=a["outside_origin"].astype(np.float64),
        outside_voxel=a["outside_voxel"].astype(np.float64),
        outside_cap=a["outside_cap"].astype(np.float64), meshes=meshes,
    )
