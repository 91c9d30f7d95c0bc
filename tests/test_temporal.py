"""Temporal smoothing of R²ET's residuals (core/temporal.py, r2et_inference.smooth_residual)."""
import numpy as np

from r2et_blender.core import quaternion as Q
from r2et_blender.core import temporal
from r2et_blender.r2et.inference import smooth_residual


def random_unit(rng, shape):
    return Q.normalize(rng.normal(size=shape + (4,)))


def test_kernel_normalised_and_off():
    assert np.allclose(temporal.gaussian_kernel(0.0), [1.0])
    k = temporal.gaussian_kernel(1.5)
    assert len(k) % 2 == 1 and abs(k.sum() - 1) < 1e-12 and np.allclose(k, k[::-1])


def test_smooth_keeps_constants_and_lines_and_damps_noise():
    t = np.arange(50, dtype=float)
    assert np.allclose(temporal.smooth(np.full((50, 3), 2.5), 2.0), 2.5)
    line = 0.3 * t - 1.0
    assert np.allclose(temporal.smooth(line, 2.0)[8:-8], line[8:-8])  # zero phase inside
    noise = np.random.default_rng(0).normal(size=(400,))
    acc = lambda x: np.abs(np.diff(x, 2)).mean()
    assert acc(temporal.smooth(noise, 1.5)) < 0.2 * acc(noise)
    assert np.allclose(temporal.smooth(noise[:1], 3.0), noise[:1])
    assert temporal.smooth(noise[:3], 5.0).shape == (3,)


def test_smooth_rotations_unit_and_sign_invariant():
    rng = np.random.default_rng(1)
    q = random_unit(rng, (30, 22))
    flipped = q * np.where(rng.random((30, 22, 1)) < 0.5, -1.0, 1.0)
    a, b = temporal.smooth_rotations(q, 1.5), temporal.smooth_rotations(flipped, 1.5)
    assert np.allclose(np.linalg.norm(a, axis=-1), 1.0)
    assert np.allclose(np.abs(np.sum(a * b, axis=-1)), 1.0, atol=1e-9)  # same rotations


def test_smooth_residual_keeps_input_detail_and_smooths_what_networks_add():
    rng = np.random.default_rng(2)
    t = 120
    q_in = random_unit(rng, (t, 22))                                   # arbitrary (even jumpy) input
    const = Q.from_axis_angle(np.array([0.0, 0.0, 1.0]), np.full((22,), 0.2))
    q_sem = Q.multiply(q_in, np.broadcast_to(const, (t, 22, 4)))        # a constant residual
    s_sem = smooth_residual(q_in, q_sem, 2.0)
    assert np.allclose(np.abs(np.sum(s_sem * q_sem, -1)), 1.0, atol=1e-9)   # unchanged
    # a residual that wobbles frame to frame is smoothed
    ang = 0.1 * np.where(np.arange(t) % 2 == 0, 1.0, -1.0)
    wob = Q.from_axis_angle(np.array([1.0, 0.0, 0.0]), np.broadcast_to(ang[:, None], (t, 22)))
    s_sem = smooth_residual(q_in, Q.multiply(q_in, wob), 2.0)
    resid = Q.multiply(Q.inverse(q_in), s_sem)
    assert Q.angle(resid).max() < 0.02
