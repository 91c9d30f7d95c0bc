"""Tests for r2et_blender.core.body: vertex sets, shape descriptor φ, part meshes, exact
distances and the body distance fields (sampled through r2et.torch_ops.FieldSampler)."""
from __future__ import annotations

import io
import time

import numpy as np
import pytest

from r2et_blender.core import body as B
from r2et_blender.core import kinematics
from r2et_blender.core import quaternion as Q
from r2et_blender.core import skeleton
from r2et_blender.core.types import Character

# ----------------------------------------------------------------------------- synthetic body


def uv_ellipsoid(centre, axes, n_lat, n_lon):
    """Closed UV ellipsoid: (2 + (n_lat - 2) n_lon) vertices and its triangles."""
    th = np.linspace(0, np.pi, n_lat)[1:-1]
    ph = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    t, p = np.meshgrid(th, ph, indexing="ij")
    unit = np.stack([np.sin(t) * np.cos(p), np.cos(t), np.sin(t) * np.sin(p)], -1).reshape(-1, 3)
    unit = np.concatenate([[[0.0, 1.0, 0.0]], unit, [[0.0, -1.0, 0.0]]])
    rings = n_lat - 2
    last = len(unit) - 1

    def idx(i, j):
        return 1 + i * n_lon + (j % n_lon)

    faces = []
    for j in range(n_lon):
        faces.append((0, idx(0, j + 1), idx(0, j)))
        faces.append((last, idx(rings - 1, j), idx(rings - 1, j + 1)))
    for i in range(rings - 1):
        for j in range(n_lon):
            a, b, c, d = idx(i, j), idx(i, j + 1), idx(i + 1, j), idx(i + 1, j + 1)
            faces += [(a, b, d), (a, d, c)]
    return np.asarray(centre) + unit * np.asarray(axes), np.asarray(faces, dtype=np.int64)


def synthetic_offsets():
    offs = np.zeros((skeleton.NUM_JOINTS, 3))
    offs[0] = [0.0, 1.0, 0.0]
    offs[1:6] = [[0, 0.1, 0], [0, 0.1, 0], [0, 0.1, 0], [0, 0.15, 0], [0, 0.1, 0]]
    for side, s in ((6, 1), (10, -1)):  # legs
        offs[side:side + 4] = [[0.09 * s, -0.05, 0], [0, -0.42, 0], [0, -0.42, 0], [0, -0.05, 0.12]]
    for side, s in ((14, 1), (18, -1)):  # arms
        offs[side:side + 4] = [[0.05 * s, 0.08, 0], [0.12 * s, 0, 0], [0.27 * s, 0, 0], [0.25 * s, 0, 0]]
    return offs


def synthetic_body(torso=(102, 120), head=(52, 60), spine1=True):
    """An ellipsoid torso split into Hips/Spine/Spine1/Spine2 bands by height (soft weights,
    dominant joint clear) and an ellipsoid head, ~15k vertices by default. Every vertex lies on
    its part's hull (a worst case for the hull sizes). Without ``spine1`` the Spine1 band is
    weighted to Spine (a rig without Spine1)."""
    offs = synthetic_offsets()
    tpose = kinematics.rest_positions(offs)
    tv, tf = uv_ellipsoid([0, 1.2, 0], [0.17, 0.28, 0.12], *torso)
    hv, hf = uv_ellipsoid([0, 1.66, 0], [0.10, 0.12, 0.11], *head)
    v = np.concatenate([tv, hv])
    f = np.concatenate([tf, hf + len(tv)])
    w = np.zeros((len(v), skeleton.NUM_JOINTS))
    band = np.digitize(tv[:, 1], [1.05, 1.15, 1.25])  # 0..3 → Hips, Spine, Spine1, Spine2
    if not spine1:
        band[band == 2] = 1
    rows = np.arange(len(tv))
    w[rows, band] = 0.8
    w[rows, np.where(band == 3, 4, band + 1)] += 0.2
    w[len(tv):, 5] = 1.0
    return v, f, w, tpose


@pytest.fixture(scope="module")
def body_data():
    return synthetic_body()


@pytest.fixture(scope="module")
def built(body_data):
    v, f, w, tp = body_data
    t0 = time.perf_counter()
    fields = B.build_body_fields(v, f, w, tp, resolution=32, truncation=0.2)
    return fields, time.perf_counter() - t0


def random_pose(rng, tpose):
    """World rotations (22, 4) and positions (22, 3) of a random rigid motion per joint."""
    q = Q.normalize(rng.normal(size=(skeleton.NUM_JOINTS, 4)))
    pos = tpose + rng.normal(scale=0.3, size=tpose.shape)
    return q, pos


def pose_points(x_tpose, joint, q, pos, tpose):
    """Move T-pose-frame points with joint ``joint``'s rigid transform."""
    return (x_tpose - tpose[joint]) @ Q.to_matrix(q[joint]).T + pos[joint]


# ----------------------------------------------------------------------------- φ, vertex sets


def box(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    c = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=float)
    return lo + c * (hi - lo)


def test_shape_descriptor_hand_made():
    hips = box([-0.2, 0.9, -0.1], [0.2, 1.1, 0.1])        # 0.4 x 0.2 x 0.2
    head = box([-0.1, 1.5, -0.05], [0.1, 1.8, 0.15])       # 0.2 x 0.3 x 0.2
    hand = np.array([[0.7, 1.4, 0.0]])                     # single vertex: zero extent
    v = np.concatenate([hips, head, hand])
    w = np.zeros((len(v), 22))
    w[:8, 0] = 0.6
    w[:8, 1] = 0.4                                         # Spine never dominant
    w[8:16, 5] = 1.0
    w[16, 17] = 1.0
    phi = B.shape_descriptor(v, w)
    total = np.array([0.9, 0.9, 0.25])                     # x −0.2..0.7, y 0.9..1.8, z −0.1..0.15
    np.testing.assert_allclose(phi[0], np.array([0.4, 0.2, 0.2]) / total)
    np.testing.assert_allclose(phi[5], np.array([0.2, 0.3, 0.2]) / total)
    np.testing.assert_array_equal(phi[17], 0.0)
    others = np.setdiff1d(np.arange(22), [0, 5, 17])
    np.testing.assert_array_equal(phi[others], 0.0)
    assert phi.shape == (22, 3)


def test_dominant_joint_and_vertex_sets():
    rng = np.random.default_rng(0)
    dom_true = np.arange(22).repeat(3)
    w = rng.uniform(0, 0.3, size=(len(dom_true), 22))
    w[np.arange(len(dom_true)), dom_true] = 0.9
    w = np.concatenate([w, np.zeros((1, 22))])             # a vertex without weights
    dom = B.dominant_joint(w)
    np.testing.assert_array_equal(dom[:-1], dom_true)
    assert dom[-1] == -1
    sets = B.vertex_sets(w)
    assert set(sets) == set(skeleton.VERTEX_SETS)
    for name, joints in skeleton.VERTEX_SETS.items():
        np.testing.assert_array_equal(sets[name], np.flatnonzero(np.isin(dom_true, joints)))
    # hands are inside the arm sets; neck and shoulders in none
    assert set(sets["hands"]) <= set(sets["left_arm"]) | set(sets["right_arm"])
    everything = np.concatenate(list(sets.values()))
    for j in (4, 14, 18):
        assert not np.isin(np.flatnonzero(dom_true == j), everything).any()
    assert len(w) - 1 not in everything
    with pytest.raises(ValueError):
        B.dominant_joint(np.zeros((3, 21)))


# ----------------------------------------------------------------------------- exact distances


def test_exact_distances_cube():
    mesh = B.part_mesh(box([0, 0, 0], [1, 2, 3]))
    assert mesh is not None and len(mesh.faces) == 12 and len(mesh.vertices) == 8
    pts = np.array([
        [0.5, 1.0, 1.5],     # centre: nearest face x = 0 / x = 1
        [0.9, 1.0, 1.5],
        [2.0, 1.0, 1.5],     # face region
        [2.0, 3.0, 1.5],     # edge region
        [-1.0, -2.0, 5.0],   # corner region
        [1.0, 1.0, 1.0],     # on the surface
    ])
    np.testing.assert_allclose(B.exact_inside_distance(pts, mesh), [0.5, 0.1, 0, 0, 0, 0], atol=1e-12)
    out = [0, 0, 1.0, np.sqrt(2.0), 3.0, 0]
    np.testing.assert_allclose(B.exact_outside_distance(pts, mesh), out, atol=1e-12)
    np.testing.assert_allclose(B.outside_distance(pts, mesh), out, atol=1e-9)
    # outward orientation of the triangles
    tri = mesh.triangles()
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(np.einsum("ij,ij->i", n, mesh.normals) > 0)
    assert B.part_mesh(np.zeros((3, 3))) is None                               # < 4 points
    assert B.part_mesh(np.c_[np.random.default_rng(0).random((10, 2)), np.zeros(10)]) is None  # flat


def test_exact_distances_against_trimesh():
    """Independent references: trimesh's brute-force closest points (unsigned distance) and
    scipy's Delaunay point location (inside / outside)."""
    trimesh = pytest.importorskip("trimesh")
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(1)
    mesh = B.part_mesh(rng.normal(size=(200, 3)) * [0.2, 0.1, 0.15])
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    assert tm.is_watertight and tm.is_winding_consistent and tm.volume > 0
    pts = rng.normal(size=(400, 3)) * 0.25
    _, dist, _ = trimesh.proximity.closest_point_naive(tm, pts)
    inside = Delaunay(mesh.vertices).find_simplex(pts) >= 0
    assert 0.1 < inside.mean() < 0.9
    np.testing.assert_allclose(B.exact_inside_distance(pts, mesh), np.where(inside, dist, 0), atol=1e-9)
    np.testing.assert_allclose(B.exact_outside_distance(pts, mesh), np.where(inside, 0, dist), atol=1e-9)


def test_fast_outside_distance_is_exact():
    v, _, w, _ = synthetic_body(torso=(62, 80), head=(32, 40))
    rng = np.random.default_rng(2)
    for mesh in B.part_meshes(v, w):
        lo, hi = mesh.bounds
        pts = rng.uniform(lo - 0.4, hi + 0.4, size=(300, 3))
        ref = B.exact_outside_distance(pts, mesh)
        np.testing.assert_allclose(B.outside_distance(pts, mesh), ref, atol=1e-9)
        np.testing.assert_allclose(B.outside_distance(pts, mesh, cap=0.1), np.minimum(ref, 0.1), atol=1e-9)


# ----------------------------------------------------------------------------- fields


def test_build_parts_and_time(built, body_data):
    fields, seconds = built
    v = body_data[0]
    assert len(v) >= 15000
    assert fields.names == B.BODY_PARTS
    np.testing.assert_array_equal(fields.joints, [0, 1, 2, 3, 5])
    assert fields.inside.shape == fields.outside.shape == (5, 32, 32, 32)
    assert fields.inside.dtype == fields.outside.dtype == np.float32
    np.testing.assert_allclose(fields.tpose_positions, body_data[3][[0, 1, 2, 3, 5]])
    # boxes: the inside box holds the part, the outside box the part + truncation
    for p, mesh in enumerate(fields.meshes):
        lo, hi = mesh.bounds
        ilo, ihi = fields.box("inside")
        olo, ohi = fields.box("outside")
        assert np.all(ilo[p] < lo) and np.all(ihi[p] > hi)
        assert np.all(olo[p] < lo - fields.truncation) and np.all(ohi[p] > hi + fields.truncation)
    print(f"build 32^3 x 5 parts on {len(v)} vertices: {seconds:.2f} s")  # (a benchmark's figure, not a test)


def test_missing_part_is_skipped():
    v, f, w, tp = synthetic_body(torso=(40, 40), head=(20, 20), spine1=False)
    fields = B.build_body_fields(v, f, w, tp, resolution=12)
    assert fields.names == ("Hips", "Spine", "Spine2", "Head")
    assert fields.inside.shape == (4, 12, 12, 12)


def test_build_from_character():
    v, f, w, _ = synthetic_body(torso=(30, 30), head=(16, 16))
    ch = Character("synthetic", synthetic_offsets(), np.ones(22, bool), v.astype(np.float32),
                   f.astype(np.int32), w.astype(np.float32))
    a = B.build_body_fields(ch, resolution=10)
    b = B.build_body_fields(v, f, w, kinematics.rest_positions(synthetic_offsets()), resolution=10)
    np.testing.assert_allclose(a.inside, b.inside, atol=1e-6)
    np.testing.assert_allclose(a.outside, b.outside, atol=1e-6)


def test_grid_nodes_are_exact(built):
    """Grid node values are the exact distances (outside ones clamped to the cap)."""
    fields, _ = built
    rng = np.random.default_rng(3)
    res = fields.resolution
    for p, mesh in enumerate(fields.meshes):
        sel = rng.choice(res ** 3, 600, replace=False)
        nodes = B._grid_nodes(fields.inside_origin[p], fields.inside_voxel[p], res)[sel]
        np.testing.assert_allclose(fields.inside[p].reshape(-1)[sel], B.exact_inside_distance(nodes, mesh),
                                   atol=1e-6)
        nodes = B._grid_nodes(fields.outside_origin[p], fields.outside_voxel[p], res)[sel]
        ref = np.minimum(B.outside_distance(nodes, mesh), fields.outside_cap[p])
        np.testing.assert_allclose(fields.outside[p].reshape(-1)[sel], ref, atol=1e-6)


def _sampler(fields):
    torch = pytest.importorskip("torch")
    torch.set_num_threads(1)
    from r2et_blender.r2et.torch_ops import FieldSampler
    return torch, FieldSampler(fields, dtype=torch.float64)


@pytest.mark.parametrize("posed", [False, True], ids=["tpose", "posed"])
def test_sampling_matches_exact_distances(built, body_data, posed):
    """Sampled fields vs exact distances to the (posed) part meshes, per part.

    The grids are anisotropic (R nodes per axis over each part's box), so "a voxel" is the
    largest voxel edge of the grid: trilinear interpolation of a 1-Lipschitz distance function
    is then off by at most about half of it where the field has a kink inside a cell (the hull
    surface, the medial axis of the inside field). Every point must be within half a voxel and
    99 % within a quarter.
    """
    fields, _ = built
    tpose = body_data[3]
    rng = np.random.default_rng(10 + posed)
    q, pos = random_pose(rng, tpose) if posed else (Q.identity(22), tpose.copy())
    report = []
    for p, mesh in enumerate(fields.meshes):
        torch, sampler = _sampler(fields.select([mesh.joint]))
        j = mesh.joint
        posed_mesh = B.part_mesh(pose_points(mesh.vertices, j, q, pos, tpose))
        rot_t, pos_t = torch.tensor(q), torch.tensor(pos)
        for kind in ("inside", "outside"):
            lo, hi = (c[p] for c in fields.box(kind))
            x = pose_points(rng.uniform(lo, hi, size=(4000, 3)), j, q, pos, tpose)
            xt = torch.tensor(x)
            if kind == "inside":
                got = sampler.inside(xt, rot_t, pos_t).numpy()
                ref = B.exact_inside_distance(x, posed_mesh)
                keep = np.ones(len(x), bool)
                assert (ref > 0).mean() > 0.2
            else:
                got = sampler.outside(xt, rot_t, pos_t, truncate=False).numpy()
                ref = B.outside_distance(x, posed_mesh)
                keep = ref < fields.truncation
                assert keep.mean() > 0.3 and (ref[keep] > 0).mean() > 0.5
            voxel = getattr(fields, f"{kind}_voxel")[p]
            err = np.abs(got - ref)[keep] / voxel.max()
            report.append(f"{mesh.name}/{kind}: max {err.max():.3f} p99 {np.percentile(err, 99):.3f}"
                          f" (max {np.abs(got - ref)[keep].max() / voxel.min():.3f} min-edge voxels)")
            assert err.max() <= 0.5, report[-1]
            assert np.percentile(err, 99) <= 0.25, report[-1]
    print("\n".join(report))


def test_union_of_parts_posed(built, body_data):
    """The full sampler is the max (inside) / min (outside) over parts, in a skeleton pose."""
    fields, _ = built
    tpose = body_data[3]
    offs = synthetic_offsets()
    rng = np.random.default_rng(20)
    axes = Q.normalize(rng.normal(size=(2, 22, 3)))
    local = Q.from_axis_angle(axes, rng.uniform(-0.4, 0.4, size=(2, 22)))
    world, positions = kinematics.forward_kinematics(local, offs)
    torch, sampler = _sampler(fields)
    for t in range(2):
        xs, meshes = [], []
        for p, mesh in enumerate(fields.meshes):
            lo, hi = (c[p] for c in fields.box("outside"))
            x_t = rng.uniform(lo, hi, size=(500, 3))
            xs.append(pose_points(x_t, mesh.joint, world[t], positions[t], tpose))
            meshes.append(B.part_mesh(pose_points(mesh.vertices, mesh.joint, world[t], positions[t], tpose)))
        x = np.concatenate(xs)
        ins = np.max([B.exact_inside_distance(x, m) for m in meshes], axis=0)
        out = np.min([B.outside_distance(x, m) for m in meshes], axis=0)
        args = torch.tensor(x), torch.tensor(world[t]), torch.tensor(positions[t])
        tol = 0.5 * max(fields.inside_voxel.max(), fields.outside_voxel.max())
        got_in = sampler.inside(*args).numpy()
        assert np.abs(got_in - ins).max() <= tol
        got_out = sampler.outside(*args).numpy()
        near = out < fields.truncation - tol
        assert np.abs(got_out - out)[near].max() <= tol
        far = out > fields.truncation + tol
        assert far.any() and np.all(got_out[far] == 0)


def test_sign_sanity_and_truncation(built, body_data):
    fields, _ = built
    tpose = body_data[3]
    torch, sampler = _sampler(fields)
    rot, pos = torch.tensor(Q.identity(22)), torch.tensor(tpose)
    for p, mesh in enumerate(fields.meshes):
        c = mesh.vertices.mean(axis=0)
        lo, hi = mesh.bounds
        depth = B.exact_inside_distance(c[None], mesh)[0]
        assert depth > 0.03
        above = c + [0.0, 0.0, hi[2] - c[2] + 0.05]           # 5 cm in front of the bounding box
        far = c + [0.0, 0.0, hi[2] - c[2] + 0.5]              # 50 cm in front
        pts = torch.tensor(np.stack([c, above, far]))
        sub = fields.select([mesh.joint])
        _, s = _sampler(sub)
        ins, out = s.inside(pts, rot, pos).numpy(), s.outside(pts, rot, pos).numpy()
        assert ins[0] == pytest.approx(depth, abs=0.5 * fields.inside_voxel[p].max())
        assert out[0] == 0.0 and ins[1] == 0.0 and ins[2] == 0.0
        assert out[1] > 0.03 and out[2] == 0.0
        # the raw outside field saturates at the cap, the truncated term is zero there
        raw = s.outside(pts, rot, pos, truncate=False).numpy()
        assert raw[2] >= fields.truncation
    # a point far from the whole body: no pull, no push
    far = torch.tensor([[3.0, 1.0, 0.0]])
    assert sampler.outside(far, rot, pos).item() == 0.0 and sampler.inside(far, rot, pos).item() == 0.0


def test_save_load_round_trip(built, body_data):
    fields, _ = built
    buf = io.BytesIO()
    np.savez(buf, **B.save(fields))
    buf.seek(0)
    with np.load(buf) as data:
        back = B.load(data)
    assert back.names == fields.names and back.resolution == fields.resolution
    assert B.BodyFields.load(fields.save()).names == fields.names     # method spellings
    assert back.truncation == fields.truncation
    for name in ("joints", "tpose_positions", "inside", "inside_origin", "inside_voxel", "outside",
                 "outside_origin", "outside_voxel", "outside_cap"):
        np.testing.assert_array_equal(getattr(back, name), getattr(fields, name))
    for a, b in zip(back.meshes, fields.meshes):
        assert a.joint == b.joint
        for name in ("vertices", "faces", "normals", "offsets"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    torch, s1 = _sampler(fields)
    _, s2 = _sampler(back)
    _, s3 = _sampler(B.save(fields))                     # the sampler also takes the dict
    x = torch.tensor(np.random.default_rng(4).uniform([-0.4, 0.8, -0.4], [0.4, 1.9, 0.4], (300, 3)))
    rot, pos = torch.tensor(Q.identity(22)), torch.tensor(body_data[3])
    assert torch.equal(s1.inside(x, rot, pos), s2.inside(x, rot, pos))
    assert torch.equal(s1.outside(x, rot, pos), s2.outside(x, rot, pos))
    assert torch.equal(s1.inside(x, rot, pos), s3.inside(x, rot, pos))
