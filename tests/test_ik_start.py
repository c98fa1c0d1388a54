"""Start strategies of the IK (``jaxmoc.ik.start``), with a stand-in solve whose answer is known."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxmoc.ik import CoarseToFine, ColdStart, GivenStart, IKOptions, interpolate_keys

N, K = 21, 3


def fake_solve(calls):
    """A 'solve' that puts frame f at t = (f, 2f, 3f) and reports 7 steps per frame."""

    def solve(max_steps, start, frames=None):
        frames = np.arange(N) if frames is None else np.asarray(frames)
        calls.append((max_steps, np.asarray(start).shape, frames))
        t = jnp.asarray(frames[:, None] * np.array([1.0, 2.0, 3.0]), jnp.float32)
        return t, jnp.zeros(len(frames), jnp.int32), jnp.full(len(frames), 7, jnp.int32)

    return solve


def test_cold_start_is_zero_and_solves_nothing_itself():
    calls = []
    start, steps, extra = ColdStart(50)(fake_solve(calls), N, K)
    assert calls == [] and steps == 50 and extra == 0
    np.testing.assert_array_equal(start, np.zeros((N, K)))


def test_given_start_is_passed_through():
    t0 = np.arange(N * K, dtype=np.float32).reshape(N, K)
    start, steps, extra = GivenStart(t0, 9)(fake_solve([]), N, K)
    np.testing.assert_array_equal(start, t0)
    assert steps == 9 and extra == 0


def test_coarse_to_fine_solves_key_frames_and_interpolates_between_them():
    calls = []
    start, steps, extra = CoarseToFine(stride=8, key_steps=15, refine_steps=3)(fake_solve(calls), N, K)
    (max_steps, shape, frames), = calls
    np.testing.assert_array_equal(frames, [0, 8, 16, 20])  # every 8th frame and the last
    assert max_steps == 15 and shape == (4, K) and steps == 3
    # the fake solution is linear in the frame index, so linear interpolation recovers it exactly
    np.testing.assert_allclose(start, np.arange(N)[:, None] * np.array([1.0, 2.0, 3.0]), atol=1e-5)
    np.testing.assert_array_equal(np.nonzero(np.asarray(extra))[0], frames)
    assert int(np.asarray(extra)[8]) == 7


def test_coarse_to_fine_keeps_each_clip_of_a_joined_solve_to_its_own_key_frames():
    """Clips solved together (``segments``): each has every 8th of its own frames and its last as
    keys, all in one solve, and interpolates between its own keys alone: frames 0..9 and 10..20
    as two clips start as each clip alone would (the fake solution is a line per clip here only
    because it is one over all frames, so the second clip's own keys must be used: 10, 18, 20)."""
    calls = []
    start, steps, extra = CoarseToFine(stride=8, key_steps=15, refine_steps=3)(fake_solve(calls), N, K,
                                                                               [(0, 10), (10, N)])
    (max_steps, shape, frames), = calls
    np.testing.assert_array_equal(frames, [0, 8, 9, 10, 18, 20])
    np.testing.assert_allclose(start, np.arange(N)[:, None] * np.array([1.0, 2.0, 3.0]), atol=1e-5)
    np.testing.assert_array_equal(np.nonzero(np.asarray(extra))[0], frames)
    # across the boundary nothing is interpolated: frame 9 is a key of the first clip, 10 of the second
    alone = CoarseToFine(stride=8, key_steps=15, refine_steps=3)(fake_solve([]), 11, K)[0]
    np.testing.assert_allclose(start[10:], alone + 10 * np.array([1.0, 2.0, 3.0]), atol=1e-5)
    for bad in ([(0, 10), (11, N)], [(0, 10)], [(1, N)]):
        with pytest.raises(ValueError, match="segments must cover"):
            CoarseToFine(stride=8, key_steps=15, refine_steps=3)(fake_solve([]), N, K, bad)


def test_interpolation_holds_a_single_key_constant():
    np.testing.assert_array_equal(interpolate_keys(jnp.ones((1, 2)), np.array([0]), 4), np.ones((4, 2)))


@pytest.mark.parametrize("options,kind", [(IKOptions(), CoarseToFine), (IKOptions(stride=1), ColdStart)])
def test_options_choose_the_strategy(options, kind):
    assert isinstance(options.start(), kind)
    assert isinstance(options.start(np.zeros((3, 2))), GivenStart)
