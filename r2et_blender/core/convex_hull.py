"""Convex hulls of 3-D point sets in numpy (quickhull), for the body part meshes (:mod:`.body`).

Why own code rather than a library: Blender ships numpy but not scipy (whose ``ConvexHull`` wraps
Qhull), and the core must stay bpy-free, so neither ``bmesh.ops.convex_hull`` nor
``mathutils`` can be used here. The hulls are small (hundreds of points on a body part), so a
plain quickhull with numpy for the point work is fast enough (milliseconds to tens of them).

Result: the same hull as ``scipy.spatial.ConvexHull`` with its default options (Qhull, triangulated
output): the vertices are the point set's extreme points, as indices into the input in ascending
order (one index per repeated coordinate: its first occurrence); the faces triangulate the hull,
counter-clockwise seen from outside, each with its outward unit normal and offset. Where four or
more extreme points share a facet plane, the triangulation may differ from Qhull's, but the
planes are the same (a test compares the planes and vertices with scipy's where scipy is installed).

Method (robust against coplanar and collinear input, e.g. grids or flat mesh regions):

1. quickhull on the distinct points *joggled* by a tiny deterministic random offset (``1e-11`` of
   the bounding box diagonal; Qhull's option ``QJ`` does the same), so that no four points are
   coplanar and every step of the algorithm is well conditioned; a rare numerical failure is
   retried with a 10× larger joggle;
2. in the original coordinates, hull vertices that are not extreme (points in the middle of a
   facet or an edge, which the joggle may have pushed out) are recognised by the normals of their
   triangles spanning fewer than three directions, dropped, and the hull of the rest is computed
   again (same polytope, now every vertex extreme);
3. normals and offsets are computed from the original coordinates.

Units are those of the input (metres in this project); no frame is assumed.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Hull", "HullError", "convex_hull"]

_JOGGLE = 1e-11
"""Joggle half-width, relative to the bounding box diagonal."""
_EPS = 1e-14
"""Visibility tolerance of the quickhull steps, relative to the largest coordinate magnitude."""
_FLAT = 1e-18
"""A vertex is not extreme when the scatter matrix of its triangles' unit normals has
λ_min / λ_max below this (all normals within ~1e-9 rad of one plane)."""
_SEED = 0x5EED


class HullError(ValueError):
    """The points span no volume (fewer than 4 distinct points, or all on a plane or a line)."""


class _Degenerate(RuntimeError):
    """A quickhull step was numerically ill-conditioned (retried with a larger joggle)."""


@dataclass(frozen=True)
class Hull:
    """A closed convex triangle mesh over the input points."""

    vertices: np.ndarray
    """(H,) int64 indices of the extreme points into the input, ascending."""
    faces: np.ndarray
    """(T, 3) int64 triangles, indices into the input points, counter-clockwise from outside."""
    normals: np.ndarray
    """(T, 3) float64 outward unit normals."""
    offsets: np.ndarray
    """(T,) float64: ``normals @ x + offsets <= 0`` for every triangle iff x is in the hull."""
    volume: float


def convex_hull(points) -> Hull:
    """The convex hull of ``points`` (n, 3); raises :class:`HullError` when they span no volume."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if not np.isfinite(pts).all():
        raise ValueError("points must be finite")
    if len(pts) < 4:
        raise HullError(f"a hull needs at least 4 points, got {len(pts)}")
    _, first = np.unique(pts, axis=0, return_index=True)
    cand = np.sort(first)  # distinct points, first occurrences in input order
    lo, hi = pts[cand].min(axis=0), pts[cand].max(axis=0)
    diag = float(np.linalg.norm(hi - lo))
    if len(cand) < 4 or diag == 0.0:
        raise HullError("fewer than 4 distinct points")
    eps = _EPS * max(float(np.abs(pts[cand]).max()), diag)
    rng = np.random.default_rng(_SEED)
    for attempt in range(4):
        joggle = _JOGGLE * 10.0 ** attempt * diag
        try:
            faces = _extreme_hull(pts, cand, rng, joggle, eps)
            break
        except _Degenerate:
            continue
    else:  # pragma: no cover - only for pathological input
        raise HullError("the hull could not be computed robustly (nearly flat point set?)")
    normals, offsets = _planes(pts, faces)
    tri = pts[faces]
    volume = float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)
    return Hull(np.unique(faces), faces, normals, offsets, volume)


def _extreme_hull(pts, cand, rng, joggle, eps) -> np.ndarray:
    """Faces (indices into ``pts``) of the hull of ``pts[cand]`` whose vertices are all extreme."""
    for _ in range(4):
        jog = pts[cand] + rng.uniform(-joggle, joggle, size=(len(cand), 3))
        faces = cand[_quickhull(jog, eps)]
        keep = _extreme_vertices(pts, faces)
        if len(keep) == len(np.unique(faces)):
            return faces
        if len(keep) < 4:
            raise HullError("the points lie on a plane or a line")
        cand = keep
    raise _Degenerate("non-extreme vertices kept reappearing")


def _planes(pts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals and offsets of triangles ``faces`` over ``pts`` (degenerate ones: zero)."""
    tri = pts[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.divide(n, length, out=np.zeros_like(n), where=length > 0)
    return n, -np.einsum("ij,ij->i", n, tri.mean(axis=1))


def _extreme_vertices(pts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The hull vertices (ascending) whose non-degenerate triangles' normals, in the original
    coordinates, span three directions: the extreme points. A point in a facet's interior sees one
    normal direction, a point inside an edge two."""
    tri = pts[faces]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    cross = np.cross(e1, e2)
    length = np.linalg.norm(cross, axis=1)
    ok = length > 1e-12 * np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1)
    n = cross[ok] / length[ok, None]
    verts, inv = np.unique(faces[ok], return_inverse=True)
    scatter = np.zeros((len(verts), 3, 3))
    outer = n[:, :, None] * n[:, None, :]
    for k in range(3):
        np.add.at(scatter, inv.reshape(-1, 3)[:, k], outer)
    eig = np.linalg.eigvalsh(scatter)  # ascending
    extreme = eig[:, 0] > _FLAT * eig[:, 2]
    return verts[extreme]


def _quickhull(p: np.ndarray, eps: float) -> np.ndarray:
    """(T, 3) faces (indices into ``p``) of the hull of points ``p`` in general position.

    Each point outside the current hull is assigned to one face it is above (by more than
    ``eps``); the point farthest above its face is added next: the faces it sees, grown from its
    face over the face adjacency, are removed and their horizon is coned to the point; the
    removed faces' points are assigned again among the new faces.
    """
    n = len(p)
    i0 = int(np.argmin(p[:, 0]))
    i1 = int(np.argmax(np.linalg.norm(p - p[i0], axis=1)))
    axis = p[i1] - p[i0]
    d_line = np.linalg.norm(np.cross(p - p[i0], axis), axis=1)
    i2 = int(np.argmax(d_line))
    nrm = np.cross(axis, p[i2] - p[i0])
    if not np.linalg.norm(nrm) > eps * np.linalg.norm(axis):
        raise HullError("the points lie on a line")
    nrm /= np.linalg.norm(nrm)
    d_plane = (p - p[i0]) @ nrm
    i3 = int(np.argmax(np.abs(d_plane)))
    if not abs(d_plane[i3]) > eps:
        raise _Degenerate("flat initial simplex")

    faces: list[tuple[int, int, int]] = []
    normals = np.zeros((64, 3))
    offsets = np.zeros(64)
    alive = np.zeros(64, dtype=bool)
    edge: dict[tuple[int, int], int] = {}

    def add_faces(tris: np.ndarray) -> np.ndarray:
        """Add triangles (k, 3) (counter-clockwise from outside); returns their face ids."""
        nonlocal normals, offsets, alive
        f0, k = len(faces), len(tris)
        nv = np.cross(p[tris[:, 1]] - p[tris[:, 0]], p[tris[:, 2]] - p[tris[:, 0]])
        length = np.sqrt(np.einsum("ij,ij->i", nv, nv))
        if not (length > 0.0).all():
            raise _Degenerate("zero-area face")
        while f0 + k > len(normals):
            normals = np.concatenate([normals, np.zeros_like(normals)])
            offsets = np.concatenate([offsets, np.zeros_like(offsets)])
            alive = np.concatenate([alive, np.zeros_like(alive)])
        ids = np.arange(f0, f0 + k)
        normals[ids] = nv / length[:, None]
        offsets[ids] = -np.einsum("ij,ij->i", normals[ids], p[tris[:, 0]])
        alive[ids] = True
        for f, (a, b, c) in zip(range(f0, f0 + k), tris.tolist()):
            faces.append((a, b, c))
            for key in ((a, b), (b, c), (c, a)):
                if key in edge:
                    raise _Degenerate("non-manifold horizon")
                edge[key] = f
        return ids

    simplex = (i0, i1, i2, i3)
    first = []
    for k in range(4):
        a, b, c = (simplex[m] for m in range(4) if m != k)
        out = np.cross(p[b] - p[a], p[c] - p[a]) @ (p[simplex[k]] - p[a]) > 0
        first.append((a, c, b) if out else (a, b, c))
    add_faces(np.asarray(first, dtype=np.int64))

    assign = np.full(n, -1, dtype=np.int64)
    dist = np.full(n, -np.inf)

    def distribute(idx: np.ndarray, new: np.ndarray) -> None:
        d = p[idx] @ normals[new].T + offsets[new]
        best = np.argmax(d, axis=1)
        dmax = d[np.arange(len(idx)), best]
        above = dmax > eps
        assign[idx] = np.where(above, new[best], -1)
        dist[idx] = np.where(above, dmax, -np.inf)

    rest = np.setdiff1d(np.arange(n), simplex)
    distribute(rest, np.arange(4))

    while True:
        eye = int(np.argmax(dist))
        if dist[eye] == -np.inf:
            break
        pe = p[eye]
        f0 = int(assign[eye])
        visible, hidden = {f0}, set()
        stack, horizon = [f0], []
        while stack:
            f = stack.pop()
            a, b, c = faces[f]
            for u, v in ((a, b), (b, c), (c, a)):
                g = edge[(v, u)]
                if g in visible:
                    continue
                if g not in hidden and float(normals[g] @ pe + offsets[g]) > eps:
                    visible.add(g)
                    stack.append(g)
                else:
                    hidden.add(g)
                    horizon.append((u, v, eye))
        starts = [h[0] for h in horizon]
        if len(set(starts)) != len(starts):
            raise _Degenerate("the visible region is not a disc")
        for f in visible:
            a, b, c = faces[f]
            for key in ((a, b), (b, c), (c, a)):
                del edge[key]
        gone = np.fromiter(visible, dtype=np.int64)
        alive[gone] = False
        new = add_faces(np.asarray(horizon, dtype=np.int64))
        assign[eye], dist[eye] = -1, -np.inf
        owner = np.where(assign >= 0, assign, len(faces))  # len(faces): a live new face id
        dead = np.zeros(len(faces) + 1, dtype=bool)
        dead[gone] = True
        moved = np.flatnonzero(dead[owner])
        if len(moved):
            distribute(moved, new)
    return np.asarray(faces, dtype=np.int64)[alive[:len(faces)]]
