"""Vectorised rotation utilities: quaternions, rotation matrices, axis-angle and Euler angles.

Conventions
-----------
- Quaternions are stored as ``(w, x, y, z)`` in the last axis (shape ``(..., 4)``).
- The product is the Hamilton product; ``multiply(a, b)`` applies ``b`` first, then ``a``.
- Rotations are *active* and act on column vectors: ``rotate(q, v) = q v q*`` and the matrix
  of ``q`` satisfies ``to_matrix(q) @ v == rotate(q, v)``.
- Matrices have shape ``(..., 3, 3)`` and act on column vectors, ``v' = M @ v``.
- Angles are in radians.
- Euler angles follow Blender: ``e[..., 0]`` is always the X angle, ``e[..., 1]`` the Y angle and
  ``e[..., 2]`` the Z angle; the order string lists the axes in the order they are applied,
  so ``'XYZ'`` means ``R = Rz(e[2]) @ Ry(e[1]) @ Rx(e[0])``.

Every function works over arbitrary leading dimensions and broadcasts them where it takes
several arrays. Integer inputs are promoted to float64; float inputs keep their dtype
(mixed float inputs follow numpy's promotion rules).

Nothing here imports ``bpy`` or ``mathutils``.
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "identity",
    "normalize",
    "multiply",
    "conjugate",
    "inverse",
    "rotate",
    "to_matrix",
    "from_matrix",
    "orthonormalize",
    "from_axis_angle",
    "to_axis_angle",
    "angle",
    "angle_between",
    "standardize",
    "nlerp",
    "make_continuous",
    "between_vectors",
    "align_frames",
    "swing_twist",
    "euler_to_matrix",
    "matrix_to_euler",
    "euler_make_continuous",
    "EULER_ORDERS",
]

EULER_ORDERS: tuple[str, ...] = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")
"""Blender's Euler rotation orders (axes listed in application order)."""

_AXIS = {"X": 0, "Y": 1, "Z": 2}


# ----------------------------------------------------------------------------- helpers


def _float(x) -> np.ndarray:
    """``x`` as a float ndarray (integers and bools become float64; floats keep their dtype)."""
    x = np.asarray(x)
    if not np.issubdtype(x.dtype, np.floating):
        x = x.astype(np.float64)
    return x


def _floats(*xs) -> list[np.ndarray]:
    """Several inputs converted to one common float dtype.

    The dtype is that of the non-scalar inputs (scalars do not upcast, e.g. a Python float
    ``t`` keeps float32 arrays float32); non-float results become float64.
    """
    arrs = [np.asarray(x) for x in xs]
    dtype = np.result_type(*([a.dtype for a in arrs if a.ndim > 0] or [a.dtype for a in arrs]))
    if not np.issubdtype(dtype, np.floating):
        dtype = np.float64
    return [a.astype(dtype, copy=False) for a in arrs]


def _tiny(dtype) -> float:
    return float(np.finfo(dtype).tiny) * 1e3


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dot product over the last axis, keeping it (shape ``(..., 1)``)."""
    return np.sum(a * b, axis=-1, keepdims=True)


def _unit(v: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    """Vectors divided by their norm (zero vectors stay zero)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, eps)


def _check_shape(x: np.ndarray, n: int, name: str) -> None:
    if x.ndim < 1 or x.shape[-1] != n:
        raise ValueError(f"{name} must have shape (..., {n}), got {x.shape}")


def _check_matrix(m: np.ndarray, name: str = "m") -> None:
    if m.ndim < 2 or m.shape[-2:] != (3, 3):
        raise ValueError(f"{name} must have shape (..., 3, 3), got {m.shape}")


# ----------------------------------------------------------------------------- basics


def identity(shape=(), dtype=np.float64) -> np.ndarray:
    """Identity quaternions ``(1, 0, 0, 0)`` of shape ``shape + (4,)``."""
    if isinstance(shape, (int, np.integer)):
        shape = (int(shape),)
    q = np.zeros(tuple(shape) + (4,), dtype=dtype)
    q[..., 0] = 1
    return q


def normalize(q, eps: float = 1e-12) -> np.ndarray:
    """Unit quaternions ``q / |q|`` (shape ``(..., 4)``); norms below ``eps`` divide by ``eps``.

    Works for any last-axis length, so it also normalises vectors.
    """
    q = _float(q)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    return q / np.maximum(n, eps)


def multiply(a, b) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of ``(..., 4)`` quaternions (leading dims broadcast).

    As rotations, the result applies ``b`` first and then ``a``.
    """
    a, b = _floats(a, b)
    _check_shape(a, 4, "a")
    _check_shape(b, 4, "b")
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), dtype=np.result_type(a, b))
    out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
    out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def conjugate(q) -> np.ndarray:
    """Quaternion conjugate ``(w, -x, -y, -z)``; the inverse rotation for unit quaternions."""
    q = _float(q)
    _check_shape(q, 4, "q")
    return q * np.array([1, -1, -1, -1], dtype=q.dtype)


def inverse(q) -> np.ndarray:
    """Multiplicative inverse ``q* / |q|²`` of ``(..., 4)`` quaternions."""
    q = _float(q)
    n2 = np.sum(q * q, axis=-1, keepdims=True)
    return conjugate(q) / np.maximum(n2, _tiny(q.dtype))


def standardize(q) -> np.ndarray:
    """Flip the sign of ``(..., 4)`` quaternions so that ``w >= 0`` (same rotations)."""
    q = _float(q)
    _check_shape(q, 4, "q")
    return np.where(q[..., :1] < 0, -q, q)


def rotate(q, v) -> np.ndarray:
    """Rotate ``(..., 3)`` vectors ``v`` by ``(..., 4)`` quaternions ``q`` (broadcasting).

    Computes ``q v q⁻¹``, which equals ``q v q*`` for unit ``q``; a non-unit ``q`` therefore
    rotates without scaling.
    """
    q, v = _floats(q, v)
    _check_shape(q, 4, "q")
    _check_shape(v, 3, "v")
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    uu = x * x + y * y + z * z
    n2 = np.maximum(w * w + uu, _tiny(q.dtype))
    # q v q* = (w² - u·u) v + 2 (u·v) u + 2 w (u × v), by components (no cross/sum calls)
    a = (w * w - uu) / n2
    b = 2 * (x * vx + y * vy + z * vz) / n2
    c = 2 * w / n2
    out = np.empty(np.broadcast_shapes(q.shape[:-1], v.shape[:-1]) + (3,), dtype=np.result_type(q, v))
    out[..., 0] = a * vx + b * x + c * (y * vz - z * vy)
    out[..., 1] = a * vy + b * y + c * (z * vx - x * vz)
    out[..., 2] = a * vz + b * z + c * (x * vy - y * vx)
    return out


# ----------------------------------------------------------------------------- matrices


def to_matrix(q) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of quaternions ``(..., 4)`` (normalised internally).

    ``to_matrix(q) @ v == rotate(q, v)`` for column vectors ``v``.
    """
    q = _float(q)
    _check_shape(q, 4, "q")
    w, x, y, z = np.moveaxis(q, -1, 0)
    s = 2.0 / np.maximum(w * w + x * x + y * y + z * z, _tiny(q.dtype))
    xx, yy, zz = s * x * x, s * y * y, s * z * z
    xy, xz, yz = s * x * y, s * x * z, s * y * z
    wx, wy, wz = s * w * x, s * w * y, s * w * z
    m = np.stack(
        (
            1 - yy - zz, xy - wz, xz + wy,
            xy + wz, 1 - xx - zz, yz - wx,
            xz - wy, yz + wx, 1 - xx - yy,
        ),
        axis=-1,
    )
    return m.reshape(q.shape[:-1] + (3, 3))


def from_matrix(m) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` with ``w >= 0`` of rotation matrices ``(..., 3, 3)``.

    Robust for every rotation (including rotations by pi): per matrix it uses the formula
    built on the largest of ``1 + trace`` and the ``1 + 2 m_ii - trace`` terms. Input should be
    a rotation; for a general matrix, apply :func:`orthonormalize` first.
    """
    m = _float(m)
    _check_matrix(m)
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # Four times the squares of |w|, |x|, |y|, |z|.
    sq = np.stack(
        (
            1 + m00 + m11 + m22,
            1 + m00 - m11 - m22,
            1 - m00 + m11 - m22,
            1 - m00 - m11 + m22,
        ),
        axis=-1,
    )
    r = np.sqrt(np.maximum(sq, 0.0))  # 2|w|, 2|x|, 2|y|, 2|z|
    # Candidate k (rows) is 2 r_k times the quaternion, derived from component k.
    cand = np.stack(
        (
            np.stack((sq[..., 0], m21 - m12, m02 - m20, m10 - m01), axis=-1),
            np.stack((m21 - m12, sq[..., 1], m01 + m10, m02 + m20), axis=-1),
            np.stack((m02 - m20, m01 + m10, sq[..., 2], m12 + m21), axis=-1),
            np.stack((m10 - m01, m02 + m20, m12 + m21, sq[..., 3]), axis=-1),
        ),
        axis=-2,
    )  # (..., 4 candidates, 4 components)
    best = np.argmax(sq, axis=-1)[..., None, None]
    q = np.take_along_axis(cand, best, axis=-2)[..., 0, :]
    rb = np.take_along_axis(r, best[..., 0], axis=-1)
    q = q / np.maximum(2 * rb, _tiny(m.dtype))
    return standardize(normalize(q))


_POLAR_STEPS = 3
"""Newton steps of :func:`orthonormalize` before the SVD takes over (inputs a rotation times a
scale need 1–2: the error squares every step)."""


def _cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx), axis=-1)


def _orthonormalize_svd(m: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    d = np.where(d == 0, 1.0, d).astype(m.dtype)
    u = u.copy()
    u[..., :, 2] *= d[..., None]
    return u @ vt


def _orthonormal_error(x: np.ndarray) -> np.ndarray:
    """Largest entry of ``|x xᵀ − I|`` per (N, 3, 3) matrix, from the rows' six dot products."""
    r0, r1, r2 = x[:, 0], x[:, 1], x[:, 2]
    dots = np.stack([np.einsum("ij,ij->i", a, b) for a, b in ((r0, r0), (r1, r1), (r2, r2), (r0, r1), (r0, r2),
                                                                (r1, r2))])
    dots[:3] -= 1.0
    return np.abs(dots).max(axis=0)


def orthonormalize(m) -> np.ndarray:
    """Nearest rotation matrices (Frobenius norm) to ``(..., 3, 3)`` matrices, det = +1.

    The orthogonal polar factor: ``M = U S Vᵀ → U diag(1, 1, det(U Vᵀ)) Vᵀ``; this strips scale
    and shear (e.g. from Blender object/bone matrices). A reflection is turned into the closest
    proper rotation.

    Fast path for what Blender hands out (a rotation times a uniform scale, in float32): Newton's
    polar iteration ``X ← (X + X⁻ᵀ)/2`` from ``M / det(M)^⅓`` (``X⁻ᵀ`` from cross products of the
    columns) converges to the same polar factor, quadratically (the error squares every step), so
    1–2 steps reach rounding; a matrix that has not converged to 1e-12 (float32: 1e-5) after
    :data:`_POLAR_STEPS` steps (strong shear, non-uniform scale) or has det ≤ 0 goes through the
    SVD.
    """
    m = _float(m)
    _check_matrix(m)
    shape = m.shape
    flat = m.reshape(-1, 3, 3)
    if flat.shape[0] == 0:
        return m.copy()
    # Rows of x are the columns of M (x = Mᵀ), so x⁻ᵀ's rows are cross products of x's rows.
    x = np.swapaxes(flat, -1, -2)
    det = np.einsum("ij,ij->i", x[:, 0], _cross_rows(x[:, 1], x[:, 2]))
    good = det > _tiny(m.dtype)
    x = x / np.cbrt(np.where(good, det, 1.0))[:, None, None]
    tol = 1e-12 if m.dtype == np.float64 else 1e-5
    ok = good & (_orthonormal_error(x) < tol)  # already a rotation (e.g. composed in float64): no step
    for _ in range(_POLAR_STEPS if good.any() and not ok.all() else 0):
        c12 = _cross_rows(x[:, 1], x[:, 2])
        det = np.einsum("ij,ij->i", x[:, 0], c12)
        good &= det > _tiny(m.dtype)
        inv_t = np.stack((c12, _cross_rows(x[:, 2], x[:, 0]), _cross_rows(x[:, 0], x[:, 1])), axis=1)
        inv_t /= np.where(good, det, 1.0)[:, None, None]
        x = np.where(good[:, None, None], 0.5 * (x + inv_t), x)
        ok = good & (_orthonormal_error(x) < tol)
        if ok.all():
            break
    out = np.swapaxes(x, -1, -2)
    if not ok.all():
        out = out.copy()
        out[~ok] = _orthonormalize_svd(flat[~ok])
    return out.reshape(shape)


# ----------------------------------------------------------------------------- axis-angle


def from_axis_angle(axis, angle) -> np.ndarray:
    """Quaternions ``(..., 4)`` rotating by ``angle`` (``(...)``) about ``axis`` (``(..., 3)``).

    ``axis`` need not be unit; it is normalised (a zero axis gives the identity). Positive
    angles rotate counter-clockwise looking down the axis (right-hand rule).
    """
    axis, ang = _floats(axis, angle)
    _check_shape(axis, 3, "axis")
    a = _unit(axis)
    half = 0.5 * ang[..., None]
    xyz = np.sin(half) * a
    w = np.broadcast_to(np.cos(half), xyz.shape[:-1] + (1,))
    q = np.concatenate((w, xyz), axis=-1)
    zero = np.linalg.norm(axis, axis=-1, keepdims=True) < 1e-12
    return np.where(zero, identity((), dtype=q.dtype), q)


def angle(q) -> np.ndarray:
    """Rotation angle in ``[0, pi]`` of each ``(..., 4)`` quaternion (shape ``(...)``)."""
    q = _float(q)
    _check_shape(q, 4, "q")
    return 2.0 * np.arctan2(np.linalg.norm(q[..., 1:], axis=-1), np.abs(q[..., 0]))


def to_axis_angle(q) -> tuple[np.ndarray, np.ndarray]:
    """Axis ``(..., 3)`` (unit) and angle ``(...)`` in ``[0, pi]`` of quaternions ``(..., 4)``.

    For (near-)identity rotations the axis is arbitrary: ``(1, 0, 0)`` is returned.
    """
    q = standardize(q)
    v = q[..., 1:]
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    ang = 2.0 * np.arctan2(n[..., 0], q[..., 0])
    fallback = np.zeros_like(v)
    fallback[..., 0] = 1
    axis = np.where(n > 1e-12, v / np.maximum(n, 1e-12), fallback)
    return axis, ang


def angle_between(a, b) -> np.ndarray:
    """Angle in ``[0, pi]`` of the rotation ``a⁻¹ ⊗ b`` taking ``a`` to ``b`` (shape ``(...)``)."""
    return angle(multiply(inverse(a), b))


# ----------------------------------------------------------------------------- interpolation


def nlerp(a, b, t) -> np.ndarray:
    """Normalised linear interpolation from ``a`` (t = 0) to ``b`` (t = 1).

    ``a``, ``b``: ``(..., 4)``; ``t``: scalar or broadcastable to ``(..., 1)``. ``b`` is first
    moved into ``a``'s hemisphere (sign flipped where ``a·b < 0``) so the shorter arc is taken.
    """
    a, b, t = _floats(a, b, t)
    _check_shape(a, 4, "a")
    _check_shape(b, 4, "b")
    b = np.where(_dot(a, b) < 0, -b, b)
    return normalize((1 - t) * a + t * b)


def make_continuous(q, axis: int = 0) -> np.ndarray:
    """Flip signs along the time ``axis`` so consecutive quaternions have a non-negative dot.

    ``q``: ``(..., 4)`` with the time axis anywhere but last. The first sample keeps its sign;
    each later one is put in the same hemisphere as its (already fixed) predecessor. Rotations
    are unchanged.
    """
    q = _float(q)
    _check_shape(q, 4, "q")
    ax = axis % q.ndim
    if ax == q.ndim - 1:
        raise ValueError("the time axis cannot be the quaternion axis")
    t = np.moveaxis(q, ax, 0)
    if t.shape[0] < 2:
        return q.copy()
    d = np.sum(t[1:] * t[:-1], axis=-1, keepdims=True)
    s = np.where(d < 0, -1.0, 1.0).astype(q.dtype)
    s = np.concatenate((np.ones_like(s[:1]), np.cumprod(s, axis=0)), axis=0)
    return np.moveaxis(t * s, 0, ax)


# ----------------------------------------------------------------------------- constructions


def _any_perpendicular(u: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to each unit vector ``u`` (``(..., 3)``)."""
    k = np.argmin(np.abs(u), axis=-1)
    e = (np.arange(3) == k[..., None]).astype(u.dtype)
    return _unit(np.cross(u, e))


def between_vectors(u, v, fallback_axis=None) -> np.ndarray:
    """Minimal rotation ``(..., 4)`` taking the direction of ``u`` to the direction of ``v``.

    ``u``, ``v``: ``(..., 3)`` (any length; broadcast). For antiparallel vectors the rotation is
    by pi about ``fallback_axis`` (``(..., 3)``) projected perpendicular to ``u`` when given and
    not parallel to ``u``, otherwise about some axis perpendicular to ``u``. A zero vector gives
    the identity.
    """
    if fallback_axis is None:
        u, v = _floats(u, v)
    else:
        u, v, fallback_axis = _floats(u, v, fallback_axis)
    _check_shape(u, 3, "u")
    _check_shape(v, 3, "v")
    uh, vh = _unit(u), _unit(v)
    uh, vh = np.broadcast_arrays(uh, vh)
    # Half-way construction: q ∝ (1 + u·v, u × v).
    q = np.concatenate((1 + _dot(uh, vh), np.cross(uh, vh)), axis=-1)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    thresh = np.sqrt(np.finfo(q.dtype).eps) * 1e-2
    anti = n < thresh
    if np.any(anti):
        perp = _any_perpendicular(uh)
        if fallback_axis is not None:
            _check_shape(fallback_axis, 3, "fallback_axis")
            f = _unit(fallback_axis)
            f = f - _dot(f, uh) * uh
            fn = np.linalg.norm(f, axis=-1, keepdims=True)
            perp = np.where(fn > 1e-6, f / np.maximum(fn, _tiny(q.dtype)), perp)
        pi_rot = np.concatenate((np.zeros_like(perp[..., :1]), perp), axis=-1)
        q = np.where(anti, pi_rot, q / np.maximum(n, _tiny(q.dtype)))
    else:
        q = q / n
    zero = (np.linalg.norm(u, axis=-1, keepdims=True) < 1e-12) | (
        np.linalg.norm(v, axis=-1, keepdims=True) < 1e-12
    )
    return np.where(zero, identity((), dtype=q.dtype), q)


def _frame(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal frame (columns ``û, v̂⊥, û × v̂⊥``) and ``|v⊥| / |v|`` for ``(..., 3)`` inputs."""
    e1 = _unit(u)
    vp = v - _dot(v, e1) * e1
    vn = np.linalg.norm(v, axis=-1)
    ratio = np.linalg.norm(vp, axis=-1) / np.maximum(vn, 1e-300)
    e2 = _unit(vp, eps=1e-300)
    e3 = np.cross(e1, e2)
    return np.stack((e1, e2, e3), axis=-1), ratio


def align_frames(u_src, v_src, u_dst, v_dst, eps: float = 1e-6) -> np.ndarray:
    """Rotation ``(..., 4)`` with ``R û_src = û_dst`` exactly and ``R v_src`` closest to ``v_dst``.

    All inputs ``(..., 3)`` (broadcast). Orthonormal frames are built from ``(u, v)`` by
    Gram-Schmidt on both sides and ``R = F_dst F_srcᵀ``. Where ``v`` is (nearly) parallel to
    ``u`` on either side (sine of their angle below ``eps``, or a zero vector) the result falls
    back to ``between_vectors(u_src, u_dst)``.
    """
    u_src, v_src, u_dst, v_dst = _floats(u_src, v_src, u_dst, v_dst)
    for name, x in (("u_src", u_src), ("v_src", v_src), ("u_dst", u_dst), ("v_dst", v_dst)):
        _check_shape(x, 3, name)
    f_src, r_src = _frame(u_src, v_src)
    f_dst, r_dst = _frame(u_dst, v_dst)
    rot = from_matrix(f_dst @ np.swapaxes(f_src, -1, -2))
    fallback = between_vectors(u_src, u_dst)
    degenerate = ((r_src < eps) | (r_dst < eps))[..., None]
    rot, fallback, degenerate = np.broadcast_arrays(rot, fallback, degenerate)
    return np.where(degenerate, fallback, rot)


def swing_twist(q, axis) -> tuple[np.ndarray, np.ndarray]:
    """Decompose ``q`` (``(..., 4)``) as ``q = swing ⊗ twist``.

    ``twist`` rotates about ``axis`` (``(..., 3)``, expressed in the rotated frame's local
    coordinates, i.e. before ``q`` is applied); ``swing`` rotates ``axis`` to ``rotate(q, axis)``
    along the shortest arc (its rotation axis is perpendicular to ``axis``). Where the twist is
    undefined (q a rotation by pi about an axis perpendicular to ``axis``) twist is the identity.
    Both parts are unit quaternions; ``twist`` has ``w >= 0``.
    """
    q, axis = _floats(q, axis)
    _check_shape(q, 4, "q")
    _check_shape(axis, 3, "axis")
    q = normalize(q)
    a = _unit(axis)
    proj = _dot(q[..., 1:], a) * a
    w = np.broadcast_to(q[..., :1], proj.shape[:-1] + (1,))
    t = np.concatenate((w, proj), axis=-1)
    n = np.linalg.norm(t, axis=-1, keepdims=True)
    twist = np.where(n > 1e-9, t / np.maximum(n, _tiny(q.dtype)), identity((), dtype=t.dtype))
    twist = standardize(twist)
    swing = multiply(q, conjugate(twist))
    return swing, twist


# ----------------------------------------------------------------------------- Euler angles


def _parse_order(order: str) -> tuple[int, int, int, float]:
    """Axis indices ``(i, j, k)`` in application order and the parity sign of the order."""
    if not isinstance(order, str) or order.upper() not in EULER_ORDERS:
        raise ValueError(f"unknown Euler order {order!r}; expected one of {EULER_ORDERS}")
    i, j, k = (_AXIS[c] for c in order.upper())
    s = 1.0 if (j - i) % 3 == 1 else -1.0  # +1 for the cyclic orders XYZ, YZX, ZXY
    return i, j, k, s


def _axis_rotation(axis: int, ang: np.ndarray) -> np.ndarray:
    """Elementary rotation matrices ``(..., 3, 3)`` about coordinate ``axis`` by ``ang``."""
    c, s = np.cos(ang), np.sin(ang)
    one, zero = np.ones_like(ang), np.zeros_like(ang)
    if axis == 0:
        rows = (one, zero, zero, zero, c, -s, zero, s, c)
    elif axis == 1:
        rows = (c, zero, s, zero, one, zero, -s, zero, c)
    else:
        rows = (c, -s, zero, s, c, zero, zero, zero, one)
    return np.stack(rows, axis=-1).reshape(ang.shape + (3, 3))


def euler_to_matrix(e, order: str = "XYZ") -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of Blender Euler angles ``e`` (``(..., 3)``, radians).

    ``e[..., 0/1/2]`` are the X/Y/Z angles whatever the order; ``order`` lists the axes in
    application order, e.g. ``'ZXY'`` gives ``Ry(e[1]) @ Rx(e[0]) @ Rz(e[2])``.
    """
    e = _float(e)
    _check_shape(e, 3, "e")
    i, j, k, _ = _parse_order(order)
    return _axis_rotation(k, e[..., k]) @ _axis_rotation(j, e[..., j]) @ _axis_rotation(i, e[..., i])


def matrix_to_euler(m, order: str = "XYZ") -> np.ndarray:
    """Blender Euler angles ``(..., 3)`` (X, Y, Z angles) of rotation matrices ``(..., 3, 3)``.

    Inverse of :func:`euler_to_matrix`. The middle axis of ``order`` gets an angle in
    ``[-pi/2, pi/2]``, the other two angles lie in ``[-pi, pi]``. In gimbal lock the split
    between the first and last angle is arbitrary but the matrix is reproduced. Branch-free
    and stable near gimbal lock.
    """
    m = _float(m)
    _check_matrix(m)
    i, j, k, s = _parse_order(order)
    # m = R_k(c) R_j(b) R_i(a): row k is (-s sin b, s cos b sin a, cos b cos a) on (i, j, k).
    a = np.arctan2(s * m[..., k, j], m[..., k, k])
    cb = np.hypot(m[..., k, j], m[..., k, k])
    b = np.arctan2(-s * m[..., k, i], cb)
    # m R_i(a)ᵀ = R_k(c) R_j(b); its column j is R_k(c) e_j = cos c e_j - s sin c e_i.
    ca, sa = np.cos(a), np.sin(a)
    col_j = ca[..., None] * m[..., :, j] - s * sa[..., None] * m[..., :, k]
    c = np.arctan2(-s * col_j[..., i], col_j[..., j])
    out = np.empty(m.shape[:-2] + (3,), dtype=m.dtype)
    out[..., i] = a
    out[..., j] = b
    out[..., k] = c
    return out


def _wrap_near(x: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``x + 2 pi n`` closest to ``ref`` (elementwise)."""
    two_pi = 2 * np.pi
    return x + two_pi * np.round((ref - x) / two_pi)


def euler_make_continuous(e, order: str = "XYZ", axis: int = 0) -> np.ndarray:
    """Make Euler angle tracks continuous along the time ``axis`` (like Blender's compatible Euler).

    ``e``: ``(..., 3)`` X/Y/Z angles with the time axis anywhere but last. The first frame is
    kept; each later frame is replaced by the equivalent triple — either the given solution or
    its twin ``(a + pi, pi - b, c + pi)`` (first, middle, last axis of ``order``), each angle
    shifted by multiples of 2 pi — closest (sum of absolute differences) to the previous output
    frame. The rotations are unchanged.
    """
    e = _float(e)
    _check_shape(e, 3, "e")
    ax = axis % e.ndim
    if ax == e.ndim - 1:
        raise ValueError("the time axis cannot be the angle axis")
    _, j, _, _ = _parse_order(order)
    t = np.moveaxis(e, ax, 0)
    out = np.empty_like(t)
    if t.shape[0] == 0:
        return np.moveaxis(out, 0, ax)
    out[0] = t[0]
    sign = np.ones(3, dtype=e.dtype)
    sign[j] = -1
    for f in range(1, t.shape[0]):
        prev = out[f - 1]
        c1 = _wrap_near(t[f], prev)
        c2 = _wrap_near(sign * t[f] + np.pi, prev)  # the twin solution
        d1 = np.sum(np.abs(c1 - prev), axis=-1, keepdims=True)
        d2 = np.sum(np.abs(c2 - prev), axis=-1, keepdims=True)
        out[f] = np.where(d2 < d1, c2, c1)
    return np.moveaxis(out, 0, ax)
