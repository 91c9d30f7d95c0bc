"""Tests for r2et_blender.r2et.torch_ops: quaternions, FK, skinning and field sampling in torch."""
from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from r2et_blender.core import body as B  # noqa: E402
from r2et_blender.core import kinematics  # noqa: E402
from r2et_blender.core import quaternion as Q  # noqa: E402
from r2et_blender.r2et import torch_ops as T  # noqa: E402
from r2et_blender.r2et import torch_quaternion as TQ  # noqa: E402
from r2et_blender.core.skeleton import NUM_JOINTS  # noqa: E402

from test_body import synthetic_body, synthetic_offsets  # noqa: E402


def t64(x):
    return torch.tensor(np.asarray(x), dtype=torch.float64)


def random_quats(rng, shape):
    return Q.normalize(rng.normal(size=tuple(shape) + (4,)))


def test_quaternion_ops_match_numpy():
    rng = np.random.default_rng(0)
    a, b = random_quats(rng, (50,)), random_quats(rng, (50,))
    v = rng.normal(size=(50, 3))
    np.testing.assert_allclose(TQ.multiply(t64(a), t64(b)).numpy(), Q.multiply(a, b), atol=1e-12)
    np.testing.assert_allclose(TQ.rotate(t64(a), t64(v)).numpy(), Q.rotate(a, v), atol=1e-12)
    s = rng.uniform(0.5, 2.0, size=(50, 1))                     # non-unit: rotation without scale
    np.testing.assert_allclose(TQ.rotate(t64(a * s), t64(v)).numpy(), Q.rotate(a * s, v), atol=1e-12)
    np.testing.assert_allclose(TQ.inverse(t64(a * s)).numpy(), Q.inverse(a * s), atol=1e-12)
    np.testing.assert_allclose(TQ.normalize(t64(a * s)).numpy(), a, atol=1e-12)
    np.testing.assert_allclose(TQ.to_matrix(t64(a * s)).numpy(), Q.to_matrix(a), atol=1e-12)
    # broadcasting: one quaternion, many vectors
    np.testing.assert_allclose(TQ.rotate(t64(a[0]), t64(v)).numpy(), Q.rotate(a[0], v), atol=1e-12)
    np.testing.assert_allclose((TQ.to_matrix(t64(a)) @ t64(v)[..., None])[..., 0].numpy(),
                               Q.rotate(a, v), atol=1e-12)


@pytest.mark.parametrize("with_root", [False, True])
def test_forward_kinematics_matches_numpy(with_root):
    rng = np.random.default_rng(1)
    local = random_quats(rng, (4, 3, NUM_JOINTS))
    offsets = rng.normal(scale=0.2, size=(NUM_JOINTS, 3))          # broadcast over (4, 3)
    root = rng.normal(size=(4, 3, 3)) if with_root else None
    w_np, p_np = kinematics.forward_kinematics(local, offsets, root_position=root)
    w_t, p_t = T.forward_kinematics(t64(local), t64(offsets), None if root is None else t64(root))
    assert w_t.shape == (4, 3, NUM_JOINTS, 4) and p_t.shape == (4, 3, NUM_JOINTS, 3)
    np.testing.assert_allclose(w_t.numpy(), w_np, atol=1e-6)
    np.testing.assert_allclose(p_t.numpy(), p_np, atol=1e-6)
    assert np.abs(w_t.numpy() - w_np).max() < 1e-12 and np.abs(p_t.numpy() - p_np).max() < 1e-12


def _skin_reference(verts, weights, tpose, world, positions):
    """Per-joint loop, numpy: Σ_j w_j (R_j (v − P^T_j) + P_j)."""
    out = np.zeros(world.shape[:-2] + verts.shape)
    for j in range(NUM_JOINTS):
        moved = Q.rotate(world[..., j, None, :], verts - tpose[j]) + positions[..., j, None, :]
        out += weights[:, j, None] * moved
    return out


def _skinning_case(rng, num_vertices=40, frames=(2, 3)):
    verts = rng.normal(size=(num_vertices, 3))
    weights = rng.uniform(size=(num_vertices, NUM_JOINTS)) * (rng.uniform(size=(1, NUM_JOINTS)) < 0.5)
    weights[:, 0] += 1e-3
    weights /= weights.sum(1, keepdims=True)
    offsets = rng.normal(scale=0.2, size=(NUM_JOINTS, 3))
    tpose = kinematics.rest_positions(offsets)
    world, positions = kinematics.forward_kinematics(random_quats(rng, frames + (NUM_JOINTS,)), offsets,
                                                     root_position=rng.normal(size=frames + (3,)))
    return verts, weights, tpose, world, positions


def test_skin_identity_returns_tpose_and_matches_reference():
    rng = np.random.default_rng(2)
    verts, weights, tpose, world, positions = _skinning_case(rng)
    rest = t64(np.broadcast_to(tpose, (5,) + tpose.shape))
    ident = T.skin(verts, weights, tpose, t64(Q.identity((5, NUM_JOINTS))), rest)
    assert ident.shape == (5, len(verts), 3)
    np.testing.assert_allclose(ident.numpy(), np.broadcast_to(verts, ident.shape), atol=1e-12)
    got = T.skin(verts, weights, tpose, t64(world), t64(positions))
    ref = _skin_reference(verts, weights, tpose, world, positions)
    np.testing.assert_allclose(got.numpy(), ref, atol=1e-12)
    # a vertex subset, and explicit joints, give the same vertices
    idx = np.array([3, 0, 17, 17, 30])
    sub = T.skin(verts, weights, tpose, t64(world), t64(positions), vertex_indices=idx)
    np.testing.assert_allclose(sub.numpy(), got.numpy()[..., idx, :], atol=1e-12)
    joints = T.active_joints(torch.as_tensor(weights))
    assert len(joints) < NUM_JOINTS
    again = T.skin(t64(verts), t64(weights), t64(tpose), t64(world), t64(positions), joints=joints)
    np.testing.assert_allclose(again.numpy(), got.numpy(), atol=1e-12)
    # float32 in, float32 out
    f32 = T.skin(verts, weights, tpose, torch.tensor(world, dtype=torch.float32),
                 torch.tensor(positions, dtype=torch.float32))
    assert f32.dtype == torch.float32
    np.testing.assert_allclose(f32.numpy(), got.numpy(), atol=1e-5)


def test_skin_gradcheck():
    rng = np.random.default_rng(3)
    verts, weights, tpose, world, positions = _skinning_case(rng, num_vertices=6, frames=(2,))
    q = t64(world).requires_grad_()
    p = t64(positions).requires_grad_()
    assert torch.autograd.gradcheck(lambda q, p: T.skin(verts, weights, tpose, q, p), (q, p))
    # end to end through forward kinematics from local rotations
    local = t64(random_quats(rng, (2, NUM_JOINTS))).requires_grad_()
    offs = t64(rng.normal(scale=0.2, size=(NUM_JOINTS, 3)))
    tp = kinematics.rest_positions(offs.numpy())

    def through_fk(local):
        w, pos = T.forward_kinematics(local, offs)
        return T.skin(verts, weights, tp, w, pos)

    assert torch.autograd.gradcheck(through_fk, (local,))


@pytest.fixture(scope="module")
def small_fields():
    v, f, w, tp = synthetic_body(torso=(40, 48), head=(20, 24))
    return B.build_body_fields(v, f, w, tp, resolution=12, truncation=0.2), tp


def _cell_centre_points(fields, p, kind, rng, n):
    """T-pose points near the centres of cells whose 8 nodes are all non-zero (and, outside,
    below the truncation), so that gradcheck's steps stay within one smooth trilinear cell."""
    origin, voxel = getattr(fields, f"{kind}_origin")[p], getattr(fields, f"{kind}_voxel")[p]
    g = getattr(fields, kind)[p]
    corners = [g[i:g.shape[0] - 1 + i, j:g.shape[1] - 1 + j, k:g.shape[2] - 1 + k]
               for i in (0, 1) for j in (0, 1) for k in (0, 1)]
    good = np.all([(c > 0) & (c < fields.truncation) for c in corners], axis=0)
    cells = np.argwhere(good)
    pick = cells[rng.choice(len(cells), n, replace=False)]
    return origin + (pick + rng.uniform(0.35, 0.65, size=pick.shape)) * voxel


@pytest.mark.parametrize("kind", ["inside", "outside"])
def test_field_sampler_gradcheck(small_fields, kind):
    fields, tpose = small_fields
    rng = np.random.default_rng(4)
    sub = fields.select(["Hips"])
    sampler = T.FieldSampler(sub, dtype=torch.float64)
    j = int(sub.joints[0])
    q = random_quats(rng, (NUM_JOINTS,))
    pos = tpose + rng.normal(scale=0.2, size=tpose.shape)
    x_t = _cell_centre_points(sub, 0, kind, rng, 6)
    x = (x_t - tpose[j]) @ Q.to_matrix(q[j]).T + pos[j]
    args = (t64(x).requires_grad_(), t64(q).requires_grad_(), t64(pos).requires_grad_())
    fn = sampler.inside if kind == "inside" else (lambda *a: sampler.outside(*a, truncate=False))
    values = fn(*args)
    assert torch.all(values > 0)
    assert torch.autograd.gradcheck(fn, args, eps=1e-7, atol=1e-6)
    # each partial derivative of a trilinear cell is an average of the 1-Lipschitz distance's
    # node differences along its axis, so |gradient| ≤ √3; a distance field is not flat
    g, = torch.autograd.grad(values.sum(), args[0])
    norms = g.norm(dim=-1)
    assert torch.all(norms <= np.sqrt(3) + 1e-9) and norms.mean() > 0.5


def test_field_sampler_batching_and_dtype(small_fields):
    fields, tpose = small_fields
    rng = np.random.default_rng(5)
    sampler = T.FieldSampler(fields)                                    # float32 buffers
    local = random_quats(rng, (2, 3, NUM_JOINTS)) * 0.2 + Q.identity((2, 3, NUM_JOINTS))
    world, positions = T.forward_kinematics(torch.tensor(Q.normalize(local), dtype=torch.float32),
                                            torch.tensor(synthetic_offsets(), dtype=torch.float32))
    pts = rng.uniform([-0.4, 0.8, -0.4], [0.4, 1.9, 0.4], size=(2, 3, 50, 3))
    pts = torch.tensor(pts, dtype=torch.float32)
    ins = sampler.inside(pts, world, positions)
    out = sampler.outside(pts, world, positions)
    assert ins.shape == out.shape == (2, 3, 50) and ins.dtype == torch.float32
    for b in range(2):
        for t in range(3):
            np.testing.assert_allclose(sampler.inside(pts[b, t], world[b, t], positions[b, t]).numpy(),
                                       ins[b, t].numpy(), atol=1e-6)
            np.testing.assert_allclose(sampler.outside(pts[b, t], world[b, t], positions[b, t]).numpy(),
                                       out[b, t].numpy(), atol=1e-6)
    # shared points broadcast against per-frame poses
    shared = sampler.inside(pts[0, 0], world, positions)
    assert shared.shape == (2, 3, 50)
    np.testing.assert_allclose(shared[0, 0].numpy(), ins[0, 0].numpy(), atol=1e-6)
    # a point inside some part is at distance 0 from the union (up to interpolation)
    assert torch.all(out[ins > 0.5 * fields.inside_voxel.max()] < 0.5 * fields.outside_voxel.max())
    # skinning + sampling: identity pose puts the body's own torso vertices on its part surfaces
    v, f, w, tp = synthetic_body(torso=(40, 48), head=(20, 24))
    ident = torch.tensor(Q.identity(NUM_JOINTS), dtype=torch.float32)
    tpos = torch.tensor(tp, dtype=torch.float32)
    skinned = T.skin(v, w, tp, ident, tpos)
    assert sampler.outside(skinned, ident, tpos).abs().max() < 0.5 * fields.outside_voxel.max()
