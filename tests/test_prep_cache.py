"""The on-disk cache of per-character preparation (core/prep_cache.py), as the contact geometry
uses it: a hit rebuilds nothing and gives the same geometry, a changed mesh is rebuilt, a corrupt
or foreign file is ignored and replaced."""
from __future__ import annotations

import numpy as np
import pytest

from r2et_blender.core import contact_features, prep_cache


@pytest.fixture
def cache_dir(tmp_path):
    prep_cache.set_directory(tmp_path)
    yield tmp_path
    prep_cache.set_directory(None)


@pytest.fixture
def builds(monkeypatch):
    """Counts the real builds of the contact geometry."""
    calls = []
    real = contact_features._build_geometry

    def counting(*args):
        calls.append(1)
        return real(*args)

    monkeypatch.setattr(contact_features, "_build_geometry", counting)
    return calls


def _same(a: contact_features.ContactGeometry, b: contact_features.ContactGeometry) -> None:
    for name in ("offsets", "tpose_positions", "points", "point_weights", "point_valid", "part_joints",
                 "normals", "plane_offsets", "planes"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.height == b.height and len(a.hulls) == len(b.hulls)
    for ha, hb in zip(a.hulls, b.hulls):
        assert ha.joint == hb.joint
        np.testing.assert_array_equal(ha.faces, hb.faces)
        np.testing.assert_array_equal(ha.vertices, hb.vertices)


def test_hit_gives_the_same_geometry_without_building(cache_dir, builds, broad_character):
    c = broad_character
    first = contact_features.geometry(c.offsets, c.vertices, c.weights)
    again = contact_features.geometry(c.offsets, c.vertices, c.weights)
    assert len(builds) == 1 and len(list(cache_dir.glob("contact-*.npz"))) == 1
    _same(first, again)
    # The features computed from the cached geometry are the same.
    q = np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (3, 22, 1))
    np.testing.assert_array_equal(contact_features.region_distances(first, q)[0],
                                  contact_features.region_distances(again, q)[0])


def test_a_changed_mesh_is_rebuilt(cache_dir, builds, broad_character):
    c = broad_character
    contact_features.geometry(c.offsets, c.vertices, c.weights)
    moved = c.vertices.copy()
    moved[0, 0] += 0.01
    contact_features.geometry(c.offsets, moved, c.weights)
    heavier = c.weights.copy()
    heavier[:, [0, 1]] = heavier[:, [1, 0]]
    contact_features.geometry(c.offsets, c.vertices, heavier)
    assert len(builds) == 3 and len(list(cache_dir.glob("contact-*.npz"))) == 3


def test_a_corrupt_file_is_ignored_and_rewritten(cache_dir, builds, broad_character):
    c = broad_character
    good = contact_features.geometry(c.offsets, c.vertices, c.weights)
    (path,) = cache_dir.glob("contact-*.npz")
    path.write_bytes(b"not an npz file")
    rebuilt = contact_features.geometry(c.offsets, c.vertices, c.weights)
    _same(good, rebuilt)
    assert len(builds) == 2
    # A readable file with the wrong contents (another format) is rebuilt too.
    np.savez(path, points=np.zeros(3))
    _same(good, contact_features.geometry(c.offsets, c.vertices, c.weights))
    assert len(builds) == 3
    contact_features.geometry(c.offsets, c.vertices, c.weights)
    assert len(builds) == 3  # the rewritten file is used again


def test_another_format_version_is_another_key(monkeypatch):
    a = np.arange(6.0)
    key = prep_cache.content_key("contact", a)
    assert prep_cache.content_key("contact", a) == key
    assert prep_cache.content_key("contact", a.astype(np.float32)) != key
    monkeypatch.setattr(prep_cache, "FORMAT_VERSION", prep_cache.FORMAT_VERSION + 1)
    assert prep_cache.content_key("contact", a) != key


def test_an_unwritable_folder_only_costs_the_rebuild(tmp_path, builds, broad_character):
    blocker = tmp_path / "file"
    blocker.write_text("a file where the folder should be")
    prep_cache.set_directory(blocker / "prep")
    try:
        c = broad_character
        contact_features.geometry(c.offsets, c.vertices, c.weights)
        contact_features.geometry(c.offsets, c.vertices, c.weights)
        assert len(builds) == 2
    finally:
        prep_cache.set_directory(None)
