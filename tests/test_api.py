"""The top-level entry points: one dispatch between plain encoding and rate control."""

import dataclasses
import json

import numpy as np
import pytest

import jaxmoc
from jaxmoc.api import encode_motion, settings_with
from jaxmoc.bitstream import unpack
from jaxmoc.codec import CodecSettings, encode
from jaxmoc.errors import JaxmocError
from jaxmoc.ik import IKOptions
from jaxmoc.kinematics import reference_positions
from jaxmoc.metrics import distortion

# the same solve as test_codec, test_rate and test_evaluation (one worker runs them all)
IK = IKOptions(key_steps=20, refine_steps=20)
SETTINGS = CodecSettings(geodesics=12, drop_levels=2, ik=IK)


@pytest.fixture(scope="module")
def walk():
    return jaxmoc.load(jaxmoc.sample_path("walk")).slice(0, 256)


def test_no_target_encodes_the_settings_as_given(walk):
    assert jaxmoc.compress(walk, SETTINGS) == encode(walk, SETTINGS).data
    assert jaxmoc.compress(walk, SETTINGS, geodesics=8) == encode(walk, dataclasses.replace(SETTINGS, geodesics=8)).data
    assert encode_motion(walk, SETTINGS).data == encode(walk, SETTINGS).data


def test_settings_with_applies_overrides():
    assert settings_with(None, {}) == CodecSettings()
    assert settings_with(SETTINGS, {"geodesics": 4}).geodesics == 4


def test_a_target_runs_rate_control_and_keeps_the_fields_given(walk):
    data = jaxmoc.compress(walk, SETTINGS, target_distortion=12.0, geodesics=12, end_joints="merged", drop_levels=2,
                           representation="pga")
    meta = json.loads(unpack(data)[b"META"][0])
    assert meta["model"]["k"] == 12 and meta["tracks"]["drop"] == 2  # fixed by the caller
    decoded = jaxmoc.decompress(data)
    assert distortion(jaxmoc.global_positions(walk), jaxmoc.global_positions(decoded)) <= 12.0
    # rate control spends the target: coarser than the fixed default steps
    assert len(data) < len(encode(walk, SETTINGS).data)


def test_evaluate_reports_the_round_trip(walk):
    report = jaxmoc.evaluate(walk, SETTINGS, timing=False)
    data = encode(walk, SETTINGS).data
    assert report["compressed_bytes"] == len(data)
    assert report["raw_bytes"] == 256 * walk.skeleton.num_channels * 4
    assert report["ratio"] == pytest.approx(report["raw_bytes"] / len(data))
    decoded = jaxmoc.decompress(data)
    expected = distortion(reference_positions(walk), reference_positions(decoded))
    assert report["distortion"] == pytest.approx(expected, rel=1e-9)
    assert report["compile_s"] is None and report["decode_ms_per_frame"] > 0
    assert np.isfinite(report["foot_skate_cm_per_s"]) and 0 <= report["ik_converged_fraction"] <= 1


def test_a_bound_on_every_joint_gives_an_error_bounded_file_that_keeps_it(walk):
    data = jaxmoc.compress(walk, max_error_cm=1.0, representation="bounded")
    assert json.loads(unpack(data)[b"META"][0])["representation"] == "bounded"
    errors = np.sqrt(np.sum((reference_positions(jaxmoc.decompress(data)) - reference_positions(walk)) ** 2, -1))
    assert errors.max() * walk.skeleton.cm_per_unit <= 1.0


def test_auto_keeps_the_smaller_representation_that_meets_the_targets(walk):
    # a distortion target alone: both representations can meet it, and the smaller file wins
    chosen = encode_motion(walk, SETTINGS, target_distortion=12.0, fixed={"geodesics", "end_joints", "ik"})
    bounded = encode_motion(walk, SETTINGS, target_distortion=12.0, representation="bounded")
    # the PGA/IK search is deterministic and test_rate checks it; here: auto is never worse than bounded
    assert len(chosen.data) <= len(bounded.data)
    assert chosen.representation in ("bounded", "pga")
    assert distortion(reference_positions(walk), reference_positions(jaxmoc.decompress(chosen.data))) <= 12.0
    d = distortion(reference_positions(walk), reference_positions(jaxmoc.decompress(bounded.data)))
    assert d <= 12.0


def test_an_unknown_representation_or_a_bounded_file_without_a_bound_is_refused(walk):
    with pytest.raises(JaxmocError, match="representation"):
        encode_motion(walk, SETTINGS, target_distortion=5.0, representation="wavelet")
    with pytest.raises(JaxmocError, match="needs a bound"):
        encode_motion(walk, SETTINGS, representation="bounded")
