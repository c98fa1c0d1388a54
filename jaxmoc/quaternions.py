"""Unit quaternions and the SO(3) maps, as pure ``jax.numpy`` functions.

Conventions (DESIGN.md §2-3):

* a quaternion is an array ``(..., 4)`` in ``(w, x, y, z)`` order, Hamilton product;
* a rotation vector is ``(..., 3)``: axis times angle in radians;
* matrices act on column vectors, ``(..., 3, 3)``;
* ``exp(v) = (cos(|v|/2), sin(|v|/2) v/|v|)``, ``log`` is its inverse on the hemisphere ``w >= 0``;
* a *Gibbs vector* ``g = 2 tan(angle/2) axis`` (:func:`gibbs`, :func:`from_gibbs`) is a rotation
  vector to second order near the identity, mapped without trigonometry (the Cayley map): the
  error-bounded files of format version 4 code their details so.

Every function broadcasts over leading axes and is ``jit``/``vmap``/``grad``-able; ``exp`` and ``log``
use series near 0 and stay finite (with finite gradients) at the identity and at a half turn.

The conversions (products, matrices, Euler angles) also accept NumPy arrays and then compute in
NumPy at the input's precision: the file readers and writers use them in float64, so that a file
round trip loses nothing to float32.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "identity",
    "multiply",
    "conjugate",
    "inverse",
    "normalize",
    "rotate",
    "exp",
    "log",
    "from_matrix",
    "to_matrix",
    "from_euler",
    "to_euler",
    "euler_track",
    "make_continuous",
    "rplus",
    "rminus",
    "gibbs",
    "from_gibbs",
    "slerp",
    "geodesic_distance",
    "EULER_ORDERS",
    "array_namespace",
    "axis_rotation",
]

EULER_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")
_AXIS = {"X": 0, "Y": 1, "Z": 2}


def array_namespace(*arrays):
    """NumPy for NumPy inputs, ``jax.numpy`` for JAX arrays and tracers."""
    return jnp if any(isinstance(a, jax.Array) for a in arrays) else np


def identity(shape: tuple[int, ...] = (), dtype=jnp.float32) -> jax.Array:
    """The identity rotation, broadcast to ``shape + (4,)``."""
    return jnp.broadcast_to(jnp.array([1.0, 0.0, 0.0, 0.0], dtype), (*shape, 4))


def multiply(p: jax.Array, q: jax.Array) -> jax.Array:
    """Hamilton product ``p q`` (apply ``q`` first, then ``p``). Shapes ``(..., 4)``."""
    if type(p) is np.ndarray and type(q) is np.ndarray:  # the encoder's many small calls: no dispatch
        return _multiply_numpy(p, q)
    xp = array_namespace(p, q)
    if xp is np:  # the same products, written into one array (NumPy's stack costs more than the arithmetic)
        return _multiply_numpy(np.asarray(p), np.asarray(q))
    return xp.stack(product(tuple(xp.moveaxis(p, -1, 0)), tuple(xp.moveaxis(q, -1, 0))), axis=-1)


#: For each output component, the ``q`` component each of ``p``'s four multiplies, and its sign,
#: in :func:`product`'s order of terms (so both give the same bits).
_PRODUCT_Q = np.array([[0, 1, 2, 3], [1, 0, 3, 2], [2, 3, 0, 1], [3, 2, 1, 0]])
_PRODUCT_SIGN = np.array([[1.0, -1.0, -1.0, -1.0], [1.0, 1.0, 1.0, -1.0], [1.0, -1.0, 1.0, 1.0], [1.0, 1.0, -1.0, 1.0]])
#: Up to this many quaternions, :func:`multiply` forms all 16 terms in three array operations
#: instead of 28 (the error-bounded encoder multiplies a few frames at a time, thousands of times;
#: measured 2-3 times faster there, slower on large arrays for the 4x temporaries).
_FEW_QUATERNIONS = 512


def _multiply_numpy(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    shape = p.shape if p.shape == q.shape else np.broadcast_shapes(p.shape, q.shape)
    if math.prod(shape) <= 4 * _FEW_QUATERNIONS:
        sign = _PRODUCT_SIGN.astype(np.result_type(p, q), copy=False)
        terms = p[..., None, :] * q[..., _PRODUCT_Q] * sign  # (..., 4 components, 4 terms)
        return ((terms[..., 0] + terms[..., 1]) + terms[..., 2]) + terms[..., 3]
    out = np.empty(shape, np.result_type(p, q))
    for i, c in enumerate(product(tuple(p[..., i] for i in range(4)), tuple(q[..., i] for i in range(4)))):
        out[..., i] = c
    return out


def _cross_numpy(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross`` of ``(..., 3)`` arrays, the same products without its axis bookkeeping."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), np.result_type(a, b))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def conjugate(q: jax.Array) -> jax.Array:
    """``(w, -x, -y, -z)``: the inverse of a unit quaternion."""
    if type(q) is np.ndarray and q.dtype == np.float64:
        return q * _CONJUGATE
    xp = array_namespace(q)
    return q * xp.asarray([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


_CONJUGATE = np.array([1.0, -1.0, -1.0, -1.0])
_CONJUGATE.setflags(write=False)


inverse = conjugate


def normalize(q: jax.Array) -> jax.Array:
    """Scale to unit norm. Shape ``(..., 4)``."""
    xp = array_namespace(q)
    if _numpy_quaternions(q):
        # the sum of squares in the order np.linalg.norm adds them (to the bit), without its copies
        return q / np.sqrt(_dot4(q, q))[..., None]
    return q / xp.linalg.norm(q, axis=-1, keepdims=True)


def _numpy_quaternions(q) -> bool:
    """Whether ``q`` is a NumPy float32 or float64 array of quaternions: where :func:`_dot4` adds
    as NumPy's reduction does (float16 reduces in float32; integers could overflow)."""
    return isinstance(q, np.ndarray) and q.dtype in (np.float32, np.float64) and q.shape[-1:] == (4,)


def _dot4(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``sum(p * q, axis=-1)`` of NumPy ``(..., 4)`` arrays, the terms added first to last as
    NumPy's reduction of 4 adds them (the same bits), in three operations on whole arrays."""
    s = p[..., 0] * q[..., 0]
    s += p[..., 1] * q[..., 1]
    s += p[..., 2] * q[..., 2]
    s += p[..., 3] * q[..., 3]
    return s


def rotate(q: jax.Array, v: jax.Array) -> jax.Array:
    """Rotate vectors ``v (..., 3)`` by unit quaternions ``q (..., 4)``."""
    xp = array_namespace(q, v)
    w = q[..., :1]
    u = q[..., 1:]
    cross = _cross_numpy if xp is np else xp.cross
    t = 2.0 * cross(u, v)
    return v + w * t + cross(u, t)


def exp(v: jax.Array) -> jax.Array:
    """Rotation vectors ``(..., 3)`` (radians) to unit quaternions ``(..., 4)``."""
    xp = array_namespace(v)
    return xp.stack(exp_parts(tuple(v[..., i] for i in range(3))), axis=-1)


def log(q: jax.Array) -> jax.Array:
    """Unit quaternions ``(..., 4)`` to rotation vectors ``(..., 3)`` with angle in ``[0, pi]``.

    ``q`` and ``-q`` give the same result (the hemisphere ``w >= 0`` is taken first).
    """
    xp = array_namespace(q)
    return xp.stack(log_parts(tuple(q[..., i] for i in range(4))), axis=-1)


# -- the same maps on quaternions given as their components ------------------------------------
# A quaternion as a tuple (w, x, y, z) of arrays, a rotation vector as (x, y, z): the layout the
# pyramid decoders compute in (XLA's CPU code runs 4 times faster on arrays of one component than
# on a trailing axis of 4). The functions above are these, stacked.

def product(p: tuple, q: tuple) -> tuple:
    """Hamilton product ``p q`` of component tuples (see :func:`multiply`)."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (pw * qw - px * qx - py * qy - pz * qz, pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx, pw * qz + px * qy - py * qx + pz * qw)


def conjugate_parts(q: tuple) -> tuple:
    """``(w, -x, -y, -z)`` of a component tuple."""
    return (q[0], -q[1], -q[2], -q[3])


def normalize_parts(q: tuple) -> tuple:
    """A component tuple scaled to unit norm."""
    xp = array_namespace(*q)
    norm = xp.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return tuple(c / norm for c in q)


def exp_parts(v: tuple) -> tuple:
    """:func:`exp` of a rotation vector's components ``(x, y, z)``: ``(w, x, y, z)``."""
    xp = array_namespace(*v)
    sq = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
    small = sq < 1e-10  # the safe copy keeps both branches (and their gradients) finite at 0
    angle = xp.sqrt(xp.where(small, 1.0, sq))
    # Taylor series of cos(|v|/2) and sin(|v|/2)/|v| near zero.
    w = xp.where(small, 1.0 - sq / 8.0, xp.cos(0.5 * angle))
    s = xp.where(small, 0.5 - sq / 48.0, xp.sin(0.5 * angle) / angle)
    return (w, s * v[0], s * v[1], s * v[2])


def log_parts(q: tuple) -> tuple:
    """:func:`log` of a unit quaternion's components ``(w, x, y, z)``: ``(x, y, z)``."""
    xp = array_namespace(*q)
    flip = q[0] < 0
    w, x, y, z = (xp.where(flip, -c, c) for c in q)
    sq = x * x + y * y + z * z
    small = sq < 1e-10
    s = xp.sqrt(xp.where(small, 1.0, sq))
    # 2 atan2(|u|, w) is accurate at both ends, unlike acos(w) near w = 1.
    safe_w = xp.where(small, w, 1.0)
    series = 2.0 / safe_w * (1.0 - sq / (3.0 * safe_w * safe_w))
    half_angle = _atan2_float32(s, w) if xp is jnp and w.dtype == jnp.float32 else xp.arctan2(s, w)
    scale = xp.where(small, series, 2.0 * half_angle / s)
    return (scale * x, scale * y, scale * z)


def rminus_parts(q: tuple, base: tuple) -> tuple:
    """:func:`rminus` of component tuples."""
    return log_parts(product(conjugate_parts(base), q))


def rplus_parts(base: tuple, v: tuple) -> tuple:
    """:func:`rplus` of component tuples."""
    return normalize_parts(product(base, exp_parts(v)))


def gibbs_parts(q: tuple) -> tuple:
    """:func:`gibbs` of a component tuple."""
    xp = array_namespace(*q)
    w = q[0]
    w = xp.where(xp.abs(w) < 1e-6, xp.where(w < 0, -1e-6, 1e-6), w)
    return (2.0 * q[1] / w, 2.0 * q[2] / w, 2.0 * q[3] / w)


def half_gibbs_parts(g: tuple) -> tuple:
    """``(1, g / 2)``: the quaternion of a Gibbs vector's components, not normalised (a product
    with it is normalised once, after)."""
    xp = array_namespace(*g)
    return (xp.ones_like(g[0]), 0.5 * g[0], 0.5 * g[1], 0.5 * g[2])


def _atan2_float32(y: jax.Array, x: jax.Array) -> jax.Array:
    """``atan2(y, x)`` for ``y, x >= 0`` (not both 0) in float32 arithmetic alone (Cephes' atanf
    reduction and polynomial, within 2 ulp): XLA's CPU ``atan2`` is a scalar call, 16 ns an element
    on the development machine, and the decoders take millions of logs."""
    swap = y > x
    big = jnp.maximum(jnp.maximum(y, x), jnp.finfo(jnp.float32).tiny)
    r = jnp.minimum(y, x) / big  # in [0, 1]
    upper = r > 0.41421356  # tan(pi / 8)
    t = jnp.where(upper, (r - 1.0) / (r + 1.0), r)
    z = t * t
    poly = (((8.05374449538e-2 * z - 1.38776856032e-1) * z + 1.99777106478e-1) * z - 3.33329491539e-1) * z * t + t
    angle = jnp.where(upper, 0.78539816339 + poly, poly)
    return jnp.where(swap, 1.57079632679 - angle, angle)


#: Entry ``[r][c]`` of the rotation matrix of ``(w, x, y, z)``.
_MATRIX_ENTRIES = (
    (lambda w, x, y, z: 1 - 2 * (y * y + z * z), lambda w, x, y, z: 2 * (x * y - w * z),
     lambda w, x, y, z: 2 * (x * z + w * y)),
    (lambda w, x, y, z: 2 * (x * y + w * z), lambda w, x, y, z: 1 - 2 * (x * x + z * z),
     lambda w, x, y, z: 2 * (y * z - w * x)),
    (lambda w, x, y, z: 2 * (x * z - w * y), lambda w, x, y, z: 2 * (y * z + w * x),
     lambda w, x, y, z: 1 - 2 * (x * x + y * y)),
)


def to_matrix(q: jax.Array) -> jax.Array:
    """Unit quaternions ``(..., 4)`` to rotation matrices ``(..., 3, 3)``."""
    xp = array_namespace(q)
    parts = tuple(xp.moveaxis(q, -1, 0))
    return xp.stack([xp.stack([entry(*parts) for entry in row], -1) for row in _MATRIX_ENTRIES], axis=-2)


def from_matrix(m: jax.Array) -> jax.Array:
    """Rotation matrices ``(..., 3, 3)`` to unit quaternions ``(..., 4)`` with ``w >= 0``.

    Uses the numerically best of the four Shepperd candidates per matrix.
    """
    xp = array_namespace(m)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    trace = m00 + m11 + m22
    cands = xp.stack(
        [
            xp.stack([1 + trace, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
            xp.stack([m[..., 2, 1] - m[..., 1, 2], 1 + m00 - m11 - m22, m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
            xp.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 - m00 + m11 - m22, m[..., 1, 2] + m[..., 2, 1]], -1),
            xp.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1], 1 - m00 - m11 + m22], -1),
        ],
        axis=-2,
    )
    best = xp.argmax(xp.stack([trace, m00, m11, m22], -1), axis=-1)
    q = xp.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    q = normalize(q)
    return xp.where(q[..., :1] < 0, -q, q)


def axis_rotation(axis: int, angle: jax.Array) -> jax.Array:
    """The rotation by ``angle`` radians about coordinate axis ``axis`` (0 x, 1 y, 2 z); ``(..., 4)``."""
    xp = array_namespace(angle)
    half = 0.5 * angle
    zeros = xp.zeros_like(half)
    parts = [xp.cos(half), zeros, zeros, zeros]
    parts[1 + axis] = xp.sin(half)
    return xp.stack(parts, axis=-1)


def from_euler(angles: jax.Array, order: str, degrees: bool = False) -> jax.Array:
    """Euler angles ``(..., 3)`` to quaternions, BVH convention.

    ``order`` names the axes in the order the angles are listed, e.g. ``"ZYX"`` for a BVH
    ``Zrotation Yrotation Xrotation`` line; the rotation is ``R = R_Z(a0) R_Y(a1) R_X(a2)``
    acting on column vectors (the last listed axis is applied to the vector first).
    """
    xp = array_namespace(angles)
    order = order.upper()
    if order not in EULER_ORDERS:
        raise ValueError(f"unknown Euler order {order!r}; expected one of {EULER_ORDERS}")
    if degrees:
        angles = xp.deg2rad(angles)
    q = axis_rotation(_AXIS[order[0]], angles[..., 0])
    q = multiply(q, axis_rotation(_AXIS[order[1]], angles[..., 1]))
    return multiply(q, axis_rotation(_AXIS[order[2]], angles[..., 2]))


def to_euler(q: jax.Array, order: str, degrees: bool = False) -> jax.Array:
    """Quaternions to Euler angles ``(..., 3)`` such that ``from_euler(to_euler(q, o), o)`` is ``±q``.

    Middle angle in ``[-pi/2, pi/2]``, the others in ``(-pi, pi]``. At gimbal lock the last angle is 0.
    """
    xp = array_namespace(q)
    order = order.upper()
    if order not in EULER_ORDERS:
        raise ValueError(f"unknown Euler order {order!r}; expected one of {EULER_ORDERS}")
    i, j, k = (_AXIS[a] for a in order)
    # R = R_i(a) R_j(b) R_k(c). With sign = parity of (i, j, k):
    # R[i, k] = sign * sin(b); the rest follow from the standard decomposition.
    sign = 1.0 if (j - i) % 3 == 1 else -1.0
    if xp is np:  # the seven entries used, each as to_matrix computes it (the same bits, without the other two)
        parts = tuple(np.moveaxis(q, -1, 0))

        def r(row: int, column: int):
            return _MATRIX_ENTRIES[row][column](*parts)
    else:  # JAX: from the whole matrix, as jitted decoders have always computed it (XLA fuses it its own way)
        matrix = to_matrix(q)

        def r(row: int, column: int):
            return matrix[..., row, column]

    sin_b = xp.clip(sign * r(i, k), -1.0, 1.0)
    b = xp.arcsin(sin_b)
    cos_b = xp.sqrt(xp.maximum(1.0 - sin_b * sin_b, 0.0))
    locked = cos_b < 1e-6
    a = xp.arctan2(-sign * r(j, k), r(k, k))
    c = xp.arctan2(-sign * r(i, j), r(i, i))
    # Gimbal lock: only a + c (or a - c) is defined; put it all in a.
    a_locked = xp.arctan2(sign * r(k, j), r(j, j))
    a = xp.where(locked, a_locked, a)
    c = xp.where(locked, 0.0, c)
    out = xp.stack([a, b, c], axis=-1)
    return xp.rad2deg(out) if degrees else out


def make_continuous(q: jax.Array, axis: int = 0) -> jax.Array:
    """Flip signs along ``axis`` so that consecutive samples lie in the same hemisphere."""
    xp = array_namespace(q)
    q = xp.moveaxis(q, axis, 0)
    if _numpy_quaternions(q) and q.ndim >= 2:
        # the same flips (the same bits) counted as a parity instead of multiplied out
        flipped = np.zeros(q.shape[:-1], bool)
        if len(q) > 1:
            flipped[1:] = np.cumsum(_dot4(q[1:], q[:-1]) < 0, axis=0) & 1
        return np.moveaxis(q * np.where(flipped, -1.0, 1.0)[..., None], 0, axis)  # float64, as the product was
    dots = xp.sum(q[1:] * q[:-1], axis=-1, keepdims=True)
    flips = xp.concatenate([xp.ones((1,) + dots.shape[1:], q.dtype), xp.where(dots < 0, -1.0, 1.0)], axis=0)
    return xp.moveaxis(q * xp.cumprod(flips, axis=0), 0, axis)


def rplus(base: jax.Array, v: jax.Array) -> jax.Array:
    """``normalize(base · exp(v))``: move from ``base`` along the tangent vector ``v`` (``(..., 3)``,
    radians, in ``base``'s local frame). Inverse of :func:`rminus`."""
    return normalize(multiply(base, exp(v)))


def rminus(q: jax.Array, base: jax.Array) -> jax.Array:
    """``log(base⁻¹ · q)``: the tangent vector ``(..., 3)`` at ``base`` that reaches ``q``, so that
    ``rplus(base, rminus(q, base)) == q`` (up to sign)."""
    return log(multiply(conjugate(base), q))


def gibbs(q: jax.Array) -> jax.Array:
    """The Gibbs vector ``2 u / w`` ``(..., 3)`` of quaternions ``q = (w, u)`` ``(..., 4)``, any norm:
    ``2 tan(angle / 2)`` times the axis, the same for ``q`` and ``-q``. Finite up to a half turn
    (``|w|`` is kept above 1e-6, about 4e6 at a half turn)."""
    xp = array_namespace(q)
    return xp.stack(gibbs_parts(tuple(q[..., i] for i in range(4))), axis=-1)


def from_gibbs(g: jax.Array) -> jax.Array:
    """The unit quaternion ``normalize(1, g / 2)`` ``(..., 4)`` of Gibbs vectors ``g`` ``(..., 3)``
    (inverse of :func:`gibbs` on the hemisphere ``w > 0``)."""
    xp = array_namespace(g)
    return xp.stack(normalize_parts(half_gibbs_parts(tuple(g[..., i] for i in range(3)))), axis=-1)


def slerp(p: jax.Array, q: jax.Array, t: jax.Array) -> jax.Array:
    """Geodesic interpolation from ``p`` (t = 0) to ``q`` (t = 1), the short way round."""
    xp = array_namespace(p, q, t)
    return multiply(p, exp(xp.asarray(t)[..., None] * rminus(q, p)))


def geodesic_distance(p: jax.Array, q: jax.Array) -> jax.Array:
    """Rotation angle in radians, in ``[0, pi]``, between ``p`` and ``q``. Shape ``(...)``."""
    xp = array_namespace(p, q)
    return xp.linalg.norm(rminus(q, p), axis=-1)


def euler_track(q: np.ndarray, axes: str) -> np.ndarray:
    """Euler angles of a rotation track for 1 to 3 listed axes, continuous over time (NumPy only).

    ``q`` is ``(T, 4)``; ``axes`` lists the axes as a BVH CHANNELS line does (``"ZYX"``, or fewer,
    e.g. ``"ZX"`` for a 2-dof joint: ``R = R_Z R_X``). Returns ``(T, len(axes))`` radians. Each frame
    takes, of the equivalent Euler triples (the two solutions, each up to multiples of 2 pi), the one
    nearest the previous frame's, so angles do not jump by 360°. Rotations outside the span of fewer
    than three axes are projected: a missing axis is put in the middle of the order, where its angle
    (dropped) is smallest and gimbal lock cannot occur.
    """
    axes = axes.upper()
    missing = "".join(a for a in "XYZ" if a not in axes)
    full = axes if len(axes) == 3 else axes[0] + missing[:1] + axes[1:] + missing[1:]
    angles = to_euler(np.asarray(q, np.float64), full)
    # The second solution changes the middle angle to pi - b, which a dropped axis cannot carry.
    candidates = [angles]
    if len(axes) == 3:
        alt = angles + np.array([np.pi, 0.0, np.pi])
        alt[:, 1] = np.pi - angles[:, 1]
        candidates.append(alt)
    # Frame i keeps the candidate nearest (up to 2 pi per angle) to what frame i - 1 kept; only
    # that choice is sequential, so it runs over precomputed distances, then one unwrap.
    stacked = np.stack(candidates)  # (C, T, 3)
    step = stacked[:, None, 1:] - stacked[None, :, :-1]  # (C now, C before, T - 1, 3)
    wrapped = step - 2.0 * np.pi * np.round(step / (2.0 * np.pi))
    best = np.argmin(np.sum(wrapped**2, axis=-1), axis=0)  # (C before, T - 1): the choice given the last
    chosen = np.zeros(len(angles), np.int64)
    previous = 0
    for i, row in enumerate(best.T.tolist() if len(candidates) > 1 else (), start=1):  # one candidate: all 0
        previous = row[previous]
        chosen[i] = previous
    picked = stacked[chosen, np.arange(len(angles))]
    out = picked[:1] + np.concatenate([np.zeros((1, 3)), np.cumsum(
        wrapped[chosen[1:], chosen[:-1], np.arange(len(angles) - 1)], axis=0)])
    return out[:, [full.index(a) for a in axes]]
