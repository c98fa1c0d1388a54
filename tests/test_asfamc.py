"""ASF/AMC: every shared file loads and round-trips; bad and hostile files fail with one error naming file and line."""

import numpy as np
import pytest

import jaxmoc
from jaxmoc.errors import MotionFormatError
from jaxmoc.io import SAMPLES, asfamc
from jaxmoc.io.asfamc import format_amc, format_asf, parse_amc, parse_asf

from helpers import AMC_FILES, data_file, line_is, line_starting, raises_at, with_line

RUN_AMC, RUN_ASF = SAMPLES["run"]


def rotation_gap(a, b):
    return float(np.max(np.abs(np.abs(np.sum(a * b, -1)) - 1)))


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


@pytest.mark.parametrize("amc,asf", AMC_FILES)
def test_real_amc_frames_are_numbered_from_1_by_1(amc, asf):
    """What the frame-number check relies on: CMU numbers frames 1, 2, 3, ... with no gap."""
    numbers = [int(l.strip()) for l in data_file(amc).read_text().splitlines() if l.strip().isdigit()]
    assert numbers == list(range(1, len(numbers) + 1))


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


# ---------------------------------------------------------------- bad input (moved from test_io)

BAD_AMC = {
    "unknown_bone": (lambda t: t.replace("rfemur", "rfemurX", 1), "bone 'rfemurX' is not in the ASF"),
    "extra_value": (lambda t: t.replace("rtibia ", "rtibia 1 ", 1), "has 2 values"),
    "not_a_number": (lambda t: t.replace("rtibia ", "rtibia x", 1), "expected numbers"),
    "truncated": (lambda t: "\n".join(t.splitlines()[:-5]), "truncated"),
    "empty": (lambda t: "", "no frames"),
}


@pytest.mark.parametrize("case", sorted(BAD_AMC))
def test_bad_amc(tmp_path, case):
    asf = data_file("asfamc/09.asf")
    edit, message = BAD_AMC[case]
    path = tmp_path / "09_06.amc"
    path.write_text(edit(data_file("asfamc/09_06.amc").read_text()))
    with pytest.raises(MotionFormatError, match=message) as info:
        jaxmoc.load(path, asf)
    assert str(path) in str(info.value)


def test_bad_asf(tmp_path):
    asf = data_file("asfamc/09.asf")
    bad_asf = tmp_path / "09.asf"
    bad_asf.write_text(asf.read_text().replace("dof rx ry rz", "dof rx ry qq", 1))
    with pytest.raises(MotionFormatError, match="dof 'qq'") as info:
        jaxmoc.load(data_file("asfamc/09_06.amc"), bad_asf)
    assert info.value.line is not None


# ---------------------------------------------------------------- hostile ASF

ASF = RUN_ASF.read_text()
HIER_END = [i for i, l in enumerate(ASF.splitlines(), start=1) if l.strip() == "end"][-1]  # the :hierarchy's 'end'


def begin_of(text, name):
    """Line of the 'begin' of bone ``name``'s block."""
    lines = text.splitlines()
    n = line_is(text, f"name {name}")
    return max(i for i in range(1, n) if lines[i - 1].strip() == "begin")


def _asf_case(case):
    """(text, line, message) of a hostile ASF built from the bundled 09.asf."""
    def add_to_hierarchy(entry):  # a new :hierarchy line just before its 'end'
        return with_line(ASF, HIER_END, f"    {entry}\n  end"), HIER_END

    if case == "cycle":
        text = ASF.replace("root lhipjoint rhipjoint lowerback", "root rhipjoint lowerback")
        text = with_line(text, HIER_END, "    ltoes lhipjoint\n  end")
        return text, HIER_END, r"cycle: lhipjoint -> lfemur -> ltibia -> lfoot -> ltoes -> lhipjoint"
    if case == "two_bone_cycle":  # lfoot -> ltoes -> lfoot, ltibia left without its child
        text = with_line(ASF.replace("    ltibia lfoot\n", ""), HIER_END - 1, "    ltoes lfoot\n  end")
        return text, HIER_END - 1, r"cycle: lfoot -> ltoes -> lfoot"
    if case == "own_child":
        text, line = add_to_hierarchy("lfoot lfoot")
        return text, line, "bone 'lfoot' is listed as its own child"
    if case == "two_parents":
        text, line = add_to_hierarchy("rfemur ltibia")
        return text, line, rf"bone 'ltibia' already has the parent 'lfemur' \(line {line_is(ASF, 'lfemur ltibia')}\)"
    if case == "undefined_parent":
        text, line = add_to_hierarchy("nosuchbone ltoes")
        return text, line, "hierarchy names 'nosuchbone', which is not a bone"
    if case == "undefined_child":
        text, line = add_to_hierarchy("lfoot nosuchbone")
        return text, line, "hierarchy names 'nosuchbone', which is not a bone"
    if case == "root_as_child":
        text, line = add_to_hierarchy("lfoot root")
        return text, line, "the root cannot be the child of a bone"
    if case == "orphan_branch":
        text = ASF.replace("root lhipjoint rhipjoint lowerback", "root rhipjoint lowerback")
        return text, line_is(ASF, "lhipjoint lfemur"), "bone 'lhipjoint' has children but no parent"
    if case == "bone_not_in_hierarchy":
        text = ASF.replace("    lfoot ltoes\n", "")
        return text, begin_of(ASF, "ltoes"), "bone 'ltoes' is not in the :hierarchy"
    if case == "duplicate_bone_name":
        line = line_is(ASF, "name rfemur")
        return (with_line(ASF, line, "     name lfemur"), line,
                rf"duplicate bone name 'lfemur' \(first at line {line_is(ASF, 'name lfemur')}\)")
    if case == "bone_named_root":
        line = line_is(ASF, "name ltoes")
        return with_line(ASF, line, "     name root"), line, "a bone cannot be named 'root'"
    if case == "name_without_word":
        line = line_is(ASF, "name ltoes")
        return with_line(ASF, line, "     name"), line, "a bone name is one word"
    if case == "length_1e308":
        line = line_starting(ASF, "length 7.54288")
        return with_line(ASF, line, "     length 1e308"), line, r"length: 1e\+308 is out of range"
    if case == "length_inf":
        line = line_starting(ASF, "length 7.54288")
        return with_line(ASF, line, "     length inf"), line, "length: 'inf' is not a finite number"
    if case == "direction_nan":
        line = line_starting(ASF, "direction 0.34202")
        return with_line(ASF, line, "     direction 0.3 nan 0"), line, "direction: 'nan' is not a finite number"
    if case == "direction_1e7":
        line = line_starting(ASF, "direction 0.34202")
        return with_line(ASF, line, "     direction 0.3 1e7 0"), line, "direction: 1e\\+07 is out of range"
    if case == "axis_angle_1e308":
        line = line_starting(ASF, "axis 0 0 20")
        return with_line(ASF, line, "     axis 0 1e308 20 XYZ"), line, "axis: 1e\\+308 is out of range"
    if case == "root_position_1e308":
        line = line_starting(ASF, "position 0 0 0")
        return with_line(ASF, line, "   position 0 1e308 0"), line, "position: 1e\\+308 is out of range"
    if case == "root_orientation_inf":
        line = line_starting(ASF, "orientation 0 0 0")
        return with_line(ASF, line, "   orientation 0 -inf 0"), line, "orientation: '-inf' is not a finite number"
    if case == "root_axis_not_xyz":
        line = line_starting(ASF, "axis XYZ")
        return with_line(ASF, line, "   axis XQZ"), line, "axis order 'XQZ' is not a permutation of XYZ"
    if case == "root_axis_missing":
        line = line_starting(ASF, "axis XYZ")
        return with_line(ASF, line, "   axis"), line, "root axis needs an order"
    if case == "units_length_inf":
        line = line_starting(ASF, "length 0.45")
        return with_line(ASF, line, "  length inf"), line, "length: 'inf' is not a finite number"
    raise KeyError(case)


ASF_CASES = ["cycle", "two_bone_cycle", "own_child", "two_parents", "undefined_parent", "undefined_child",
             "root_as_child", "orphan_branch", "bone_not_in_hierarchy", "duplicate_bone_name", "bone_named_root",
             "name_without_word", "length_1e308", "length_inf", "direction_nan", "direction_1e7", "axis_angle_1e308",
             "root_position_1e308", "root_orientation_inf", "root_axis_not_xyz", "root_axis_missing",
             "units_length_inf"]


@pytest.mark.parametrize("case", ASF_CASES)
def test_hostile_asf_is_one_error_naming_file_and_line(tmp_path, case):
    text, line, message = _asf_case(case)
    path = tmp_path / "09.asf"
    path.write_text(text)
    raises_at(path, line, message, lambda: jaxmoc.load(RUN_AMC, path))


def test_the_hierarchy_end_line_is_found():
    lines = ASF.splitlines()
    assert lines[HIER_END - 1].strip() == "end" and not any(l.strip() for l in lines[HIER_END:])
    assert line_is(ASF, ":hierarchy") < HIER_END


def test_too_many_bones_refused(monkeypatch):
    monkeypatch.setattr(asfamc, "MAX_JOINTS", 3)
    raises_at("<input>", line_is(ASF, "end", nth=4), "more than 3 bones", lambda: parse_asf(ASF))


# ---------------------------------------------------------------- hostile AMC

AMC = RUN_AMC.read_text()
F1 = line_is(AMC, "1")  # the line of frame number 1
F3 = line_is(AMC, "3")
RTIBIA1 = line_starting(AMC, "rtibia ")


def _amc_case(case):
    if case == "bone_twice_in_a_frame":
        dup = AMC.splitlines()[RTIBIA1 - 1]
        return (with_line(AMC, RTIBIA1, dup + "\n" + dup), RTIBIA1 + 1,
                rf"bone 'rtibia' is listed twice in frame 1 \(first at line {RTIBIA1}\)")
    if case == "frame_skipped":  # 1, 2, 4
        return with_line(AMC, F3, "4"), F3, "frame number 4 after frame 2 skips"
    if case == "frame_repeated":  # 1, 2, 2
        return with_line(AMC, F3, "2"), F3, "frame number 2 after frame 2 repeats"
    if case == "frame_goes_back":  # 1, 2, 1
        return with_line(AMC, F3, "1"), F3, "frame number 1 after frame 2 goes back"
    if case == "value_1e308":
        line = line_starting(AMC, "root ")
        return with_line(AMC, line, "root 1e308 17.1113 -36.2281 4.68854 2.37172 2.1196"), line, r"1e\+308 is out of range"
    if case == "angle_1e7":
        return with_line(AMC, RTIBIA1, "rtibia 1e7"), RTIBIA1, r"bone 'rtibia': 1e\+07 is out of range"
    if case == "value_1e400":
        return with_line(AMC, RTIBIA1, "rtibia 1e400"), RTIBIA1, "'1e400' is not a finite number"
    if case == "value_inf":
        return with_line(AMC, RTIBIA1, "rtibia inf"), RTIBIA1, "'inf' is not a finite number"
    if case == "value_nan":
        return with_line(AMC, RTIBIA1, "rtibia nan"), RTIBIA1, "'nan' is not a finite number"
    if case == "value_underscore":
        return with_line(AMC, RTIBIA1, "rtibia 10_8"), RTIBIA1, "expected numbers"
    if case == "bone_missing_from_frame":
        return with_line(AMC, RTIBIA1, ""), line_is(AMC, "2"), "frame 1 lacks bone 'rtibia'"
    if case == "last_frame_truncated":
        lines = AMC.splitlines()
        return "\n".join(lines[:-3]) + "\n", line_is(AMC, "141"), r"last frame \(141\) lacks bone"
    raise KeyError(case)


AMC_CASES = ["bone_twice_in_a_frame", "frame_skipped", "frame_repeated", "frame_goes_back", "value_1e308", "angle_1e7",
             "value_1e400", "value_inf", "value_nan", "value_underscore", "bone_missing_from_frame",
             "last_frame_truncated"]


@pytest.mark.parametrize("case", AMC_CASES)
def test_hostile_amc_is_one_error_naming_file_and_line(tmp_path, case):
    text, line, message = _amc_case(case)
    path = tmp_path / "09_06.amc"
    path.write_text(text)
    raises_at(path, line, message, lambda: jaxmoc.load(path, RUN_ASF))


def test_amc_frames_may_start_at_any_number():
    """Frames must go up by one; a clip cut from a longer one may start at any number."""
    skel = parse_asf(ASF)
    lines = AMC.splitlines()
    renumbered = "\n".join(str(int(l) + 99) if l.strip().isdigit() else l for l in lines) + "\n"
    a, b = parse_amc(AMC, skel), parse_amc(renumbered, skel)
    np.testing.assert_array_equal(a.rotations, b.rotations)


def test_too_many_amc_frames_refused(monkeypatch):
    skel = parse_asf(ASF)
    monkeypatch.setattr(asfamc, "MAX_JOINT_FRAMES", 2 * skel.num_joints)
    raises_at("<input>", F3, "more than 2 frames of 31 bones", lambda: parse_amc(AMC, skel))


# ---------------------------------------------------------------- BOM, deep chains


@pytest.mark.parametrize("which", ["asf", "amc", "both"])
def test_utf8_bom_is_accepted(tmp_path, which):
    asf, amc = tmp_path / "09.asf", tmp_path / "09_06.amc"
    bom = b"\xef\xbb\xbf"
    asf.write_bytes((bom if which in ("asf", "both") else b"") + RUN_ASF.read_bytes())
    amc.write_bytes((bom if which in ("amc", "both") else b"") + RUN_AMC.read_bytes())
    m, ref = jaxmoc.load(amc, asf), jaxmoc.load(RUN_AMC, RUN_ASF)
    np.testing.assert_array_equal(m.rotations, ref.rotations)
    np.testing.assert_array_equal(m.root_positions, ref.root_positions)


def test_bom_keeps_line_numbers(tmp_path):
    path = tmp_path / "09_06.amc"
    path.write_bytes(b"\xef\xbb\xbf" + with_line(AMC, RTIBIA1, "rtibia x").encode())
    raises_at(path, RTIBIA1, "expected numbers", lambda: jaxmoc.load(path, RUN_ASF))


DEPTH = 10_000


def deep_chain_asf(depth=DEPTH):
    out = [":version 1.10", ":name deep", ":units", "  mass 1.0", "  length 0.45", "  angle deg", ":root",
           "   order TX TY TZ RX RY RZ", "   axis XYZ", "   position 0 0 0", "   orientation 0 0 0", ":bonedata"]
    for i in range(1, depth):
        out += ["  begin", f"     id {i}", f"     name b{i}", "     direction 0 1 0", "     length 0.01",
                "     axis 0 0 0 XYZ", "     dof rz", "  end"]
    out += [":hierarchy", "  begin", "    root b1"] + [f"    b{i} b{i + 1}" for i in range(1, depth - 1)] + ["  end"]
    return "\n".join(out) + "\n"


@pytest.fixture(scope="module")
def deep_asf():
    return parse_asf(deep_chain_asf())


def test_deep_asf_chain_reads(deep_asf):
    assert deep_asf.num_joints == DEPTH and list(deep_asf.parents[1:]) == list(range(DEPTH - 1))
    assert deep_asf.default_end_points() == (DEPTH,)
    assert deep_asf.rest_positions()[-1, 1] == pytest.approx(0.01 * (DEPTH - 1))


def test_deep_asf_chain_round_trips(deep_asf):
    again = parse_asf(format_asf(deep_asf))
    assert again.same_hierarchy(deep_asf)
    rng = np.random.default_rng(0)
    angles = np.round(rng.uniform(-30, 30, (2, DEPTH - 1)), 3)
    amc = "\n".join(["1", "root 0 0 0 0 0 0"] + [f"b{i} {angles[0, i - 1]}" for i in range(1, DEPTH)]
                    + ["2", "root 0 1 0 0 0 0"] + [f"b{i} {angles[1, i - 1]}" for i in range(1, DEPTH)]) + "\n"
    m = parse_amc(amc, deep_asf)
    m2 = parse_amc(format_amc(m), again)
    assert rotation_gap(m2.rotations, m.rotations) < 1e-9


def test_deep_chain_asf_saved_as_bvh(tmp_path, deep_asf):
    m = parse_amc("1\nroot 0 0 0 0 0 0\n" + "".join(f"b{i} 1\n" for i in range(1, DEPTH)), deep_asf)
    jaxmoc.save(m, tmp_path / "deep.bvh")
    back = jaxmoc.load(tmp_path / "deep.bvh")
    assert back.skeleton.num_joints == DEPTH
    assert rotation_gap(back.rotations, m.rotations) < 1e-9
