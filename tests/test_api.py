"""The top-level entry points: one dispatch between plain encoding and rate control."""

import dataclasses

import numpy as np
import pytest

import jaxmoc
from jaxmoc.api import encode_motion, settings_with
from jaxmoc.bitstream import unpack
from jaxmoc.codec import CodecSettings, encode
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
    import json

    data = jaxmoc.compress(walk, SETTINGS, target_distortion=12.0, geodesics=12, end_joints="merged", drop_levels=2)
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
