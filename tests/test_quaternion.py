"""Property tests for r2et_blender.core.quaternion."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from r2et_blender.core import quaternion as Q

SETTINGS = settings(max_examples=25, deadline=None)
seeds = st.integers(min_value=0, max_value=2**32 - 1)
orders = st.sampled_from(Q.EULER_ORDERS)


def random_quats(rng: np.random.Generator, n: int = 64) -> np.ndarray:
    """``n`` unit quaternions: special cases (identity, rotations by pi, 90° turns), then random."""
    q = rng.normal(size=(n, 4))
    special = [
        [1, 0, 0, 0],
        [0, 1, 0, 0],
        [0, 0, 1, 0],
        [0, 0, 0, 1],
        [0, 1, 1, 0],
        [0, 1, -1, 1],
        [1, 1, 0, 0],
        [1, 0, -1, 0],
        [1, 0, 0, 1],
        [1e-9, 1, 0, 0],
        [-1, 1e-9, 0, 0],
    ]
    k = min(n, len(special))
    q[:k] = np.array(special[:k], dtype=float)
    return Q.normalize(q * rng.choice([-1.0, 1.0], size=(len(q), 1)))


def same_rotation(a, b, atol=1e-9):
    """Quaternions equal up to sign."""
    d = np.abs(np.sum(Q.normalize(a) * Q.normalize(b), axis=-1))
    return np.allclose(d, 1.0, atol=atol)


def rand_vecs(rng, n=64):
    return rng.normal(size=(n, 3))


# ----------------------------------------------------------------------------- basics


def test_identity_and_shapes():
    assert Q.identity().shape == (4,)
    assert Q.identity((2, 3)).shape == (2, 3, 4)
    assert Q.identity(5).shape == (5, 4)
    np.testing.assert_array_equal(Q.identity(), [1, 0, 0, 0])
    v = np.array([0.3, -1.0, 2.0])
    np.testing.assert_allclose(Q.rotate(Q.identity(), v), v)
    np.testing.assert_allclose(Q.to_matrix(Q.identity()), np.eye(3))


def test_known_rotation():
    # 90° about +Y takes +Z (forward) to +X (character's left) in the canonical frame.
    q = Q.from_axis_angle([0, 1, 0], np.pi / 2)
    np.testing.assert_allclose(Q.rotate(q, [0, 0, 1]), [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(Q.to_matrix(q) @ [0, 0, 1], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(Q.angle(q), np.pi / 2)


def test_dtype_preserved():
    q = Q.normalize(np.random.default_rng(0).normal(size=(8, 4))).astype(np.float32)
    assert Q.multiply(q, q).dtype == np.float32
    assert Q.to_matrix(q).dtype == np.float32
    assert Q.from_matrix(Q.to_matrix(q)).dtype == np.float32
    assert Q.rotate(q, np.ones(3, np.float32)).dtype == np.float32
    assert Q.nlerp(q, q[::-1], 0.5).dtype == np.float32
    assert Q.identity().dtype == np.float64
    assert Q.normalize([1, 2, 3, 4]).dtype == np.float64


@SETTINGS
@given(seeds)
def test_normalize(seed):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(10, 4)) * rng.uniform(0.1, 10, size=(10, 1))
    np.testing.assert_allclose(np.linalg.norm(Q.normalize(q), axis=-1), 1.0)
    assert np.all(np.isfinite(Q.normalize(np.zeros(4))))


@SETTINGS
@given(seeds)
def test_matrix_round_trip(seed):
    rng = np.random.default_rng(seed)
    q = random_quats(rng)
    m = Q.to_matrix(q)
    # Proper rotations.
    np.testing.assert_allclose(m @ np.swapaxes(m, -1, -2), np.broadcast_to(np.eye(3), m.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-12)
    q2 = Q.from_matrix(m)
    assert np.all(q2[..., 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q2, axis=-1), 1.0, atol=1e-12)
    assert same_rotation(q, q2, atol=1e-12)
    np.testing.assert_allclose(Q.to_matrix(q2), m, atol=1e-12)
    # Batched (2-D leading dims) gives the same.
    np.testing.assert_allclose(Q.from_matrix(m[:60].reshape(6, 10, 3, 3)).reshape(60, 4), q2[:60])


def test_from_matrix_pi_rotations():
    for axis in np.eye(3).tolist() + [[1, 1, 0], [0, 1, -1], [1, -1, 1]]:
        q = Q.from_axis_angle(axis, np.pi)
        q2 = Q.from_matrix(Q.to_matrix(q))
        assert same_rotation(q, q2, atol=1e-12)


@SETTINGS
@given(seeds)
def test_multiply_matches_matrix_product(seed):
    rng = np.random.default_rng(seed)
    a, b = random_quats(rng), random_quats(rng)
    np.testing.assert_allclose(Q.to_matrix(Q.multiply(a, b)), Q.to_matrix(a) @ Q.to_matrix(b), atol=1e-12)
    # Broadcasting of leading dims.
    ab = Q.multiply(a[:, None], b[None, :5])
    assert ab.shape == (len(a), 5, 4)
    np.testing.assert_allclose(ab[3, 2], Q.multiply(a[3], b[2]))


@SETTINGS
@given(seeds)
def test_rotate_matches_matrix(seed):
    rng = np.random.default_rng(seed)
    q = random_quats(rng)
    v = rand_vecs(rng, len(q))
    r = Q.rotate(q, v)
    np.testing.assert_allclose(r, (Q.to_matrix(q) @ v[..., None])[..., 0], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(r, axis=-1), np.linalg.norm(v, axis=-1))
    # Explicit q v q* with the Hamilton product.
    vq = np.concatenate((np.zeros((len(v), 1)), v), axis=-1)
    np.testing.assert_allclose(Q.multiply(Q.multiply(q, vq), Q.conjugate(q))[..., 1:], r, atol=1e-12)
    # Non-unit q rotates without scaling.
    np.testing.assert_allclose(Q.rotate(3.0 * q, v), r, atol=1e-12)
    # One quaternion, many vectors.
    np.testing.assert_allclose(Q.rotate(q[0], v), (Q.to_matrix(q[0]) @ v.T).T, atol=1e-12)


@SETTINGS
@given(seeds)
def test_inverse_and_conjugate(seed):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(20, 4))
    one = Q.multiply(q, Q.inverse(q))
    np.testing.assert_allclose(one, Q.identity(20), atol=1e-12)
    np.testing.assert_allclose(Q.multiply(Q.inverse(q), q), Q.identity(20), atol=1e-12)
    u = Q.normalize(q)
    np.testing.assert_allclose(Q.inverse(u), Q.conjugate(u), atol=1e-12)
    v = rand_vecs(rng, 20)
    np.testing.assert_allclose(Q.rotate(Q.conjugate(u), Q.rotate(u, v)), v, atol=1e-12)


def test_orthonormalize():
    rng = np.random.default_rng(1)
    q = random_quats(rng, 20)
    r = Q.to_matrix(q)
    # Scale (positive, possibly non-uniform small) and tiny shear are stripped.
    scaled = r * 2.5
    np.testing.assert_allclose(Q.orthonormalize(scaled), r, atol=1e-12)
    noisy = r + 1e-4 * rng.normal(size=r.shape)
    o = Q.orthonormalize(noisy)
    np.testing.assert_allclose(o @ np.swapaxes(o, -1, -2), np.broadcast_to(np.eye(3), o.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(o), 1.0)
    assert np.abs(o - r).max() < 1e-3
    # A reflection becomes a proper rotation.
    refl = r @ np.diag([1.0, 1.0, -1.0])
    np.testing.assert_allclose(np.linalg.det(Q.orthonormalize(refl)), 1.0)


def test_orthonormalize_fast_path_is_the_svd_polar_factor():
    """The Newton fast path (Blender's float32 rotations × uniform scale) and the SVD fallback
    (non-uniform scale, shear, noise, reflections, singular) give the SVD's polar factor, in
    one mixed batch too."""
    rng = np.random.default_rng(2)
    r = Q.to_matrix(random_quats(rng, 300))
    cases = {
        "float32": r.astype(np.float32).astype(np.float64),
        "cm": r * 0.01,
        "non-uniform": r * rng.uniform(0.5, 2.0, size=(300, 1, 3)),
        "noisy": r + 0.2 * rng.normal(size=r.shape),
        "shear": r @ np.array([[1.0, 0.6, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
        "reflection": r @ np.diag([1.0, -1.0, 1.0]),
        "singular": r @ np.diag([1.0, 1.0, 0.0]),
    }
    for name, m in cases.items():
        np.testing.assert_allclose(Q.orthonormalize(m), Q._orthonormalize_svd(m), atol=1e-11, err_msg=name)
    mixed = np.stack(list(cases.values()), axis=1)  # (300, 7, 3, 3)
    np.testing.assert_allclose(Q.orthonormalize(mixed), Q._orthonormalize_svd(mixed), atol=1e-11)
    assert Q.orthonormalize(np.zeros((0, 3, 3))).shape == (0, 3, 3)
    np.testing.assert_allclose(Q.orthonormalize(np.eye(3).astype(np.float32)), np.eye(3), atol=1e-6)


# ----------------------------------------------------------------------------- axis-angle


@SETTINGS
@given(seeds)
def test_axis_angle_round_trip(seed):
    rng = np.random.default_rng(seed)
    axis = Q.normalize(rand_vecs(rng, 30))
    ang = rng.uniform(0, np.pi, size=30)
    q = Q.from_axis_angle(axis, ang)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0)
    ax2, ang2 = Q.to_axis_angle(q)
    np.testing.assert_allclose(ang2, ang, atol=1e-9)
    np.testing.assert_allclose(ax2, axis, atol=1e-7)
    np.testing.assert_allclose(Q.angle(q), ang, atol=1e-9)
    # Negative angles map into [0, pi] with a flipped axis.
    ax3, ang3 = Q.to_axis_angle(Q.from_axis_angle(axis, -ang))
    np.testing.assert_allclose(ang3, ang, atol=1e-9)
    assert same_rotation(Q.from_axis_angle(ax3, ang3), Q.from_axis_angle(axis, -ang))
    # Rotation about the axis leaves it fixed.
    np.testing.assert_allclose(Q.rotate(q, axis), axis, atol=1e-12)


def test_axis_angle_identity():
    ax, ang = Q.to_axis_angle(Q.identity((3,)))
    np.testing.assert_allclose(ang, 0.0)
    np.testing.assert_allclose(np.linalg.norm(ax, axis=-1), 1.0)
    np.testing.assert_allclose(Q.from_axis_angle(np.zeros(3), 1.0), Q.identity())


@SETTINGS
@given(seeds)
def test_angle_between(seed):
    rng = np.random.default_rng(seed)
    a = random_quats(rng, 20)
    axis = rand_vecs(rng, 20)
    ang = rng.uniform(0, np.pi, size=20)
    b = Q.multiply(a, Q.from_axis_angle(axis, ang))
    np.testing.assert_allclose(Q.angle_between(a, b), ang, atol=1e-7)
    np.testing.assert_allclose(Q.angle_between(a, -b), ang, atol=1e-7)  # sign does not matter
    assert np.all((Q.angle(a) >= 0) & (Q.angle(a) <= np.pi + 1e-12))


def test_standardize():
    q = np.array([[-0.5, 0.5, 0.5, 0.5], [0.5, -0.5, 0.5, 0.5]])
    s = Q.standardize(q)
    np.testing.assert_allclose(s, [[0.5, -0.5, -0.5, -0.5], [0.5, -0.5, 0.5, 0.5]])


# ----------------------------------------------------------------------------- interpolation


@SETTINGS
@given(seeds)
def test_nlerp(seed):
    rng = np.random.default_rng(seed)
    a, b = random_quats(rng, 30), random_quats(rng, 30)
    assert same_rotation(Q.nlerp(a, b, 0.0), a)
    assert same_rotation(Q.nlerp(a, b, 1.0), b)
    t = rng.uniform(0, 1, size=(30, 1))
    m = Q.nlerp(a, b, t)
    np.testing.assert_allclose(np.linalg.norm(m, axis=-1), 1.0)
    # Hemisphere handling: -b is the same rotation, so the result is identical.
    np.testing.assert_allclose(Q.nlerp(a, -b, t), m, atol=1e-12)
    # The shorter arc: the result is never further from a than b is.
    assert np.all(Q.angle_between(a, m) <= Q.angle_between(a, b) + 1e-9)
    # t = 0.5 is half-way between a and b.
    h = Q.nlerp(a, b, 0.5)
    np.testing.assert_allclose(Q.angle_between(a, h), Q.angle_between(h, b), atol=1e-7)
    # Broadcast: one pair, many weights.
    assert Q.nlerp(a[0], b[0], np.linspace(0, 1, 7)[:, None]).shape == (7, 4)


@SETTINGS
@given(seeds)
def test_make_continuous(seed):
    rng = np.random.default_rng(seed)
    # A smooth path of rotations (2 tracks), with random sign flips.
    t = np.linspace(0, 1, 50)
    axis = Q.normalize(rng.normal(size=(2, 3)))
    ang = rng.uniform(0, 4 * np.pi, size=(2,))
    q = Q.from_axis_angle(axis[None], ang[None] * t[:, None])  # (50, 2, 4)
    flipped = q * rng.choice([-1.0, 1.0], size=(50, 2, 1))
    c = Q.make_continuous(flipped)
    assert np.all(np.sum(c[1:] * c[:-1], axis=-1) >= 0)
    assert same_rotation(c, q)
    np.testing.assert_allclose(c[0], flipped[0])
    # Another time axis.
    c1 = Q.make_continuous(np.swapaxes(flipped, 0, 1), axis=1)
    np.testing.assert_allclose(np.swapaxes(c1, 0, 1), c)


# ----------------------------------------------------------------------------- constructions


@SETTINGS
@given(seeds)
def test_between_vectors(seed):
    rng = np.random.default_rng(seed)
    u = rand_vecs(rng, 40) * rng.uniform(0.1, 5, size=(40, 1))
    v = rand_vecs(rng, 40)
    q = Q.between_vectors(u, v)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0)
    np.testing.assert_allclose(Q.rotate(q, Q.normalize(u)), Q.normalize(v), atol=1e-12)
    # Minimal: the rotation angle equals the angle between the vectors, axis ⟂ both.
    cos = np.sum(Q.normalize(u) * Q.normalize(v), axis=-1)
    np.testing.assert_allclose(Q.angle(q), np.arccos(np.clip(cos, -1, 1)), atol=1e-7)
    np.testing.assert_allclose(np.sum(q[..., 1:] * u, axis=-1), 0.0, atol=1e-12)
    # Parallel vectors give the identity.
    np.testing.assert_allclose(Q.between_vectors(u, 2 * u), Q.identity(40), atol=1e-12)


@SETTINGS
@given(seeds)
def test_between_vectors_antiparallel(seed):
    rng = np.random.default_rng(seed)
    u = np.concatenate((rand_vecs(rng, 20), np.eye(3), -np.eye(3)))
    q = Q.between_vectors(u, -3 * u)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0)
    np.testing.assert_allclose(Q.rotate(q, Q.normalize(u)), -Q.normalize(u), atol=1e-12)
    np.testing.assert_allclose(Q.angle(q), np.pi, atol=1e-9)
    # With a fallback axis: a rotation by pi about its part perpendicular to u.
    f = rand_vecs(rng, len(u))
    qf = Q.between_vectors(u, -u, fallback_axis=f)
    uh = Q.normalize(u)
    fp = Q.normalize(f - np.sum(f * uh, axis=-1, keepdims=True) * uh)
    assert same_rotation(qf, Q.from_axis_angle(fp, np.pi))
    # A fallback axis parallel to u is ignored (some perpendicular axis is used).
    qp = Q.between_vectors(u, -u, fallback_axis=u)
    np.testing.assert_allclose(Q.rotate(qp, uh), -uh, atol=1e-12)
    # Mixed batch: only the antiparallel entries use the fallback.
    v = np.where(np.arange(len(u))[:, None] % 2 == 0, -u, f)
    qm = Q.between_vectors(u, v, fallback_axis=f)
    np.testing.assert_allclose(Q.rotate(qm, uh), Q.normalize(v), atol=1e-12)


@SETTINGS
@given(seeds)
def test_align_frames(seed):
    rng = np.random.default_rng(seed)
    r = random_quats(rng, 30)
    u_src, v_src = rand_vecs(rng, 30), rand_vecs(rng, 30)
    # Exact case: destination vectors are a rotation (and rescaling) of the source ones.
    u_dst, v_dst = 2.0 * Q.rotate(r, u_src), 0.5 * Q.rotate(r, v_src)
    q = Q.align_frames(u_src, v_src, u_dst, v_dst)
    assert same_rotation(q, r, atol=1e-9)
    # General case: u maps exactly; v lands in the (u_dst, v_dst) half-plane.
    v_dst2 = rand_vecs(rng, 30)
    q2 = Q.align_frames(u_src, v_src, u_dst, v_dst2)
    ud = Q.normalize(u_dst)
    np.testing.assert_allclose(Q.rotate(q2, Q.normalize(u_src)), ud, atol=1e-12)
    rv = Q.rotate(q2, v_src)
    normal = np.cross(ud, v_dst2)
    np.testing.assert_allclose(np.sum(rv * normal, axis=-1), 0.0, atol=1e-9)
    perp_r = rv - np.sum(rv * ud, axis=-1, keepdims=True) * ud
    perp_d = v_dst2 - np.sum(v_dst2 * ud, axis=-1, keepdims=True) * ud
    assert np.all(np.sum(perp_r * perp_d, axis=-1) >= 0)
    # ...and it is at least as close to v_dst as any other rotation with R u_src = u_dst.
    spin = Q.from_axis_angle(ud, rng.uniform(-np.pi, np.pi, size=30))
    other = Q.rotate(Q.multiply(spin, q2), Q.normalize(v_src))
    best = np.sum(Q.normalize(rv) * Q.normalize(v_dst2), axis=-1)
    assert np.all(best >= np.sum(other * Q.normalize(v_dst2), axis=-1) - 1e-12)


def test_align_frames_degenerate():
    u_src = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    v_src = np.array([[0.0, 2.0, 0.0], [0.0, 0.0, 1.0]])  # first parallel to u
    u_dst = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    v_dst = np.array([[0.0, 0.0, 1.0], [-3.0, 0.0, 0.0]])  # second parallel to u
    q = Q.align_frames(u_src, v_src, u_dst, v_dst)
    np.testing.assert_allclose(q, Q.between_vectors(u_src, u_dst), atol=1e-12)
    np.testing.assert_allclose(Q.rotate(q, u_src), u_dst, atol=1e-12)


@SETTINGS
@given(seeds)
def test_swing_twist(seed):
    rng = np.random.default_rng(seed)
    q = random_quats(rng, 40)
    axis = rand_vecs(rng, 40)
    swing, twist = Q.swing_twist(q, axis)
    assert same_rotation(Q.multiply(swing, twist), q, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(swing, axis=-1), 1.0)
    np.testing.assert_allclose(np.linalg.norm(twist, axis=-1), 1.0)
    a = Q.normalize(axis)
    # Twist is about the axis: it leaves the axis fixed.
    np.testing.assert_allclose(Q.rotate(twist, a), a, atol=1e-9)
    # Swing has no component about the axis and takes the axis where q does.
    np.testing.assert_allclose(np.sum(swing[..., 1:] * a, axis=-1), 0.0, atol=1e-9)
    np.testing.assert_allclose(Q.rotate(swing, a), Q.rotate(q, a), atol=1e-9)
    # A pure twist decomposes into itself.
    pure = Q.from_axis_angle(a, rng.uniform(-np.pi, np.pi, size=40))
    s2, t2 = Q.swing_twist(pure, a)
    assert same_rotation(t2, pure, atol=1e-12)
    np.testing.assert_allclose(Q.angle(s2), 0.0, atol=1e-6)
    # One axis for all quaternions.
    s3, t3 = Q.swing_twist(q, [0.0, 1.0, 0.0])
    assert same_rotation(Q.multiply(s3, t3), q, atol=1e-12)


def test_swing_twist_degenerate():
    q = Q.from_axis_angle([1.0, 0.0, 0.0], np.pi)  # pi about an axis perpendicular to Y
    swing, twist = Q.swing_twist(q, [0.0, 1.0, 0.0])
    np.testing.assert_allclose(twist, Q.identity(), atol=1e-12)
    assert same_rotation(swing, q)


# ----------------------------------------------------------------------------- Euler


def _euler_in_range(rng, n, order):
    e = rng.uniform(-np.pi, np.pi, size=(n, 3))
    j = "XYZ".index(order[1])
    e[:, j] = rng.uniform(-np.pi / 2, np.pi / 2, size=n) * 0.999
    return e


def _elementary(axis, a):
    c, s = np.cos(a), np.sin(a)
    return {
        "X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


def test_euler_order_meaning():
    e = np.array([0.3, -0.5, 1.1])
    for order in Q.EULER_ORDERS:
        rot = {ax: _elementary(ax, e["XYZ".index(ax)]) for ax in "XYZ"}
        expected = rot[order[2]] @ rot[order[1]] @ rot[order[0]]
        np.testing.assert_allclose(Q.euler_to_matrix(e, order), expected, atol=1e-12)
    with pytest.raises(ValueError):
        Q.euler_to_matrix(e, "XXY")


@SETTINGS
@given(seeds, orders)
def test_euler_round_trip(seed, order):
    rng = np.random.default_rng(seed)
    e = _euler_in_range(rng, 50, order)
    m = Q.euler_to_matrix(e, order)
    np.testing.assert_allclose(Q.matrix_to_euler(m, order), e, atol=1e-9)
    # Any rotation (including gimbal lock) is reproduced from its Euler angles.
    q = random_quats(rng)
    mq = Q.to_matrix(q)
    e2 = Q.matrix_to_euler(mq, order)
    np.testing.assert_allclose(Q.euler_to_matrix(e2, order), mq, atol=1e-12)
    j = "XYZ".index(order[1])
    assert np.all(np.abs(e2[:, j]) <= np.pi / 2 + 1e-12)
    assert np.all(np.abs(e2) <= np.pi + 1e-12)
    # Gimbal lock: middle angle exactly ±pi/2.
    eg = e.copy()
    eg[:, j] = np.where(rng.random(50) < 0.5, np.pi / 2, -np.pi / 2)
    mg = Q.euler_to_matrix(eg, order)
    np.testing.assert_allclose(Q.euler_to_matrix(Q.matrix_to_euler(mg, order), order), mg, atol=1e-12)


def test_euler_matches_mathutils():
    pytest.importorskip("bpy")
    import mathutils

    rng = np.random.default_rng(7)
    e = rng.uniform(-np.pi, np.pi, size=(40, 3))
    for order in Q.EULER_ORDERS:
        ours = Q.euler_to_matrix(e, order)
        theirs = np.array([np.array(mathutils.Euler(x.tolist(), order).to_matrix()) for x in e])
        np.testing.assert_allclose(ours, theirs, atol=1e-5)
        # mathutils' own Euler extraction describes the same rotation as ours.
        back = np.array([list(mathutils.Matrix(m.tolist()).to_euler(order)) for m in ours])
        np.testing.assert_allclose(
            Q.euler_to_matrix(Q.matrix_to_euler(ours, order), order), Q.euler_to_matrix(back, order), atol=1e-5
        )
    # Quaternion convention (w, x, y, z), same matrices.
    q = random_quats(rng, 20)
    theirs = np.array([np.array(mathutils.Quaternion(x.tolist()).to_matrix()) for x in q])
    np.testing.assert_allclose(Q.to_matrix(q), theirs, atol=1e-5)
    v = rand_vecs(rng, 20)
    theirs_v = np.array([list(mathutils.Quaternion(a.tolist()) @ mathutils.Vector(b.tolist())) for a, b in zip(q, v)])
    np.testing.assert_allclose(Q.rotate(q, v), theirs_v, atol=1e-5)


@SETTINGS
@given(seeds, orders)
def test_euler_make_continuous(seed, order):
    rng = np.random.default_rng(seed)
    # A smooth path in Euler space spanning several turns (2 tracks).
    t = np.linspace(0, 1, 400)[:, None, None]
    amp = rng.uniform(0, 3 * np.pi, size=(1, 2, 3))
    freq = rng.uniform(0.5, 2, size=(1, 2, 3))
    phase = rng.uniform(0, 2 * np.pi, size=(1, 2, 3))
    path = amp * np.sin(2 * np.pi * freq * t + phase)
    step = np.abs(np.diff(path, axis=0)).max()
    m = Q.euler_to_matrix(path, order)
    raw = Q.matrix_to_euler(m, order)  # wrapped into canonical ranges: jumps
    cont = Q.euler_make_continuous(raw, order)
    np.testing.assert_allclose(Q.euler_to_matrix(cont, order), m, atol=1e-9)
    np.testing.assert_allclose(cont[0], raw[0])
    assert np.abs(np.diff(cont, axis=0)).max() <= step + 1e-6
    # Time axis elsewhere.
    cont1 = Q.euler_make_continuous(np.swapaxes(raw, 0, 1), order, axis=1)
    np.testing.assert_allclose(np.swapaxes(cont1, 0, 1), cont)


def test_euler_make_continuous_wraps():
    e = np.array([[0.0, 0.0, 3.1], [0.0, 0.0, -3.1], [0.0, 0.0, -3.0]])
    out = Q.euler_make_continuous(e, "XYZ")
    np.testing.assert_allclose(out[:, 2], [3.1, 2 * np.pi - 3.1, 2 * np.pi - 3.0])
