"""BVH: every shared file loads and round-trips; bad and hostile files fail with one error naming file and line."""

import io

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import jaxmoc
from jaxmoc.errors import MotionFormatError
from jaxmoc.io import bvh
from jaxmoc.io.bvh import channel_values, format_bvh, format_hierarchy, parse_bvh, parse_hierarchy
from jaxmoc.skeleton import Skeleton

from helpers import BVH_FILES, GOOD_BVH, data_file, raises_at, source_channel_values


def rotation_gap(a, b):
    return float(np.max(np.abs(np.abs(np.sum(a * b, -1)) - 1)))


def line_of(text, needle, nth=1):
    """1-based number of the ``nth`` line of ``text`` that contains ``needle``."""
    hits = [i for i, l in enumerate(text.splitlines(), start=1) if needle in l]
    return hits[nth - 1]


@pytest.mark.parametrize("relative", BVH_FILES)
def test_bvh_loads_and_round_trips(relative, load_data):
    path = data_file(relative)
    m = load_data(relative)
    src = source_channel_values(path)
    assert m.num_frames == src.shape[0] and m.skeleton.num_channels == src.shape[1]
    # Our channels encode exactly the source's rotations and positions ...
    again_from_source = jaxmoc.io.bvh.motion_from_channels(m.skeleton, m.frame_time, src)
    assert rotation_gap(again_from_source.rotations, m.rotations) < 1e-12
    ours = channel_values(m)
    same = jaxmoc.io.bvh.motion_from_channels(m.skeleton, m.frame_time, ours)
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


def test_unit_detection_and_override():
    m = jaxmoc.load(jaxmoc.sample_path("walk"))
    assert m.skeleton.cm_per_unit == pytest.approx(2.54 / 0.45)
    m = jaxmoc.load(jaxmoc.sample_path("walk"), cm_per_unit=1.0)
    assert m.skeleton.cm_per_unit == 1.0


# ---------------------------------------------------------------- the hierarchy alone


def reference_format_hierarchy(skel):
    """The recursive writer format_bvh used before the hierarchy got its own function (the bytes
    that the codec's ``_skeleton_text`` stores for BVH skeletons)."""
    out = io.StringIO()
    out.write("HIERARCHY\n")
    children = {i: [] for i in range(skel.num_joints)}
    for i, p in enumerate(skel.parents[1:], start=1):
        children[int(p)].append(i)
    ends = {i: [] for i in range(skel.num_joints)}
    for s, p in enumerate(skel.end_site_parents):
        ends[int(p)].append(s)
    fmt = bvh.format_number

    def write_joint(j, depth):
        pad = "\t" * depth
        out.write(f"{pad}{'ROOT' if j == 0 else 'JOINT'} {skel.names[j]}\n{pad}{{\n")
        out.write(f"{pad}\tOFFSET {' '.join(fmt(v) for v in skel.offsets[j])}\n")
        if skel.channels[j]:
            out.write(f"{pad}\tCHANNELS {len(skel.channels[j])} {' '.join(skel.channels[j])}\n")
        for s in ends[j]:
            out.write(f"{pad}\tEnd Site\n{pad}\t{{\n{pad}\t\tOFFSET {' '.join(fmt(v) for v in skel.end_sites[s])}\n{pad}\t}}\n")
        for c in children[j]:
            write_joint(c, depth + 1)
        out.write(f"{pad}}}\n")

    write_joint(0, 0)
    return out.getvalue()


def skeleton_text_as_the_codec_builds_it(skeleton):
    """``jaxmoc.codec._skeleton_text`` for a BVH skeleton: format_bvh of a one-frame stub, cut at MOTION."""
    stub = jaxmoc.Motion(skeleton, 1.0, skeleton.offsets[:1], np.tile([1.0, 0, 0, 0], (1, skeleton.num_joints, 1)))
    text = format_bvh(stub)
    return text[: text.index("MOTION")]


def test_format_hierarchy_is_the_codec_skeleton_text_on_the_walk():
    skel = jaxmoc.load(jaxmoc.sample_path("walk")).skeleton
    text = format_hierarchy(skel)
    assert text.encode() == reference_format_hierarchy(skel).encode()
    assert text.encode() == skeleton_text_as_the_codec_builds_it(skel).encode()
    assert text.startswith("HIERARCHY\nROOT ") and text.endswith("}\n") and "MOTION" not in text


def test_format_hierarchy_of_an_asf_skeleton_in_bvh_layout():
    m = bvh.as_bvh_layout(jaxmoc.load(jaxmoc.sample_path("run")))
    assert format_hierarchy(m.skeleton) == reference_format_hierarchy(m.skeleton)


@pytest.mark.parametrize("relative", BVH_FILES)
def test_format_hierarchy_matches_the_recursive_writer(relative, load_data):
    skel = load_data(relative).skeleton
    assert format_hierarchy(skel) == reference_format_hierarchy(skel)
    assert format_bvh(load_data(relative)).startswith(format_hierarchy(skel) + "MOTION\n")


def test_parse_hierarchy_reads_what_format_hierarchy_writes():
    skel = jaxmoc.load(jaxmoc.sample_path("walk")).skeleton
    back = parse_hierarchy(format_hierarchy(skel))
    assert isinstance(back, Skeleton) and back.same_hierarchy(skel)
    np.testing.assert_allclose(back.offsets, skel.offsets, atol=5e-7)
    np.testing.assert_allclose(back.end_sites, skel.end_sites, atol=5e-7)
    assert back.cm_per_unit == pytest.approx(skel.cm_per_unit)
    assert parse_hierarchy(format_hierarchy(skel), cm_per_unit=2.0).cm_per_unit == 2.0


@pytest.mark.parametrize(
    "case",
    ["with_motion", "trailing_text", "empty", "truncated", "bad_offset"],
)
def test_parse_hierarchy_errors_name_the_line(case):
    skel = jaxmoc.load(jaxmoc.sample_path("walk")).skeleton
    text = format_hierarchy(skel)
    n = len(text.splitlines())
    cases = {
        "with_motion": (text + "MOTION\nFrames: 1\n", n + 1, "unexpected 'MOTION' after the hierarchy"),
        "trailing_text": (text + "\nhello\n", n + 2, "unexpected 'hello'"),
        "empty": ("", None, "empty file"),
        "truncated": (text[: text.rindex("}")], n - 1, "ends inside the hierarchy"),
        "bad_offset": (text.replace("OFFSET 0 0 0", "OFFSET 0 1e400 0", 1), 4, "'1e400' is not a finite number"),
    }
    bad, line, message = cases[case]
    raises_at("skel.jmoc", line, message, lambda: parse_hierarchy(bad, "skel.jmoc"))


# ---------------------------------------------------------------- bad input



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
    """Under ``strict`` (what a lenient read warns about is refused too)."""
    path = tmp_path / "bad.bvh"
    path.write_text(text)
    with pytest.raises(MotionFormatError, match=message) as info:
        jaxmoc.load(path, strict=True)
    assert str(path) in str(info.value)
    assert info.value.line == line


def _frame(values):
    return " ".join(values) + "\n"


HOSTILE_BVH = {
    # 1. counts: refused before anything is allocated for them
    "frames_99999999999": (GOOD_BVH.replace("Frames: 2", "Frames: 99999999999"), 20,
                           r"declared 99999999999 frames but the file has 2 frame lines"),
    "frames_more_than_lines": (GOOD_BVH.replace("Frames: 2", "Frames: 3"), 20,
                               r"truncated: 'Frames: 3' \(line 17\) declared 3 frames but the file has 2 frame lines"),
    "frames_fewer_than_lines": (GOOD_BVH.replace("Frames: 2", "Frames: 1"), 20,
                                r"more frame lines .* declared 1 frames but the file has 2 frame lines"),
    "frames_huge_integer": (GOOD_BVH.replace("Frames: 2", "Frames: " + "9" * 5000), 17, "not an integer"),
    "channels_absurd_count": (GOOD_BVH.replace("CHANNELS 3 Zrotation Yrotation Xrotation", "CHANNELS 99999999999"),
                              9, "CHANNELS 99999999999: a joint has 0 to 6 channels"),
    "channels_negative_count": (GOOD_BVH.replace("CHANNELS 3 Zrotation Yrotation Xrotation", "CHANNELS -3"),
                                9, "a joint has 0 to 6 channels"),
    "channels_seven": (GOOD_BVH.replace("CHANNELS 3 Zrotation Yrotation Xrotation",
                                        "CHANNELS 7 Zrotation Yrotation Xrotation Xposition Yposition Zposition Xrotation"),
                       9, "a joint has 0 to 6 channels"),
    # 4. numbers beyond any capture
    "frame_1e308_position": (GOOD_BVH.replace("0 1 0 0 0 0 11 21 31", "1e308 1 0 0 0 0 11 21 31"), 20,
                             r"frame 1 holds 1e\+308, out of range .*\(Hips Xposition\)"),
    "frame_1e308_angle": (GOOD_BVH.replace("0 1 0 0 0 0 11 21 31", "0 1 0 0 0 0 11 1e308 31"), 20,
                          r"out of range .*\(Leg Yrotation\)"),
    "frame_1e7_position": (GOOD_BVH.replace("0 1 0 0 0 0 10 20 30", "0 1e7 0 0 0 0 10 20 30"), 19,
                           r"frame 0 holds 1e\+07, out of range \(more than 1e\+06 in magnitude\)"),
    "frame_1e7_angle": (GOOD_BVH.replace("0 1 0 0 0 0 10 20 30", "0 1 0 1e7 0 0 10 20 30"), 19,
                        r"out of range .*\(Hips Zrotation\)"),
    "frame_overflow_1e400": (GOOD_BVH.replace("11 21 31", "11 1e400 31"), 20, "NaN or infinite value"),
    "frame_inf": (GOOD_BVH.replace("11 21 31", "11 21 inf"), 20, r"NaN or infinite value \(Leg Xrotation\)"),
    "frame_minus_infinity": (GOOD_BVH.replace("0 1 0 0 0 0 10", "0 -infinity 0 0 0 0 10"), 19, "NaN or infinite"),
    "frame_underscore_digits": (GOOD_BVH.replace("11 21 31", "11 2_1 31"), 20, "'2_1' is not a number"),
    "frame_non_ascii_digit": (GOOD_BVH.replace("11 21 31", "11 \u0662 31"), 20, "is not a number"),
    "offset_1e308": (GOOD_BVH.replace("OFFSET 0 -1 0\n    CHANNELS", "OFFSET 0 1e308 0\n    CHANNELS"), 8,
                     r"OFFSET: 1e\+308 is out of range"),
    "offset_minus_2e6": (GOOD_BVH.replace("OFFSET 0 0 0", "OFFSET -2e6 0 0"), 4, "OFFSET: -2e\\+06 is out of range"),
    "offset_inf": (GOOD_BVH.replace("OFFSET 0 0 0", "OFFSET inf 0 0"), 4, "'inf' is not a finite number"),
    "offset_nan": (GOOD_BVH.replace("OFFSET 0 0 0", "OFFSET 0 nan 0"), 4, "'nan' is not a finite number"),
    "end_site_offset_1e308": (GOOD_BVH.replace("      OFFSET 0 -1 0", "      OFFSET 0 -1e308 0"), 12, "out of range"),
    "frame_time_inf": (GOOD_BVH.replace("Frame Time: 0.0333333", "Frame Time: inf"), 18, "not a finite number"),
    "frame_time_1e308": (GOOD_BVH.replace("Frame Time: 0.0333333", "Frame Time: 1e308"), 18, "out of range"),
    # 5. names
    "duplicate_joint_name": (GOOD_BVH.replace("JOINT Leg", "JOINT Hips"), 6, r"duplicate joint name 'Hips' \(first at line 2\)"),
    # structure
    "joint_without_brace": (GOOD_BVH.replace("  JOINT Leg\n  {\n", "  JOINT Leg\n"), 7, "expected '{', found 'OFFSET'"),
}


@pytest.mark.parametrize("case", sorted(HOSTILE_BVH))
def test_hostile_bvh_is_one_error_naming_file_and_line(tmp_path, case):
    text, line, message = HOSTILE_BVH[case]
    path = tmp_path / "hostile.bvh"
    path.write_text(text, encoding="utf-8")
    raises_at(path, line, message, lambda: jaxmoc.load(path, strict=True))


def test_duplicate_names_checked_on_later_joints_too():
    text = GOOD_BVH.replace("    End Site\n    {\n      OFFSET 0 -1 0\n    }\n",
                            "    JOINT Leg\n    {\n      OFFSET 0 -1 0\n    }\n")
    raises_at("<input>", 10, "duplicate joint name 'Leg' \\(first at line 6\\)", lambda: parse_bvh(text))


def test_too_many_joint_frames_refused_at_the_frames_line(monkeypatch):
    monkeypatch.setattr(bvh, "MAX_JOINT_FRAMES", 3)
    raises_at("<input>", 17, "2 frames of 2 joints is more than the 3 joint-frames", lambda: parse_bvh(GOOD_BVH))


def test_too_many_joints_refused(monkeypatch):
    monkeypatch.setattr(bvh, "MAX_JOINTS", 1)
    raises_at("<input>", 6, "more than 1 joints", lambda: parse_bvh(GOOD_BVH))


@pytest.mark.parametrize("newline", ["\n", "\r\n"])
def test_utf8_bom_is_accepted(tmp_path, newline):
    path = tmp_path / "bom.bvh"
    path.write_bytes(b"\xef\xbb\xbf" + GOOD_BVH.replace("\n", newline).encode())
    m = jaxmoc.load(path)
    np.testing.assert_array_equal(m.rotations, parse_bvh(GOOD_BVH).rotations)
    assert parse_bvh("\ufeff" + GOOD_BVH).num_frames == 2


def test_bom_alone_is_an_empty_file(tmp_path):
    path = tmp_path / "bom.bvh"
    path.write_bytes(b"\xef\xbb\xbf\n")
    raises_at(path, None, "empty file", lambda: jaxmoc.load(path))


# ---------------------------------------------------------------- a 10,000-deep chain

DEPTH = 10_000


def deep_chain_bvh(depth=DEPTH):
    lines = ["HIERARCHY", "ROOT j0", "{", "\tOFFSET 0 0 0",
             "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation"]
    for i in range(1, depth):
        lines += [f"JOINT j{i}", "{", "OFFSET 0 0.01 0", "CHANNELS 1 Zrotation"]
    lines += ["End Site", "{", "OFFSET 0 0.01 0", "}"] + ["}"] * depth
    rng = np.random.default_rng(0)
    rows = np.round(rng.uniform(-10, 10, (2, 6 + depth - 1)), 3)
    lines += ["MOTION", "Frames: 2", "Frame Time: 0.01"] + [" ".join(map(str, r)) for r in rows]
    return "\n".join(lines) + "\n", rows


@pytest.fixture(scope="module")
def deep_chain():
    text, rows = deep_chain_bvh()
    return parse_bvh(text), rows


def test_deep_chain_reads(deep_chain):
    m, rows = deep_chain
    assert m.skeleton.num_joints == DEPTH and list(m.skeleton.parents[1:]) == list(range(DEPTH - 1))
    np.testing.assert_allclose(channel_values(m), rows, atol=1e-9)


def test_deep_chain_formats_and_round_trips(deep_chain):
    m, rows = deep_chain
    text = format_bvh(m)
    assert text.startswith(format_hierarchy(m.skeleton))
    assert len(text) < 20_000_000  # indentation stops growing: the text stays linear in the depth
    m2 = parse_bvh(text)
    assert m2.skeleton.same_hierarchy(m.skeleton)
    assert rotation_gap(m2.rotations, m.rotations) < 1e-9
    np.testing.assert_allclose(channel_values(m2), rows, atol=1e-6)
    assert parse_hierarchy(format_hierarchy(m.skeleton)).same_hierarchy(m.skeleton)


def test_deep_chain_end_points(deep_chain):
    skel = deep_chain[0].skeleton
    assert skel.default_end_points() == (DEPTH,)  # the End Site
    assert skel.root_chain() == (0,)
    assert skel.rest_positions()[-1, 1] == pytest.approx(0.01 * DEPTH)


def test_indentation_is_unchanged_up_to_the_cap():
    text, _ = deep_chain_bvh(bvh.MAX_INDENT + 3)
    out = format_hierarchy(parse_bvh(text).skeleton)
    pads = [len(l) - len(l.lstrip("\t")) for l in out.splitlines() if l.strip().startswith("JOINT")]
    assert pads == list(range(1, bvh.MAX_INDENT + 1)) + [bvh.MAX_INDENT] * 2


# ---------------------------------------------------------------- random round trips


@st.composite
def random_motions(draw):
    n = draw(st.integers(1, 8))
    parents = [-1]
    path = [0]  # the ancestors of the last joint, and it: a BVH file lists joints depth first
    for i in range(1, n):
        depth = draw(st.integers(0, len(path) - 1))
        parents.append(path[depth])
        path = path[: depth + 1] + [i]
    channels = []
    for j in range(n):
        rot = list(draw(st.permutations("XYZ")))[: draw(st.integers(1 if j == 0 else 0, 3))]
        chans = [f"{a}rotation" for a in rot]
        if j == 0 or draw(st.booleans()):  # positions: on the root, and on other joints at times (6 channels)
            chans += [f"{a}position" for a in "XYZ"]
            chans = draw(st.permutations(chans))
        channels.append(tuple(chans))
    leaves = [j for j in range(n) if j not in parents]
    end_parents = [j for j in leaves if draw(st.booleans())]
    coord = st.floats(-100, 100, allow_nan=False)
    offsets = np.array([[draw(coord) for _ in range(3)] for _ in range(n)])
    end_sites = np.array([[draw(coord) for _ in range(3)] for _ in end_parents]).reshape(-1, 3)
    skel = Skeleton(tuple(f"joint{j}" for j in range(n)), np.array(parents), offsets, tuple(channels), end_sites,
                    np.array(end_parents, np.int64), 1.0, "bvh")
    t = draw(st.integers(1, 4))
    angle = st.floats(-170, 170, allow_nan=False)
    columns = [c for ch in channels for c in ch]
    values = np.array([[draw(coord if c.endswith("position") else angle) for c in columns] for _ in range(t)])
    frame_time = draw(st.sampled_from([1 / 24, 1 / 30, 1 / 60, 1 / 120, 0.0083333]))
    return bvh.motion_from_channels(skel, frame_time, values)


def aligned(a, b):
    """``b`` with each quaternion's sign flipped to match ``a``."""
    return b * np.where(np.sum(a * b, -1, keepdims=True) < 0, -1.0, 1.0)


@settings(deadline=None, max_examples=30, derandomize=True)
@given(random_motions())
def test_random_motions_round_trip_through_bvh_text(m):
    text = format_bvh(m)
    m2 = parse_bvh(text)
    assert m2.skeleton.same_hierarchy(m.skeleton)
    np.testing.assert_allclose(m2.skeleton.offsets, m.skeleton.offsets, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(m2.skeleton.end_sites, m.skeleton.end_sites, rtol=1e-6, atol=1e-6)
    assert m2.frame_time == pytest.approx(m.frame_time, rel=1e-6)
    np.testing.assert_allclose(aligned(m.rotations, m2.rotations), m.rotations, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(m2.local_translations(), m.local_translations(), rtol=1e-6, atol=1e-6)
    # the re-read channel values are those written, and they encode the same rotations
    written = np.array([l.split() for l in text.split("Frame Time:")[1].splitlines()[1:]], float)
    np.testing.assert_allclose(written, channel_values(m), rtol=1e-6, atol=1e-6)
    again = bvh.motion_from_channels(m2.skeleton, m2.frame_time, written)
    np.testing.assert_allclose(aligned(m.rotations, again.rotations), m.rotations, rtol=1e-6, atol=1e-6)
