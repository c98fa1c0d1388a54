"""Loading and saving by suffix: inputs checked, outputs atomic, modes kept, nothing overwritten without force."""

import os
import stat
import subprocess
import sys

import numpy as np
import pytest

import jaxmoc
from jaxmoc.errors import JaxmocError, MotionFormatError, MotionFormatWarning
from jaxmoc.io import SAMPLES, asfamc, atomic_write, bvh, check_input, check_output, files

from helpers import GOOD_BVH

RUN_AMC, RUN_ASF = SAMPLES["run"]
WALK = jaxmoc.sample_path("walk")



def one_line_error(kind, path, message, call):
    """``call()`` raises exactly ``kind``, one line, naming ``path``, matching ``message``."""
    with pytest.raises(kind, match=message) as info:
        call()
    assert type(info.value) is kind
    text = str(info.value)
    assert str(path) in text and "\n" not in text
    return info.value


@pytest.fixture
def small_motion():
    return bvh.parse_bvh(GOOD_BVH)


@pytest.fixture
def umask():
    """Set the process umask for one test: ``umask(0o027)``; restored afterwards."""
    old = os.umask(0o022)
    os.umask(old)

    def set_mask(mask):
        os.umask(mask)

    yield set_mask
    os.umask(old)


def mode(path):
    return stat.S_IMODE(os.stat(path).st_mode)


# ---------------------------------------------------------------- moved from test_io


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
    bvh_back = jaxmoc.load(out)
    assert bvh_back.num_frames == 5
    assert not list(tmp_path.glob("*.part")) and not list(tmp_path.glob(".*.part"))


def test_amc_saved_as_bvh_keeps_global_positions(tmp_path):
    m = jaxmoc.load(jaxmoc.sample_path("run"))
    jaxmoc.save(m, tmp_path / "run.bvh")
    b = jaxmoc.load(tmp_path / "run.bvh")
    np.testing.assert_allclose(jaxmoc.global_positions(b), jaxmoc.global_positions(m), atol=1e-3)


def test_cli_info_and_errors(tmp_path):
    ok = subprocess.run([sys.executable, "-m", "jaxmoc", "info", str(jaxmoc.sample_path("walk"))],
                        capture_output=True, text=True)
    assert ok.returncode == 0 and "1247" in ok.stdout and "31 (7 End Sites" in ok.stdout
    bad = tmp_path / "bad.bvh"
    bad.write_text(GOOD_BVH.replace("0 1 0 0 0 0 11 21 31", "0 1 0"))
    out = subprocess.run([sys.executable, "-m", "jaxmoc", "info", "--strict", str(bad)], capture_output=True, text=True)
    assert out.returncode == 2
    assert f"{bad}:20" in out.stderr and "Traceback" not in out.stderr
    missing = subprocess.run([sys.executable, "-m", "jaxmoc", "info", str(tmp_path / "nope.bvh")],
                             capture_output=True, text=True)
    assert missing.returncode == 2 and "no such file" in missing.stderr


# ---------------------------------------------------------------- unreadable input


def deny(monkeypatch, target, flag):
    """Make ``os.access(target, ...)`` fail for ``flag`` (tests run as root, who may read anything)."""
    real = os.access

    def access(path, mode, *args, **kwargs):
        if os.path.abspath(path) == os.path.abspath(target) and mode & flag:
            return False
        return real(path, mode, *args, **kwargs)

    monkeypatch.setattr(os, "access", access)


INPUT_CASES = ["missing", "directory", "unreadable", "fifo", "nul_byte", "under_a_file"]


def _bad_input(tmp_path, monkeypatch, case, suffix):
    path = tmp_path / f"clip{suffix}"
    if case == "missing":
        return path, "no such file"
    if case == "directory":
        path.mkdir()
        return path, "is a directory, not a file"
    if case == "unreadable":
        path.write_text(GOOD_BVH)
        deny(monkeypatch, path, os.R_OK)
        return path, "cannot read: permission denied"
    if case == "fifo":
        os.mkfifo(path)
        return path, "is not a regular file"
    if case == "nul_byte":
        return f"{tmp_path}/cl\0ip{suffix}", "not a usable path"
    if case == "under_a_file":
        (tmp_path / "afile").write_text("x")
        return tmp_path / "afile" / f"clip{suffix}", "no such file"
    raise KeyError(case)


@pytest.mark.parametrize("case", INPUT_CASES)
def test_load_bad_motion_path_is_one_jaxmoc_error(tmp_path, monkeypatch, case):
    path, message = _bad_input(tmp_path, monkeypatch, case, ".bvh")
    one_line_error(JaxmocError, str(path).replace("\0", "\\x00") if "\0" in str(path) else path, message,
                   lambda: jaxmoc.load(path))


@pytest.mark.parametrize("case", INPUT_CASES)
def test_load_bad_skeleton_path_is_one_jaxmoc_error(tmp_path, monkeypatch, case):
    path, message = _bad_input(tmp_path, monkeypatch, case, ".asf")
    shown = str(path).replace("\0", "\\x00") if "\0" in str(path) else path
    one_line_error(JaxmocError, shown, message, lambda: jaxmoc.load(RUN_AMC, path))


def test_check_input_accepts_a_readable_file():
    assert check_input(str(WALK)) == WALK


@pytest.mark.parametrize("reader", ["read_bvh", "read_asf", "read_amc"])
def test_readers_on_a_directory_give_motion_format_error(tmp_path, reader):
    path = tmp_path / "folder"
    path.mkdir()
    args = {"read_bvh": (path,), "read_asf": (path,), "read_amc": (path, jaxmoc.io.asfamc.read_asf(RUN_ASF))}[reader]
    module = bvh if reader == "read_bvh" else asfamc
    one_line_error(MotionFormatError, path, "is a directory, not a file", lambda: getattr(module, reader)(*args))


@pytest.mark.parametrize("error", [PermissionError(13, "Permission denied"), OSError(5, "Input/output error")])
def test_readers_turn_os_errors_into_one_line(tmp_path, monkeypatch, error):
    path = tmp_path / "clip.bvh"
    path.write_text(GOOD_BVH)

    def failing_open(*args, **kwargs):
        raise error

    monkeypatch.setattr(bvh, "open", failing_open, raising=False)
    one_line_error(MotionFormatError, path, f"cannot read: {error.strerror}", lambda: bvh.read_bvh(path))
    one_line_error(MotionFormatError, path, f"cannot read: {error.strerror}", lambda: asfamc.read_asf(path))


def test_binary_file_is_one_line(tmp_path):
    path = tmp_path / "clip.bvh"
    path.write_bytes(b"HIERARCHY\n\xff\xfe\x00garbage")
    one_line_error(MotionFormatError, path, "not a text file", lambda: jaxmoc.load(path, strict=True))
    with pytest.warns(MotionFormatWarning, match="byte 10 .* read as Windows-1252"):  # read so, then its NUL
        one_line_error(MotionFormatError, path, "control character U\\+0000", lambda: jaxmoc.load(path))


def test_amc_without_asf_asks_for_skeleton(tmp_path):
    path = tmp_path / "42_01.amc"
    path.write_text(RUN_AMC.read_text())
    one_line_error(MotionFormatError, path, r"pass skeleton='SUBJECT\.asf'", lambda: jaxmoc.load(path))


def test_asf_alone_says_how_to_load_it():
    one_line_error(JaxmocError, RUN_ASF, rf"load the AMC with skeleton='{RUN_ASF}'", lambda: jaxmoc.load(RUN_ASF))


def test_unknown_input_suffix(tmp_path):
    path = tmp_path / "clip.txt"
    path.write_text("x")
    one_line_error(JaxmocError, path, "unknown motion format '.txt'", lambda: jaxmoc.load(path))


@pytest.mark.parametrize("value", [0, -1.0, float("nan"), float("inf"), "two", True])
def test_load_refuses_bad_cm_per_unit(value):
    with pytest.raises(JaxmocError, match="unknown unit 'two'" if value == "two" else "cm_per_unit must be a positive number"):
        jaxmoc.load(WALK, cm_per_unit=value)


@pytest.mark.parametrize("value", [0, -0.01, float("nan")])
def test_load_refuses_bad_frame_time(value):
    with pytest.raises(JaxmocError, match="frame_time must be a positive number"):
        jaxmoc.load(RUN_AMC, RUN_ASF, frame_time=value)


# ---------------------------------------------------------------- outputs


@pytest.mark.parametrize("mask,expected", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664), (0o027, 0o640)])
def test_new_files_honour_the_umask(tmp_path, umask, mask, expected):
    umask(mask)
    atomic_write(tmp_path / "out.bin", b"data")
    assert mode(tmp_path / "out.bin") == expected


@pytest.mark.parametrize("existing", [0o644, 0o600, 0o640, 0o755])
def test_force_keeps_the_existing_mode(tmp_path, umask, existing):
    umask(0o077)
    out = tmp_path / "out.bin"
    out.write_bytes(b"old")
    os.chmod(out, existing)
    atomic_write(out, b"new", force=True)
    assert out.read_bytes() == b"new" and mode(out) == existing


def test_save_honours_the_umask(tmp_path, umask, small_motion):
    umask(0o022)
    written = jaxmoc.save(jaxmoc.load(RUN_AMC, RUN_ASF), tmp_path / "run.amc")
    assert [mode(p) for p in written] == [0o644, 0o644]
    jaxmoc.save(small_motion, tmp_path / "small.bvh")
    assert mode(tmp_path / "small.bvh") == 0o644


OUTPUT_CASES = ["missing_directory", "is_a_directory", "is_a_directory_force", "parent_is_a_file",
                "unwritable_directory", "exists", "fifo_force", "dangling_symlink"]


def _bad_output(tmp_path, monkeypatch, case):
    """(path, force, message) of an output that must be refused before anything is written."""
    if case == "missing_directory":
        return tmp_path / "no" / "such" / "out.bvh", False, r"the output directory .*no/such does not exist"
    if case in ("is_a_directory", "is_a_directory_force"):
        (tmp_path / "out.bvh").mkdir()
        return tmp_path / "out.bvh", case.endswith("force"), "is a directory; give the name of a file"
    if case == "parent_is_a_file":
        (tmp_path / "afile").write_text("x")
        return tmp_path / "afile" / "out.bvh", False, "afile is not a directory"
    if case == "unwritable_directory":
        (tmp_path / "ro").mkdir()
        deny(monkeypatch, tmp_path / "ro", os.W_OK)
        return tmp_path / "ro" / "out.bvh", True, "the output directory .*ro is not writable"
    if case == "exists":
        (tmp_path / "out.bvh").write_text("keep me")
        return tmp_path / "out.bvh", False, r"file exists; pass force=True to overwrite it"
    if case == "fifo_force":
        os.mkfifo(tmp_path / "out.bvh")
        return tmp_path / "out.bvh", True, "exists and is not a regular file"
    if case == "dangling_symlink":
        os.symlink(tmp_path / "nowhere", tmp_path / "out.bvh")
        return tmp_path / "out.bvh", False, "file exists"
    raise KeyError(case)


def _snapshot(folder):
    return sorted((str(p.relative_to(folder)), p.is_file() and not p.is_symlink() and p.read_bytes())
                  for p in folder.rglob("*") if not stat.S_ISFIFO(os.lstat(p).st_mode))


@pytest.mark.parametrize("case", OUTPUT_CASES)
def test_check_output_refuses(tmp_path, monkeypatch, case):
    path, force, message = _bad_output(tmp_path, monkeypatch, case)
    one_line_error(JaxmocError, path, message, lambda: check_output(path, force))


@pytest.mark.parametrize("case", OUTPUT_CASES)
def test_atomic_write_refuses_before_writing(tmp_path, monkeypatch, case):
    path, force, message = _bad_output(tmp_path, monkeypatch, case)
    before = _snapshot(tmp_path)
    one_line_error(JaxmocError, path, message, lambda: atomic_write(path, b"data", force))
    assert _snapshot(tmp_path) == before


@pytest.mark.parametrize("case", OUTPUT_CASES)
def test_save_refuses_before_writing(tmp_path, monkeypatch, case, small_motion):
    path, force, message = _bad_output(tmp_path, monkeypatch, case)
    before = _snapshot(tmp_path)
    one_line_error(JaxmocError, path, message, lambda: jaxmoc.save(small_motion, path, force=force))
    assert _snapshot(tmp_path) == before


def test_check_output_accepts_a_new_file_and_force(tmp_path):
    assert check_output(str(tmp_path / "new.bvh")) == tmp_path / "new.bvh"
    (tmp_path / "old.bvh").write_text("x")
    assert check_output(tmp_path / "old.bvh", force=True) == tmp_path / "old.bvh"


def test_check_output_in_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert str(check_output("out.bvh")) == "out.bvh"
    atomic_write("out.bvh", "text")
    assert (tmp_path / "out.bvh").read_text() == "text"


SAME_CASES = ["same_path", "relative_spelling", "symlink_to_input", "hard_link", "neither_exists"]


def _same_as_input(tmp_path, monkeypatch, case):
    src = tmp_path / "X.bvh"
    if case != "neither_exists":
        src.write_text(GOOD_BVH)
    if case == "same_path":
        return src, src
    if case == "relative_spelling":
        (tmp_path / "sub").mkdir()
        monkeypatch.chdir(tmp_path / "sub")
        return "../X.bvh", src
    if case == "symlink_to_input":
        os.symlink(src, tmp_path / "link.bvh")
        return tmp_path / "link.bvh", src
    if case == "hard_link":
        os.link(src, tmp_path / "other.bvh")
        return tmp_path / "other.bvh", src
    if case == "neither_exists":
        return tmp_path / "sub" / ".." / "X.bvh", src
    raise KeyError(case)


@pytest.mark.parametrize("case", SAME_CASES)
def test_output_may_never_be_an_input_even_with_force(tmp_path, monkeypatch, case):
    out, src = _same_as_input(tmp_path, monkeypatch, case)
    if case == "neither_exists":
        (tmp_path / "sub").mkdir()
    one_line_error(JaxmocError, out, "is the input file", lambda: check_output(out, True, inputs=[src]))
    one_line_error(JaxmocError, out, "is the input file", lambda: atomic_write(out, b"x", True, inputs=[src]))
    if src.exists():
        assert src.read_text() == GOOD_BVH


def test_compressing_a_file_onto_itself_keeps_the_source(tmp_path, small_motion):
    src = tmp_path / "X.bvh"
    src.write_text(GOOD_BVH)
    one_line_error(JaxmocError, src, "is the input file",
                   lambda: jaxmoc.save(small_motion, src, force=True, inputs=[src]))
    assert src.read_text() == GOOD_BVH


def test_save_amc_onto_its_input_asf_is_refused(tmp_path):
    m = jaxmoc.load(RUN_AMC, RUN_ASF)
    asf = tmp_path / "run.asf"
    asf.write_text(RUN_ASF.read_text())
    one_line_error(JaxmocError, asf, "is the input file",
                   lambda: jaxmoc.save(m, tmp_path / "run.amc", force=True, inputs=[RUN_AMC, asf]))
    assert not (tmp_path / "run.amc").exists()


def test_save_amc_checks_both_outputs_before_writing(tmp_path):
    m = jaxmoc.load(RUN_AMC, RUN_ASF)
    (tmp_path / "copy.asf").write_text("keep")
    one_line_error(JaxmocError, tmp_path / "copy.asf", "file exists", lambda: jaxmoc.save(m, tmp_path / "copy.amc"))
    assert not (tmp_path / "copy.amc").exists() and (tmp_path / "copy.asf").read_text() == "keep"


@pytest.mark.parametrize("name", ["out.txt", "out", "out.bvh.gz"])
def test_save_unknown_suffix_writes_nothing(tmp_path, small_motion, name):
    one_line_error(JaxmocError, tmp_path / name, "unknown output format", lambda: jaxmoc.save(small_motion, tmp_path / name))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("step", ["link", "replace", "write"])
def test_a_failed_write_leaves_nothing_behind(tmp_path, monkeypatch, step):
    out = tmp_path / "out.bin"
    force = step == "replace"
    if force:
        out.write_bytes(b"old")

    def fail(*args, **kwargs):
        raise OSError(28, "No space left on device")

    if step == "write":
        monkeypatch.setattr(os, "fsync", fail)
    else:
        monkeypatch.setattr(os, step, fail)
    one_line_error(JaxmocError, out, "cannot write: No space left on device", lambda: atomic_write(out, b"new", force))
    assert [p.name for p in tmp_path.iterdir()] == (["out.bin"] if force else [])
    if force:
        assert out.read_bytes() == b"old"


def test_no_hard_links_falls_back_to_rename(tmp_path, monkeypatch):
    def no_links(*args, **kwargs):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "link", no_links)
    atomic_write(tmp_path / "out.bin", b"data")
    assert (tmp_path / "out.bin").read_bytes() == b"data" and len(list(tmp_path.iterdir())) == 1


def test_a_file_appearing_after_the_check_is_not_replaced(tmp_path, monkeypatch):
    out = tmp_path / "out.bin"
    real = files.check_output

    def check_then_race(*args, **kwargs):
        result = real(*args, **kwargs)
        out.write_bytes(b"someone else's")
        return result

    monkeypatch.setattr(files, "check_output", check_then_race)
    one_line_error(JaxmocError, out, "file exists", lambda: atomic_write(out, b"ours"))
    assert out.read_bytes() == b"someone else's" and len(list(tmp_path.iterdir())) == 1


def test_long_names_are_written(tmp_path):
    out = tmp_path / ("x" * 250 + ".bvh")
    atomic_write(out, "text")
    assert out.read_text() == "text"
