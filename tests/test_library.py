"""Motion libraries (``.jmlib``): pack, list, read one clip by its byte range, refuse corruption."""

from __future__ import annotations

import hashlib
import io
import json
import shutil
import struct
import zlib

import numpy as np
import pytest

import jaxmoc
import jaxmoc.cli
from jaxmoc.codec import CodecSettings
from jaxmoc.errors import JmocFormatError
from jaxmoc.library import _FOOTER, FOOTER_MAGIC, Library, library_bytes
from jaxmoc.packing import PARTS_MARKER

from helpers import data_file

SETTINGS = ["-k", "8", "--drop-levels", "3", "--step", "2"]
CODEC = CodecSettings(geodesics=8, drop_levels=3, position_step_cm=2.0, root_step_cm=2.0)
#: A mixed folder: 31-joint BVH, ASF/AMC (two clips of one skeleton), 43-joint BVH, the non-CMU BVH.
FILES = ["bvh/131_02_max.bvh", "asfamc/07_02.amc", "asfamc/07_04.amc", "asfamc/07.asf", "asfamc/09_06.amc",
         "asfamc/09.asf", "bvh/05_11_pirouette_daz.bvh", "noncmu/bandai_dataset-2_walk_elderly_004.bvh"]


def copied(tmp_path_factory, name, files):
    """A folder ``NAME/clips`` holding copies of the shared ``files``."""
    root = tmp_path_factory.mktemp(name)
    (root / "clips").mkdir()
    for relative in files:
        shutil.copyfile(data_file(relative), root / "clips" / relative.split("/")[-1])
    return root


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return copied(tmp_path_factory, "library", FILES)


@pytest.fixture(scope="module")
def packed(folder):
    lib = folder / "all.jmlib"
    assert jaxmoc.cli.main(["pack", str(folder / "clips"), "-o", str(lib), *SETTINGS, "-q"]) == 0
    return lib


def single_file(folder, name):
    clips = folder / "clips"
    path = next(p for p in clips.iterdir() if p.stem == name and p.suffix in (".bvh", ".amc"))
    return jaxmoc.compress(jaxmoc.load(path), CODEC)


def test_every_clip_is_its_single_file_byte_for_byte(packed, folder):
    with Library(packed) as lib:
        assert lib.names == ["05_11_pirouette_daz", "07_02", "07_04", "09_06", "131_02_max",
                             "bandai_dataset-2_walk_elderly_004"]  # the folder's files in name order
        singles = {name: single_file(folder, name) for name in lib.names}
        for name in lib.names:
            assert lib.jmoc(name) == singles[name]
            info = lib.info(name)
            header = jaxmoc.codec.read_sections(singles[name])[1]
            assert (info.frames, info.format, info.representation) == (header["frames"], header["format"], "pga")
        # one skeleton stored for the two clips of subject 07, and the library smaller than its files
        assert lib.info("07_02").skeleton == lib.info("07_04").skeleton
        assert len({lib.info(n).skeleton for n in lib.names}) == 5
        assert packed.stat().st_size < sum(map(len, singles.values()))


def test_ls_lists_every_clip(packed, capsys):
    assert jaxmoc.cli.main(["ls", str(packed), "--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["name"] for r in rows][:3] == ["05_11_pirouette_daz", "07_02", "07_04"]
    assert {r["name"]: r["frames"] for r in rows}["09_06"] == 141
    assert jaxmoc.cli.main(["ls", str(packed)]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].split()[:3] == ["name", "frames", "frame_rate"] and len(table) == 7


def test_unpack_decodes_a_window_as_the_single_file_does(packed, folder, tmp_path):
    out = tmp_path / "out"
    assert jaxmoc.cli.main(["unpack", str(packed), "--clip", "09_06", "--frames", "20", "80", "-O", str(out), "-q"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["09_06.amc", "09_06.asf"]
    unpacked = jaxmoc.load(out / "09_06.amc", out / "09_06.asf")
    alone = jaxmoc.decompress(single_file(folder, "09_06"), frames=(20, 80))
    assert unpacked.num_frames == 60
    np.testing.assert_allclose(jaxmoc.global_positions(unpacked), jaxmoc.global_positions(alone), atol=1e-4)


class CountingFile(io.BytesIO):
    """A file that records the byte ranges read from it."""

    def __init__(self, data):
        super().__init__(data)
        self.reads = []

    def read(self, size=-1):
        start = self.tell()
        data = super().read(size)
        self.reads.append((start, start + len(data)))
        return data


def test_one_clip_reads_only_its_own_bytes_and_the_index(packed):
    data = packed.read_bytes()
    f = CountingFile(data)
    lib = Library(f)
    index_reads = list(f.reads)
    assert sum(b - a for a, b in index_reads) < 1000  # header, footer, index
    info = lib.info("07_04")
    f.reads.clear()
    lib.jmoc("07_04")
    skeleton = lib._skeletons[info.skeleton]
    assert sorted(f.reads) == sorted([(info.offset, info.offset + info.length), (skeleton[0], skeleton[0] + skeleton[1])])


def corrupted(data: bytes, at: int) -> bytes:
    data = bytearray(data)
    data[at] ^= 0x5A
    return bytes(data)


def test_a_corrupt_clip_is_refused_by_name_and_the_others_still_read(packed):
    data = packed.read_bytes()
    good = Library(io.BytesIO(data))
    target = good.info("07_02")
    lib = Library(io.BytesIO(corrupted(data, target.offset + target.length // 2)))
    with pytest.raises(JmocFormatError, match=r"at byte \d+: clip '07_02' \(bytes \d+\.\.\d+\) is corrupt"):
        lib.jmoc("07_02")
    assert lib.jmoc("07_04") == good.jmoc("07_04")  # shares 07_02's skeleton, not its bytes
    # a corrupt skeleton names the clips it serves
    shared = good._skeletons[target.skeleton]
    lib = Library(io.BytesIO(corrupted(data, shared[0] + 20)))
    with pytest.raises(JmocFormatError, match="the skeleton of clip '07_04'"):
        lib.jmoc("07_04")
    assert lib.jmoc("09_06") == good.jmoc("09_06")


@pytest.mark.parametrize("damage,message", [
    (lambda d: d[:-10], "no library footer"),
    (lambda d: d[:30], "too short for a .jmlib"),
    (lambda d: b"", "too short for a .jmlib"),
    (lambda d: b"JMOC" + d[4:], "wrong magic bytes: not a .jmlib"),
    (lambda d: corrupted(d, len(d) - 70), "the index is corrupt"),
    (lambda d: corrupted(d, len(d) - 50), "does not end at the footer"),
])
def test_a_damaged_library_is_refused_with_one_line(packed, damage, message):
    with pytest.raises(JmocFormatError, match=message) as caught:
        Library(io.BytesIO(damage(packed.read_bytes())))
    assert "\n" not in str(caught.value)


def test_two_clips_of_one_name_are_refused():
    data = jaxmoc.compress(jaxmoc.load(jaxmoc.sample_path("run")), CODEC)
    with pytest.raises(jaxmoc.JaxmocError, match="a second clip named 'run'"):
        library_bytes([("run", "a.amc", data), ("run", "b.amc", data)])


# -- packing on Dask, and resuming ---------------------------------------------------------------

import os  # noqa: E402
import signal  # noqa: E402
import socket  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

from helpers import ROOT  # noqa: E402

CACHE = os.environ.get("JAXMOC_CACHE", str(ROOT / ".jax_cache"))
SMALL = ["asfamc/07_02.amc", "asfamc/07_04.amc", "asfamc/07.asf", "asfamc/09_06.amc", "asfamc/09.asf"]


#: The small packs share one pose model among their clips (two subjects' skeletons, one hierarchy),
#: so that the fit's map-reduce runs on the workers too.
SHARED = [*SETTINGS, "--pose-model", "shared"]


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """Three AMC clips and the library ``--workers 0`` makes of them (the reference bytes)."""
    root = copied(tmp_path_factory, "small", SMALL)
    reference = root / "reference.jmlib"
    assert jaxmoc.cli.main(["pack", str(root / "clips"), "-o", str(reference), *SHARED, "--workers", "0", "-q"]) == 0
    return root, reference.read_bytes()


def test_clips_of_one_hierarchy_share_one_pose_model(small, capsys):
    root, reference = small
    lib = Library(io.BytesIO(reference))
    assert [lib.info(n).model for n in lib.names] == [0, 0, 0] and len(lib._models) == 1
    assert len({lib.info(n).skeleton for n in lib.names}) == 2  # 07's skeleton and 09's: one model for both
    for name in lib.names:
        sections, meta = jaxmoc.codec.read_sections(lib.jmoc(name))
        assert meta["model"]["shared"] and meta["model"]["stored_k"] == meta["model"]["k"] == 8  # cut to the k used
    assert jaxmoc.cli.main(["ls", str(root / "reference.jmlib")]) == 0
    table = capsys.readouterr().out
    assert "pose model" in table.splitlines()[0] and table.count("shared 0") == 3


def test_a_shared_clip_reads_its_bytes_its_skeleton_and_its_model_only(small):
    _, reference = small
    f = CountingFile(reference)
    lib = Library(f)
    info = lib.info("09_06")
    f.reads.clear()
    lib.jmoc("09_06")
    skeleton, model = lib._skeletons[info.skeleton], lib._models[info.model]
    assert sorted(f.reads) == sorted([(info.offset, info.offset + info.length), (skeleton[0], skeleton[0] + skeleton[1]),
                                      (model[0], model[0] + model[1])])
    # a corrupt model is refused by the clips it serves, by name
    damaged = Library(io.BytesIO(corrupted(reference, model[0] + 20)))
    with pytest.raises(JmocFormatError, match="the pose model of clip '07_02'"):
        damaged.jmoc("07_02")


def test_at_a_target_a_shared_model_is_kept_only_where_the_library_is_smaller(small, tmp_path):
    """``pose_model="auto"`` encodes each clip both ways at the target and keeps, per clip, the
    smaller in the library, and the family's model only if it pays for itself."""
    from jaxmoc.bitstream import section_size
    from jaxmoc.codec.header import MODEL_SECTION
    from jaxmoc.io import find_asf
    from jaxmoc.packing import PackJob, pack

    root, _ = small
    settings = CodecSettings(geodesics=12, drop_levels=3)
    jobs = [PackJob(p.stem, str(p), str(find_asf(p)), settings, frozenset({"geodesics", "drop_levels"}), "pga",
                    (6.0, None, None)) for p in sorted((root / "clips").glob("*.amc"))]
    packed = pack(jobs, tmp_path / "auto.jmlib", pose_model="auto")
    lib = Library(tmp_path / "auto.jmlib")
    users = [n for n in lib.names if lib.info(n).model is not None]
    for name in lib.names:
        data = lib.jmoc(name)
        if name in users:  # the clip less its shared model is smaller than its own file
            assert len(data) - section_size(data, MODEL_SECTION) < packed["own_bytes"][name]
        else:
            assert len(data) == packed["own_bytes"][name]
        original = jaxmoc.load(next((root / "clips").glob(f"{name}.amc")))
        d = jaxmoc.metrics.distortion(np.asarray(jaxmoc.kinematics.motion_global_positions(original), np.float64),
                                      np.asarray(jaxmoc.kinematics.motion_global_positions(lib[name]), np.float64))
        assert d <= 6.0, (name, d)  # the target, on the decode from the library
    assert users, "on these short clips the family's model wins (measured: 5477 bytes against 7503)"
    saved = sum(packed["own_bytes"][n] - (len(lib.jmoc(n)) - section_size(lib.jmoc(n), MODEL_SECTION)) for n in users)
    assert saved > lib._models[0][1] and packed["model_saved"] > 0  # the kept model saves more than it costs


def test_a_clip_no_file_can_serve_fails_the_pack_in_one_line_naming_it(small, tmp_path, capsys):
    root, _ = small  # a target PGA/IK cannot reach with these settings held
    code = jaxmoc.cli.main(["pack", str(root / "clips" / "09_06.amc"), "-o", str(tmp_path / "lib.jmlib"), "--workers", "0",
                            "--representation", "pga", "--target-distortion", "0.01", "-k", "4", "--drop-levels", "3",
                            "--end-joints", "merged", "-q"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "09_06.amc: no PGA/IK settings" in err, err
    assert not (tmp_path / "lib.jmlib").exists()


def test_a_library_without_shared_models_is_version_1_as_before(packed, small):
    """Readers from before shared models read every library that has none: it is written as version 1."""
    data = packed.read_bytes()
    offset, length, _, _ = _FOOTER.unpack(data[-_FOOTER.size:])
    index = json.loads(zlib.decompress(data[offset:offset + length]))
    assert data[8:10] == struct.pack("<H", 1) and index["format"] == 1 and "models" not in index
    assert all("model" not in c for c in index["clips"])
    _, with_models = small
    assert with_models[8:10] == struct.pack("<H", 2)


def test_two_local_dask_workers_write_the_same_library(small, tmp_path, capsys):
    root, reference = small
    lib = tmp_path / "two.jmlib"
    assert jaxmoc.cli.main(["pack", str(root / "clips"), "-o", str(lib), *SHARED, "--workers", "2", "-q"]) == 0
    assert "2 workers" in capsys.readouterr().out
    assert lib.read_bytes() == reference
    assert not (tmp_path / "two.jmlib.parts").exists()  # the parts are gone once the library is written


def test_a_workers_reading_warnings_reach_the_command_line(tmp_path, capsys):
    """A clip read leniently on a Dask worker warns where the pack was asked for, one line naming
    its file and line, as a pack in this process does (the worker's own warnings used to stay in
    its log)."""
    from test_dialects import frames_line, walk_parts, write

    head, frame_time, frames = walk_parts(64)
    (tmp_path / "clips").mkdir()
    path = write(tmp_path / "clips" / "declared_80.bvh", head + ["Frames: 80", frame_time] + frames)
    lib = tmp_path / "lenient.jmlib"
    assert jaxmoc.cli.main(["pack", str(tmp_path / "clips"), "-o", str(lib), "--max-error-cm", "1",
                            "--representation", "bounded", "--workers", "1", "-q"]) == 0
    said = [line for line in capsys.readouterr().err.splitlines() if line.startswith("jaxmoc: warning: ")]
    assert said == [f"jaxmoc: warning: {path}:{frames_line(path)}: 'Frames: 80' but the file has 64 complete frame "
                    "lines: read those 64 (--strict refuses such a file)"], said
    assert jaxmoc.Library(lib).info("declared_80").frames == 64


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_scheduler_and_a_worker_started_apart_pack_through_scheduler(small, tmp_path, capsys):
    root, reference = small
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, JAXMOC_CACHE=CACHE)
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    scheduler = subprocess.Popen(dask + ["--host", "127.0.0.1", "--port", str(port), "--no-dashboard"], env=env,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
                               "--no-dashboard"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        lib = tmp_path / "remote.jmlib"
        assert jaxmoc.cli.main(["pack", str(root / "clips"), "-o", str(lib), *SHARED, "--scheduler", address, "-q"]) == 0
        assert f"on {address}" in capsys.readouterr().out
        assert lib.read_bytes() == reference
    finally:
        for process in (worker, scheduler):
            process.terminate()
        for process in (worker, scheduler):
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()


def test_a_killed_pack_resumes_and_writes_the_same_library(small, tmp_path, capsys):
    root, reference = small
    lib = tmp_path / "resumed.jmlib"
    parts = tmp_path / "resumed.jmlib.parts"
    command = [sys.executable, "-m", "jaxmoc", "pack", str(root / "clips"), "-o", str(lib), *SHARED, "--workers", "0", "-q"]
    process = subprocess.Popen(command, env=dict(os.environ, JAXMOC_CACHE=CACHE), stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not list(parts.glob("*.key")) and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)  # mid-way: one clip finished, the others not
    process.wait()
    finished = sorted(p.stem for p in parts.glob("*.key"))
    assert not lib.exists() and 1 <= len(finished) < 3, finished
    assert jaxmoc.cli.main(["pack", str(root / "clips"), "-o", str(lib), *SHARED, "--workers", "0", "-q"]) == 0
    assert f"{len(finished)} resumed" in capsys.readouterr().out
    assert lib.read_bytes() == reference and not parts.exists()


def test_a_part_made_with_other_settings_is_redone(small, tmp_path, capsys):
    root, reference = small
    lib = tmp_path / "changed.jmlib"
    parts = tmp_path / "changed.jmlib.parts"
    parts.mkdir()
    (parts / PARTS_MARKER).write_text("as an earlier pack leaves it")
    (parts / "07_02.jmoc").write_bytes(b"not what these settings make")
    (parts / "07_02.key").write_text("another job")
    (parts / "notes.txt").write_text("put here by hand")
    assert jaxmoc.cli.main(["pack", str(root / "clips"), "-o", str(lib), *SHARED, "--workers", "0", "-q"]) == 0
    assert "resumed" not in capsys.readouterr().out
    assert lib.read_bytes() == reference
    # pack removes what it wrote there, and nothing else: the folder stays for the file put in by hand
    assert sorted(p.name for p in parts.iterdir()) == ["notes.txt"]


def test_a_part_key_is_the_same_in_every_process(small):
    """The key must not follow the hash seed of the process that wrote it (a set's order does)."""
    root, _ = small
    code = ("import sys; from jaxmoc.packing import PackJob; from jaxmoc.codec import CodecSettings; "
            "print(PackJob('07_02', sys.argv[1], None, CodecSettings(), frozenset({'geodesics', 'drop_levels', "
            "'position_step_cm', 'root_step_cm'}), 'auto', (5.1, None, None)).key())")
    keys = {subprocess.run([sys.executable, "-c", code, str(root / "clips" / "07_02.amc")], capture_output=True, text=True,
                           env=dict(os.environ, PYTHONHASHSEED=str(seed)), check=True).stdout for seed in (1, 2, 3)}
    assert len(keys) == 1


def with_index(data: bytes, change) -> bytes:
    """The library with its index changed by ``change(index)`` and a footer that vouches for it."""
    offset, length, _, _ = _FOOTER.unpack(data[-_FOOTER.size:])
    index = json.loads(zlib.decompress(data[offset:offset + length]))
    change(index)
    raw = zlib.compress(json.dumps(index).encode())
    return data[:offset] + raw + _FOOTER.pack(offset, len(raw), hashlib.sha256(raw).digest(), FOOTER_MAGIC)


def set_first(field, value):
    def change(index):
        index["clips"][0][field] = value
    return change


@pytest.mark.parametrize("change,message", [
    (set_first("name", "../escaped"), "path separator"),
    (set_first("name", ".."), "empty or a folder's"),
    (set_first("length", -5), "is not a whole number"),
    (set_first("offset", 10**30), "is not a whole number"),
    (set_first("frames", "12"), "is not a whole number"),
    (set_first("frame_time", 0), "is not a positive number"),
    (set_first("skeleton", 99), "is not a whole number"),
    (lambda index: index["clips"].append(dict(index["clips"][0])), "names a clip twice"),
    (lambda index: index.update(clips="nothing"), "does not parse"),
])
def test_a_crafted_index_is_refused_before_any_clip_is_read(packed, change, message):
    with pytest.raises(JmocFormatError, match=message):
        Library(io.BytesIO(with_index(packed.read_bytes(), change)))


def test_a_crafted_skeleton_position_is_refused_on_read(packed):
    lib = Library(io.BytesIO(with_index(packed.read_bytes(), set_first("skeleton_at", 9))))
    with pytest.raises(JmocFormatError, match="puts its SKEL section at 9"):
        lib.jmoc(lib.names[0])


def test_errors_cross_process_boundaries_as_themselves():
    import pickle

    from jaxmoc.errors import MotionFormatError

    error = MotionFormatError("walk.bvh", 12, "CHANNELS says 3 but lists 2", cli="the CLI's words")
    again = pickle.loads(pickle.dumps(error))
    assert type(again) is MotionFormatError and str(again) == str(error) == "walk.bvh:12: CHANNELS says 3 but lists 2"
    assert again.for_cli() == error.for_cli() and again.path == "walk.bvh"
