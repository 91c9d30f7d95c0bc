"""The semantic inputs of ΔF_s (core/semantic_inputs.py): the torque is the exact gradient of the
semantic loss with respect to right-composed residual rotations, numpy and torch agree, and the
inputs have the invariances the loss has."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from r2et_blender.core import quaternion as Q
from r2et_blender.core import semantic_inputs as SI
from r2et_blender.core.skeleton import PARENTS
from r2et_blender.core.tpose import TPOSE_DIRECTIONS
from r2et_blender.r2et.torch_inputs import semantic_inputs_torch
from r2et_blender.r2et.torch_ops import forward_kinematics
from r2et_blender.r2et import torch_quaternion as TQ
from r2et_blender.training.losses import semantic_matrix

torch.set_num_threads(1)


def skeleton(rng, scale=1.0):
    lengths = 0.05 + 0.15 * rng.random(22)
    return scale * np.asarray(TPOSE_DIRECTIONS) * lengths[:, None] + 0.01 * rng.normal(size=(22, 3))


def _expmap(v):
    """Unit quaternions of rotation vectors (..., 3)."""
    a = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.concatenate((np.cos(a / 2), np.sinc(a / (2 * np.pi)) * 0.5 * v), axis=-1)


def test_descendants_follow_the_parents():
    m = SI.descendants()
    assert m[0].sum() == 21 and m[:, 0].sum() == 0
    for k in range(1, 22):
        assert m[PARENTS[k], k] == 1
    leaves = [j for j in range(22) if j not in PARENTS]
    assert all(m[j].sum() == 0 for j in leaves)


def test_position_gradient_matches_autograd():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(4, 22, 3)), rng.normal(size=(4, 22, 3))
    pb = torch.tensor(b, requires_grad=True)
    loss = ((semantic_matrix(pb, eps=1e-24) - semantic_matrix(torch.tensor(a), eps=1e-24)) ** 2).sum()
    loss.backward()
    np.testing.assert_allclose(SI.position_gradient(b, a), pb.grad.numpy(), atol=1e-12)
    np.testing.assert_allclose(SI.semantic_loss(b, a).sum(), float(loss.detach()), rtol=1e-12)


def test_torque_is_the_gradient_of_right_composed_residuals():
    rng = np.random.default_rng(1)
    off_a, off_b = skeleton(rng), skeleton(rng, 1.3)
    q = _expmap(0.6 * rng.normal(size=(3, 22, 3)))
    feats = SI.semantic_inputs(q, off_a, off_b)
    w = torch.zeros(3, 22, 3, dtype=torch.float64, requires_grad=True)
    dq = torch.cat((torch.ones(3, 22, 1, dtype=torch.float64), 0.5 * w), dim=-1)  # first order at 0
    zero = torch.zeros(3, 3, dtype=torch.float64)
    qt = torch.tensor(q)
    pa = forward_kinematics(qt, torch.tensor(off_a), root=zero)[1]
    pb = forward_kinematics(TQ.multiply(qt, dq), torch.tensor(off_b), root=zero)[1]
    loss = ((semantic_matrix(pb, eps=1e-24) - semantic_matrix(pa, eps=1e-24)) ** 2).sum()
    loss.backward()
    np.testing.assert_allclose(feats[..., :3], SI.TORQUE_SCALE * w.grad.numpy(), atol=1e-10)
    assert np.abs(feats[..., :3]).max() > 1e-3  # the skeletons differ: a real gradient


def test_same_skeleton_has_no_torque_and_inputs_are_scale_free():
    rng = np.random.default_rng(2)
    off = skeleton(rng)
    q = _expmap(0.5 * rng.normal(size=(5, 22, 3)))
    same = SI.semantic_inputs(q, off, off)
    np.testing.assert_allclose(same[..., :3], 0.0, atol=1e-12)
    off_b = skeleton(rng)
    base = SI.semantic_inputs(q, off, off_b)
    np.testing.assert_allclose(SI.semantic_inputs(q, 0.5 * off, 2.0 * off_b), base, atol=1e-10)


def test_inputs_do_not_depend_on_the_facing():
    rng = np.random.default_rng(3)
    off_a, off_b = skeleton(rng), skeleton(rng)
    q = _expmap(0.5 * rng.normal(size=(4, 22, 3)))
    yaw = _expmap(np.array([0.0, 1.1, 0.0]))
    turned = q.copy()
    turned[:, 0] = Q.multiply(yaw, q[:, 0])
    np.testing.assert_allclose(SI.semantic_inputs(turned, off_a, off_b), SI.semantic_inputs(q, off_a, off_b),
                               atol=1e-10)


def test_torch_matches_numpy():
    rng = np.random.default_rng(4)
    off_a = np.stack([skeleton(rng), skeleton(rng)])
    off_b = np.stack([skeleton(rng, 1.2), skeleton(rng, 0.8)])
    q = _expmap(0.6 * rng.normal(size=(2, 6, 22, 3)))
    ref = SI.semantic_inputs(q, off_a[:, None], off_b[:, None])
    got = semantic_inputs_torch(torch.tensor(q), torch.tensor(off_a), torch.tensor(off_b)).numpy()
    np.testing.assert_allclose(got, ref, atol=1e-10)
    got32 = semantic_inputs_torch(torch.tensor(q, dtype=torch.float32), torch.tensor(off_a, dtype=torch.float32),
                                     torch.tensor(off_b, dtype=torch.float32)).numpy()
    np.testing.assert_allclose(got32, ref, atol=2e-3)
