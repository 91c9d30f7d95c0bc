"""The contact pull inputs (core/contact_pull.py): each J is the derivative of the region point's
distance along the normal with respect to a right-composed residual rotation of the joint, numpy
and torch agree, and the inputs do not depend on the character's facing or scale."""
from __future__ import annotations

import numpy as np
import torch

from r2et_blender.core import contact_features as CF
from r2et_blender.core import contact_pull as CP
from r2et_blender.core import kinematics
from r2et_blender.core import quaternion as Q
from r2et_blender.core.tpose import TPOSE_DIRECTIONS
from r2et_blender.r2et.torch_inputs import pull_inputs_torch

torch.set_num_threads(1)
NR = len(CF.REGIONS)


def skeleton(rng, scale=1.0):
    lengths = 0.05 + 0.15 * rng.random(22)
    return scale * np.asarray(TPOSE_DIRECTIONS) * lengths[:, None] + 0.01 * rng.normal(size=(22, 3))


def _expmap(v):
    a = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.concatenate((np.cos(a / 2), np.sinc(a / (2 * np.pi)) * 0.5 * v), axis=-1)


def _features(rng, lead):
    f = np.zeros(lead + (CF.NUM_FEATURES,))
    f[..., :NR] = rng.uniform(-1, 1, lead + (NR,))
    n = rng.normal(size=lead + (NR, 3))
    f[..., NR:4 * NR] = (n / np.linalg.norm(n, axis=-1, keepdims=True)).reshape(lead + (3 * NR,))
    return f


def _unpack(x):  # (..., 72) → J (..., R, 3 joints, 3), J·d (..., R, 3, 3)
    y = x.reshape(x.shape[:-1] + (NR, 3, 6))
    return y[..., :3], y[..., 3:]


def test_inputs_are_the_derivative_of_the_distance_along_the_normal():
    rng = np.random.default_rng(0)
    offs = skeleton(rng)
    q = _expmap(rng.normal(scale=0.5, size=(1, 22, 3)))
    feats = _features(rng, (1,))
    jac, jd = _unpack(CP.pull_inputs(q, offs, feats)[0])
    normal = feats[0, NR:4 * NR].reshape(NR, 3)
    size = np.linalg.norm(offs[1:], axis=-1).sum()
    np.testing.assert_allclose(jd, jac * feats[0, :NR, None, None], atol=1e-12)

    def along(qq):
        pos = kinematics.forward_kinematics(qq, offs, root_position=np.zeros(3))[1]
        return (CP.region_points(pos) * normal).sum(-1)             # (R,)

    eps = 1e-6
    for r, arm in enumerate(CP.ARM_OF_REGION):
        for k, j in enumerate(CP._JOINTS[r]):
            for a in range(3):
                d = np.zeros(3)
                d[a] = eps
                qp, qm = q[0].copy(), q[0].copy()
                qp[j] = Q.multiply(q[0, j], _expmap(d))
                qm[j] = Q.multiply(q[0, j], _expmap(-d))
                fd = (along(qp)[r] - along(qm)[r]) / (2 * eps)
                np.testing.assert_allclose(jac[r, k, a] * size / CP.PULL_SCALE, fd, atol=1e-6)


def test_torch_matches_numpy():
    rng = np.random.default_rng(1)
    offs = np.stack([skeleton(rng) for _ in range(3)])
    q = _expmap(rng.normal(scale=0.6, size=(3, 5, 22, 3)))
    feats = _features(rng, (3, 5))
    ref = CP.pull_inputs(q, offs, feats)
    got = pull_inputs_torch(torch.as_tensor(q), torch.as_tensor(offs), torch.as_tensor(feats)).numpy()
    assert got.shape == (3, 5, CP.NUM_INPUTS)
    np.testing.assert_allclose(got, ref, atol=1e-10)


def test_no_body_geometry_gives_zero_inputs():
    rng = np.random.default_rng(2)
    q = _expmap(rng.normal(scale=0.5, size=(4, 22, 3)))
    out = CP.pull_inputs(q, skeleton(rng), CF.absent((4,)))
    assert np.all(out == 0.0)


def test_invariant_to_facing_and_scale():
    rng = np.random.default_rng(3)
    offs = skeleton(rng)
    q = _expmap(rng.normal(scale=0.5, size=(6, 22, 3)))
    feats = _features(rng, (6,))
    ref = CP.pull_inputs(q, offs, feats)
    turn = Q.from_axis_angle(np.array([0.0, 1.0, 0.0]), 1.1)
    q2 = q.copy()
    q2[:, 0] = Q.multiply(turn, q[:, 0])
    f2 = feats.copy()
    f2[:, NR:4 * NR] = Q.rotate(turn, feats[:, NR:4 * NR].reshape(6, NR, 3)).reshape(6, -1)
    np.testing.assert_allclose(CP.pull_inputs(q2, offs, f2), ref, atol=1e-10)
    np.testing.assert_allclose(CP.pull_inputs(q, 1.7 * offs, feats), ref, atol=1e-10)
