"""The numpy quickhull (core.convex_hull) against scipy's Qhull: same vertices and planes on random
point sets, degenerate ones (grids, duplicates, cylinders) and the bundled characters' body parts;
and the body part meshes and distances without scipy."""
from __future__ import annotations

import sys

import numpy as np
import pytest

from r2et_blender.core import body as B
from r2et_blender.core.convex_hull import HullError, convex_hull
from r2et_blender.paths import REPO_ROOT

CHARACTERS = REPO_ROOT / "assets" / "characters"


def _plane_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance from a plane [n, d] of either set to its nearest plane in the other."""
    d = np.abs(a[:, None] - b[None]).max(axis=-1)
    return float(max(d.min(axis=1).max(), d.min(axis=0).max()))


def _assert_same_as_scipy(points: np.ndarray) -> None:
    spatial = pytest.importorskip("scipy.spatial")
    ours = convex_hull(points)
    ref = spatial.ConvexHull(points)
    np.testing.assert_array_equal(ours.vertices, np.sort(ref.vertices))
    assert len(ours.faces) == len(ref.simplices)  # 2H - 4 triangles whatever the triangulation
    planes = np.concatenate([ours.normals, ours.offsets[:, None]], axis=1)
    assert _plane_distance(planes, ref.equations) < 1e-9
    assert ours.volume == pytest.approx(ref.volume, rel=1e-9)
    # every point inside (or on) every plane; faces counter-clockwise from outside
    assert (points @ ours.normals.T + ours.offsets).max() < 1e-9
    tri = points[ours.faces]
    area = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert (np.einsum("ij,ij->i", area, ours.normals) > 0).all()


@pytest.mark.parametrize("n", [4, 5, 9, 50, 400, 3000])
@pytest.mark.parametrize("kind", ["gauss", "cube", "sphere"])
def test_random_points_match_scipy(kind, n):
    rng = np.random.default_rng(n)
    if kind == "gauss":
        p = rng.normal(size=(n, 3)) * [0.3, 1.0, 0.1] + [0.0, 1.2, 0.0]
    elif kind == "cube":
        p = rng.uniform(size=(n, 3))
    else:  # every point a vertex
        p = rng.normal(size=(n, 3))
        p /= np.linalg.norm(p, axis=1, keepdims=True)
    _assert_same_as_scipy(p)


def test_degenerate_point_sets_match_scipy():
    grid = np.stack(np.meshgrid(*[np.linspace(0.0, 1.0, 5)] * 3, indexing="ij"), -1).reshape(-1, 3)
    _assert_same_as_scipy(grid)  # 8 corners, points on edges and faces dropped
    _assert_same_as_scipy(np.concatenate([grid, grid[::-1]]))  # duplicates
    _assert_same_as_scipy(grid * 0.1 + [0.3, 1.2, -0.4])
    th = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    cyl = np.concatenate([np.stack([np.cos(th), np.full_like(th, z), np.sin(th)], 1)
                          for z in np.linspace(0, 1, 7)])
    _assert_same_as_scipy(cyl)  # coplanar caps, points on the side lines


def test_flat_and_tiny_inputs():
    with pytest.raises(HullError):
        convex_hull(np.zeros((3, 3)))
    with pytest.raises(HullError):
        convex_hull(np.random.default_rng(0).uniform(size=(50, 2)) @ np.eye(2, 3))  # a plane
    with pytest.raises(HullError):
        convex_hull(np.linspace(0, 1, 20)[:, None] * [1.0, 2.0, 3.0])  # a line
    with pytest.raises(HullError):
        convex_hull(np.ones((10, 3)))
    assert B.part_mesh(np.zeros((3, 3))) is None
    assert B.part_mesh(np.random.default_rng(0).uniform(size=(50, 2)) @ np.eye(2, 3)) is None


def _bundled_parts():
    """Dominant-joint vertex sets of the body parts of two bundled characters (read with bpy)."""
    pytest.importorskip("bpy")
    import bpy

    sys.path.insert(0, str(REPO_ROOT))
    from r2et_blender.blender import file_io, scene_reader

    out = []
    for name in ("obese_man", "thin_woman"):
        bpy.ops.wm.read_homefile(use_empty=True)
        arm = file_io.pick_armature(file_io.import_file(CHARACTERS / f"{name}.glb"), role="target")
        ch = scene_reader.read_character(arm)
        dom = B.dominant_joint(ch.weights)
        for j in B.BODY_PART_JOINTS:
            out.append((f"{name}/{j}", np.asarray(ch.vertices, np.float64)[dom == j]))
    return out


def test_bundled_character_parts_match_scipy():
    parts = _bundled_parts()
    assert len(parts) == 10
    for name, points in parts:
        assert len(points) >= 4, name
        _assert_same_as_scipy(points)


@pytest.fixture
def without_scipy(monkeypatch):
    """scipy made unimportable, as in a stock Blender."""
    for name in list(sys.modules):
        if name == "scipy" or name.startswith("scipy."):
            monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "scipy", None)
    monkeypatch.setitem(sys.modules, "scipy.spatial", None)
    with pytest.raises(ImportError):
        import scipy.spatial  # noqa: F401


def test_outside_distance_without_scipy_is_exact(without_scipy):
    rng = np.random.default_rng(3)
    p = rng.normal(size=(600, 3)) * [0.15, 0.2, 0.1]
    mesh = B.part_mesh(p, 2)
    lo, hi = mesh.bounds
    x = rng.uniform(lo - 0.3, hi + 0.3, size=(400, 3))
    ref = B.exact_outside_distance(x, mesh)
    np.testing.assert_allclose(B.outside_distance(x, mesh), ref, atol=1e-9)
    np.testing.assert_allclose(B.outside_distance(x, mesh, cap=0.05, max_radius=0.01),
                               np.minimum(ref, 0.05), atol=1e-9)


def test_nearest_numpy_matches_brute_force():
    rng = np.random.default_rng(4)
    c, x = rng.normal(size=(500, 3)), rng.normal(size=(300, 3))
    got = B._nearest_numpy(c, x, 6)
    d = np.linalg.norm(x[:, None] - c[None], axis=-1)
    np.testing.assert_array_equal(np.sort(got, axis=1), np.sort(np.argsort(d, axis=1)[:, :6], axis=1))
