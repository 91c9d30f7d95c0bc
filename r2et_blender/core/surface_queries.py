"""Fast inside tests and distances against a posed body surface, in numpy (the add-on's readout).

Why own code: the benchmark's measures (:mod:`.metrics`) use libigl's fast winding number and
point-mesh distance, which Blender does not ship, and the exact numpy winding number costs
seconds per frame. The readout needs a few milliseconds per frame, so:

- **Inside** (:func:`inside`): the body surface is closed once per character
  (:class:`ClosedSurface`: seam duplicates welded by position, each boundary loop — where the arms
  and legs were cut off — capped by a fan to the loop's mean point), and a point is inside when its
  *signed ray crossing count* along +z is positive: each triangle the ray crosses adds the sign of
  its normal's z. For a closed surface that count is the winding number, so the test equals the
  benchmark's ``winding number > 0.5`` of the open surface except next to the cuts, where the open
  surface's winding number is fractional and a fan bulges where its cut is not planar: there the
  open surface's winding number is itself within about 0.1 of the threshold (a test checks it on a
  bundled character), and closing the cut decides those borderline points one way. Triangles are
  binned on a 2-D (x, y) grid per frame, so each point meets only the triangles above and below it;
  a ray through an edge or a vertex is decided by a symbolic perturbation of the point, so a ray
  through a shared edge is counted once.
- **Distance** (:func:`min_distance`): the smallest exact point-triangle distance from a point set
  (a hand) to the surface, with points and triangles in spatially compact groups (fixed once on
  the T-pose) and pairs of groups visited nearest box first until the boxes are farther apart than
  the best distance found (a two-level bounding-box search).

Units are the caller's (metres); any frame (the ray axis is the frame's z).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .body import _closest_on_triangles

__all__ = ["ClosedSurface", "closed_surface", "crossings", "inside", "min_distance", "spatial_groups",
           "winding_number"]

_CELL_TRIANGLES = 2.0
"""Grid cells per triangle of the 2-D binning (about one to a few triangles per cell and layer)."""


@dataclass(frozen=True)
class ClosedSurface:
    """A triangle surface closed by caps, as indices into a posed vertex array plus cap centres."""

    triangles: np.ndarray
    """(F, 3) int64 into ``concat(vertices, centres)``: the surface's own triangles, then the caps'."""
    loops: np.ndarray
    """(L,) int64 vertex indices of the boundary loops, concatenated."""
    loop_starts: np.ndarray
    """(K,) start of each loop in ``loops``; cap centre k is the mean of its loop's vertices."""
    num_vertices: int
    num_surface: int
    """Triangles of the surface itself; the caps follow, loop k's at ``num_surface + loop_starts[k]``
    (one per boundary edge)."""

    def positions(self, vertices: np.ndarray) -> np.ndarray:
        """(..., F, 3, 3) triangle corners for posed ``vertices`` (..., V, 3)."""
        v = np.asarray(vertices, dtype=np.float64)
        if len(self.loop_starts):
            sums = np.add.reduceat(v[..., self.loops, :], self.loop_starts, axis=-2)
            counts = np.diff(np.append(self.loop_starts, len(self.loops)))
            v = np.concatenate([v, sums / counts[:, None]], axis=-2)
        return v[..., self.triangles, :]

    def inside(self, vertices: np.ndarray, points: np.ndarray) -> np.ndarray:
        """(P,) bool: ``points`` (P, 3) inside the closed surface for posed ``vertices`` (V, 3)."""
        v = np.asarray(vertices, dtype=np.float64)
        if len(self.loop_starts):
            sums = np.add.reduceat(v[self.loops], self.loop_starts, axis=0)
            counts = np.diff(np.append(self.loop_starts, len(self.loops)))
            v = np.concatenate([v, sums / counts[:, None]])
        corners = self.triangles.T
        xyz = [np.ascontiguousarray(v[:, k])[corners] for k in range(3)]  # (3, F) each
        return _crossings(*xyz, points) > 0


def closed_surface(vertices, faces) -> ClosedSurface:
    """Close the surface ``faces`` (F, 3) over T-pose ``vertices`` (V, 3): vertices at the same
    position are one vertex for the topology, and every boundary loop gets a cap (triangles from
    each boundary edge to the loop's mean point, oriented like the surface)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    _, first, weld = np.unique(v, axis=0, return_index=True, return_inverse=True)
    weld = weld.reshape(-1)
    rep = first  # welded id -> a representative original vertex
    wf = weld[f]
    directed = np.concatenate([wf[:, [0, 1]], wf[:, [1, 2]], wf[:, [2, 0]]])
    directed = directed[directed[:, 0] != directed[:, 1]]
    m = int(weld.max()) + 1 if len(weld) else 1
    key = directed[:, 0] * m + directed[:, 1]
    rev = directed[:, 1] * m + directed[:, 0]
    boundary = directed[~np.isin(key, rev)]
    nxt: dict[int, list[int]] = {}
    for a, b in boundary.tolist():
        nxt.setdefault(a, []).append(b)
    loops, starts, caps = [], [], []
    centre = len(v)
    while nxt:
        a0 = next(iter(nxt))
        loop, a = [], a0
        while a in nxt:
            b = nxt[a].pop()
            if not nxt[a]:
                del nxt[a]
            loop.append((a, b))
            a = b
            if a == a0:
                break
        if a != a0 or len(loop) < 3:
            continue  # an open chain (non-manifold boundary): leave it uncapped
        starts.append(sum(len(x) for x in loops))
        loops.append([rep[p] for p, _ in loop])
        caps.extend((rep[q], rep[p], centre) for p, q in loop)
        centre += 1
    tri = np.concatenate([f, np.asarray(caps, dtype=np.int64).reshape(-1, 3)])
    return ClosedSurface(tri, np.asarray([i for x in loops for i in x], dtype=np.int64),
                         np.asarray(starts, dtype=np.int64), len(v), len(f))


def _sign(e, ax, ay, bx, by):
    """Sign of the edge function ``e`` = (b − a) × (p − a) in 2-D, never zero: a zero is replaced
    by the sign it takes when p moves by (ε, ε²), so that the two triangles of a shared edge
    disagree on it and a ray through the edge is counted once."""
    out = np.sign(e)
    zero = np.flatnonzero(out == 0)
    if len(zero):
        dy, dx = (by - ay)[zero], (bx - ax)[zero]
        out[zero] = np.where(dy != 0, -np.sign(dy), np.sign(dx))
    return out


def inside(tri: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(P,) bool: ``points`` (P, 3) inside the closed surface ``tri`` (F, 3, 3)."""
    return crossings(tri, points) > 0


def crossings(tri: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(P,) int64 signed crossing count of the ray from each of ``points`` (P, 3) along +z with the
    triangles ``tri`` (F, 3, 3): each crossed triangle adds the sign of its normal's z. For a
    closed surface this is the winding number (1 inside, 0 outside an outward-oriented one)."""
    tri = np.asarray(tri, dtype=np.float64).reshape(-1, 3, 3)
    return _crossings(*(np.ascontiguousarray(tri[..., k].T) for k in range(3)), points)


def _crossings(x: np.ndarray, y: np.ndarray, z: np.ndarray, points) -> np.ndarray:
    """:func:`crossings` with the triangles' corner coordinates as (3, F) arrays ``x, y, z``."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(len(pts), dtype=np.int64)
    if len(pts) == 0 or x.shape[1] == 0:
        return out
    tx_lo, tx_hi = np.minimum(np.minimum(x[0], x[1]), x[2]), np.maximum(np.maximum(x[0], x[1]), x[2])
    ty_lo, ty_hi = np.minimum(np.minimum(y[0], y[1]), y[2]), np.maximum(np.maximum(y[0], y[1]), y[2])
    tz_hi = np.maximum(np.maximum(z[0], z[1]), z[2])
    lo = np.array([tx_lo.min(), ty_lo.min(), np.minimum(np.minimum(z[0], z[1]), z[2]).min()])
    hi = np.array([tx_hi.max(), ty_hi.max(), tz_hi.max()])
    cand = np.flatnonzero(((pts >= lo) & (pts <= hi)).all(axis=1))
    if len(cand) == 0:
        return out
    p = pts[cand]
    # --- only triangles that reach the points' box in (x, y) and are not wholly below them --------
    p_lo, p_hi = p.min(axis=0), p.max(axis=0)
    use = np.flatnonzero((tx_hi >= p_lo[0]) & (tx_lo <= p_hi[0]) & (ty_hi >= p_lo[1]) & (ty_lo <= p_hi[1])
                         & (tz_hi >= p_lo[2]))
    if len(use) == 0:
        return out
    x, y, z = x[:, use], y[:, use], z[:, use]
    tx_lo, tx_hi, ty_lo, ty_hi = tx_lo[use], tx_hi[use], ty_lo[use], ty_hi[use]
    lo = np.array([min(tx_lo.min(), p_lo[0]), min(ty_lo.min(), p_lo[1])])
    hi = np.array([max(tx_hi.max(), p_hi[0]), max(ty_hi.max(), p_hi[1])])
    # --- an (x, y) grid; points sorted by cell ----------------------------------------------------
    ext = np.maximum(hi - lo, 1e-12)
    h = float(np.sqrt(ext[0] * ext[1] / max(1.0, _CELL_TRIANGLES * len(use))))
    ny = int(np.ceil(ext[1] / h)) + 1
    ncell = (int(np.ceil(ext[0] / h)) + 1) * ny
    pcell = (np.floor((p[:, 0] - lo[0]) / h).astype(np.int64) * ny
             + np.floor((p[:, 1] - lo[1]) / h).astype(np.int64))
    p_order = np.argsort(pcell)
    p_count = np.bincount(pcell, minlength=ncell)
    p_start = np.cumsum(p_count) - p_count
    # --- (triangle, cell) pairs over each triangle's box, kept where points are -------------------
    ix0 = np.floor((tx_lo - lo[0]) / h).astype(np.int64)
    iy0 = np.floor((ty_lo - lo[1]) / h).astype(np.int64)
    sx = np.floor((tx_hi - lo[0]) / h).astype(np.int64) - ix0 + 1
    sy = np.floor((ty_hi - lo[1]) / h).astype(np.int64) - iy0 + 1
    count = sx * sy
    t_of = np.repeat(np.arange(len(use)), count)
    local = np.arange(len(t_of)) - np.repeat(np.cumsum(count) - count, count)
    cell = (ix0[t_of] + local % sx[t_of]) * ny + iy0[t_of] + local // sx[t_of]
    n = p_count[cell]
    keep = n > 0
    t_of, cell, n = t_of[keep], cell[keep], n[keep]
    # --- (point, triangle) pairs -----------------------------------------------------------------
    ti = np.repeat(t_of, n)
    offset = np.arange(len(ti)) - np.repeat(np.cumsum(n) - n, n)
    pi = p_order[np.repeat(p_start[cell], n) + offset]
    px, py, pz = p[pi, 0], p[pi, 1], p[pi, 2]
    ax, bx, cx = x[0, ti], x[1, ti], x[2, ti]
    ay, by, cy = y[0, ti], y[1, ti], y[2, ti]
    w0 = (cx - bx) * (py - by) - (cy - by) * (px - bx)  # barycentric weight of a (× 2 area)
    w1 = (ax - cx) * (py - cy) - (ay - cy) * (px - cx)
    w2 = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
    s0 = _sign(w0, bx, by, cx, cy)
    s1 = _sign(w1, cx, cy, ax, ay)
    s2 = _sign(w2, ax, ay, bx, by)
    area = w0 + w1 + w2
    hit = (s0 == s1) & (s1 == s2) & (area != 0)
    w0, w1, w2, area, pz, ti, pi = w0[hit], w1[hit], w2[hit], area[hit], pz[hit], ti[hit], pi[hit]
    zh = (w0 * z[0, ti] + w1 * z[1, ti] + w2 * z[2, ti]) / area
    crossing = zh > pz
    winding = np.bincount(pi[crossing], weights=np.sign(area[crossing]), minlength=len(p))
    out[cand] = np.rint(winding).astype(np.int64)
    return out


def winding_number(tri: np.ndarray, points: np.ndarray, chunk: int = 2048) -> np.ndarray:
    """(P,) generalized winding number of the triangles ``tri`` (F, 3, 3) at ``points`` (P, 3):
    the sum of the triangles' signed solid angles (Van Oosterom–Strackee) over 4π, exact."""
    tri = np.asarray(tri, dtype=np.float64)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.empty(len(pts))
    step = max(1, chunk * 64 // max(1, len(tri)))
    for s in range(0, len(pts), step):
        d = tri[None] - pts[s:s + step, None, None, :]                   # (P, F, 3, 3)
        a, b, c = d[:, :, 0], d[:, :, 1], d[:, :, 2]
        la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
        num = np.einsum("pfi,pfi->pf", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("pfi,pfi->pf", a, b) * lc + np.einsum("pfi,pfi->pf", b, c) * la
               + np.einsum("pfi,pfi->pf", c, a) * lb)
        out[s:s + step] = (2 * np.arctan2(num, den)).sum(axis=1) / (4 * np.pi)
    return out


def _closest_sq(p, a, b, c):
    """Squared distances of pairs (p[m], triangle a[m] b[m] c[m]), exact: the body's
    point-triangle kernel (:func:`.body._closest_on_triangles`)."""
    ab, ac = b - a, c - a
    e_len2 = np.stack([np.einsum("ij,ij->i", e, e) for e in (ab, c - b, ac)], axis=-1)
    return _closest_on_triangles(p, a, ab, ac, e_len2)[1]


def _box_gap(lo_a, hi_a, lo_b, hi_b) -> np.ndarray:
    """Distance between axis-aligned boxes (broadcast over leading axes); 0 where they overlap."""
    gap = np.maximum(np.maximum(lo_a - hi_b, lo_b - hi_a), 0.0)
    return np.sqrt((gap * gap).sum(axis=-1))


def spatial_groups(points, size: int = 16) -> np.ndarray:
    """An order of ``points`` (N, 3) in which each run of ``size`` is spatially compact (Morton
    order on a 1024³ grid over their box): group k is ``order[k * size:(k + 1) * size]``. Computed
    once on the T-pose; the groups stay compact when posed (the bodies move nearly rigidly)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros(0, dtype=np.int64)
    lo, ext = p.min(axis=0), np.maximum(np.ptp(p, axis=0), 1e-12)
    q = np.minimum((p - lo) / ext.max() * 1024, 1023).astype(np.uint64)
    code = np.zeros(len(p), dtype=np.uint64)
    for bit in range(10):
        for axis in range(3):
            code |= ((q[:, axis] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(3 * bit + axis)
    return np.argsort(code, kind="stable")


class TriangleGroups:
    """Posed triangles ``tri`` (F, 3, 3) in spatially compact groups of ``group`` (runs of
    ``order``, :func:`spatial_groups` of the T-pose), with their boxes: built once per frame and
    queried by :meth:`min_distance` for each point set (each hand)."""

    def __init__(self, tri: np.ndarray, order: np.ndarray | None = None, group: int = 32):
        tri = np.asarray(tri, dtype=np.float64)
        if order is None:
            order = spatial_groups(tri.mean(axis=1), group)
        self.group = int(group)
        tp = tri[order]
        self.a, self.b, self.c = tp[:, 0], tp[:, 1], tp[:, 2]
        self.lo = np.minimum(np.minimum(self.a, self.b), self.c)
        self.hi = np.maximum(np.maximum(self.a, self.b), self.c)
        starts = np.arange(0, len(tp), self.group)
        self.g_lo = np.minimum.reduceat(self.lo, starts) if len(tp) else np.zeros((0, 3))
        self.g_hi = np.maximum.reduceat(self.hi, starts) if len(tp) else np.zeros((0, 3))

    def __len__(self) -> int:
        return len(self.a)

    def min_distance(self, points: np.ndarray, order: np.ndarray | None = None, group: int = 16,
                     batch: int = 1 << 15, upto: float | None = None) -> float:
        """Smallest distance from ``points`` (P, 3) to the triangles, exact; with ``upto``, only
        decided against it: a value ≤ ``upto`` (an upper bound) as soon as one is found, or a
        value > ``upto`` (a lower bound) when no pair can come that close.

        The points are taken in groups of ``group`` (runs of ``order``, :func:`spatial_groups`;
        computed here when not given). Pairs of point and triangle groups are visited nearest box
        first, about ``batch`` point-triangle pairs at a time, and only while their boxes are
        nearer than the best distance so far; inside a visited pair, a triangle whose box is
        farther from the point than the best so far is skipped.
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(pts) == 0 or len(self) == 0:
            return float("inf")
        if order is None:
            order = spatial_groups(pts, group)
        pp = pts[order]
        ps = np.arange(0, len(pp), group)
        gp_lo, gp_hi = np.minimum.reduceat(pp, ps), np.maximum.reduceat(pp, ps)
        gap2 = np.zeros((len(ps), len(self.g_lo)))
        for k in range(3):
            g = np.maximum(np.maximum(gp_lo[:, None, k] - self.g_hi[None, :, k],
                                      self.g_lo[None, :, k] - gp_hi[:, None, k]), 0.0)
            gap2 += g * g
        # the nearest pair of groups gives a first bound; only pairs within it are sorted
        first = int(np.argmin(gap2))
        if upto is not None and gap2.flat[first] > upto * upto:
            return float(np.sqrt(gap2.flat[first]))
        best2 = self._pairs_min(pp, *np.divmod(np.array([first]), gap2.shape[1]), group, np.inf)
        if upto is not None and best2 <= upto * upto:
            return float(np.sqrt(best2))
        cand = np.flatnonzero(gap2.reshape(-1) <= best2)
        cand = cand[np.argsort(gap2.reshape(-1)[cand])]
        gaps2 = gap2.reshape(-1)[cand]
        pg, tg = np.divmod(cand, gap2.shape[1])
        per = max(1, batch // (4 * group * self.group))  # a small first batch, then growing
        s = 0
        while s < len(cand) and gaps2[s] <= best2:
            sel = slice(s, s + per)
            s, per = s + per, min(per * 2, max(1, batch // (group * self.group)))
            keep = gaps2[sel] <= best2
            best2 = self._pairs_min(pp, pg[sel][keep], tg[sel][keep], group, best2)
            if upto is not None and best2 <= upto * upto:
                break
        return float(np.sqrt(best2))

    def _pairs_min(self, pp, pg, tg, group, best2) -> float:
        """min(best2, smallest squared distance over the point-triangle pairs of group pairs)."""
        pi, ti = _expand(pg, tg, group, self.group, len(pp), len(self))
        g = np.maximum(np.maximum(self.lo[ti] - pp[pi], pp[pi] - self.hi[ti]), 0.0)
        near = np.einsum("ij,ij->i", g, g) <= best2
        pi, ti = pi[near], ti[near]
        if not len(pi):
            return best2
        return min(best2, float(_closest_sq(pp[pi], self.a[ti], self.b[ti], self.c[ti]).min()))


def min_distance(tri: np.ndarray, points: np.ndarray) -> float:
    """Smallest distance from ``points`` (P, 3) to the triangles ``tri`` (F, 3, 3), exact (see
    :class:`TriangleGroups`, which keeps the grouping for several point sets)."""
    return TriangleGroups(tri).min_distance(points)


def _expand(pg: np.ndarray, tg: np.ndarray, pgroup: int, tgroup: int, n_p: int, n_t: int):
    """All (point, triangle) index pairs of the group pairs (pg[m], tg[m]), within bounds."""
    pi = (pg[:, None, None] * pgroup + np.arange(pgroup)[None, :, None]).repeat(tgroup, axis=2)
    ti = (tg[:, None, None] * tgroup + np.arange(tgroup)[None, None, :]).repeat(pgroup, axis=1)
    ok = (pi < n_p) & (ti < n_t)
    return pi[ok], ti[ok]
