import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxmoc import quaternions as quat

RNG = np.random.default_rng(1234)


def random_rotvecs(n, max_angle=np.pi * 0.999):
    axis = RNG.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return axis * RNG.uniform(0, max_angle, (n, 1))


def same_rotation(p, q, atol):
    return np.all(np.abs(np.abs(np.sum(np.asarray(p) * np.asarray(q), -1)) - 1) < atol)


def axis_matrix(axis, a):
    c, s = np.cos(a), np.sin(a)
    m = {"X": [[1, 0, 0], [0, c, -s], [0, s, c]], "Y": [[c, 0, s], [0, 1, 0], [-s, 0, c]],
         "Z": [[c, -s, 0], [s, c, 0], [0, 0, 1]]}[axis]
    return np.array(m)


def test_exp_log_inverse_float32_and_float64():
    v = random_rotvecs(2000)
    np.testing.assert_allclose(np.asarray(quat.log(quat.exp(jnp.asarray(v, jnp.float32)))), v, atol=2e-5)
    np.testing.assert_allclose(quat.log(quat.exp(v)), v, atol=1e-12)
    q = quat.normalize(RNG.normal(size=(2000, 4)))
    assert same_rotation(quat.exp(quat.log(q)), q, 1e-12)


def test_exp_log_series_near_zero():
    v = random_rotvecs(100, 1e-6)
    np.testing.assert_allclose(np.asarray(quat.log(quat.exp(jnp.asarray(v, jnp.float32)))), v, rtol=1e-4, atol=1e-12)


@pytest.mark.parametrize("order", quat.EULER_ORDERS)
def test_euler_matches_matrix_product_and_round_trips(order):
    a = RNG.uniform(-np.pi, np.pi, (500, 3))
    a[:, 1] *= 0.49  # middle angle within (-pi/2, pi/2): the principal solution is unique
    q = quat.from_euler(a, order)
    m = np.stack([axis_matrix(order[0], x) @ axis_matrix(order[1], y) @ axis_matrix(order[2], z) for x, y, z in a])
    np.testing.assert_allclose(quat.to_matrix(q), m, atol=1e-12)
    np.testing.assert_allclose(quat.to_euler(q, order), a, atol=1e-9)
    q32 = quat.from_euler(jnp.asarray(a, jnp.float32), order)
    np.testing.assert_allclose(np.asarray(quat.to_euler(q32, order)), a, atol=5e-5)
    np.testing.assert_allclose(quat.to_euler(q, order, degrees=True), np.rad2deg(a), atol=1e-7)


@pytest.mark.parametrize("order", quat.EULER_ORDERS)
def test_euler_at_gimbal_lock_gives_the_same_rotation(order):
    a = RNG.uniform(-np.pi, np.pi, (50, 3))
    a[:, 1] = np.pi / 2 * RNG.choice([-1, 1], 50)
    q = quat.from_euler(a, order)
    assert same_rotation(quat.from_euler(quat.to_euler(q, order), order), q, 1e-9)


def test_matrix_round_trip():
    q = quat.normalize(RNG.normal(size=(1000, 4)))
    assert same_rotation(quat.from_matrix(quat.to_matrix(q)), q, 1e-12)
    # half turns, where the trace candidate is worst
    half = np.concatenate([np.zeros((3, 1)), np.eye(3)], axis=1)
    assert same_rotation(quat.from_matrix(quat.to_matrix(half)), half, 1e-12)


def test_rotate_matches_matrix():
    q = quat.normalize(RNG.normal(size=(100, 4)))
    v = RNG.normal(size=(100, 3))
    np.testing.assert_allclose(quat.rotate(q, v), np.einsum("nij,nj->ni", quat.to_matrix(q), v), atol=1e-12)


@pytest.mark.parametrize("point", ["identity", "half_turn"])
def test_gradients_finite_at_identity_and_half_turn(point):
    v = jnp.zeros(3) if point == "identity" else jnp.array([np.pi, 0.0, 0.0])
    q = quat.exp(v)
    for f, x in [(lambda v: jnp.sum(quat.exp(v)), v), (lambda q: jnp.sum(quat.log(q)), q),
                 (lambda v: jnp.sum(quat.log(quat.exp(v)) ** 2), v),
                 (lambda q: jnp.sum(quat.to_euler(q, "ZYX")), quat.exp(v + 0.3))]:
        g = jax.grad(f)(x)
        assert np.all(np.isfinite(np.asarray(g))), (point, g)
    # log's derivative at the identity is 2 on the vector part (log(1, u) ~ 2u).
    np.testing.assert_allclose(np.asarray(jax.jacfwd(quat.log)(jnp.array([1.0, 0, 0, 0])))[:, 1:], 2 * np.eye(3), atol=1e-6)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3), st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
       st.floats(0.0, 1.0))
def test_slerp_and_distance_properties(a, b, t):
    p, q = quat.exp(np.array(a)), quat.exp(np.array(b))
    assert same_rotation(quat.slerp(p, q, 0.0), p, 1e-9)
    assert same_rotation(quat.slerp(p, q, 1.0), q, 1e-9)
    d = quat.geodesic_distance(p, q)
    assert 0 <= d <= np.pi + 1e-9
    np.testing.assert_allclose(quat.geodesic_distance(p, quat.slerp(p, q, t)), t * d, atol=1e-7)


def test_make_continuous_removes_sign_flips():
    q = quat.exp(np.linspace(0, 1, 50)[:, None] * np.array([[0.0, 0.0, 3.0]]))
    flipped = q * RNG.choice([-1.0, 1.0], (50, 1))
    fixed = quat.make_continuous(flipped)
    assert np.all(np.sum(fixed[1:] * fixed[:-1], -1) > 0)
    assert same_rotation(fixed, q, 1e-12)
    np.testing.assert_allclose(np.asarray(quat.make_continuous(jnp.asarray(flipped))), fixed, atol=1e-6)


def test_euler_track_is_continuous_and_exact():
    # a spin about Z of 3 full turns: a principal-value decomposition jumps, the track does not
    angles = np.stack([np.linspace(0, 6 * np.pi, 400), 0.3 * np.sin(np.linspace(0, 5, 400)), np.zeros(400)], 1)
    q = quat.from_euler(angles, "ZYX")
    track = quat.euler_track(q, "ZYX")
    np.testing.assert_allclose(track, angles, atol=1e-9)


def test_unknown_euler_order_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown Euler order"):
        quat.from_euler(np.zeros(3), "XXY")


def test_euler_track_with_two_axes_is_exact_for_their_span():
    angles = np.stack([np.linspace(-3, 3, 200), np.linspace(1.4, -1.6, 200)], 1)
    q = quat.multiply(quat.axis_rotation(2, angles[:, 0]), quat.axis_rotation(0, angles[:, 1]))
    np.testing.assert_allclose(quat.euler_track(q, "ZX"), angles, atol=1e-9)


@pytest.mark.parametrize("shape", [(4,), (7, 4), (3, 5, 4), (2000, 4), (600, 3, 4)])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_numpy_multiply_gives_the_component_products_bits_at_every_size(shape, dtype):
    """NumPy's ``multiply`` has a path for few quaternions and one for many: both are
    :func:`quat.product` to the bit, in the inputs' dtype, broadcasting as NumPy does."""
    rng = np.random.default_rng(len(shape))
    p, q = rng.normal(size=shape).astype(dtype), rng.normal(size=shape).astype(dtype)
    expected = np.stack(quat.product(tuple(p[..., i] for i in range(4)), tuple(q[..., i] for i in range(4))), -1)
    out = quat.multiply(p, q)
    assert out.dtype == dtype and np.array_equal(out, expected)
    one = p[:1] if p.ndim > 1 else p  # broadcast against all of q
    assert np.array_equal(quat.multiply(one, q), np.stack(quat.product(
        tuple(one[..., i] for i in range(4)), tuple(q[..., i] for i in range(4))), -1))


@pytest.mark.parametrize("shape,axis", [((4,), 0), ((1, 4), 0), ((9, 4), 0), ((300, 31, 4), 0), ((5, 40, 4), 1),
                                        ((0, 3, 4), 0)])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_numpy_normalize_and_make_continuous_keep_the_reductions_bits(shape, axis, dtype):
    """NumPy's ``normalize`` and ``make_continuous`` add the four products by hand: the same
    bits as ``np.linalg.norm`` and the product of sign flips they replace (a float32 track comes
    back float64 from ``make_continuous``, as it did), zeros and exact ties included."""
    rng = np.random.default_rng(shape[0])
    q = (rng.normal(size=shape) * 10.0 ** rng.uniform(-3, 3, shape[:-1] + (1,))).astype(dtype)
    q[rng.random(shape) < 0.05] = 0.0
    if q.ndim >= 2 and q.shape[0] >= 9:  # exact ties: consecutive quaternions whose dot product is 0 or -0
        q[3:9] = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 0], [-1, 0, 0, 0], [0, 0, 0, 1]],
                          dtype).reshape((6,) + (1,) * (q.ndim - 2) + (4,))
    with np.errstate(invalid="ignore"):  # a zero quaternion normalizes to NaN, in both
        norm = q / np.linalg.norm(q, axis=-1, keepdims=True) if q.size else q
        assert np.array_equal(quat.normalize(q), norm, equal_nan=True) and quat.normalize(q).dtype == dtype
    if q.ndim == 1:
        return  # one quaternion: no track to make continuous
    moved = np.moveaxis(q, axis, 0)
    dots = np.sum(moved[1:] * moved[:-1], axis=-1, keepdims=True)
    flips = np.concatenate([np.ones((1,) + dots.shape[1:], dtype), np.where(dots < 0, -1.0, 1.0)], axis=0)
    expected = np.moveaxis(moved * np.cumprod(flips, axis=0), 0, axis)
    out = quat.make_continuous(q, axis)
    assert out.dtype == expected.dtype and np.array_equal(out.view(np.uint8), expected.view(np.uint8))


def test_normalize_of_other_inputs_takes_the_general_path():
    """Lists, float16 (NumPy reduces it in float32) and integers normalize as ``np.linalg.norm`` does."""
    np.testing.assert_allclose(quat.normalize([1.0, 2.0, 2.0, 4.0]), np.array([1, 2, 2, 4]) / 5.0)
    half = np.random.default_rng(1).normal(size=(50, 4)).astype(np.float16)
    assert np.array_equal(quat.normalize(half), half / np.linalg.norm(half, axis=-1, keepdims=True))
    big = np.full((2, 4), 2**62, np.int64)
    np.testing.assert_allclose(quat.normalize(big), np.full((2, 4), 0.5))
