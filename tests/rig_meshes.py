"""The low-poly skinned mesh of the synthetic test characters (:mod:`rigs`): lofted limb and
torso parts, closed ellipsoids for the head, hands and feet, and skin weights that fall off
along each bone chain. Character space as in :mod:`rigs` (metres, Z up, facing -Y).
"""
from __future__ import annotations

import math

import numpy as np


def _unit(v):
    v = np.asarray(v, dtype=float)
    n = np.linalg.norm(v)
    return v / n if n > 0 else v


# --------------------------------------------------------------------------------------------
# mesh parts


class _Part:
    def __init__(self):
        self.verts: list[np.ndarray] = []
        self.faces: list[tuple[int, ...]] = []
        self.weights: list[dict[str, np.ndarray]] = []
        self.side: list[int] = []  # per block: arm side (rotated in the A pose) or 0
        self.count = 0

    def add(self, verts, faces, weights, side=0):
        off = self.count
        self.verts.append(verts)
        self.faces.extend(tuple(int(i) + off for i in f) for f in faces)
        self.weights.append(weights)
        self.side.append(side)
        self.count += len(verts)


def _rings(centers, ru, rv, U, V, n, pole0, pole1):
    """Closed surface through ``len(centers)`` elliptical rings of ``n`` vertices plus two poles.
    Outward normals when U x V points from pole0 towards pole1."""
    m = len(centers)
    a = np.arange(n) * (2 * math.pi / n)
    ca, sa = np.cos(a), np.sin(a)
    verts = (centers[:, None, :] + ru[:, None, None] * ca[None, :, None] * U[None, None, :]
             + rv[:, None, None] * sa[None, :, None] * V[None, None, :]).reshape(-1, 3)
    verts = np.vstack([verts, pole0, pole1])
    p0, p1 = m * n, m * n + 1
    faces = []
    for k in range(m - 1):
        for i in range(n):
            j = (i + 1) % n
            faces.append((k * n + i, k * n + j, (k + 1) * n + j, (k + 1) * n + i))
    last = (m - 1) * n
    for i in range(n):
        j = (i + 1) % n
        faces.append((p0, j, i))
        faces.append((p1, last + i, last + j))
    return verts, faces


def _loft(p0, p1, prof, n_around, n_along, hint, cap0, cap1, n_cap=3):
    """Capsule-like tube from p0 to p1. ``prof``: rows (fraction along, ru, rv, v_offset),
    interpolated; ru along the component of ``hint`` normal to the axis. ``cap0``/``cap1``: length
    of the rounded end caps beyond p0 / p1."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    t = p1 - p0
    L = float(np.linalg.norm(t))
    t /= L
    U = _unit(np.asarray(hint, float) - np.dot(hint, t) * t)
    V = np.cross(t, U)
    prof = np.asarray(prof, float)
    f = np.linspace(0.0, 1.0, max(2, n_along))
    ru = np.interp(f, prof[:, 0], prof[:, 1])
    rv = np.interp(f, prof[:, 0], prof[:, 2])
    vo = np.interp(f, prof[:, 0], prof[:, 3])
    s = f * L
    th = np.arange(n_cap, 0, -1) * (0.5 * math.pi / (n_cap + 1))  # decreasing angles
    c0s, c0r = -cap0 * np.sin(th), np.cos(th)  # start cap rings (from pole side)
    c1s, c1r = L + cap1 * np.sin(th[::-1]), np.cos(th[::-1])
    S = np.concatenate([c0s, s, c1s])
    RU = np.concatenate([ru[0] * c0r, ru, ru[-1] * c1r])
    RV = np.concatenate([rv[0] * c0r, rv, rv[-1] * c1r])
    VO = np.concatenate([np.full(n_cap, vo[0]), vo, np.full(n_cap, vo[-1])])
    centers = p0[None] + S[:, None] * t[None] + VO[:, None] * V[None]
    pole0 = p0 - cap0 * t + vo[0] * V
    pole1 = p1 + cap1 * t + vo[-1] * V
    verts, faces = _rings(centers, RU, RV, U, V, n_around, pole0, pole1)
    return verts, faces, p0, t


def _ellipsoid(center, radii, n_around, n_rings):
    """Ellipsoid with its axis along Z; radii (rx, ry, rz)."""
    center = np.asarray(center, float)
    th = np.linspace(-0.5 * math.pi, 0.5 * math.pi, n_rings + 2)[1:-1]
    t = np.array([0.0, 0.0, 1.0])
    centers = center[None] + (radii[2] * np.sin(th))[:, None] * t[None]
    verts, faces = _rings(centers, radii[0] * np.cos(th), radii[1] * np.cos(th),
                          np.array([1.0, 0, 0]), np.array([0.0, 1, 0]), n_around,
                          center - radii[2] * t, center + radii[2] * t)
    return verts, faces


def _chain_weights(s, knots, bones, band, twist=None):
    """Rigid weights along an axis with linear blends at the knots.

    ``bones[i]`` owns ``knots[i-1] < s < knots[i]`` (bones[0] everything before knots[0], the last
    bone everything after the last knot); at each knot the weight crosses over linearly within
    ±band (clipped so that neighbouring bands never overlap). ``twist``: bone -> twist bone that
    takes up to 70 % of the bone's weight in the middle of its segment."""
    knots = np.asarray(knots, float)
    n = len(bones)
    assert len(knots) == n - 1
    ts = [np.ones_like(s)]
    for j, k in enumerate(knots):
        b = band
        if j + 1 < len(knots):
            b = min(b, 0.45 * (knots[j + 1] - k))
        if j > 0:
            b = min(b, 0.45 * (k - knots[j - 1]))
        b = max(b, 1e-6)
        ts.append(np.clip((s - (k - b)) / (2 * b), 0.0, 1.0))
    ts.append(np.zeros_like(s))
    out: dict[str, np.ndarray] = {}
    for i, bone in enumerate(bones):
        w = ts[i] * (1.0 - ts[i + 1])
        tw = (twist or {}).get(bone)
        if tw is not None and 0 < i < n - 1:
            seg = knots[i] - knots[i - 1]
            phi = 0.7 * np.sin(math.pi * np.clip((s - knots[i - 1]) / seg, 0.0, 1.0))
            out[tw] = out.get(tw, 0.0) + w * phi
            w = w * (1.0 - phi)
        out[bone] = out.get(bone, 0.0) + w
    return out


def _build_mesh(P, meta, bones, chains, twist, fingers, resolution):
    u, wu = meta["u"], meta["wu"]
    heads = {b.name: b.head for b in bones}
    band = 0.02 * u
    R = max(0.25, float(resolution))

    def na(n):
        return max(6, int(round(n * R / 2)) * 2)

    part = _Part()

    def skin(verts, faces, chain, p0, t, side=0):
        s = (verts - p0) @ t
        knots = [float((heads[b] - p0) @ t) for b in chain[1:]]
        part.add(verts, faces, _chain_weights(s, knots, chain, band, twist), side)

    z = np.array([0.0, 0, 1])
    xax = np.array([1.0, 0, 0])
    yax = np.array([0.0, 1, 0])

    # torso: profile rows (z0 for leg_scale 1, rx, ry), relative to the hip joint
    hipz = P["hip_L"][2]

    def zr(z0):
        return hipz + (z0 - 0.49) * u

    rows = [(0.455, 0.085, 0.056), (0.50, 0.098, 0.062), (0.56, 0.092, 0.058), (0.62, 0.082, 0.055),
            (0.70, 0.092, 0.062), (0.76, 0.104, 0.064), (0.80, 0.110, 0.058), (0.83, 0.090, 0.048)]
    z0, z1 = zr(rows[0][0]), zr(rows[-1][0])
    prof = [((zr(r[0]) - z0) / (z1 - z0), r[1] * wu, r[2] * wu, 0.0) for r in rows]
    p0, p1 = np.array([0.0, 0.008 * u, z0]), np.array([0.0, 0.008 * u, z1])
    v, f, q0, t = _loft(p0, p1, prof, na(32), na(24), xax, 0.03 * u, 0.022 * u)
    skin(v, f, chains["torso"], q0, t)

    # neck and head
    p0, p1 = P["neck"] + np.array([0, 0, -0.01 * u]), P["head"] + np.array([0, 0, 0.012 * u])
    v, f, q0, t = _loft(p0, p1, [(0, 0.034 * u, 0.036 * u, 0), (1, 0.028 * u, 0.032 * u, 0)],
                        na(16), na(6), xax, 0.0, 0.0, n_cap=1)
    skin(v, f, chains["neck"], q0, t)
    top = P["top"][2]
    rz = 0.073 * u
    c = np.array([0.0, -0.012 * u, top - rz])
    v, f = _ellipsoid(c, (0.062 * u, 0.074 * u, rz), na(24), na(16))
    skin(v, f, chains["head"], c - z * rz, z)

    fingers_keys = ("index", "middle", "pinky", "thumb") if fingers else ("index",)
    for S, sd in (("L", 1), ("R", -1)):
        # arm
        sh, wr = P["shoulder_" + S], P["wrist_" + S]
        fe = np.linalg.norm(P["elbow_" + S] - sh) / np.linalg.norm(wr - sh)
        prof = [(0, 0.037, 0.037), (0.25 * fe / 0.5, 0.032, 0.031), (fe, 0.026, 0.025),
                (fe + 0.3 * (1 - fe), 0.028, 0.026), (1, 0.019, 0.016)]
        prof = [(a, b * u, c_ * u, 0.0) for a, b, c_ in prof]
        v, f, q0, t = _loft(sh, wr, prof, na(16), na(24), z, 0.03 * u, 0.008 * u)
        skin(v, f, chains["arm_" + S], q0, t, sd)
        # palm
        kn = wr + np.array([sd, 0.0, 0.0]) * 0.47 * meta["hand_len"]
        v, f, q0, t = _loft(wr + yax * 0.001 * u, kn + yax * 0.001 * u,
                            [(0, 0.02 * u, 0.011 * u, 0), (1, 0.026 * u, 0.009 * u, 0)],
                            na(12), na(6), yax, 0.006 * u, 0.006 * u, n_cap=2)
        skin(v, f, chains["hand_" + S], q0, t, sd)
        for key in fingers_keys:
            a, b = P[f"{key}1_{S}"], P[f"{key}tip_{S}"]
            r0 = (0.0075 if key == "thumb" else 0.0058) * u
            v, f, q0, t = _loft(a, b, [(0, r0, r0 * 0.9, 0), (1, r0 * 0.8, r0 * 0.7, 0)],
                                na(8), na(6), z, 0.003 * u, 0.004 * u, n_cap=2)
            skin(v, f, chains[f"finger_{key}_{S}"], q0, t, sd)
        # leg
        hp, an = P["hip_" + S], P["ankle_" + S]
        fk = np.linalg.norm(P["knee_" + S] - hp) / np.linalg.norm(an - hp)
        prof = [(0, 0.054, 0.056), (0.3 * fk, 0.052, 0.054), (0.85 * fk, 0.040, 0.041),
                (fk, 0.036, 0.037), (fk + 0.25 * (1 - fk), 0.040, 0.043), (0.9, 0.027, 0.028),
                (1, 0.024, 0.025)]
        prof = [(a, b * u, c_ * u, 0.0) for a, b, c_ in prof]
        v, f, q0, t = _loft(hp, an, prof, na(16), na(28), xax, 0.05 * u, 0.02 * u)
        skin(v, f, chains["leg_" + S], q0, t)
        # foot: along -Y from the heel, sole on the floor
        he = P["heel_" + S] * [1, 1, 0]
        te = P["toeend_" + S] * [1, 1, 0] + np.array([0, -0.003 * u, 0])
        ft = np.linalg.norm(P["toe_" + S][:2] - he[:2]) / np.linalg.norm(te - he)
        fa = np.linalg.norm(P["ankle_" + S][:2] - he[:2]) / np.linalg.norm(te - he)
        rows = [(0, 0.024, 0.030), (fa, 0.026, 0.034), (0.5 * (fa + ft), 0.030, 0.024),
                (ft, 0.033, 0.015), (1, 0.028, 0.011)]
        prof = [(a, b * u, c_ * u, c_ * u) for a, b, c_ in rows]
        v, f, q0, t = _loft(he, te, prof, na(12), na(12), xax, 0.012 * u, 0.012 * u)
        v[:, 2] = np.maximum(v[:, 2], 0.0)
        skin(v, f, chains["foot_" + S], q0, t)
    return part
