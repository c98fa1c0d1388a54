"""Every error of the command line, in-process: one line, exit 2, no traceback, nothing written.

Each case builds its files in ``tmp_path`` and runs ``jaxmoc.cli.main``. The checks of paths come
before any work, so the expensive steps (encode, rate control, IK, evaluation) are replaced by a
function that fails the test: a case passes only if the CLI refused before starting the work.
"""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import jaxmoc
import jaxmoc.cli
import jaxmoc.viewer
from jaxmoc.codec import CodecSettings, encode

from helpers import ROOT, line_is, with_line

WALK = jaxmoc.sample_path("walk")
RUN_AMC, RUN_ASF = jaxmoc.io.SAMPLES["run"]
CACHE = os.environ.get("JAXMOC_CACHE", str(ROOT / ".jax_cache"))

#: The work each verb does after its checks; none of it may start in these tests.
WORK = [("jaxmoc.api", "encode_motion"), ("jaxmoc.api", "evaluate"), ("jaxmoc.codec", "encode"),
        ("jaxmoc.codec", "reconstruct"), ("jaxmoc.codec", "decode"), ("jaxmoc.rate", "choose_settings"),
        ("jaxmoc.editing", "apply"), ("jaxmoc.editing", "to_jmoc"), ("jaxmoc.plotting", "rate_distortion_figure"),
        ("jaxmoc.packing", "compress_job"), ("jaxmoc.packing", "fit_shared_models")]


@pytest.fixture(scope="module")
def jmoc_bytes():
    """A small valid .jmoc of the walk (encode only, no IK)."""
    motion = jaxmoc.load(WALK)
    return encode(motion, CodecSettings(geodesics=4, drop_levels=3, position_step_cm=2.0)).data


@pytest.fixture(autouse=True)
def no_work(monkeypatch):
    import importlib

    def refuse(*args, **kwargs):
        raise AssertionError("the CLI started the work before its checks failed")

    for module, name in WORK:
        monkeypatch.setattr(importlib.import_module(module), name, refuse)
    monkeypatch.setenv("JAXMOC_CACHE", CACHE)  # main() turns the cache on: keep the tests' one


def _deny(monkeypatch, path, mode):
    """``os.access`` says no to ``mode`` on ``path`` (tests run as root, where chmod does not stop I/O)."""
    real = os.access
    target = os.path.realpath(path)

    def access(p, m, *args, **kwargs):
        if m & mode and os.path.realpath(p) == target:
            return False
        return real(p, m, *args, **kwargs)

    monkeypatch.setattr(os, "access", access)


def _walk(tmp):
    p = tmp / "walk.bvh"
    shutil.copyfile(WALK, p)
    return p


def _jmoc(tmp, data, name="walk.jmoc"):
    p = tmp / name
    p.write_bytes(data)
    return p


def _motion_lines(path):
    lines = path.read_text().splitlines(keepends=True)
    start = next(i for i, line in enumerate(lines) if line.startswith("MOTION")) + 3  # MOTION, Frames, Frame Time
    return lines, start


# Each case: (tmp_path, jmoc_bytes, monkeypatch) -> (argv, what the one line must contain: the
# offending path, or a tuple of it and other words).
# ``tmp_path`` is the working directory.

def c_skeleton_missing(tmp, data, mp):
    return ["compress", _walk(tmp), tmp / "out.jmoc", "--skeleton", tmp / "nope.asf"], tmp / "nope.asf"


def c_skeleton_directory(tmp, data, mp):
    (tmp / "sk.asf").mkdir()
    return ["compress", _walk(tmp), tmp / "out.jmoc", "--skeleton", tmp / "sk.asf"], tmp / "sk.asf"


def c_info_skeleton_missing(tmp, data, mp):
    amc = tmp / "09_06_run.amc"
    shutil.copyfile(RUN_AMC, amc)
    return ["info", amc, "--skeleton", tmp / "09.asf"], tmp / "09.asf"


def c_output_dir_missing(tmp, data, mp):
    return ["compress", _walk(tmp), tmp / "nodir" / "out.jmoc"], tmp / "nodir"


def c_output_dir_readonly(tmp, data, mp):
    (tmp / "ro").mkdir()
    _deny(mp, tmp / "ro", os.W_OK)
    return ["compress", _walk(tmp), tmp / "ro" / "out.jmoc"], tmp / "ro"


def c_output_under_file(tmp, data, mp):
    (tmp / "afile").write_text("x")
    return ["compress", _walk(tmp), tmp / "afile" / "out.jmoc"], tmp / "afile"


def c_output_is_directory(tmp, data, mp):
    (tmp / "out.jmoc").mkdir()
    return ["compress", _walk(tmp), tmp / "out.jmoc"], tmp / "out.jmoc"


def c_output_is_directory_force(tmp, data, mp):
    (tmp / "out.jmoc").mkdir()
    return ["compress", _walk(tmp), tmp / "out.jmoc", "--force"], tmp / "out.jmoc"


def c_output_exists(tmp, data, mp):
    (tmp / "out.jmoc").write_bytes(b"keep me")
    return ["compress", _walk(tmp), tmp / "out.jmoc"], (tmp / "out.jmoc", "--force")


def c_input_missing(tmp, data, mp):
    return ["compress", tmp / "nope.bvh", tmp / "out.jmoc"], tmp / "nope.bvh"


def c_input_directory(tmp, data, mp):
    (tmp / "d.bvh").mkdir()
    return ["compress", tmp / "d.bvh", tmp / "out.jmoc"], tmp / "d.bvh"


def c_input_unreadable(tmp, data, mp):
    walk = _walk(tmp)
    _deny(mp, walk, os.R_OK)
    return ["compress", walk, tmp / "out.jmoc"], walk


def c_output_is_input(tmp, data, mp):
    walk = _walk(tmp)
    return ["compress", walk, walk, "--force"], walk


def c_output_is_input_dot_spelling(tmp, data, mp):
    _walk(tmp)
    (tmp / "sub").mkdir()
    return ["compress", "./walk.bvh", tmp / "sub" / ".." / "walk.bvh", "--force"], "walk.bvh"


def c_output_is_input_symlink(tmp, data, mp):
    walk = _walk(tmp)
    (tmp / "link.bvh").symlink_to(walk)
    return ["compress", walk, tmp / "link.bvh", "--force"], tmp / "link.bvh"


def c_compress_suffix(tmp, data, mp):
    return ["compress", _walk(tmp), tmp / "out.bvh"], (tmp / "out.bvh", ".jmoc")


def c_decompress_suffix(tmp, data, mp):
    return ["decompress", _jmoc(tmp, data), tmp / "out.jmoc"], (tmp / "out.jmoc", ".bvh or .amc")


def c_edit_suffix(tmp, data, mp):
    return ["edit", _jmoc(tmp, data), tmp / "out.txt", "--pin-feet"], (tmp / "out.txt", ".jmoc, .bvh or .amc")


def c_plot_suffix(tmp, data, mp):
    return ["eval", _walk(tmp), "--plot", tmp / "rd.txt"], (tmp / "rd.txt", ".png, .svg or .pdf")


def c_decompress_input_missing(tmp, data, mp):
    return ["decompress", tmp / "nope.jmoc", tmp / "out.bvh"], tmp / "nope.jmoc"


def c_decompress_dir_missing(tmp, data, mp):
    return ["decompress", _jmoc(tmp, data), tmp / "nodir" / "out.bvh"], tmp / "nodir"


def c_decompress_output_is_directory_force(tmp, data, mp):
    (tmp / "out.bvh").mkdir()
    return ["decompress", _jmoc(tmp, data), tmp / "out.bvh", "--force"], tmp / "out.bvh"


def c_decompress_output_exists(tmp, data, mp):
    (tmp / "out.bvh").write_text("keep me")
    return ["decompress", _jmoc(tmp, data), tmp / "out.bvh"], (tmp / "out.bvh", "--force")


def c_decompress_output_is_input(tmp, data, mp):
    jmoc = _jmoc(tmp, data)
    return ["decompress", jmoc, jmoc, "--force"], jmoc


def c_decompress_amc_asf_exists(tmp, data, mp):
    (tmp / "out.asf").write_text("keep me")
    return ["decompress", _jmoc(tmp, data), tmp / "out.amc"], tmp / "out.asf"


def c_decompress_amc_of_bvh_source(tmp, data, mp):
    return ["decompress", _jmoc(tmp, data), tmp / "out.amc"], tmp / "out.amc"


def c_edit_output_is_input(tmp, data, mp):
    jmoc = _jmoc(tmp, data)
    return ["edit", jmoc, jmoc, "--offset-root", "0", "0", "1", "--force"], jmoc


def c_edit_output_is_input_symlink(tmp, data, mp):
    jmoc = _jmoc(tmp, data)
    (tmp / "link.jmoc").symlink_to(jmoc)
    return ["edit", jmoc, tmp / "link.jmoc", "--pin-feet", "--force"], tmp / "link.jmoc"


def c_edit_input_missing(tmp, data, mp):
    return ["edit", tmp / "nope.jmoc", tmp / "out.bvh", "--pin-feet"], tmp / "nope.jmoc"


def c_edit_dir_readonly(tmp, data, mp):
    (tmp / "ro").mkdir()
    _deny(mp, tmp / "ro", os.W_OK)
    return ["edit", _jmoc(tmp, data), tmp / "ro" / "out.jmoc", "--pin-feet"], tmp / "ro"


def c_edit_nothing_given(tmp, data, mp):
    return ["edit", _jmoc(tmp, data), tmp / "out.bvh"], "--pin-feet"


def c_eval_input_missing(tmp, data, mp):
    return ["eval", _walk(tmp), tmp / "nope.bvh"], tmp / "nope.bvh"


def c_plot_dir_missing(tmp, data, mp):
    return ["eval", _walk(tmp), "--plot", tmp / "nodir" / "rd.png"], tmp / "nodir"


def c_plot_exists(tmp, data, mp):
    (tmp / "rd.png").write_bytes(b"keep me")
    return ["eval", _walk(tmp), "--plot", tmp / "rd.png"], (tmp / "rd.png", "--force")


def c_plot_is_input(tmp, data, mp):
    (tmp / "walk.png").symlink_to(_walk(tmp))
    return ["eval", tmp / "walk.bvh", "--plot", tmp / "walk.png", "--force"], tmp / "walk.png"


def c_demo_output_is_file(tmp, data, mp):
    (tmp / "demo").write_text("keep me")
    return ["demo", "--output", tmp / "demo"], tmp / "demo"


def c_demo_output_under_file(tmp, data, mp):
    (tmp / "afile").write_text("keep me")
    return ["demo", "--output", tmp / "afile" / "demo"], tmp / "afile"


def c_demo_parent_readonly(tmp, data, mp):
    (tmp / "ro").mkdir()
    _deny(mp, tmp / "ro", os.W_OK)
    return ["demo", "--output", tmp / "ro" / "a" / "demo"], tmp / "ro"


def c_demo_outputs_exist(tmp, data, mp):
    (tmp / "demo").mkdir()
    (tmp / "demo" / "131_02_walk.jmoc").write_bytes(b"keep me")
    return ["demo", "--output", tmp / "demo"], (tmp / "demo" / "131_02_walk.jmoc", "--force")


def c_amc_without_asf(tmp, data, mp):
    amc = tmp / "09_06_run.amc"
    shutil.copyfile(RUN_AMC, amc)
    return ["compress", amc, tmp / "out.jmoc"], (amc, "--skeleton SUBJECT.asf")


def c_asf_as_input(tmp, data, mp):
    asf = tmp / "09.asf"
    shutil.copyfile(RUN_ASF, asf)
    return ["compress", asf, tmp / "out.jmoc"], (asf, f"--skeleton {asf}")


def c_read_oserror(tmp, data, mp):
    walk = _walk(tmp)

    def load(path, *args, **kwargs):
        raise OSError(errno.EIO, os.strerror(errno.EIO), str(path))

    mp.setattr(jaxmoc.io, "load", load)
    return ["info", walk], f"{walk}: {os.strerror(errno.EIO)}"


def c_write_oserror(tmp, data, mp):
    import types

    out = tmp / "out.jmoc"

    def encode_motion(motion, *args, **kwargs):
        return types.SimpleNamespace(data=b"x" * 100, settings=CodecSettings(), summary=lambda: "fake")

    def atomic_write(path, *args, **kwargs):  # the temporary file beside the output fills the disk
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(Path(path).parent / f".{Path(path).name}.k2j4.part"))

    mp.setattr(jaxmoc.api, "encode_motion", encode_motion)
    mp.setattr(jaxmoc.io, "atomic_write", atomic_write)
    return ["compress", _walk(tmp), out], f"{out}: {os.strerror(errno.ENOSPC)}"


def c_bvh_truncated_motion(tmp, data, mp):
    lines, start = _motion_lines(WALK)
    bad = tmp / "trunc.bvh"
    bad.write_text("".join(lines[: start + 600]))  # says 1247 frames, holds 600 (read with a warning, but --strict)
    return ["compress", "--strict", bad, tmp / "out.jmoc"], f"{bad}:"


def c_bvh_not_a_number(tmp, data, mp):
    lines, start = _motion_lines(WALK)
    values = lines[start + 7].split()
    values[2] = "abc"
    lines[start + 7] = " ".join(values) + "\n"
    bad = tmp / "nan.bvh"
    bad.write_text("".join(lines))
    return ["info", bad], f"{bad}:{start + 8}"


def c_jmoc_cut_to_10_bytes(tmp, data, mp):
    return ["decompress", _jmoc(tmp, data[:10]), tmp / "out.bvh"], tmp / "walk.jmoc"


def c_jmoc_flipped_byte(tmp, data, mp):
    flipped = bytearray(data)
    flipped[len(flipped) // 2] ^= 0x40
    jmoc = _jmoc(tmp, bytes(flipped))
    return ["decompress", jmoc, tmp / "out.bvh"], f"{jmoc} at byte"


def c_jmoc_empty(tmp, data, mp):
    return ["info", _jmoc(tmp, b"")], tmp / "walk.jmoc"


# Hostile inputs of the readers (their parser-level cases are in test_bvh and test_asfamc), here
# through the CLI: the one line names the file and the line, ``info`` reads only, and ``compress``
# refuses before any work.

def _bvh_frames_99999999999(tmp):
    lines, start = _motion_lines(WALK)
    assert lines[start - 2].startswith("Frames:")
    lines[start - 2] = "Frames: 99999999999\n"
    bad = tmp / "frames.bvh"
    bad.write_text("".join(lines[: start + 2]))  # two frame lines
    return bad, (f"{bad}:{start + 2}: ", "declared 99999999999 frames but the file has 2 frame lines")


def _bvh_frame_1e308(tmp):
    lines, start = _motion_lines(WALK)
    values = lines[start + 4].split()
    values[3] = "1e308"  # frame 4, Hips Zrotation
    lines[start + 4] = " ".join(values) + "\n"
    bad = tmp / "frame1e308.bvh"
    bad.write_text("".join(lines))
    return bad, (f"{bad}:{start + 5}: ", "frame 4 holds 1e+308, out of range", "(Hips Zrotation)")


def c_bvh_frames_99999999999(tmp, data, mp):
    bad, named = _bvh_frames_99999999999(tmp)
    return ["info", "--strict", bad], named


def c_bvh_frames_99999999999_compress(tmp, data, mp):
    bad, named = _bvh_frames_99999999999(tmp)
    return ["compress", "--strict", bad, tmp / "out.jmoc"], named


def c_bvh_frame_1e308(tmp, data, mp):
    bad, named = _bvh_frame_1e308(tmp)
    return ["info", bad], named


def c_bvh_frame_1e308_compress(tmp, data, mp):
    bad, named = _bvh_frame_1e308(tmp)
    return ["compress", bad, tmp / "out.jmoc"], named


def c_bvh_offset_1e308(tmp, data, mp):
    text = WALK.read_text()
    line = line_is(text, "OFFSET 1.24777 -1.64261 0.71711")  # LeftHip's
    bad = tmp / "offset1e308.bvh"
    bad.write_text(with_line(text, line, "\t\t\tOFFSET 1.24777 1e308 0.71711"))
    return ["info", bad], (f"{bad}:{line}: ", "OFFSET: 1e+308 is out of range")


def c_bvh_duplicate_joint_name(tmp, data, mp):
    text = WALK.read_text()
    first, second = line_is(text, "JOINT LHipJoint"), line_is(text, "JOINT LeftHip")
    bad = tmp / "dup.bvh"
    bad.write_text(with_line(text, second, "\t\tJOINT LHipJoint"))
    return ["info", bad], (f"{bad}:{second}: ", f"duplicate joint name 'LHipJoint' (first at line {first})")


def c_asf_hierarchy_cycle(tmp, data, mp):
    text = RUN_ASF.read_text().replace("root lhipjoint rhipjoint lowerback", "root rhipjoint lowerback")
    end = [i for i, l in enumerate(text.splitlines(), start=1) if l.strip() == "end"][-1]  # the :hierarchy's
    asf, amc = tmp / "09.asf", tmp / "09_06_run.amc"
    asf.write_text(with_line(text, end, "    ltoes lhipjoint\n  end"))
    shutil.copyfile(RUN_AMC, amc)
    return ["info", amc, "--skeleton", asf], (f"{asf}:{end}: ", "cycle: lhipjoint -> lfemur -> ltibia -> lfoot -> ltoes -> lhipjoint")


def _run_amc_with(tmp, edit):
    asf, amc = tmp / "09.asf", tmp / "09_06_run.amc"
    shutil.copyfile(RUN_ASF, asf)
    amc.write_text(edit(RUN_AMC.read_text()))
    return amc, asf


def c_amc_bone_twice_in_a_frame(tmp, data, mp):
    rtibia = [i for i, l in enumerate(RUN_AMC.read_text().splitlines(), start=1) if l.startswith("rtibia ")][0]
    amc, asf = _run_amc_with(tmp, lambda t: with_line(t, rtibia, t.splitlines()[rtibia - 1] + "\n" + t.splitlines()[rtibia - 1]))
    return (["info", amc, "--skeleton", asf],
            (f"{amc}:{rtibia + 1}: ", f"bone 'rtibia' is listed twice in frame 1 (first at line {rtibia})"))


def c_amc_frame_numbers_skip(tmp, data, mp):
    third = line_is(RUN_AMC.read_text(), "3")
    amc, asf = _run_amc_with(tmp, lambda t: with_line(t, third, "4"))  # frames 1, 2, 4
    return ["info", amc, "--skeleton", asf], (f"{amc}:{third}: ", "frame number 4 after frame 2 skips")


def c_many_files_whose_names_differ_only_in_case(tmp, data, mp):
    """A case-blind disk would write both to one file: refused before any work."""
    (tmp / "a").mkdir()
    (tmp / "b").mkdir()
    first, second = tmp / "a" / "Walk.bvh", tmp / "b" / "walk.bvh"
    shutil.copyfile(WALK, first)
    shutil.copyfile(WALK, second)
    return ["compress", first, second, "--output-dir", tmp / "out"], (str(second), "different names")


def c_many_files_into_a_folder_that_is_a_file(tmp, data, mp):
    (tmp / "out").write_text("a file")
    return ["compress", _walk(tmp), "--output-dir", tmp / "out"], (str(tmp / "out"), "not a directory")


def c_many_files_one_output_exists(tmp, data, mp):
    (tmp / "out").mkdir()
    (tmp / "out" / "walk.jmoc").write_bytes(b"keep")
    return ["compress", _walk(tmp), "--output-dir", tmp / "out"], (str(tmp / "out" / "walk.jmoc"), "--force")


def c_many_files_without_a_folder(tmp, data, mp):
    return ["decompress", _jmoc(tmp, data), _jmoc(tmp, data, "b.jmoc"), _jmoc(tmp, data, "c.jmoc")], \
        "IN OUT, or IN... --output-dir DIR"


def c_view_suffix(tmp, data, mp):
    return ["view", _jmoc(tmp, data), "-o", tmp / "page.png"], (str(tmp / "page.png"), "must end in .html")


def c_view_default_page_exists(tmp, data, mp):
    (tmp / "walk.html").write_text("keep")  # the default page name, in the current folder
    return ["view", _jmoc(tmp, data)], ("walk.html", "--force")


def c_view_page_is_the_original(tmp, data, mp):
    walk = _walk(tmp)
    return ["view", _jmoc(tmp, data), "--compare", walk, "-o", walk], (str(walk), "input")


def c_view_dir_readonly(tmp, data, mp):
    (tmp / "ro").mkdir()
    _deny(mp, tmp / "ro", os.W_OK)
    return ["view", _jmoc(tmp, data), "-o", tmp / "ro" / "page.html"], tmp / "ro"


def c_view_input_missing(tmp, data, mp):
    return ["view", tmp / "gone.jmoc"], tmp / "gone.jmoc"


def c_view_jmoc_flipped_byte(tmp, data, mp):
    flipped = bytearray(data)
    flipped[len(flipped) // 2] ^= 0x40
    jmoc = _jmoc(tmp, bytes(flipped))
    return ["view", jmoc], f"{jmoc} at byte"


def c_view_original_truncated(tmp, data, mp):
    lines, start = _motion_lines(WALK)
    bad = tmp / "trunc.bvh"
    bad.write_text("".join(lines[: start + 600]))  # says 1247 frames, holds 600
    return ["view", _jmoc(tmp, data), "--strict", "--compare", bad], f"{bad}:"


def c_view_original_of_another_skeleton(tmp, data, mp):
    amc, asf = _run_amc_with(tmp, lambda t: t)
    return ["view", _jmoc(tmp, data), "--compare", amc], (f"{amc}: its joint 0 is 'root'", "'Hips'")


def c_view_original_with_other_frames(tmp, data, mp):
    short = tmp / "walk1000.bvh"
    jaxmoc.save(jaxmoc.load(WALK).slice(0, 1000), short)
    return ["view", _jmoc(tmp, data), "--compare", short], (f"{short}: 1000 frames", "has 1247")


def c_view_jmoc_as_original(tmp, data, mp):
    jmoc = _jmoc(tmp, data)
    return ["view", jmoc, "--compare", jmoc], (str(jmoc), "is a motion file")


def c_view_frames_outside(tmp, data, mp):
    return ["view", _jmoc(tmp, data), "--frames", "1200", "1300"], "--frames 1200 1300: not inside the clip's 0..1247"


def c_view_too_long_for_a_page(tmp, data, mp):
    mp.setattr(jaxmoc.viewer, "MAX_POINT_FRAMES", 1000)  # refused from the header, before the decode
    jmoc = _jmoc(tmp, data)
    return ["view", jmoc], (f"{jmoc}: 1247 frames of 38 points is too long", "--frames START STOP")


def c_view_error_scale_negative(tmp, data, mp):
    return ["view", _jmoc(tmp, data), "--compare", _walk(tmp), "--error-scale", "-2"], "--error-scale must be a positive"


def _library(tmp, data, name="lib.jmlib"):
    from jaxmoc.library import library_bytes

    p = tmp / name
    p.write_bytes(library_bytes([("walk", "walk.bvh", data)]))
    return p


def c_pack_suffix(tmp, data, mp):
    return ["pack", _walk(tmp), "-o", tmp / "lib.zip"], (str(tmp / "lib.zip"), "must end in .jmlib")


def c_pack_output_exists(tmp, data, mp):
    (tmp / "lib.jmlib").write_bytes(b"keep")
    return ["pack", _walk(tmp), "-o", tmp / "lib.jmlib"], (str(tmp / "lib.jmlib"), "--force")


def c_pack_two_clips_of_one_name(tmp, data, mp):
    (tmp / "a").mkdir()
    (tmp / "b").mkdir()
    shutil.copyfile(WALK, tmp / "a" / "walk.bvh")
    shutil.copyfile(WALK, tmp / "b" / "Walk.bvh")
    return ["pack", tmp / "a", tmp / "b", "-o", tmp / "lib.jmlib"], (str(tmp / "b" / "Walk.bvh"), "different names")


def c_pack_folder_without_motion(tmp, data, mp):
    (tmp / "empty").mkdir()
    (tmp / "empty" / "notes.txt").write_text("no motion here")
    return ["pack", tmp / "empty", "-o", tmp / "lib.jmlib"], (str(tmp / "empty"), "no .bvh or .amc files")


def c_pack_input_missing(tmp, data, mp):
    return ["pack", tmp / "gone.bvh", "-o", tmp / "lib.jmlib"], tmp / "gone.bvh"


def c_pack_on_workers_without_dask(tmp, data, mp):
    import importlib.util

    real = importlib.util.find_spec
    mp.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "distributed" else real(name, *a))
    return ["pack", _walk(tmp), "-o", tmp / "lib.jmlib", "--workers", "2"], "pip install 'jaxmoc[library]'"


def c_pack_amc_without_its_asf(tmp, data, mp):
    amc = tmp / "09_06_run.amc"
    shutil.copyfile(RUN_AMC, amc)  # no ASF beside it, none given
    return ["pack", amc, "-o", tmp / "lib.jmlib"], (str(amc), "--skeleton SUBJECT.asf")


def c_pack_workers_and_scheduler(tmp, data, mp):
    return ["pack", _walk(tmp), "-o", tmp / "lib.jmlib", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "not both"


def c_pack_parts_name_is_a_folder_of_the_users(tmp, data, mp):
    (tmp / "lib.jmlib.parts" / "sub").mkdir(parents=True)
    (tmp / "lib.jmlib.parts" / "thesis.tex").write_text("years of work")
    (tmp / "lib.jmlib.parts" / "sub" / "data.csv").write_text("1,2,3")
    return ["pack", _walk(tmp), "-o", tmp / "lib.jmlib"], (str(tmp / "lib.jmlib.parts"), "not made by jaxmoc pack")


def c_pack_input_is_the_parts_folder(tmp, data, mp):
    (tmp / "lib.jmlib.parts").mkdir()
    shutil.copyfile(WALK, tmp / "lib.jmlib.parts" / "walk.bvh")
    return ["pack", tmp / "lib.jmlib.parts", "-o", tmp / "lib.jmlib"], (str(tmp / "lib.jmlib.parts"), "not made by")


def c_pack_parts_name_is_a_symlink(tmp, data, mp):
    (tmp / "elsewhere").mkdir()
    (tmp / "elsewhere" / "walk.jmoc").write_bytes(b"someone's file")
    (tmp / "elsewhere" / "walk.key").write_text("someone's key")
    (tmp / "elsewhere" / ".jaxmoc-pack-parts").write_text("even with a marker inside")
    os.symlink(tmp / "elsewhere", tmp / "lib.jmlib.parts")
    return ["pack", _walk(tmp), "-o", tmp / "lib.jmlib"], (str(tmp / "lib.jmlib.parts"), "symbolic link")


def c_pack_parts_name_is_a_file(tmp, data, mp):
    (tmp / "lib.jmlib.parts").write_text("notes")
    return ["pack", _walk(tmp), "-o", tmp / "lib.jmlib"], (str(tmp / "lib.jmlib.parts"), "not made by")


def c_pack_negative_workers(tmp, data, mp):
    return ["pack", _walk(tmp), "-o", tmp / "lib.jmlib", "--workers", "-1"], "--workers must be 0"


def c_ls_index_corrupt(tmp, data, mp):
    lib = _library(tmp, data)
    raw = bytearray(lib.read_bytes())
    raw[-70] ^= 0x5A
    lib.write_bytes(bytes(raw))
    return ["ls", lib], (f"{lib} at byte", "the index is corrupt")


def c_ls_not_a_library(tmp, data, mp):
    return ["ls", _jmoc(tmp, data)], ("walk.jmoc at byte 0", "not a .jmlib library")


def c_unpack_unknown_clip(tmp, data, mp):
    return ["unpack", _library(tmp, data), "--clip", "jump", "-O", tmp / "out"], ("no clip named 'jump'", "jaxmoc ls")


def c_unpack_frames_outside(tmp, data, mp):
    return ["unpack", _library(tmp, data), "--frames", "0", "5000", "-O", tmp / "out"], "--frames 0 5000: not inside"


def c_unpack_output_exists(tmp, data, mp):
    (tmp / "out").mkdir()
    (tmp / "out" / "walk.bvh").write_text("keep")
    return ["unpack", _library(tmp, data), "-O", tmp / "out"], (str(tmp / "out" / "walk.bvh"), "--force")


CASES = {name[2:].replace("_", "-"): case for name, case in dict(globals()).items() if name.startswith("c_")}


def _tree(root: Path) -> dict:
    """Every path under ``root`` with its bytes (or link target) and mode: what must not change."""
    tree = {}
    for folder, dirs, files in os.walk(root):
        for name in dirs + files:
            p = Path(folder) / name
            st = os.lstat(p)
            if p.is_symlink():
                content = ("link", os.readlink(p))
            elif p.is_dir():
                content = "dir"
            else:
                content = p.read_bytes()
            tree[str(p.relative_to(root))] = (content, st.st_mode)
    return tree


@pytest.mark.parametrize("case", CASES.values(), ids=CASES.keys())
def test_error_is_one_line_and_nothing_is_written(case, tmp_path, jmoc_bytes, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    argv, named = case(tmp_path, jmoc_bytes, monkeypatch)
    before = _tree(tmp_path)
    code = jaxmoc.cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert code == 2, (out, err)
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert err.startswith("jaxmoc: error: "), err
    for words in named if isinstance(named, tuple) else (named,):
        assert str(words) in err, err
    assert "Traceback" not in err and "skeleton=" not in err and "force=True" not in err, err
    assert out == ""
    after = _tree(tmp_path)
    assert after == before, f"files changed: {sorted(set(after) ^ set(before)) or 'contents or modes'}"


def test_a_real_terminal_sees_no_traceback(tmp_path):
    walk = _walk(tmp_path)
    (tmp_path / "d.jmoc").mkdir()
    env = dict(os.environ, JAXMOC_CACHE=CACHE)
    r = subprocess.run([sys.executable, "-m", "jaxmoc", "compress", str(walk), str(tmp_path / "d.jmoc"), "--force"],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("jaxmoc: error: ") and "d.jmoc" in r.stderr, r.stderr
    assert r.stdout == "" and sorted(p.name for p in tmp_path.iterdir()) == ["d.jmoc", "walk.bvh"]
    assert walk.read_bytes() == WALK.read_bytes()


@pytest.fixture
def fake_encode(monkeypatch):
    """``compress`` without the encode: the CLI's own path checks and the real atomic write."""
    import types

    def encode_motion(motion, *args, **kwargs):
        return types.SimpleNamespace(data=b"jmoc bytes", settings=CodecSettings(), summary=lambda: "fake")

    monkeypatch.setattr(jaxmoc.api, "encode_motion", encode_motion)


@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_outputs_respect_the_umask(umask, fake_encode, tmp_path, capsys):
    out = tmp_path / "out.jmoc"
    old = os.umask(umask)
    try:
        assert jaxmoc.cli.main(["compress", str(_walk(tmp_path)), str(out)]) == 0
    finally:
        os.umask(old)
    assert out.read_bytes() == b"jmoc bytes" and (out.stat().st_mode & 0o777) == 0o666 & ~umask
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.jmoc", "walk.bvh"]


def test_force_keeps_the_mode_of_the_file_it_replaces(fake_encode, tmp_path, capsys):
    out = tmp_path / "out.jmoc"
    out.write_bytes(b"old")
    out.chmod(0o640)
    assert jaxmoc.cli.main(["compress", str(_walk(tmp_path)), str(out), "--force"]) == 0
    assert out.read_bytes() == b"jmoc bytes" and (out.stat().st_mode & 0o777) == 0o640
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.jmoc", "walk.bvh"]


def test_info_reads_a_bvh_with_a_utf8_bom(tmp_path, capsys):
    bom = tmp_path / "bom.bvh"
    bom.write_bytes(b"\xef\xbb\xbf" + WALK.read_bytes())
    assert jaxmoc.cli.main(["info", str(bom)]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    assert out.startswith(f"{bom}\n") and "  frames      1247 at 120.000 fps" in out, out


def test_demo_runs_again_over_its_own_folder_and_nowhere_else(tmp_path, monkeypatch, capsys):
    """A second ``jaxmoc demo`` rewrites the folder the first made (its marker inside); a folder
    of the user's with a file of the demo's name still needs ``--force``. The rate control, the
    decode and the measures are stand-ins here: the folder's ownership is what is tested."""
    import types

    import jaxmoc.api
    import jaxmoc.codec
    import jaxmoc.rate

    walk = jaxmoc.load(WALK)
    chosen = types.SimpleNamespace(encoded=types.SimpleNamespace(data=b"jmoc bytes", settings=CodecSettings()), trials=[])
    monkeypatch.setattr(jaxmoc.rate, "choose_settings", lambda *a, **k: chosen)
    monkeypatch.setattr(jaxmoc.codec, "decode", lambda *a, **k: types.SimpleNamespace(motion=walk))
    monkeypatch.setattr(jaxmoc.api, "evaluate", lambda *a, **k: {"frames": walk.num_frames})
    demo = tmp_path / "demo"
    for _ in range(2):
        assert jaxmoc.cli.main(["demo", "--output", str(demo)]) == 0, capsys.readouterr().err
    assert sorted(p.name for p in demo.iterdir()) == [".jaxmoc-demo", "131_02_walk.jmoc", "131_02_walk_decoded.bvh"]
    assert (demo / "131_02_walk.jmoc").read_bytes() == b"jmoc bytes"
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "131_02_walk.jmoc").write_bytes(b"keep me")
    assert jaxmoc.cli.main(["demo", "--output", str(theirs)]) == 2
    assert "--force" in capsys.readouterr().err and (theirs / "131_02_walk.jmoc").read_bytes() == b"keep me"
