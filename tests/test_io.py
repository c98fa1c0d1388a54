"""Every file of the shared data loads and round-trips; bad files fail with file and line named."""

import subprocess
import sys

import numpy as np
import pytest

import jaxmoc
from jaxmoc import quaternions as quat
from jaxmoc.asfamc import format_amc, format_asf, parse_amc, parse_asf
from jaxmoc.bvh import channel_values, format_bvh, parse_bvh
from jaxmoc.errors import MotionFormatError

from conftest import AMC_FILES, BVH_FILES, data_file


def rotation_gap(a, b):
    return float(np.max(np.abs(np.abs(np.sum(a * b, -1)) - 1)))


def source_channel_values(path):
    lines = path.read_text().splitlines()
    start = next(i for i, l in enumerate(lines) if l.strip().lower().startswith("frame time")) + 1
    return np.array([l.split() for l in lines[start:] if l.strip()], float)


@pytest.mark.parametrize("relative", BVH_FILES)
def test_bvh_loads_and_round_trips(relative, load_data):
    path = data_file(relative)
    m = load_data(relative)
    src = source_channel_values(path)
    assert m.num_frames == src.shape[0] and m.skeleton.num_channels == src.shape[1]
    # Our channels encode exactly the source's rotations and positions ...
    again_from_source = jaxmoc.bvh.motion_from_channels(m.skeleton, m.frame_time, src)
    assert rotation_gap(again_from_source.rotations, m.rotations) < 1e-12
    ours = channel_values(m)
    same = jaxmoc.bvh.motion_from_channels(m.skeleton, m.frame_time, ours)
    assert rotation_gap(same.rotations, m.rotations) < 1e-12
    # ... and writing then reading gives the same hierarchy and the same values to print precision.
    m2 = parse_bvh(format_bvh(m))
    assert m2.skeleton.same_hierarchy(m.skeleton)
    np.testing.assert_allclose(m2.skeleton.offsets, m.skeleton.offsets, atol=5e-7)
    np.testing.assert_allclose(m2.skeleton.end_sites, m.skeleton.end_sites, atol=5e-7)
    assert m2.frame_time == pytest.approx(m.frame_time, rel=1e-7)
    np.testing.assert_allclose(channel_values(m2), ours, atol=5e-7)
    # Angles that the source already gives in principal, continuous form come back identical.
    pos_cols = np.concatenate([[c in ("Xposition", "Yposition", "Zposition") for c in ch] for ch in m.skeleton.channels])
    np.testing.assert_allclose(ours[:, pos_cols], src[:, pos_cols], atol=1e-9)
    wrapped = np.abs(np.mod(ours - src + 180.0, 360.0) - 180.0)
    assert np.mean(wrapped[:, ~pos_cols] < 1e-6) > 0.5


@pytest.mark.parametrize("amc,asf", AMC_FILES)
def test_amc_loads_and_round_trips(amc, asf, load_data):
    m = load_data(amc, asf)
    s = m.skeleton
    assert s.num_joints == 31 and s.num_channels == 6 + sum(len(c) for c in s.channels[1:])
    frame_lines = [l for l in data_file(amc).read_text().splitlines() if l.strip().isdigit()]
    assert m.num_frames == len(frame_lines)
    s2 = parse_asf(format_asf(s))
    assert s2.same_hierarchy(s)
    np.testing.assert_allclose(s2.offsets, s.offsets, atol=1e-5)
    m2 = parse_amc(format_amc(m), s2)
    assert rotation_gap(m2.rotations, m.rotations) < 1e-9
    np.testing.assert_allclose(m2.root_positions, m.root_positions, atol=1e-4)


def test_amc_and_bvh_of_the_same_capture_agree(load_data):
    """CMU 05_11 as AMC and as cgspeed's Daz BVH (one leading T-pose frame): same head and foot paths."""
    amc = load_data("asfamc/05_pirouette.amc", "asfamc/05_pirouette.asf")
    daz = load_data("bvh/05_11_pirouette_daz.bvh")
    pa = jaxmoc.global_positions(amc) * amc.skeleton.cm_per_unit
    pd = jaxmoc.global_positions(daz)[1:] * daz.skeleton.cm_per_unit
    names_a, names_d = amc.skeleton.names, daz.skeleton.names
    for a, d in [("head", "head"), ("lfoot", "lFoot"), ("rfoot", "rFoot"), ("lhand", "lHand")]:
        ta = pa[:, names_a.index(a)] - pa[:, 0]
        td = pd[:, names_d.index(d)] - pd[:, 0]
        # Same capture, different skeleton fits (the joints sit a few cm apart, the roots 14 cm):
        # once the mean offset is removed, paths spanning 0.4-1.4 m agree to a few cm. A wrong
        # axis or Euler convention makes them differ by tens of cm.
        diff = ta - td
        assert np.median(np.linalg.norm(diff - diff.mean(0), axis=1)) < 8.0, a
        assert np.ptp(ta, axis=0).max() > 25.0


def test_unit_detection_and_override():
    m = jaxmoc.load(jaxmoc.sample_path("walk"))
    assert m.skeleton.cm_per_unit == pytest.approx(2.54 / 0.45)
    m = jaxmoc.load(jaxmoc.sample_path("walk"), cm_per_unit=1.0)
    assert m.skeleton.cm_per_unit == 1.0


def test_bundled_samples_load():
    walk = jaxmoc.load(jaxmoc.sample_path("walk"))
    run = jaxmoc.load(jaxmoc.sample_path("run"))
    assert (walk.num_frames, run.num_frames) == (1247, 141)


def test_save_is_atomic_and_refuses_to_overwrite(tmp_path):
    m = jaxmoc.load(jaxmoc.sample_path("run"))
    out = tmp_path / "run.bvh"
    jaxmoc.save(m, out)
    before = out.read_bytes()
    with pytest.raises(jaxmoc.JaxmocError, match="exists"):
        jaxmoc.save(m.slice(0, 5), out)
    assert out.read_bytes() == before
    jaxmoc.save(m.slice(0, 5), out, force=True)
    assert jaxmoc.load(out).num_frames == 5
    # AMC writes its ASF beside it; BVH from AMC carries the same poses
    written = jaxmoc.save(m, tmp_path / "copy.amc")
    assert [p.suffix for p in written] == [".asf", ".amc"]
    back = jaxmoc.load(tmp_path / "copy.amc", tmp_path / "copy.asf")
    np.testing.assert_allclose(jaxmoc.global_positions(back), jaxmoc.global_positions(m), atol=1e-3)
    bvh = jaxmoc.load(out)
    assert bvh.num_frames == 5
    assert not list(tmp_path.glob("*.part"))


def test_amc_saved_as_bvh_keeps_global_positions(tmp_path):
    m = jaxmoc.load(jaxmoc.sample_path("run"))
    jaxmoc.save(m, tmp_path / "run.bvh")
    b = jaxmoc.load(tmp_path / "run.bvh")
    np.testing.assert_allclose(jaxmoc.global_positions(b), jaxmoc.global_positions(m), atol=1e-3)


# ---------------------------------------------------------------- bad input

GOOD_BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT Leg
  {
    OFFSET 0 -1 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    End Site
    {
      OFFSET 0 -1 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
0 1 0 0 0 0 10 20 30
0 1 0 0 0 0 11 21 31
"""


def test_minimal_bvh_parses():
    m = parse_bvh(GOOD_BVH)
    assert m.num_frames == 2 and m.skeleton.num_joints == 2 and len(m.skeleton.end_sites) == 1
    m_crlf = parse_bvh(GOOD_BVH.replace("\n", "\r\n").replace("  ", "\t"))
    np.testing.assert_array_equal(m_crlf.rotations, m.rotations)


@pytest.mark.parametrize(
    "text,line,message",
    [
        ("", None, "empty file"),
        (GOOD_BVH.replace("0 1 0 0 0 0 11 21 31\n", ""), 19, "truncated"),
        (GOOD_BVH.replace("0 1 0 0 0 0 11 21 31", "0 1 0 0 0 0 11 21"), 20, "has 8 values"),
        (GOOD_BVH.replace("CHANNELS 3 Zrotation", "CHANNELS 3 Wrotation"), 9, "unknown channel 'Wrotation'"),
        (GOOD_BVH.replace("11 21 31", "11 abc 31"), 20, "'abc' is not a number"),
        (GOOD_BVH.replace("OFFSET 0 -1 0\n    CHANNELS", "OFFSET 0 x 0\n    CHANNELS"), 8, "'x' is not a number"),
        (GOOD_BVH.replace("Frames: 2", "Frames: two"), 17, "not an integer"),
        (GOOD_BVH.split("MOTION")[0][:-3], 14, "ends inside the hierarchy"),
        (GOOD_BVH.replace("0 1 0 0 0 0 10 20 30", "0 1 0 0 0 0 10 nan 30"), 19, "NaN"),
        (GOOD_BVH + "1 2 3 4 5 6 7 8 9\n", 21, "more frame lines"),
        (GOOD_BVH.replace("Frames: 2", "Frames: 0"), 17, "at least one frame"),
    ],
)
def test_bad_bvh_names_file_and_line(tmp_path, text, line, message):
    path = tmp_path / "bad.bvh"
    path.write_text(text)
    with pytest.raises(MotionFormatError, match=message) as info:
        jaxmoc.load(path)
    assert str(path) in str(info.value)
    assert info.value.line == line


def test_bad_amc_and_asf(tmp_path):
    asf = data_file("asfamc/09.asf")
    amc_text = data_file("asfamc/09_06.amc").read_text()
    cases = [
        (amc_text.replace("rfemur", "rfemurX", 1), "bone 'rfemurX' is not in the ASF"),
        (amc_text.replace("rtibia ", "rtibia 1 ", 1), "has 2 values"),
        (amc_text.replace("rtibia ", "rtibia x", 1), "expected numbers"),
        ("\n".join(amc_text.splitlines()[:-5]), "truncated"),
        ("", "no frames"),
    ]
    for text, message in cases:
        path = tmp_path / "09_06.amc"
        path.write_text(text)
        with pytest.raises(MotionFormatError, match=message) as info:
            jaxmoc.load(path, asf)
        assert str(path) in str(info.value)
    bad_asf = tmp_path / "09.asf"
    bad_asf.write_text(asf.read_text().replace("dof rx ry rz", "dof rx ry qq", 1))
    with pytest.raises(MotionFormatError, match="dof 'qq'") as info:
        jaxmoc.load(data_file("asfamc/09_06.amc"), bad_asf)
    assert info.value.line is not None


def test_cli_info_and_errors(tmp_path):
    ok = subprocess.run([sys.executable, "-m", "jaxmoc", "info", str(jaxmoc.sample_path("walk"))],
                        capture_output=True, text=True)
    assert ok.returncode == 0 and "1247" in ok.stdout and "31 (7 End Sites" in ok.stdout
    bad = tmp_path / "bad.bvh"
    bad.write_text(GOOD_BVH.replace("0 1 0 0 0 0 11 21 31", "0 1 0"))
    out = subprocess.run([sys.executable, "-m", "jaxmoc", "info", str(bad)], capture_output=True, text=True)
    assert out.returncode == 2
    assert f"{bad}:20" in out.stderr and "Traceback" not in out.stderr
    missing = subprocess.run([sys.executable, "-m", "jaxmoc", "info", str(tmp_path / "nope.bvh")],
                             capture_output=True, text=True)
    assert missing.returncode == 2 and "no such file" in missing.stderr
