"""Codec settings and the limits an encoder checks before any work."""

import json
import math

import numpy as np
import pytest

import jaxmoc
from jaxmoc.bitstream import pack, unpack
from jaxmoc.cli import main
from jaxmoc.codec import CodecSettings, encode, read
from jaxmoc.codec.header import LIMITS, MAX_COORDINATE, check_limits
from jaxmoc.errors import InvalidMotionError, InvalidSettingsError, JmocFormatError


@pytest.mark.parametrize("change", [
    {"position_step_cm": 0.0}, {"root_step_cm": -1.0}, {"rotation_step_deg": math.nan}, {"model_step": math.inf},
    {"mean_step_deg": 0}, {"geodesics": 0}, {"geodesics": 2.5}, {"levels": -1}, {"drop_levels": -1}, {"form": "tree"},
], ids=lambda c: next(iter(c)) + "=" + str(next(iter(c.values()))))
def test_settings_that_cannot_make_a_file_are_refused(change):
    with pytest.raises(InvalidSettingsError, match=next(iter(change))):
        CodecSettings(**change)


@pytest.mark.parametrize("flags,flag", [(["--drop-levels", "-1"], "--drop-levels"), (["-k", "0"], "--geodesics"),
                                        (["--step", "0"], "position_step_cm")])
def test_the_cli_refuses_them_in_one_line(flags, flag, tmp_path, capsys):
    assert main(["compress", str(jaxmoc.sample_path("walk")), str(tmp_path / "o.jmoc"), *flags]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("jaxmoc: error:") and flag in err and "Traceback" not in err
    assert not list(tmp_path.iterdir())


@pytest.fixture(scope="module")
def walk():
    return jaxmoc.load(jaxmoc.sample_path("walk")).slice(0, 64)


@pytest.mark.parametrize("field,scale", [("root_positions", 2 * MAX_COORDINATE), ("root_positions", 1e300)])
def test_coordinates_beyond_motion_capture_are_refused_before_quantizing(walk, field, scale):
    far = walk.replace(root_positions=walk.root_positions + scale)
    with pytest.raises(InvalidMotionError, match="out of range"):
        encode(far, CodecSettings(geodesics=4))
    with pytest.raises(InvalidMotionError, match="out of range"):
        jaxmoc.codec.encode_bounded(far, jaxmoc.codec.BoundedSettings(1.0))


def test_more_joints_than_a_file_holds_are_refused_before_any_work():
    """A 2100-deep chain reads (the readers allow it), but no .jmoc reader would take its file."""
    depth = LIMITS["joints"] + 100
    lines = ["HIERARCHY", "ROOT j0", "{", "OFFSET 0 0 0", "CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation"]
    for i in range(1, depth):
        lines += [f"JOINT j{i}", "{", "OFFSET 0 1 0", "CHANNELS 3 Zrotation Yrotation Xrotation"]
    lines += ["End Site", "{", "OFFSET 0 1 0", "}"] + ["}"] * depth
    lines += ["MOTION", "Frames: 2", "Frame Time: 0.01"] + [" ".join(["0"] * (3 + 3 * depth))] * 2
    motion = jaxmoc.io.bvh.parse_bvh("\n".join(lines) + "\n")
    with pytest.raises(InvalidMotionError, match=f"{depth} joints is more than a .jmoc file holds"):
        check_limits(motion)
    with pytest.raises(InvalidMotionError, match="joints is more than"):
        encode(motion, CodecSettings(geodesics=4))


def forged(data, change):
    sections = unpack(data)
    meta = json.loads(sections[b"META"][0])
    change(meta)
    return pack([(b"META", json.dumps(meta).encode()), (b"SKEL", sections[b"SKEL"][0]), (b"CODE", sections[b"CODE"][0])])


FORGED = {
    "a chain index that is not a number": lambda m: m["tracks"].update(chain=["a"]),
    "a step missing": lambda m: m["tracks"]["steps"].pop("root"),
    "a step that is not a number": lambda m: m["model"].update(model_step="x"),
    "a zero step": lambda m: m["tracks"]["steps"].update(position=0),
    "an IK option this version does not know": lambda m: m["ik"].update(solver="newton"),
    "an IK linear solver this version does not know": lambda m: m["ik"].update(linear_solver="lu"),
}


@pytest.mark.parametrize("case", list(FORGED))
def test_a_forged_header_with_a_valid_checksum_is_one_line(walk, case):
    data = forged(encode(walk, CodecSettings(geodesics=4)).data, FORGED[case])
    with pytest.raises(JmocFormatError, match="malformed|steps") as info:
        read(data)
    assert "\n" not in str(info.value) and info.value.offset is not None
