"""What real exporters write (#23): each dialect case as a small file of the same shape, through
the command line. Lenient where the intent is plain (read, with one warning line naming the file
and line), refused under ``--strict``; a rigid object compresses; the unit can be stated, and a
bound in centimetres follows it exactly."""

from __future__ import annotations

import numpy as np
import pytest

import jaxmoc
from jaxmoc.errors import MotionFormatWarning
from jaxmoc.kinematics import reference_positions

from test_cli import run_here

WALK = jaxmoc.sample_path("walk")
RUN_AMC, RUN_ASF = jaxmoc.io.SAMPLES["run"]
FRAMES = 64  # every clip here: one length bucket, so one compiled decode per skeleton


def walk_parts(frames: int = FRAMES):
    """``(hierarchy lines, 'Frame Time' line, frame lines)`` of the bundled walk's first frames."""
    lines = WALK.read_text().splitlines()
    at = next(i for i, line in enumerate(lines) if line.startswith("Frames:"))
    return lines[:at], lines[at + 1], lines[at + 2 : at + 2 + frames]


def write(path, lines) -> str:
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def warnings_of(result) -> list[str]:
    return [line for line in result.stderr.splitlines() if line.startswith("jaxmoc: warning: ")]


def assert_refused(result, *named):
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("jaxmoc: error: "), result.stderr
    for text in named:
        assert text in lines[0], (text, lines[0])


def frames_line(path) -> int:
    return next(i for i, line in enumerate(open(path).read().splitlines(), 1) if line.startswith("Frames:"))


# (name, make(tmp) -> path, frames read, warnings: (line of the file or None, text), what --strict says)
def _declared(count, present):
    def make(tmp):
        head, time, frames = walk_parts(present)
        return write(tmp / f"declared_{count}_has_{present}.bvh", head + [f"Frames: {count}", time] + frames)
    return make


def _junk(tmp):  # 64 frames, then an exporter's notes: 24 short lines
    head, time, frames = walk_parts()
    return write(tmp / "junk.bvh", head + [f"Frames: {FRAMES}", time] + frames + ["# exported by Tool 2.1"]
                 + [f"bone{i} 0 0" for i in range(23)])


def _cut_last(tmp):  # the last frame line cut mid-way (a copy that stopped)
    head, time, frames = walk_parts()
    return write(tmp / "cut.bvh", head + [f"Frames: {FRAMES}", time] + frames[:-1] + [" ".join(frames[-1].split()[:10])])


CASES = {
    "frames-250-declared-1-present": (_declared(250, 1), 1, ["'Frames: 250' but the file has 1 complete frame line"],
                                      "declared 250 frames but the file has 1 frame lines"),
    "frames-48-declared-64-present": (_declared(48, 64), 64, ["'Frames: 48' but the file has 64 complete frame lines"],
                                      "more frame lines than Frames: 48 says"),
    "trailing-junk": (_junk, FRAMES, ["24 lines after the last complete frame are not a frame"],
                      f"more frame lines than Frames: {FRAMES} says"),
    "last-frame-cut": (_cut_last, FRAMES - 1, ["1 line after the last complete frame is not a frame",
                                               f"'Frames: {FRAMES}' but the file has {FRAMES - 1} complete frame lines"],
                       f"frame {FRAMES - 1} has 10 values"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_real_exporters_frame_lines_are_read_with_a_warning_and_refused_under_strict(tmp_path, capsys, case):
    make, frames, warned, refusal = CASES[case]
    path = make(tmp_path)
    r = run_here(capsys, "info", path)
    assert r.returncode == 0, r.stderr
    assert f"frames      {frames} at" in r.stdout
    seen = warnings_of(r)
    assert len(seen) == len(warned) == len(r.stderr.strip().splitlines()), r.stderr
    for line, text in zip(seen, warned):
        assert line.startswith(f"jaxmoc: warning: {path}:") and text in line, (text, line)
    if "Frames:" in warned[-1]:  # the count's warning names the Frames: line
        assert seen[-1].startswith(f"jaxmoc: warning: {path}:{frames_line(path)}: ")
    assert_refused(run_here(capsys, "info", "--strict", path), f"{path}:", refusal)
    # the API says the same as a MotionFormatWarning
    with pytest.warns(MotionFormatWarning) as caught:
        assert jaxmoc.load(path).num_frames == frames
    assert [str(w.message) for w in caught if issubclass(w.category, MotionFormatWarning)][-1].startswith(f"{path}:")


def test_frame_lines_that_never_match_the_hierarchy_are_refused_at_the_first(tmp_path, capsys):
    """Not a trailer: no line is a complete frame (the hierarchy was edited, say), so the first
    frame line is named, as under --strict."""
    head, time, frames = walk_parts()
    path = write(tmp_path / "mismatch.bvh", head + [f"Frames: {FRAMES}", time] + [f + " 0" for f in frames])
    assert_refused(run_here(capsys, "info", path), f"{path}:{frames_line(path) + 2}: ", "frame 0 has 97 values")


def test_a_short_line_amid_frames_is_damage_not_a_trailer(tmp_path, capsys):
    head, time, frames = walk_parts()
    path = write(tmp_path / "damaged.bvh", head + [f"Frames: {FRAMES}", time] + frames[:30] + ["1 2 3"] + frames[31:])
    assert_refused(run_here(capsys, "info", path), f"{path}:{frames_line(path) + 32}: ", "frame 30 has 3 values")


def test_text_that_is_not_utf8_is_read_as_latin1_with_a_warning(tmp_path, capsys):
    """An HDM05-style AMC (Vicon software): Windows-1252 bytes in its header comment (curly quotes
    and an accent: 0x93 is a control character in Latin-1, a quote in Windows' code page); a BVH
    joint name in Latin-1 after a UTF-8 byte order mark."""
    comment = b"# written by Vicon BodyBuilder, \x93caf\xe9\x94 edition\n"
    first = comment.index(b"\x93")
    amc = tmp_path / "hdm_run.amc"
    amc.write_bytes(comment + RUN_AMC.read_bytes())
    r = run_here(capsys, "info", amc, "--skeleton", RUN_ASF)
    assert r.returncode == 0, r.stderr
    assert warnings_of(r) == [f"jaxmoc: warning: {amc}:1: byte {first} (0x93) is not UTF-8: the file is read as "
                              "Windows-1252"]
    assert jaxmoc.load(RUN_AMC, RUN_ASF).num_frames == jaxmoc.load(amc, RUN_ASF).num_frames
    assert_refused(run_here(capsys, "info", "--strict", amc, "--skeleton", RUN_ASF),
                   f"{amc}:1: not a text file (byte {first} is not UTF-8) (--strict;")
    head, time, frames = walk_parts()
    bvh = tmp_path / "latin1.bvh"
    text = ("\n".join(head + [f"Frames: {FRAMES}", time] + frames) + "\n").encode()
    bvh.write_bytes(b"\xef\xbb\xbf" + text.replace(b"JOINT LHipJoint", b"JOINT LH\xefpJoint"))
    with pytest.warns(MotionFormatWarning, match="read as Windows-1252"):
        skeleton = jaxmoc.load(bvh).skeleton
    assert "LH\u00efpJoint" in skeleton.names and skeleton.names[0] == "Hips"  # the byte order mark dropped


RIGID = """HIERARCHY
ROOT Prop
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  End Site
  {
    OFFSET 0 30 0
  }
}
MOTION
"""


def rigid_object(tmp_path) -> str:
    """A one-joint BVH (a prop, in cm: the unit is given on the command line)."""
    t = np.arange(FRAMES) / 30.0
    rows = np.stack([100 * np.sin(t), 20 + 5 * np.cos(2 * t), 50 * t, 30 * np.sin(t), 40 * t, 5 + 0 * t], axis=1)
    body = "".join(" ".join(f"{v:.4f}" for v in row) + "\n" for row in rows)
    path = tmp_path / "prop.bvh"
    path.write_text(RIGID + f"Frames: {FRAMES}\nFrame Time: 0.0333333\n" + body)
    return str(path)


def test_a_rigid_object_compresses_within_its_bound_and_decodes(tmp_path, capsys):
    prop = rigid_object(tmp_path)
    out, back = tmp_path / "prop.jmoc", tmp_path / "prop_back.bvh"
    r = run_here(capsys, "compress", prop, out, "--max-error-cm", 1, "--unit", "cm")
    assert r.returncode == 0 and "error-bounded" in r.stdout and "as given" in r.stdout, r.stdout + r.stderr
    assert run_here(capsys, "decompress", out, back).returncode == 0
    original, decoded = jaxmoc.load(prop, cm_per_unit="cm"), jaxmoc.load(back, cm_per_unit="cm")
    error = np.linalg.norm(reference_positions(original) - reference_positions(decoded), axis=-1).max()
    assert 0.5 < error <= 1.0  # cm: the bound, spent
    # without a bound there is no pose model to fit: one line says what to give
    for asked in ((), ("--representation", "pga", "--target-distortion", 5)):
        assert_refused(run_here(capsys, "compress", prop, tmp_path / "pga.jmoc", "--unit", "cm", *asked),
                       f"{prop}: ", "'Prop' has no joint below its root", "--max-error-cm")
        assert not (tmp_path / "pga.jmoc").exists()


def walk_in_metres(tmp_path, height_m: float) -> str:
    """The walk's first frames with its offsets and root positions in metres, scaled to ``height_m``."""
    m = jaxmoc.load(WALK).slice(0, FRAMES)
    scale = height_m / m.skeleton.height()
    skeleton = m.skeleton.replace(offsets=m.skeleton.offsets * scale, end_sites=m.skeleton.end_sites * scale)
    scaled = jaxmoc.Motion(skeleton, m.frame_time, m.root_positions * scale, m.rotations)
    path = tmp_path / "in_metres.bvh"
    jaxmoc.save(scaled, path)
    return str(path)


def test_a_stated_unit_changes_the_bound_exactly(tmp_path, capsys):
    """A figure 1.1 m tall in metres: its height fits no human unit, so the guess (CMU's 5.64 cm,
    the fallback) is said with a warning; with ``--unit m``, ``--max-error-cm 1`` keeps every point
    within 0.01 file units."""
    path = walk_in_metres(tmp_path, 1.1)
    r = run_here(capsys, "info", path)
    assert r.returncode == 0 and "assumed" in r.stdout and len(warnings_of(r)) == 1
    assert "fits no unit for a human" in warnings_of(r)[0] and "--unit" in warnings_of(r)[0]
    r = run_here(capsys, "info", path, "--unit", "m")
    assert r.returncode == 0 and "100 cm per file unit, as given" in r.stdout and not r.stderr, r.stderr
    out = tmp_path / "m.jmoc"
    r = run_here(capsys, "compress", path, out, "--unit", "m", "--max-error-cm", 1, "--representation", "bounded")
    assert r.returncode == 0 and not r.stderr, r.stderr
    decoded = jaxmoc.decompress(out.read_bytes())
    assert decoded.skeleton.cm_per_unit == 100.0  # stored in the file
    error_units = np.linalg.norm(reference_positions(jaxmoc.load(path, cm_per_unit="m"))
                                 - reference_positions(decoded), axis=-1).max()
    assert 0.005 < error_units <= 0.01
    # --cm-per-unit 100 is the same statement as --unit m: the same file
    again = tmp_path / "m100.jmoc"
    assert run_here(capsys, "compress", path, again, "--cm-per-unit", 100, "--max-error-cm", 1,
                    "--representation", "bounded").returncode == 0
    assert again.read_bytes() == out.read_bytes()
    assert_refused(run_here(capsys, "info", path, "--cm-per-unit", -2), "--cm-per-unit must be a positive number")
    with pytest.raises(SystemExit, match="2"):  # one or the other (argparse's usage error)
        run_here(capsys, "info", path, "--unit", "m", "--cm-per-unit", 100)
    assert "not allowed with argument --unit" in capsys.readouterr().err


def test_a_human_in_a_known_unit_is_guessed_and_said_so(capsys):
    r = run_here(capsys, "info", WALK)
    assert r.returncode == 0 and not r.stderr
    assert "5.644 cm per file unit (cmu), guessed from the height, 24.27 units" in r.stdout
