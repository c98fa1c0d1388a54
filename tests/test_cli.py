"""The command line end to end in subprocesses, on the bundled sample."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import jaxmoc
import jaxmoc.cli
from jaxmoc.metrics import distortion

from helpers import ROOT


def run(*args, env=None):
    e = dict(os.environ, JAXMOC_CACHE=os.environ.get("JAXMOC_CACHE", str(ROOT / ".jax_cache")))
    return subprocess.run([sys.executable, "-m", "jaxmoc", *map(str, args)], capture_output=True, text=True, env=e)


def run_here(capsys, *args):
    """``jaxmoc ARGS`` in this process (its compiled programs kept): what :func:`run` returns."""
    import types

    capsys.readouterr()
    code = jaxmoc.cli.main([str(a) for a in args])
    out, err = capsys.readouterr()
    return types.SimpleNamespace(returncode=code, stdout=out, stderr=err)


@pytest.fixture(scope="module")
def compressed(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cli")
    out = folder / "walk.jmoc"
    r = run("compress", jaxmoc.sample_path("walk"), out, "-k", 12, "--drop-levels", 3, "--step", 2)
    assert r.returncode == 0, r.stderr
    assert "ratio" in r.stdout
    return folder, out


def test_compress_info_decompress(compressed):
    folder, jmoc = compressed
    info = run("info", jmoc)
    assert info.returncode == 0 and "1247 at 120.000 fps" in info.stdout and "k = 12" in info.stdout
    bvh = folder / "walk.bvh"
    r = run("decompress", jmoc, bvh)
    assert r.returncode == 0, r.stderr
    original = jaxmoc.load(jaxmoc.sample_path("walk"))
    decoded = jaxmoc.load(bvh)
    assert decoded.skeleton.same_hierarchy(original.skeleton) and decoded.num_frames == original.num_frames
    assert distortion(jaxmoc.global_positions(original), jaxmoc.global_positions(decoded)) < 6.0


def test_outputs_are_never_overwritten_without_force(compressed):
    folder, jmoc = compressed
    before = jmoc.read_bytes()
    r = run("compress", jaxmoc.sample_path("run"), jmoc, "-k", 8)
    assert r.returncode == 2 and "--force" in r.stderr and jmoc.read_bytes() == before
    target = folder / "exists.bvh"
    target.write_text("keep me")
    r = run("decompress", jmoc, target)
    assert r.returncode == 2 and target.read_text() == "keep me"


def test_corrupt_jmoc_fails_cleanly(compressed):
    folder, jmoc = compressed
    data = bytearray(jmoc.read_bytes())
    data[len(data) // 2] ^= 0x40
    bad = folder / "bad.jmoc"
    bad.write_bytes(bytes(data))
    out = folder / "never.bvh"
    r = run("decompress", bad, out)
    assert r.returncode == 2 and "byte" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists() and not list(folder.glob("*.part"))
    trunc = folder / "trunc.jmoc"
    trunc.write_bytes(bytes(data[:40]))
    r = run("info", trunc)
    assert r.returncode == 2 and "Traceback" not in r.stderr


def test_eval_json_has_every_field(compressed):
    # the same skeleton and settings as the compress fixture: the compiled solve comes from the cache
    r = run("eval", jaxmoc.sample_path("walk"), "--json", "-k", 12, "--drop-levels", 3, "--step", 2)
    assert r.returncode == 0, r.stderr
    row = json.loads(r.stdout.strip().splitlines()[-1])
    for key in ("file", "frames", "joints", "channels", "geodesics", "raw_bytes", "compressed_bytes", "ratio",
                "bits_per_frame", "distortion", "mean_error_cm", "max_error_cm", "end_joint_max_error_cm",
                "jitter_cm", "decode_ms_per_frame", "compile_s", "encode_s", "foot_skate_cm_per_s"):
        assert key in row, key
    assert row["frames"] == 1247 and row["ratio"] == pytest.approx(row["raw_bytes"] / row["compressed_bytes"])
    assert 0 < row["distortion"] < 20 and np.isfinite(row["decode_ms_per_frame"])


def test_edit_offset_root(compressed):
    """The edit verb end to end (pinning itself is tested in-process in test_editing)."""
    folder, jmoc = compressed
    out = folder / "moved.bvh"
    r = run("edit", jmoc, out, "--offset-root", 0, 0, 50, "--frames", 0, 1247, "--blend", 0)
    assert r.returncode == 0, r.stderr
    plain = jaxmoc.load(jaxmoc.sample_path("walk"))
    moved = jaxmoc.load(out)
    assert moved.num_frames == 1247
    shift = (moved.root_positions - plain.root_positions).mean(axis=0) * plain.skeleton.cm_per_unit
    np.testing.assert_allclose(shift, [0, 0, 50], atol=2.0)
    r = run("edit", jmoc, out, "--offset-root", 0, 0, 50)
    assert r.returncode == 2 and "--force" in r.stderr


def test_an_error_bounded_file_from_the_command_line(tmp_path):
    out = tmp_path / "walk.jmoc"
    r = run("compress", jaxmoc.sample_path("walk"), out, "--max-error-cm", 2, "--representation", "bounded")
    assert r.returncode == 0, r.stderr
    assert "error-bounded" in r.stdout and "within 2 cm" in r.stdout
    info = run("info", out)
    assert info.returncode == 0 and "format version 4" in info.stdout and "within 2 cm" in info.stdout
    r = run("decompress", out, tmp_path / "walk.bvh")
    assert r.returncode == 0, r.stderr
    from jaxmoc.kinematics import reference_positions

    original = jaxmoc.load(jaxmoc.sample_path("walk"))
    decoded = jaxmoc.load(tmp_path / "walk.bvh")
    errors = np.sqrt(np.sum((reference_positions(decoded) - reference_positions(original)) ** 2, -1))
    # the BVH text holds angles to its printed precision: the promise is on the decoded motion, and
    # the written file stays within a hair of it
    assert errors.max() * original.skeleton.cm_per_unit <= 2.0 + 1e-3


def test_many_files_in_one_call_each_to_its_name_in_the_folder(compressed, tmp_path, capsys, monkeypatch):
    """``compress IN... --output-dir DIR`` and ``decompress IN... --output-dir DIR`` in one process:
    every file written under its own name and format, a bad input reported on one line while the
    others are written (status 2), clashing names refused before any work; no progress line
    when stderr is not a terminal."""
    folder, walk_jmoc = compressed
    monkeypatch.setenv("JAXMOC_CACHE", os.environ.get("JAXMOC_CACHE", str(ROOT / ".jax_cache")))
    truncated = tmp_path / "cut.bvh"
    truncated.write_bytes(jaxmoc.sample_path("walk").read_bytes()[:3000])
    out = tmp_path / "jmoc"
    r = run_here(capsys, "compress", jaxmoc.sample_path("walk"), jaxmoc.sample_path("run"), "-O", out, "-k", 12, "--drop-levels", 3,
            "--step", 2)
    assert r.returncode == 0 and r.stderr == "", r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["09_06_run.jmoc", "131_02_walk.jmoc"]
    assert (out / "131_02_walk.jmoc").read_bytes() == walk_jmoc.read_bytes()  # as one call per file writes it
    r = run_here(capsys, "compress", truncated, jaxmoc.sample_path("walk"), "-O", tmp_path / "partial", "-k", 12,
            "--drop-levels", 3, "--step", 2)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and r.stderr.startswith(f"jaxmoc: error: {truncated}:")
    assert [p.name for p in (tmp_path / "partial").iterdir()] == ["131_02_walk.jmoc"]
    decoded = tmp_path / "decoded"
    r = run_here(capsys, "decompress", *sorted(out.iterdir()), "--output-dir", decoded, "--frames", 0, 100)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in decoded.iterdir()) == ["09_06_run.amc", "09_06_run.asf", "131_02_walk.bvh"]
    assert jaxmoc.load(decoded / "09_06_run.amc").num_frames == jaxmoc.load(decoded / "131_02_walk.bvh").num_frames == 100
    (tmp_path / "other").mkdir()
    twin = tmp_path / "other" / "131_02_walk.jmoc"
    twin.write_bytes(walk_jmoc.read_bytes())
    r = run_here(capsys, "decompress", out / "131_02_walk.jmoc", twin, "-O", tmp_path / "clash")
    assert r.returncode == 2 and "different names" in r.stderr and not (tmp_path / "clash").exists()
    r = run_here(capsys, "compress", jaxmoc.sample_path("walk"))
    assert r.returncode == 2 and "IN OUT, or IN... --output-dir DIR" in r.stderr
