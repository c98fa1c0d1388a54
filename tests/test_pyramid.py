"""Multiscale pyramids: exact reconstruction, polynomial reproduction, lossy controls, real tracks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import jaxmoc
from jaxmoc import quaternions as quat
from jaxmoc.errors import InvalidMotionError
from jaxmoc.pyramid import ROTATION_SPACES, analyze, drop_finest, from_codes, level_sizes, max_levels, synthesize

RNG = np.random.default_rng(3)
JIT_LENGTHS = [1, 2, 3, 5, 65, 300]  # the edges, odd and even, a long one (every length 1..300: the NumPy test)


def random_quaternion_walk(n, step=0.4, xp=jnp):
    q = quat.exp(np.cumsum(RNG.normal(size=(n, 3)) * step, 0))
    q = q * RNG.choice([-1.0, 1.0], (n, 1))  # sign flips everywhere
    return jnp.asarray(q, jnp.float32) if xp is jnp else q


def test_perfect_reconstruction_every_length_numpy():
    """The same code in NumPy float64 (no compile per length): every length 1..300."""
    for n in range(1, 301):
        x = RNG.normal(size=(n, 3)) * 10
        np.testing.assert_allclose(synthesize(analyze(x)[0]), x, atol=1e-9, err_msg=str(n))
        q = random_quaternion_walk(n, xp=np)
        for space in ROTATION_SPACES:
            assert np.max(quat.geodesic_distance(synthesize(analyze(q, space=space)[0]), q)) < 1e-9, (n, space)


@pytest.fixture(scope="module")
def jitted():
    @jax.jit
    def round_trip(x):
        return synthesize(analyze(x)[0])

    @jax.jit
    def round_trip_q(q):
        return synthesize(analyze(q, space="quaternion")[0])

    @jax.jit
    def round_trip_c(q):
        return synthesize(analyze(q, space="chordal")[0])

    return round_trip, round_trip_q, round_trip_c


@pytest.mark.parametrize("n", JIT_LENGTHS)
def test_perfect_reconstruction_jitted_float32(n, jitted):
    round_trip, round_trip_q, round_trip_c = jitted
    x = jnp.asarray(RNG.normal(size=(n, 3)) * 10, jnp.float32)
    assert float(jnp.max(jnp.abs(round_trip(x) - x))) < 1e-5
    q = random_quaternion_walk(n)
    assert float(jnp.max(quat.geodesic_distance(round_trip_q(q), q))) < 1e-5
    if n in (1, 5, 65):  # the chordal space at a few lengths (each is a compile): the ends and a long one
        assert float(jnp.max(quat.geodesic_distance(round_trip_c(q), q))) < 1e-5


def test_every_level_count_reconstructs():
    x = jnp.asarray(RNG.normal(size=(45, 2)), jnp.float32)
    for levels in range(max_levels(45) + 1):
        p, codes = analyze(x, levels)
        assert codes is None and p.levels == levels and p.coarse.shape[0] == level_sizes(45, levels)[-1]
        np.testing.assert_allclose(np.asarray(synthesize(p)), np.asarray(x), atol=1e-5)


def test_cubic_curve_has_zero_details_away_from_the_ends():
    t = np.linspace(-1, 2, 257)
    curve = np.stack([t**3 - t, 0.5 * t**2, 2 - t**3], 1)
    p, _ = analyze(curve, 6)
    for d in p.details:
        if d.shape[0] > 4:
            assert float(np.max(np.abs(d[1:-2]))) < 1e-9  # first and last two use lower order
    assert float(np.max(np.abs(p.details[-1]))) > 1e-7  # not vacuous: the ends do have details


def test_constant_speed_rotation_has_zero_details_away_from_the_ends():
    axis = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    start = quat.exp(np.array([0.3, 0.1, -0.2]))
    q = quat.multiply(start, quat.exp(np.linspace(0, 9, 200)[:, None] * axis))
    # chordally too: the symmetric stencil's sum of samples of one great circle, projected back,
    # is the circle's midpoint
    for space in ROTATION_SPACES:
        p, _ = analyze(q, 5, space)
        for d in p.details:
            if d.shape[0] > 4:
                assert float(np.max(np.abs(d[1:-2]))) < 1e-9, space


def test_dropping_more_levels_never_helps_a_smooth_curve():
    t = np.linspace(0, 4 * np.pi, 400)
    curve = np.stack([np.sin(t), np.cos(2 * t), np.sin(3 * t + 1)], 1)
    p, _ = analyze(curve, 7)
    errors = [float(np.max(np.abs(synthesize(drop_finest(p, k)) - curve))) for k in range(8)]
    assert errors[0] < 1e-9
    assert all(b >= a - 1e-12 for a, b in zip(errors, errors[1:])), errors
    # analysis with drop= gives the same curve as dropping afterwards (the coarse samples are exact)
    dropped, _ = analyze(curve, 7, drop=3)
    np.testing.assert_allclose(np.asarray(synthesize(dropped)), np.asarray(synthesize(drop_finest(p, 3))), atol=1e-5)


def test_quantized_pyramid_error_is_bounded_by_the_step_and_codes_rebuild_it():
    x = np.cumsum(RNG.normal(size=(333, 3)), 0)
    step = 0.05
    p, (coarse_codes, detail_codes) = analyze(x, 6, coarse_step=step, detail_step=step)
    y = synthesize(p)
    # closed-loop prediction: each sample's error is its own rounding, never accumulated
    assert float(np.max(np.abs(y - x))) <= step / 2 + 1e-9
    rebuilt = jax.jit(lambda c, d: synthesize(from_codes(c, d, 333, "euclidean", step, step)))(coarse_codes, detail_codes)
    np.testing.assert_allclose(np.asarray(rebuilt), np.asarray(y), atol=1e-5)
    q = quat.make_continuous(random_quaternion_walk(333, 0.05, xp=np))
    pq, (cq, dq) = analyze(q, 6, "quaternion", coarse_step=1e-3, detail_step=1e-3, drop=1)
    assert dq[-1] is None and all(c is not None for c in dq[:-1])
    rebuilt_q = jax.jit(lambda c, d: synthesize(from_codes(c, d, 333, "quaternion", 1e-3, 1e-3)))(cq, dq)
    assert float(jnp.max(quat.geodesic_distance(rebuilt_q, synthesize(pq)))) < 1e-5
    # in the chordal space too, and the error is bounded by the steps (closed loop)
    pc, (cc, dc) = analyze(q, 6, "chordal", coarse_step=1e-3, detail_step=1e-3)
    rebuilt_c = jax.jit(lambda c, d: synthesize(from_codes(c, d, 333, "chordal", 1e-3, 1e-3)))(cc, dc)
    assert float(jnp.max(quat.geodesic_distance(rebuilt_c, synthesize(pc)))) < 1e-5
    assert float(np.max(quat.geodesic_distance(synthesize(pc), q))) <= 1e-3 * np.sqrt(3) / 2 + 1e-9


def test_vmap_over_tracks_and_gradient():
    tracks = jnp.asarray(RNG.normal(size=(7, 120, 3)), jnp.float32)
    batched = jax.vmap(lambda x: synthesize(analyze(x, 4, drop=2)[0]))(tracks)
    single = synthesize(analyze(tracks[3], 4, drop=2)[0])
    np.testing.assert_allclose(np.asarray(batched[3]), np.asarray(single), atol=1e-6)
    g = jax.grad(lambda x: jnp.sum(synthesize(analyze(x, 4, drop=2)[0]) ** 2))(tracks[0])
    assert np.all(np.isfinite(np.asarray(g))) and float(jnp.max(jnp.abs(g))) > 0


def test_bad_input():
    with pytest.raises(InvalidMotionError):
        analyze(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="levels"):
        analyze(np.zeros((8, 3)), 4)
    with pytest.raises(ValueError, match="space"):
        analyze(np.zeros((8, 3)), space="sphere")
    # non-unit quaternions are normalised (documented): same result as the unit ones
    q = quat.make_continuous(random_quaternion_walk(50, xp=np))
    a = synthesize(analyze(q * 3.0, space="quaternion")[0])
    assert float(np.max(quat.geodesic_distance(a, q))) < 1e-9
    # NaNs propagate to the samples they touch rather than being hidden (the codec refuses NaN input)
    x = RNG.normal(size=(40, 3))
    x[10, 0] = np.nan
    assert bool(np.isnan(synthesize(analyze(x)[0])[10, 0]))


def test_real_end_joint_tracks_error_grows_with_dropped_levels(load_data):
    m = load_data("bvh/131_02_max.bvh")
    positions = jaxmoc.global_positions(m)
    feet_hands = np.asarray(positions[:, [m.skeleton.point_names.index(n) for n in ("LeftToe_end", "lhand")]], np.float64)
    tracks = np.swapaxes(feet_hands, 0, 1)
    errors = []
    for drop in range(6):
        rebuilt = np.stack([synthesize(analyze(x, 6, drop=drop)[0]) for x in tracks])
        errors.append(float(np.mean(np.linalg.norm(rebuilt - tracks, axis=-1))) * m.skeleton.cm_per_unit)
    assert errors[0] < 1e-3
    assert all(b >= a for a, b in zip(errors, errors[1:])), errors
    assert errors[2] < 1.0 < errors[5]  # 120 fps: two levels cost under a centimetre, five do not


# ---------------------------------------------------------------- every length, any level count (hypothesis)


@st.composite
def length_and_levels(draw):
    n = draw(st.integers(1, 300))
    return n, draw(st.integers(0, max_levels(n)))


PROPERTY = settings(deadline=None, max_examples=60, derandomize=True)


@PROPERTY
@given(length_and_levels())
def test_level_sizes_halve_rounding_up(nl):
    n, levels = nl
    sizes = level_sizes(n, levels)
    assert sizes == [-(-n // 2**l) for l in range(levels + 1)]  # N, ceil(N/2), ceil(N/4), ...
    # level l keeps every 2^l-th sample
    assert sizes == [len(range(0, n, 2**l)) for l in range(levels + 1)]
    top = max_levels(n)
    assert level_sizes(n, top)[-1] == 1 and (top == 0 or level_sizes(n, top - 1)[-1] > 1)  # the fewest levels to 1
    with pytest.raises(ValueError, match="levels"):
        level_sizes(n, top + 1)


@PROPERTY
@given(length_and_levels(), st.integers(1, 4), st.floats(0.1, 100.0), st.integers(0, 2**32 - 1))
def test_lossless_pyramid_is_exact_for_any_euclidean_track(nl, dim, scale, seed):
    n, levels = nl
    x = np.random.default_rng(seed).normal(size=(n, dim)) * scale
    p, codes = analyze(x, levels, drop=0)
    assert codes is None and p.levels == levels and p.coarse.shape == (level_sizes(n, levels)[-1], dim)
    y = synthesize(p)
    assert isinstance(y, np.ndarray) and y.dtype == np.float64  # the NumPy path
    np.testing.assert_allclose(y, x, rtol=0, atol=1e-9)


@PROPERTY
@given(length_and_levels(), st.sampled_from(["uniform", "walk"]), st.integers(0, 2**32 - 1))
def test_lossless_pyramid_is_exact_for_any_unit_quaternion_track(nl, kind, seed):
    n, levels = nl
    rng = np.random.default_rng(seed)
    if kind == "uniform":  # independent random rotations: neighbours up to 180 degrees apart
        q = rng.normal(size=(n, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
    else:  # a smooth-ish walk, with sign flips everywhere
        q = quat.exp(np.cumsum(rng.normal(size=(n, 3)) * 0.3, 0)) * rng.choice([-1.0, 1.0], (n, 1))
    for space in ROTATION_SPACES:
        p, codes = analyze(q, levels, space, drop=0)
        assert codes is None and p.levels == levels and p.coarse.shape == (level_sizes(n, levels)[-1], 4)
        y = synthesize(p)
        assert isinstance(y, np.ndarray) and y.dtype == np.float64
        assert float(np.max(quat.geodesic_distance(y, q))) < 1e-9, space


@PROPERTY
@given(length_and_levels(), st.integers(1, 4), st.floats(1e-3, 1.0), st.integers(0, 2**32 - 1))
def test_quantized_euclidean_error_is_at_most_half_a_step_per_component(nl, dim, step, seed):
    n, levels = nl
    x = np.cumsum(np.random.default_rng(seed).normal(size=(n, dim)), 0)
    p, (coarse_codes, detail_codes) = analyze(x, levels, coarse_step=step, detail_step=step)
    assert coarse_codes.dtype == np.int64 and all(c is not None for c in detail_codes)
    np.testing.assert_array_equal(p.coarse, coarse_codes * step)
    for d, c in zip(p.details, detail_codes):
        np.testing.assert_array_equal(d, c * step)
    # closed loop: every sample's error is its own rounding, never piled up across levels
    assert float(np.max(np.abs(synthesize(p) - x))) <= step / 2 + 1e-9


@settings(deadline=None, max_examples=25, derandomize=True)
@given(n=st.integers(1, 300), data=st.data())
def test_a_window_is_the_whole_tracks_samples_exactly(n, data):
    from jaxmoc.pyramid import synthesize_window

    levels = data.draw(st.integers(0, max_levels(n)))
    start = data.draw(st.integers(0, n - 1))
    stop = data.draw(st.integers(start + 1, n))
    space = data.draw(st.sampled_from(["euclidean", *ROTATION_SPACES]))
    rng = np.random.default_rng(n * 1000 + start)
    x = rng.normal(size=(n, 3)) if space == "euclidean" else quat.normalize(rng.normal(size=(n, 4)))
    pyramid, _ = analyze(x, levels, space, coarse_step=0.01, detail_step=0.01)
    np.testing.assert_array_equal(np.asarray(synthesize_window(pyramid, start, stop)),
                                  np.asarray(synthesize(pyramid))[start:stop])


def test_the_chordal_space_codes_its_coarse_levels_in_the_tangent_space():
    """Format version 4: the finest CHORDAL_LEVELS levels chordal, the coarser ones as the
    tangent space (a decoder synthesizes those once per clip); a sub-pyramid of the coarse levels
    alone synthesizes the same samples given the level it ends at."""
    from jaxmoc.pyramid import CHORDAL_LEVELS, Pyramid

    q = random_quaternion_walk(300, 0.1, xp=np)
    chordal, _ = analyze(q, 7, "chordal")
    tangent, _ = analyze(q, 7, "quaternion")
    coarse_levels = 7 - CHORDAL_LEVELS
    for i in range(7):
        same = np.array_equal(chordal.details[i], tangent.details[i])
        assert same == (i < coarse_levels), i  # details coarsest first
    top = Pyramid(chordal.coarse, chordal.details[:coarse_levels], level_sizes(300, 7)[CHORDAL_LEVELS], "chordal")
    level4 = synthesize(top, finest=CHORDAL_LEVELS)
    np.testing.assert_allclose(level4, quat.make_continuous(q)[:: 2**CHORDAL_LEVELS], atol=1e-12)


@pytest.mark.parametrize("rows", [1, 5, 17, 100])
def test_the_decoders_eager_exp_is_the_same_bits_padded(rows):
    """The PGA/IK decoder's coarse quaternions: JAX's eager float32 exp on rows padded to a power
    of two gives the bits of the exp on the rows alone (what earlier versions decoded from)."""
    from jaxmoc.pyramid import _eager_exp

    rng = np.random.default_rng(rows)
    v = (rng.standard_normal((rows, 3)) * rng.choice([1e-6, 1e-2, 1.0, 3.0], size=(rows, 1))).astype(np.float32)
    assert np.array_equal(_eager_exp(v), np.asarray(quat.exp(jnp.asarray(v))))
