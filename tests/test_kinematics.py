"""Tests for r2et_blender.core.kinematics."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from r2et_blender.core import quaternion as Q
from r2et_blender.core.kinematics import forward_kinematics, local_from_world, repose_subtree, rest_positions, subtree
from r2et_blender.core.skeleton import NUM_JOINTS, PARENTS

SETTINGS = settings(max_examples=20, deadline=None)
seeds = st.integers(min_value=0, max_value=2**32 - 1)


def random_offsets(rng, lead=()):
    offs = rng.normal(scale=0.2, size=lead + (NUM_JOINTS, 3))
    offs[..., 0, :] += [0.0, 1.0, 0.0]  # root roughly at hip height
    return offs


def random_rotations(rng, lead=()):
    return Q.normalize(rng.normal(size=lead + (NUM_JOINTS, 4)))


def brute_force_fk(local, offsets, parents, root):
    """Per-sample 4x4 homogeneous matrix chain: T_j = T_parent @ [R_j | o_j]."""
    lead = local.shape[:-2]
    flat_q = local.reshape(-1, len(parents), 4)
    flat_o = np.broadcast_to(offsets, lead + offsets.shape[-2:]).reshape(-1, len(parents), 3)
    flat_r = np.broadcast_to(root, lead + (3,)).reshape(-1, 3)
    rots = np.empty(flat_q.shape[:2] + (3, 3))
    pos = np.empty(flat_q.shape[:2] + (3,))
    for n in range(flat_q.shape[0]):
        world = []
        for j, p in enumerate(parents):
            local_t = np.eye(4)
            local_t[:3, :3] = Q.to_matrix(flat_q[n, j])
            local_t[:3, 3] = flat_r[n] if p < 0 else flat_o[n, j]
            world.append(local_t if p < 0 else world[p] @ local_t)
            rots[n, j] = world[j][:3, :3]
            pos[n, j] = world[j][:3, 3]
    return rots.reshape(lead + rots.shape[1:]), pos.reshape(lead + pos.shape[1:])


def test_identity_rotations_give_rest_pose():
    rng = np.random.default_rng(0)
    offs = random_offsets(rng)
    world, pos = forward_kinematics(Q.identity((NUM_JOINTS,)), offs)
    np.testing.assert_allclose(pos, rest_positions(offs), atol=1e-12)
    np.testing.assert_allclose(world, Q.identity((NUM_JOINTS,)))
    # Rest positions are the offset sums along each chain.
    expected = np.zeros((NUM_JOINTS, 3))
    for j, p in enumerate(PARENTS):
        expected[j] = offs[j] + (expected[p] if p >= 0 else 0)
    np.testing.assert_allclose(rest_positions(offs), expected, atol=1e-12)
    # Root position override.
    _, pos2 = forward_kinematics(Q.identity((NUM_JOINTS,)), offs, root_position=[1.0, 2.0, 3.0])
    np.testing.assert_allclose(pos2 - pos, np.broadcast_to([1.0, 2.0, 3.0] - offs[0], pos.shape), atol=1e-12)


@SETTINGS
@given(seeds)
def test_fk_matches_matrix_chain(seed):
    rng = np.random.default_rng(seed)
    local = random_rotations(rng, (3, 2))
    offs = random_offsets(rng)  # fewer leading dims than the rotations
    root = rng.normal(size=(3, 2, 3))
    world, pos = forward_kinematics(local, offs, root_position=root)
    assert world.shape == (3, 2, NUM_JOINTS, 4) and pos.shape == (3, 2, NUM_JOINTS, 3)
    rots_bf, pos_bf = brute_force_fk(local, offs, PARENTS, root)
    np.testing.assert_allclose(Q.to_matrix(world), rots_bf, atol=1e-12)
    np.testing.assert_allclose(pos, pos_bf, atol=1e-12)
    # Without root_position the root sits at offsets[0].
    _, pos0 = forward_kinematics(local, offs)
    np.testing.assert_allclose(pos0[..., 0, :], np.broadcast_to(offs[0], (3, 2, 3)))
    np.testing.assert_allclose(pos0 - pos0[..., :1, :], pos - pos[..., :1, :], atol=1e-12)


@SETTINGS
@given(seeds)
def test_fk_preserves_bone_lengths(seed):
    rng = np.random.default_rng(seed)
    offs = random_offsets(rng, (4,))
    _, pos = forward_kinematics(random_rotations(rng, (4,)), offs)
    for j, p in enumerate(PARENTS):
        if p >= 0:
            np.testing.assert_allclose(
                np.linalg.norm(pos[:, j] - pos[:, p], axis=-1), np.linalg.norm(offs[:, j], axis=-1)
            )


@SETTINGS
@given(seeds)
def test_local_from_world_inverts_fk(seed):
    rng = np.random.default_rng(seed)
    local = random_rotations(rng, (5,))
    world, _ = forward_kinematics(local, random_offsets(rng))
    back = local_from_world(world)
    assert back.shape == local.shape
    np.testing.assert_allclose(np.abs(np.sum(back * local, axis=-1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(back, local, atol=1e-12)  # exact, signs included
    # And FK of the recovered locals reproduces the world rotations.
    world2, _ = forward_kinematics(back, random_offsets(rng))
    np.testing.assert_allclose(world2, world, atol=1e-12)


def test_custom_parents_and_validation():
    parents = (-1, 0, 1, 0)
    offs = np.array([[0, 1, 0], [0, 1, 0], [1, 0, 0], [0, 0, 1]], dtype=float)
    q = Q.identity((4,))
    q[1] = Q.from_axis_angle([0, 0, 1], np.pi / 2)  # joint 1 turns +X into +Y
    world, pos = forward_kinematics(q, offs, parents)
    np.testing.assert_allclose(pos, [[0, 1, 0], [0, 2, 0], [0, 3, 0], [0, 1, 1]], atol=1e-12)
    np.testing.assert_allclose(world[2], q[1], atol=1e-12)
    with pytest.raises(ValueError):
        forward_kinematics(q, offs, (-1, 2, 0, 0))  # parent after child
    with pytest.raises(ValueError):
        forward_kinematics(q, offs, (-1, 0, 1))  # wrong length
    with pytest.raises(ValueError):
        rest_positions(offs, (0, -1, 1, 0))
    with pytest.raises(ValueError):
        local_from_world(world, (-1, 0, -1, 0))


def test_float32_kept():
    rng = np.random.default_rng(3)
    world, pos = forward_kinematics(random_rotations(rng).astype(np.float32), random_offsets(rng).astype(np.float32))
    assert world.dtype == np.float32 and pos.dtype == np.float32


def _random_pose(rng, lead, dtype=np.float64):
    q = Q.normalize(rng.normal(size=lead + (NUM_JOINTS, 4))).astype(dtype)
    offsets = rng.normal(size=(NUM_JOINTS, 3)).astype(dtype)
    return q, offsets


@pytest.mark.parametrize("joints", [(15, 16, 17), (14,), (1, 2, 3, 4, 5), (10, 11, 12, 13), (21,)])
def test_repose_subtree_equals_full_forward_kinematics(joints):
    """Re-posing a limb from a known pose gives what a whole forward kinematics gives, for trials
    batched against one base (S, T) against (T,), and leaves the base untouched."""
    rng = np.random.default_rng(len(joints))
    base, offsets = _random_pose(rng, (6,))
    world, pos = forward_kinematics(base, offsets, root_position=np.zeros((6, 3)))
    trials = np.repeat(base[None], 3, axis=0)
    trials[:, :, list(joints)] = Q.normalize(rng.normal(size=(3, 6, len(joints), 4)))
    w_before, p_before = world.copy(), pos.copy()
    w_sub, p_sub = repose_subtree(world, pos, trials, offsets, joints)
    w_full, p_full = forward_kinematics(trials, offsets, root_position=np.zeros((3, 6, 3)))
    np.testing.assert_allclose(p_sub, p_full, atol=1e-12)
    np.testing.assert_allclose(w_sub, w_full, atol=1e-12)
    np.testing.assert_array_equal(world, w_before)
    np.testing.assert_array_equal(pos, p_before)
    untouched = [j for j in range(NUM_JOINTS) if j not in subtree(joints)]
    np.testing.assert_array_equal(w_sub[:, :, untouched], np.broadcast_to(world[:, untouched], w_sub[:, :, untouched].shape))


def test_subtree_and_root_refused():
    assert subtree((15,)) == (15, 16, 17)
    assert subtree((0,)) == tuple(range(NUM_JOINTS))
    for j in range(1, NUM_JOINTS):  # parents precede their children, every child is inside
        assert all(k == j or PARENTS[k] in subtree((j,)) for k in subtree((j,)))
    q, offsets = _random_pose(np.random.default_rng(0), (2,))
    world, pos = forward_kinematics(q, offsets)
    with pytest.raises(ValueError, match="root"):
        repose_subtree(world, pos, q, offsets, (0, 1))


def test_forward_kinematics_broadcasts_per_pose_offsets_and_roots():
    """Per-pose offsets (B, 1, J, 3) and roots (T, 3) broadcast against (B, T, J, 4) as the
    chained single-pose definition says."""
    rng = np.random.default_rng(3)
    q = Q.normalize(rng.normal(size=(2, 4, NUM_JOINTS, 4)))
    offsets = rng.normal(size=(2, 1, NUM_JOINTS, 3))
    root = rng.normal(size=(4, 3))
    world, pos = forward_kinematics(q, offsets, root_position=root)
    assert world.shape == (2, 4, NUM_JOINTS, 4) and pos.shape == (2, 4, NUM_JOINTS, 3)
    for b in range(2):
        for t in range(4):
            w1, p1 = forward_kinematics(q[b, t], offsets[b, 0], root_position=root[t])
            np.testing.assert_allclose(world[b, t], w1, atol=1e-12)
            np.testing.assert_allclose(pos[b, t], p1, atol=1e-12)


def test_world_from_local_is_forward_kinematics_rotations_and_inverts_local_from_world():
    from r2et_blender.core.kinematics import world_from_local

    rng = np.random.default_rng(5)
    local = Q.normalize(rng.normal(size=(7, NUM_JOINTS, 4)))
    world = world_from_local(local)
    np.testing.assert_allclose(world, forward_kinematics(local, rng.normal(size=(NUM_JOINTS, 3)))[0], atol=1e-12)
    np.testing.assert_allclose(Q.standardize(local_from_world(world)), Q.standardize(local), atol=1e-12)
