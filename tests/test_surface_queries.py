"""core.surface_queries (the readout's numpy-only inside test and distance) against exact
references: the solid-angle winding number and brute-force point-triangle distances; and the
readout's measures against the benchmark's on a posed synthetic body."""
from __future__ import annotations

import time

import numpy as np
import pytest

from r2et_blender.core import metrics
from r2et_blender.core import surface_queries as sq
from test_body import uv_ellipsoid


def _cube_mesh(lo=0.0, hi=1.0, n=4):
    """A closed, outward-oriented cube surface of (n × n squares per face) × 2 triangles, with
    vertices on a regular grid (many rays through shared edges and vertices)."""
    g = np.linspace(lo, hi, n + 1)
    verts, faces = [], []
    for axis in range(3):
        for side, sign in ((lo, -1), (hi, 1)):
            u, v = [a for a in range(3) if a != axis]
            base = len(verts)
            for i in range(n + 1):
                for j in range(n + 1):
                    p = [0.0, 0.0, 0.0]
                    p[axis], p[u], p[v] = side, g[i], g[j]
                    verts.append(p)
            for i in range(n):
                for j in range(n):
                    a, b = base + i * (n + 1) + j, base + (i + 1) * (n + 1) + j
                    tris = [(a, b, b + 1), (a, b + 1, a + 1)]
                    for t in tris:
                        tri = np.array([verts[k] for k in t])
                        normal = np.cross(tri[1] - tri[0], tri[2] - tri[0])
                        faces.append(t if normal[axis] * sign > 0 else t[::-1])
    return np.array(verts), np.array(faces)


def test_crossings_cube_with_rays_through_edges():
    v, f = _cube_mesh()
    g = np.linspace(-0.25, 1.25, 13)  # includes 0, 0.25, ... : rays along grid edges and vertices
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    pts = pts[np.all(np.abs(pts - 0.5) != 0.5, axis=1)]  # not on the surface itself
    inside = np.all((pts > 0) & (pts < 1), axis=1)
    np.testing.assert_array_equal(sq.crossings(v[f], pts), inside.astype(int))
    np.testing.assert_array_equal(sq.inside(v[f], pts), inside)


def test_crossings_ellipsoid_against_winding_number():
    v, f = uv_ellipsoid([0.1, 1.0, -0.2], [0.3, 0.5, 0.2], 20, 24)
    rng = np.random.default_rng(0)
    pts = rng.uniform([-0.3, 0.4, -0.5], [0.5, 1.6, 0.1], size=(3000, 3))
    wn = sq.winding_number(v[f], pts)
    np.testing.assert_allclose(wn, np.rint(wn), atol=1e-6)  # closed: 0 or 1
    np.testing.assert_array_equal(sq.crossings(v[f], pts), np.rint(wn).astype(int))
    # reversed orientation counts -1 inside
    np.testing.assert_array_equal(sq.crossings(v[f[:, ::-1]], pts), -np.rint(wn).astype(int))


def test_closed_surface_caps_an_open_ellipsoid():
    v, f = uv_ellipsoid([0.0, 1.0, 0.0], [0.3, 0.5, 0.2], 24, 32)
    centre = v[f].mean(axis=1)
    cut = f[centre[:, 1] > 0.62]  # the bottom cut off: one boundary loop
    # seam duplicates: a copy of some vertices, used by half the triangles that touch them
    dup = np.arange(0, len(v), 7)
    v2 = np.concatenate([v, v[dup]])
    remap = np.arange(len(v))
    remap[dup] = len(v) + np.arange(len(dup))
    faces = cut.copy()
    faces[::2] = remap[faces[::2]]
    closed = sq.closed_surface(v2, faces)
    assert len(closed.loop_starts) == 1 and closed.num_surface == len(faces)
    rng = np.random.default_rng(1)
    pts = rng.uniform([-0.35, 0.4, -0.25], [0.35, 1.55, 0.25], size=(4000, 3))
    ours = closed.inside(v2, pts)
    wn = sq.winding_number(v2[faces], pts)
    exact = wn > 0.5
    differ = ours != exact
    assert differ.mean() < 0.02
    # where the closed test and the open surface's winding number disagree, the point sits at the
    # cut (near the cap) and the winding number is close to the threshold
    assert np.all(np.abs(wn[differ] - 0.5) < 0.5)
    assert np.all(pts[differ, 1] < 0.7)


def _brute_min(tri, pts):
    pi = np.repeat(np.arange(len(pts)), len(tri))
    ti = np.tile(np.arange(len(tri)), len(pts))
    return float(np.sqrt(sq._closest_sq(pts[pi], tri[ti, 0], tri[ti, 1], tri[ti, 2]).min()))


@pytest.mark.parametrize("offset", [0.0, 0.01, 0.05, 0.4])
def test_min_distance_is_exact(offset):
    v, f = uv_ellipsoid([0.0, 1.0, 0.0], [0.3, 0.5, 0.2], 16, 20)
    tri = v[f]
    rng = np.random.default_rng(int(offset * 100))
    hand = rng.normal(scale=0.03, size=(300, 3)) + [0.3 + offset + 0.09, 1.0, 0.0]
    ref = _brute_min(tri, hand)
    groups = sq.TriangleGroups(tri, group=8)
    assert groups.min_distance(hand) == pytest.approx(ref, abs=1e-12)
    assert sq.min_distance(tri, hand) == pytest.approx(ref, abs=1e-12)
    for upto in (0.005, 0.02, 0.1):
        got = groups.min_distance(hand, upto=upto)
        assert (got <= upto) == (ref <= upto)
        assert (got >= ref - 1e-12) if got <= upto else (got <= ref + 1e-12)


def test_readout_measures_agree_with_the_benchmark_and_are_fast(monkeypatch):
    """On a synthetic character (closed ellipsoid torso and head, skinned limbs), posed so that
    the arms sink into the torso: the readout's penetration counts equal those of the exact
    solid-angle winding number (libigl's fast one is approximate and is not the reference here),
    its hand distances the exact ones, in milliseconds per frame."""
    monkeypatch.setattr(metrics, "winding_number", metrics.winding_number_exact)
    from r2et_blender.training import synthetic
    from r2et_blender.core import kinematics, quaternion as Q, skeleton

    c = synthetic.synthetic_character("readout", width=1.3, limb_radius=0.05, resolution=8)
    g_ray = metrics.BodyGeometry.of(c.vertices, c.faces, c.weights, c.offsets, inside="ray")
    g_ref = metrics.BodyGeometry.of(c.vertices, c.faces, c.weights, c.offsets)
    t = 12
    rot = np.tile(Q.identity((skeleton.NUM_JOINTS,)), (t, 1, 1))
    ang = np.linspace(0.0, 2.0, t)
    for name, sign in (("LeftArm", 1.0), ("RightArm", -1.0)):
        j = skeleton.JOINT_INDEX[name]
        rot[:, j] = Q.from_axis_angle(np.tile([0.0, 0.6 * sign, -sign], (t, 1)), ang)
    root = np.tile(kinematics.rest_positions(c.offsets)[0], (t, 1))
    posed, _ = metrics.pose_mesh(g_ref, rot, root, c.offsets)
    ref = metrics.mesh_measures(g_ref, posed)
    for k in ref.hand_distance:  # exact distances (libigl's are exact too, but may be missing)
        for i in range(t):
            v = posed[i]
            ref.hand_distance[k][i] = 0.0 if ref.hand_distance[k][i] == 0.0 else 100.0 * _brute_min(
                v[g_ref.body_faces], v[g_ref.hands[k]])
    t0 = time.perf_counter()
    ours = metrics.mesh_measures(g_ray, posed)
    per_frame = (time.perf_counter() - t0) / t
    total = sum(int(v.sum()) for v in ref.inside.values())
    assert total > 50, "the arms must cross the torso"
    assert g_ray.closed is not None and len(g_ray.closed.loop_starts) == 0  # a closed body
    for k in ref.inside:
        np.testing.assert_array_equal(ours.inside[k], ref.inside[k], err_msg=k)
    for k in ref.hand_distance:
        np.testing.assert_allclose(ours.hand_distance[k], ref.hand_distance[k], atol=1e-9)
    assert per_frame < 0.25, per_frame


def test_readout_geometry_is_cached_by_mesh_content():
    from r2et_blender.core import readout
    from r2et_blender.core.types import Character
    from r2et_blender.training import synthetic

    c = synthetic.synthetic_character("cache", resolution=8)
    ch = Character("cache", c.offsets, np.ones(len(c.offsets), bool), c.vertices, c.faces, c.weights)
    geo = readout.body_geometry(ch)
    assert geo.inside_method == "ray" and readout.body_geometry(ch) is geo
    same = Character("other name", c.offsets.copy(), ch.present, c.vertices.copy(), c.faces.copy(), c.weights.copy())
    assert readout.body_geometry(same) is geo  # the same content
    moved = Character("cache", c.offsets, ch.present, c.vertices + [0.0, 0.01, 0.0], c.faces, c.weights)
    assert readout.body_geometry(moved) is not geo  # a changed mesh is measured anew
