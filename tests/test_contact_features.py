"""Contact features (core.contact_features) and their torch twin (training.contact)."""
from __future__ import annotations

import numpy as np
import pytest

from r2et_blender.core import body, contact_features as CF, kinematics, metrics, skeleton
from r2et_blender.core import quaternion as Q

J = skeleton.JOINT_INDEX


def _random_rotations(rng, n: int, amplitude: float) -> np.ndarray:
    axis = rng.normal(size=(n, 3))
    return Q.from_axis_angle(axis / np.linalg.norm(axis, axis=1, keepdims=True), rng.uniform(-amplitude, amplitude, n))


def arm_poses(n: int, seed: int = 0) -> np.ndarray:
    """Random poses: every other one folds both forearms in front of the torso (hands often inside
    it), the others swing the arms anywhere; spine bent a little."""
    rng = np.random.default_rng(seed)
    q = np.zeros((n, skeleton.NUM_JOINTS, 4))
    q[..., 0] = 1.0
    folded = np.arange(n) % 2 == 0
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        arm, fore = J[f"{side}Arm"], J[f"{side}ForeArm"]
        down = Q.from_axis_angle([0.0, 0.0, 1.0], -1.3 * sign)
        bend = Q.from_axis_angle(np.array([0.0, 1.0, 0.0]), sign * rng.uniform(-2.8, -1.6, n))
        q[:, arm] = np.where(folded[:, None], Q.multiply(_random_rotations(rng, n, 0.3), down),
                             _random_rotations(rng, n, 1.6))
        q[:, fore] = np.where(folded[:, None], bend, _random_rotations(rng, n, 2.0))
    q[:, J["Spine1"]] = _random_rotations(rng, n, 0.3)
    return q


def reference_signed(broad_geo: CF.ContactGeometry, broad_character, q: np.ndarray) -> np.ndarray:
    """(T, R) exact signed distances of each region's nearest sample point to the coarse hulls,
    from the posed sample points (metrics.skin) and the exact hull distances (core.body)."""
    world, pos = kinematics.forward_kinematics(q, broad_character.offsets, root_position=np.zeros((len(q), 3)))
    r, k = broad_geo.points.shape[:2]
    x = metrics.skin(broad_geo.points.reshape(-1, 3), broad_geo.point_weights.reshape(r * k, -1), broad_geo.tpose_positions,
                     world, pos)                                               # (T, N, 3)
    per_part = []
    for hull in broad_geo.hulls:
        j = hull.joint
        rot = Q.to_matrix(world[:, j])                                        # (T, 3, 3)
        xt = np.einsum("tba,tnb->tna", rot, x - pos[:, j, None]) + broad_geo.tpose_positions[j]
        flat = xt.reshape(-1, 3)
        inside = body.exact_inside_distance(flat, hull)
        outside = body.exact_outside_distance(flat, hull)
        per_part.append(np.where(inside > 0, -inside, outside).reshape(len(q), -1))
    d = np.min(per_part, axis=0).reshape(len(q), r, k)
    d = np.where(broad_geo.point_valid, d, np.inf)
    return d.min(axis=-1)


def test_geometry_samples_every_region_and_the_torso(broad_geo):
    assert broad_geo.points.shape == (len(CF.REGIONS), CF.POINTS_PER_REGION, 3)
    assert broad_geo.point_valid.all()
    assert set(broad_geo.part_joints.tolist()) == {0, 1, 2, 3, 5}
    # the sample points of a region are vertices of that region's joint
    dom = np.argmax(broad_geo.point_weights, axis=-1)
    for r, j in enumerate(CF.REGION_JOINTS):
        assert (dom[r] == j).all()
    # farthest-point samples are distinct
    assert len(np.unique(broad_geo.points[0].round(6), axis=0)) == CF.POINTS_PER_REGION


def test_distances_are_exact_inside_and_a_lower_bound_outside(broad_geo, broad_character):
    q = arm_poses(48)
    d, n = CF.region_distances(broad_geo, q)
    ref = reference_signed(broad_geo, broad_character, q)
    assert (ref < 0).any() and (ref > 0).any(), "the poses should put some hands inside the torso"
    inside = ref < 0
    np.testing.assert_allclose(d[inside], ref[inside], atol=1e-6)
    assert (d[~inside] > -1e-6).all() and (d[~inside] <= ref[~inside] + 1e-6).all()
    # close to the body the plane distance is a good estimate of the true one
    near = (ref > 0) & (ref < 0.03)
    if near.any():
        assert np.abs(d[near] - ref[near]).max() < 0.02
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-9)
    hands_d, hands_n = CF.region_distances(broad_geo, q, regions=2)     # the source's regions only
    np.testing.assert_array_equal(hands_d, d[:, :2])
    np.testing.assert_array_equal(hands_n, n[:, :2])


def test_a_hand_folded_into_the_belly_is_inside_and_its_normal_points_out(broad_geo, broad_character):
    # left arm down and forward, the elbow bending by growing angles: the hand ends in the belly
    q = np.zeros((12, skeleton.NUM_JOINTS, 4))
    q[..., 0] = 1.0
    q[:, J["LeftArm"]] = Q.multiply(Q.from_axis_angle([1.0, 0.0, 0.0], 0.9), Q.from_axis_angle([0.0, 0.0, 1.0], -1.1))
    q[:, J["LeftForeArm"]] = Q.from_axis_angle(np.array([0.0, 1.0, 0.0]), np.linspace(0.0, -3.0, 12))
    d, n = CF.region_distances(broad_geo, q)
    ref = reference_signed(broad_geo, broad_character, q)
    hand = CF.REGIONS.index("left_hand")
    assert ref[0, hand] > 0 and ref[-1, hand] < 0
    np.testing.assert_allclose(d[ref[:, hand] < 0, hand], ref[ref[:, hand] < 0, hand], atol=1e-6)
    # while inside, the body's outward normal at the hand points away from the torso's axis
    world, pos = kinematics.forward_kinematics(q, broad_character.offsets, root_position=np.zeros((12, 3)))
    last = -1
    radial = pos[last, J["LeftHand"]] - pos[last, J["Spine1"]]
    radial[1] = 0.0
    assert np.dot(n[last, hand], radial) > 0


def test_distances_do_not_depend_on_the_root_and_normals_turn_with_it(broad_geo):
    q = arm_poses(10, seed=3)
    turn = Q.from_axis_angle([0.0, 1.0, 0.0], 0.9)
    q2 = q.copy()
    q2[:, 0] = Q.multiply(turn, q[:, 0])
    d1, n1 = CF.region_distances(broad_geo, q)
    d2, n2 = CF.region_distances(broad_geo, q2)
    np.testing.assert_allclose(d1, d2, atol=1e-6)
    np.testing.assert_allclose(n2, Q.rotate(turn, n1), atol=1e-9)


def test_feature_vector_layout_scaling_and_unknown_source(broad_geo):
    q = arm_poses(6, seed=1)
    f = CF.features(broad_geo, q, broad_geo, q)
    assert f.shape == (6, CF.NUM_FEATURES)
    d, n = CF.region_distances(broad_geo, q)
    nr = len(CF.REGIONS)
    np.testing.assert_allclose(f[:, :nr], np.clip(d / broad_geo.height * CF.DISTANCE_SCALE, -1, 1))
    np.testing.assert_allclose(f[:, nr:4 * nr], n.reshape(6, -1))
    np.testing.assert_allclose(f[:, 4 * nr:4 * nr + 2], f[:, :2])   # same body and pose for both
    assert (f[:, -1] == 1).all()
    unknown = CF.features(broad_geo, q)
    assert (unknown[:, -3:] == 0).all()
    np.testing.assert_array_equal(unknown[:, :4 * nr], f[:, :4 * nr])
    far = CF.absent((2, 3))
    assert far.shape == (2, 3, CF.NUM_FEATURES) and (far[..., :nr] == 1).all() and (far[..., nr:] == 0).all()


def test_a_character_without_body_parts_is_far_everywhere(broad_character):
    w = np.zeros_like(broad_character.weights)
    w[:, J["LeftHand"]] = 1.0          # every vertex on the hand: no torso, no hulls
    broad_geo = CF.geometry(broad_character.offsets, broad_character.vertices, w)
    d, n = CF.region_distances(broad_geo, arm_poses(3))
    assert np.isinf(d).all() and (n == 0).all()
    f = CF.features(broad_geo, arm_poses(3))
    assert (f[:, :4] == 1).all()


def test_torch_twin_matches_numpy(broad_geo, broad_character):
    torch = pytest.importorskip("torch")
    from r2et_blender.training.contact import TorchContactGeometry, batch_features, region_distances

    torch.set_num_threads(1)
    q = arm_poses(2 * 7 * 5, seed=2)
    tg = TorchContactGeometry(broad_geo)
    d_t, n_t = region_distances(tg, torch.as_tensor(q, dtype=torch.float32))
    d, n = CF.region_distances(broad_geo, q)
    np.testing.assert_allclose(d_t.numpy(), d, atol=2e-5)
    np.testing.assert_allclose(n_t.numpy(), n, atol=2e-4)
    # a batch: 2 samples × 35 frames; target = geometry 0, source = geometry 0 (sample 1 hidden)
    qt = torch.as_tensor(q, dtype=torch.float32).reshape(2, 35, skeleton.NUM_JOINTS, 4)
    qs = qt.flip(1)
    f = batch_features(qt, [0, 0], qs, [0, 0], [tg], source_known=torch.tensor([True, False]))
    want0 = CF.features(broad_geo, q.reshape(2, 35, 22, 4)[0], broad_geo, q.reshape(2, 35, 22, 4)[0, ::-1])
    want1 = CF.features(broad_geo, q.reshape(2, 35, 22, 4)[1])
    np.testing.assert_allclose(f[0].numpy(), want0, atol=2e-4)
    np.testing.assert_allclose(f[1].numpy(), want1, atol=2e-4)
    # a target without geometry: the absent features
    f2 = batch_features(qt, [1, 1], qs, [1, 1], [tg, None])
    np.testing.assert_array_equal(f2.numpy(), CF.absent((2, 35)))


def test_geometry_does_not_depend_on_float_noise_of_the_mesh(broad_character):
    """The same mesh with micrometre float noise (what another unit or object scale leaves after
    the importer) gives the same samples and hulls: farthest-point sampling breaks its ties by
    the mesh's order, and the hulls are drawn from the part's vertices, not from its hull's."""
    v = np.asarray(broad_character.vertices, dtype=np.float64)
    w = np.asarray(broad_character.weights)
    rng = np.random.default_rng(3)
    a = CF.geometry(broad_character.offsets, v, w)
    b = CF.geometry(broad_character.offsets, v + rng.normal(scale=4e-6, size=v.shape), w)
    np.testing.assert_allclose(a.points, b.points, atol=2e-5)
    assert [len(h.vertices) for h in a.hulls] == [len(h.vertices) for h in b.hulls]
    for ha, hb in zip(a.hulls, b.hulls):
        np.testing.assert_allclose(ha.vertices, hb.vertices, atol=2e-5)
    # inside the body the distance is exact and so the same; outside it is the largest plane
    # distance, a lower bound that also depends on how the hull's flat sides were cut into triangles
    q = arm_poses(120)
    da, db = CF.region_distances(a, q)[0], CF.region_distances(b, q)[0]
    inside = (da < 0) & (db < 0)
    assert inside.sum() > 20
    np.testing.assert_allclose(da[inside], db[inside], atol=1e-4)
    assert np.array_equal(da < -1e-3, db < -1e-3)


def test_farthest_points_ties_are_broken_by_the_point_not_by_float_noise():
    """A ring of equal distances, with noise far below the tie: always the same picks, by the
    rule (largest |x|, then y, then the lowest index)."""
    ring = np.stack([np.cos(np.arange(8) * np.pi / 4), np.sin(np.arange(8) * np.pi / 4), np.zeros(8)], axis=-1)
    rng = np.random.default_rng(0)
    picks = {tuple(CF.farthest_points(ring + rng.normal(scale=1e-7, size=ring.shape), 3)) for _ in range(20)}
    assert picks == {(0, 4, 2)}
