"""Rate control: the smallest file whose real decode meets the target, or a clear refusal."""

import numpy as np
import pytest

import jaxmoc
from jaxmoc.codec import CodecSettings
from jaxmoc.errors import JaxmocError
from jaxmoc.ik import IKOptions
from jaxmoc.metrics import distortion, position_errors
from jaxmoc.rate import choose_settings

IK = IKOptions(key_steps=20, refine_steps=20)
FIXED = {"geodesics", "end_joints", "ik"}


@pytest.fixture(scope="module")
def walk():
    return jaxmoc.load(jaxmoc.sample_path("walk")).slice(0, 256)


@pytest.fixture(scope="module")
def reported():
    """What the search told its ``on_trial`` callback: ``(trial, planned)`` per trial."""
    return []


@pytest.fixture(scope="module")
def chosen(walk, reported):
    return choose_settings(walk, 12.0, None, CodecSettings(geodesics=12, ik=IK), fixed=FIXED,
                           on_trial=lambda trial, planned: reported.append((trial, planned)))


def test_every_trial_is_reported_with_an_estimate_of_the_search_length(chosen, reported):
    assert [t for t, _ in reported] == chosen.trials
    assert [t["index"] for t, _ in reported] == list(range(1, len(chosen.trials) + 1))
    assert all(t["representation"] == "pga" and planned >= t["index"] for t, planned in reported)
    assert reported[-1][1] == len(chosen.trials)  # the last estimate is exact


def test_the_choice_meets_the_target_on_its_real_decode(walk, chosen):
    decoded = jaxmoc.decompress(chosen.encoded.data)
    d = distortion(jaxmoc.global_positions(walk), jaxmoc.global_positions(decoded))
    assert d <= 12.0 and d == pytest.approx(chosen.distortion, abs=1e-4)


def test_the_choice_is_the_smallest_passing_trial_and_keeps_fixed_fields(chosen):
    passing = [t["bytes"] for t in chosen.trials if t["ok"]]
    assert len(chosen.encoded.data) == min(passing)
    assert all(t["settings"].geodesics == 12 and t["settings"].end_joints == "merged" for t in chosen.trials)
    assert any(t["ok"] is False for t in chosen.trials)  # the search went past the target at least once


def test_an_end_joint_error_target_is_met(walk):
    result = choose_settings(walk, None, 4.0, CodecSettings(geodesics=12, drop_levels=2, ik=IK),
                             fixed=FIXED | {"drop_levels"}, bisection_steps=3)
    decoded = jaxmoc.decompress(result.encoded.data)
    a, b = np.asarray(jaxmoc.global_positions(walk)), np.asarray(jaxmoc.global_positions(decoded))
    ends = list(result.encoded.end_points)
    assert position_errors(a, b, walk.skeleton.cm_per_unit, ends)["max_cm"] <= 4.0


def test_an_unreachable_target_is_refused_with_the_best_seen(walk):
    with pytest.raises(JaxmocError, match="best distortion seen"):
        choose_settings(walk, 0.01, None, CodecSettings(geodesics=4, drop_levels=3, ik=IK),
                        fixed=FIXED | {"drop_levels"}, bisection_steps=1)


def test_no_target_is_a_usage_error(walk):
    with pytest.raises(ValueError, match="target"):
        choose_settings(walk, None, None)


def test_trials_left_undecoded_could_not_have_won(chosen):
    """A trial is decoded exactly when its file could still win: smaller than the best passing
    file so far. (Whether this search meets such a trial depends on the CPU's IK floats, so the
    rule is checked both ways on whatever trials it made.)"""
    best = None
    for t in chosen.trials:
        if not t["decoded"]:
            assert best is not None and t["bytes"] >= best and t["distortion"] is None and t["ok"] is None
            continue
        assert best is None or t["bytes"] < best, t  # decoded: it could have won
        if t["ok"]:
            best = t["bytes"] if best is None else min(best, t["bytes"])


# -- the step-scale search, on margins with a known answer ------------------------------------------


def run_search(margin_of, fine=(0.4, None), slope=None, steps=8):
    """Drive a ScaleSearch as rate control does; returns the scales tried."""
    from jaxmoc.rate import ScaleSearch

    search = ScaleSearch(fine[0], margin_of(fine[0]) if fine[1] is None else fine[1], slope)
    tried = []
    for _ in range(steps):
        scale = search.next()
        if scale is None:
            break
        tried.append(scale)
        search.record(scale, margin_of(scale))
    return search, tried


def test_the_scale_search_lands_on_a_quadrature_model_in_two_trials():
    a, c = 0.5, 0.01  # margin^2 = a + c s^2: the target (margin 1) at s = sqrt(50) = 7.07
    search, tried = run_search(lambda s: (a + c * s * s) ** 0.5)
    assert len(tried) == 2 and tried[0] == pytest.approx(40**0.5)  # the bracket's middle, then the model's aim
    assert search.passing == pytest.approx(((0.98**2 - a) / c) ** 0.5)  # margin 0.98: within 2 % of the target
    # the slope carried from an earlier search puts the first trial on the aim at once
    again, tried = run_search(lambda s: (a + c * s * s) ** 0.5, slope=search.slope)
    assert len(tried) == 1 and again.passing == pytest.approx(search.passing)


def test_the_scale_search_brackets_a_cliff_no_quadrature_describes():
    search, tried = run_search(lambda s: 1.2 if s > 5 else 0.5, steps=20)  # flat, then a jump past the target
    assert 5 / 1.03 <= search.passing <= 5 < search.failing <= 5 * 1.03  # bracketed to 3 %
    assert all(abs(t - 5) > 1e-9 for t in tried)


def test_an_undecoded_trial_moves_the_search_coarser_unless_the_model_says_it_fails():
    from jaxmoc.rate import ScaleSearch

    coarser = ScaleSearch(0.4, 0.5)
    first = coarser.next()
    coarser.record(first, None)  # not decoded: its file could not win
    assert coarser.passing == first and coarser.next() > first
    # its own model (two decodes on margin^2 = 0.5 + 0.01 s^2): an undecoded trial at the aim ends it
    own = ScaleSearch(0.4, (0.5 + 0.01 * 0.16) ** 0.5)
    own.record(3.0, (0.5 + 0.01 * 9) ** 0.5)
    aim = own.next()
    assert aim == pytest.approx(((0.98**2 - 0.5) / 0.01) ** 0.5)
    own.record(aim, None)
    assert own.next() is None
    # a slope borrowed from another search: one bisection step coarser before it gives up
    borrowed = ScaleSearch(0.4, 0.5, slope=0.01)
    aim = borrowed.next()
    assert aim == pytest.approx(((0.98**2 - (0.25 - 0.01 * 0.16)) / 0.01) ** 0.5)
    borrowed.record(aim, None)
    step = borrowed.next()
    assert step == pytest.approx((aim * 40) ** 0.5)
    borrowed.record(step, None)
    assert borrowed.next() is None


def test_the_search_does_not_stop_where_its_model_disagrees_with_a_decode():
    from jaxmoc.rate import ScaleSearch

    search = ScaleSearch(0.4, 0.5)
    search.record(6.3, 0.6)  # passes with room
    search.record(15.9, 5.0)  # far past the target: the fitted model puts the target below 6.3
    assert search.next() == pytest.approx((6.3 * 15.9) ** 0.5)  # a bisection step, not a stop


def test_no_trial_of_the_search_is_smaller_than_its_smallest_file(walk, chosen):
    """What lets ``auto`` skip the PGA/IK search: the corner of its search space, encoded without
    a decode, is no larger than any file the search writes (here with the module's fixed fields)."""
    from jaxmoc.rate import smallest_pga_bytes

    smallest = smallest_pga_bytes(walk, CodecSettings(geodesics=12, ik=IK), FIXED)
    assert smallest is not None and all(t["bytes"] >= smallest for t in chosen.trials)


def test_a_file_in_hand_that_the_search_could_beat_leaves_the_search_as_it_was(walk, chosen):
    """``bytes_to_beat`` (what ``auto`` passes: the error-bounded file's bytes) only skips ``k``
    probes that cannot win: where the corner of the search space is smaller than the file in hand,
    the search makes the same trials, decodes the same ones and lands on the same file."""
    from jaxmoc.rate import smallest_pga_bytes

    in_hand = len(chosen.encoded.data)
    assert smallest_pga_bytes(walk, CodecSettings(geodesics=12, ik=IK), FIXED) < in_hand
    again = choose_settings(walk, 12.0, None, CodecSettings(geodesics=12, ik=IK), fixed=FIXED, bytes_to_beat=in_hand)
    assert [(t["bytes"], t["decoded"]) for t in again.trials] == [(t["bytes"], t["decoded"]) for t in chosen.trials]
    assert again.encoded.data == chosen.encoded.data


def test_a_k_whose_smallest_file_cannot_beat_the_one_in_hand_is_neither_probed_nor_searched(walk):
    """``k`` free: with the file in hand as large as the second candidate's corner, only the first
    ``k`` is probed and searched (a larger ``k``, and a larger end-joint set in its place, are not)."""
    import dataclasses

    from jaxmoc.codec import encode
    from jaxmoc.kinematics import reference_positions
    from jaxmoc.rate import _corner, _k_candidates

    base, fixed = CodecSettings(ik=IK), {"ik"}
    ks = [k for k in _k_candidates(walk, reference_positions(walk), 3 * (walk.skeleton.num_joints - 1), 12.0) if k <= 18]
    corner = [len(encode(walk, _corner(base, fixed, k, "merged")).data) for k in ks[:2]]
    assert corner[0] < corner[1]  # more geodesics, more model bytes
    seen = []
    try:
        result = choose_settings(walk, 12.0, None, base, fixed=fixed, bytes_to_beat=corner[1],
                                 on_trial=lambda trial, planned: seen.append(trial))
        assert len(result.encoded.data) == min(t["bytes"] for t in seen if t["ok"])
    except JaxmocError as e:
        assert "bytes in hand" in str(e)
    assert seen and {t["settings"].geodesics for t in seen} == {ks[0]}
    assert {t["settings"].end_joints for t in seen} == {"merged"}


def test_no_probe_is_decoded_where_no_file_of_the_search_can_beat_the_one_in_hand(walk):
    """Where the corner of the search space for the first ``k`` (and so every larger one, and every
    larger end-joint set) is no smaller than the file in hand, nothing is decoded at all."""
    with pytest.raises(JaxmocError, match="no PGA/IK file could be smaller than the 1 bytes in hand"):
        choose_settings(walk, 12.0, None, CodecSettings(geodesics=12, ik=IK), fixed=FIXED, bytes_to_beat=1)


def test_a_short_clip_skips_a_pga_search_that_cannot_win(walk):
    """100 frames at 1 cm: the pose model alone outweighs the error-bounded file, so no PGA/IK
    trial is run (nor its probe decoded) and the error-bounded file is the answer."""
    from jaxmoc.api import encode_motion
    from jaxmoc.rate import smallest_pga_bytes

    short = walk.slice(0, 100)
    seen = []
    encoded = encode_motion(short, max_error_cm=1.0, on_trial=lambda trial, planned: seen.append(trial))
    assert encoded.representation == "bounded" and seen and all(t["representation"] == "bounded" for t in seen)
    assert smallest_pga_bytes(short) >= len(encoded.data)


def _trials(*measured):
    """Trial records of ``(E, d, bytes)`` against a target of 5."""
    return [{"max_error_cm": e, "distortion": d, "bytes": size, "ok": d <= 5.0} for e, d, size in measured]


def test_the_bound_search_rescales_until_it_brackets_the_target():
    from jaxmoc.rate import BOUND_BRACKET, _next_bound

    assert _next_bound(_trials((10.0, 6.0, 900)), 5.0, None) == pytest.approx(10.0 * 0.97 * 5.0 / 6.0)
    assert _next_bound(_trials((4.0, 2.5, 900)), 5.0, None) == pytest.approx(4.0 * 0.97 * 2.0)
    # a pass just under the target: looser all the same, by the bracket's width
    assert _next_bound(_trials((4.0, 4.99, 900)), 5.0, None) == pytest.approx(4.0 * BOUND_BRACKET)


def test_the_bound_search_splits_its_bracket_on_the_line_at_its_aim():
    from jaxmoc.rate import BOUND_AIM, _next_bound

    # d = E / 2 between a pass at E = 8 (d 4) and a failure at E = 12 (d 6): the line meets the aim at 2 * 0.99 * 5
    assert _next_bound(_trials((12.0, 6.0, 800), (8.0, 4.0, 900)), 5.0, None) == pytest.approx(2 * BOUND_AIM * 5.0)
    # the loosest pass and the tightest failure count, whatever the order of the trials
    assert _next_bound(_trials((8.0, 4.0, 900), (14.0, 9.0, 700), (12.0, 6.0, 800), (6.0, 3.0, 950)), 5.0,
                       None) == pytest.approx(2 * BOUND_AIM * 5.0)
    # never at the bracket's ends, whatever the line says
    assert _next_bound(_trials((12.0, 40.0, 800), (8.0, 4.0, 900)), 5.0, None) == pytest.approx(8.4)
    assert _next_bound(_trials((12.0, 5.0001, 800), (8.0, 3.0, 900)), 5.0, None) == pytest.approx(11.6)


def test_the_bound_search_stops_where_no_trial_could_make_a_smaller_file():
    from jaxmoc.rate import _next_bound

    assert _next_bound(_trials((8.1, 5.2, 880), (8.0, 4.0, 900)), 5.0, None) is None  # bounds within 2 %
    assert _next_bound(_trials((9.0, 5.5, 895), (8.0, 4.0, 900)), 5.0, None) is None  # files within 1 %
    assert _next_bound(_trials((3.0, 2.0, 900)), 5.0, 3.0) is None  # a pass at the error bound given
    assert _next_bound(_trials((9.0, 5.5, 880), (8.0, 4.0, 900)), 5.0, None) is not None
    assert _next_bound(_trials((3.0, 2.0, 900)), 5.0, 3.05) is None  # a pass within 2 % of the bound given
    assert _next_bound(_trials((3.0, 2.0, 900)), 5.0, 4.0) == pytest.approx(3.0 * 0.97 * 2.5)  # kept inside by choose_bound
    assert _next_bound(_trials((8.0, 5.5, 880), (9.0, 4.0, 850)), 5.0, None) is None  # d fell as E grew


def test_the_bound_search_goes_tighter_after_failures_and_ignores_undefined_distortions():
    from jaxmoc.rate import _next_bound

    assert _next_bound(_trials((12.0, 6.0, 800), (10.0, 5.5, 850)), 5.0, None) == pytest.approx(10.0 * 0.97 * 5.0 / 5.5)
    assert _next_bound(_trials((12.0, 6.0, 800), (7.0, float("nan"), 900)), 5.0, None) == pytest.approx(12.0 * 0.97 * 5.0 / 6.0)
    assert _next_bound(_trials((7.0, float("inf"), 900)), 5.0, None) is None


def test_the_bound_search_meets_the_target_trying_each_bound_inside_what_it_knows(walk):
    """On a real clip: the file's real decode meets the target; each trial after the first lies
    strictly between the loosest pass and the tightest failure before it; the smallest pass wins."""
    from jaxmoc.kinematics import reference_positions
    from jaxmoc.rate import choose_bound

    result = choose_bound(walk, target_distortion=5.1)
    decoded = jaxmoc.decompress(result.encoded.data)
    assert distortion(reference_positions(walk), reference_positions(decoded)) <= 5.1
    trials = result.trials
    assert len(trials) <= 5 and any(t["ok"] for t in trials) and any(not t["ok"] for t in trials)
    for i, trial in enumerate(trials[1:], 1):
        passes = [t["max_error_cm"] for t in trials[:i] if t["ok"]]
        failures = [t["max_error_cm"] for t in trials[:i] if not t["ok"]]
        assert max(passes, default=0.0) < trial["max_error_cm"] < min(failures, default=np.inf)
    assert len(result.encoded.data) == min(t["bytes"] for t in trials if t["ok"])
