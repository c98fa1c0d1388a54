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
    assert any(not t["ok"] for t in chosen.trials)  # the bisection went past the target at least once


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
