"""The top-level entry points: one dispatch between plain encoding and rate control."""

import dataclasses
import json
import types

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


def test_a_target_runs_rate_control_with_the_fields_given_kept(walk, monkeypatch):
    """The dispatch itself (rate control's own promise is test_rate's): what reaches the search."""
    import types

    calls = []

    def choose_settings(motion, target, end_bound, settings, fixed, max_error_cm=None, on_trial=None, shared_model=None,
                        bytes_to_beat=None):
        calls.append((target, end_bound, settings.geodesics, settings.drop_levels, set(fixed), max_error_cm, shared_model,
                      bytes_to_beat))
        return types.SimpleNamespace(encoded=types.SimpleNamespace(data=b"pga", representation="pga", shared_bytes=0),
                                     trials=[])

    monkeypatch.setattr(jaxmoc.api, "choose_settings", choose_settings)
    data = jaxmoc.compress(walk, SETTINGS, target_distortion=12.0, geodesics=10, drop_levels=2, representation="pga")
    assert data == b"pga"
    assert calls == [(12.0, None, 10, 2, {"geodesics", "drop_levels"}, None, None, None)]  # no file in hand


def test_under_auto_the_pga_search_knows_the_error_bounded_file_in_hand(walk, monkeypatch):
    """The PGA/IK search is told the error-bounded file's bytes (it skips the ``k`` that cannot beat them)."""
    import types

    calls = []
    bounded = types.SimpleNamespace(data=b"b" * 700, representation="bounded", shared_bytes=0)
    monkeypatch.setattr(jaxmoc.api, "choose_bound", lambda *a, **k: types.SimpleNamespace(encoded=bounded))
    monkeypatch.setattr(jaxmoc.api, "_pga_could_be_smaller", lambda *a: True)

    def choose_settings(*args, bytes_to_beat=None, **kwargs):
        calls.append(bytes_to_beat)
        return types.SimpleNamespace(encoded=types.SimpleNamespace(data=b"p" * 800, representation="pga", shared_bytes=0))

    monkeypatch.setattr(jaxmoc.api, "choose_settings", choose_settings)
    assert jaxmoc.api.encode_motion(walk, SETTINGS, target_distortion=12.0) is bounded  # the smaller file
    assert calls == [700]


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


@pytest.mark.parametrize("sizes,winner", [((10, 20), "bounded"), ((30, 20), "pga")])
def test_auto_keeps_the_smaller_representation_that_meets_the_targets(walk, monkeypatch, sizes, winner):
    import types

    def candidate(size, kind):
        return types.SimpleNamespace(encoded=types.SimpleNamespace(data=b"x" * size, representation=kind, shared_bytes=0),
                                     trials=[])

    monkeypatch.setattr(jaxmoc.api, "choose_bound", lambda motion, **targets: candidate(sizes[0], "bounded"))
    monkeypatch.setattr(jaxmoc.api, "choose_settings", lambda *a, **k: candidate(sizes[1], "pga"))
    # these files are tens of bytes: no real PGA/IK file is that small, so the search would be skipped
    monkeypatch.setattr(jaxmoc.api, "_pga_could_be_smaller", lambda *a: True)
    assert encode_motion(walk, SETTINGS, target_distortion=12.0).representation == winner


def test_auto_keeps_what_one_search_found_when_the_other_cannot(walk, monkeypatch):
    import types

    def refuse(*a, **k):
        raise JaxmocError("no settings reach it")

    monkeypatch.setattr(jaxmoc.api, "choose_settings", refuse)
    monkeypatch.setattr(jaxmoc.api, "choose_bound", lambda motion, **targets: types.SimpleNamespace(
        encoded=types.SimpleNamespace(data=b"b", representation="bounded", shared_bytes=0), trials=[]))
    assert encode_motion(walk, SETTINGS, target_distortion=1.0).representation == "bounded"
    monkeypatch.setattr(jaxmoc.api, "choose_bound", refuse)
    with pytest.raises(JaxmocError, match="no settings"):
        encode_motion(walk, SETTINGS, target_distortion=1.0)


def test_a_distortion_target_alone_is_met_by_an_error_bounded_file(walk):
    bounded = encode_motion(walk, SETTINGS, target_distortion=12.0, representation="bounded")
    assert distortion(reference_positions(walk), reference_positions(jaxmoc.decompress(bounded.data))) <= 12.0


def test_an_unknown_representation_or_a_bounded_file_without_a_bound_is_refused(walk):
    with pytest.raises(JaxmocError, match="representation"):
        encode_motion(walk, SETTINGS, target_distortion=5.0, representation="wavelet")
    with pytest.raises(JaxmocError, match="needs a bound"):
        encode_motion(walk, SETTINGS, representation="bounded")


def test_the_pga_probe_runs_only_where_the_pose_model_alone_comes_within_four_bounds(walk, monkeypatch):
    """Against a bound on every point, the PGA/IK probe (an encode at fine settings and its IK
    decode) is skipped where projecting the clip on its pose model leaves a point over
    PROBE_SCREEN bounds off; elsewhere it is encoded and measured as before."""
    from jaxmoc.api import PROBE_SCREEN, _pga_can_meet
    from jaxmoc.codec.encoder import clip_model
    from jaxmoc.metrics import position_errors
    from jaxmoc.rate import projected_positions

    model = clip_model(walk, SETTINGS)
    worst = position_errors(reference_positions(walk), projected_positions(walk, model), walk.skeleton.cm_per_unit)["max_cm"]
    probes = []
    monkeypatch.setattr(jaxmoc.api, "encode", lambda motion, settings, **k: probes.append(settings) or
                        types.SimpleNamespace(data=b"probe"))
    monkeypatch.setattr(jaxmoc.api, "_keeps_bound", lambda motion, data, bound, **measured: True)
    assert worst > PROBE_SCREEN * 1.0  # the walk's pose model alone misses 1 cm more than fourfold
    assert not _pga_can_meet(walk, SETTINGS, 1.0) and not probes
    assert _pga_can_meet(walk, SETTINGS, 1.01 * worst / PROBE_SCREEN)
    assert [(p.end_joints, p.position_step_cm, p.drop_levels, p.geodesics) for p in probes] == [("dense", 0.2, 0, 12)]


def test_a_shared_model_that_does_not_fit_the_clip_is_refused_before_the_probe(walk):
    from jaxmoc.api import _pga_can_meet
    from jaxmoc.errors import InvalidSettingsError
    from jaxmoc.pga import PoseModel

    fewer = PoseModel.fit(walk, k=4, joints=tuple(range(2, walk.skeleton.num_joints)))
    with pytest.raises(InvalidSettingsError, match="shared pose model covers joints"):
        _pga_can_meet(walk, SETTINGS, 1.0, shared_model=fewer)
