"""Hostile input, the second round: forged headers, decompression bombs, absurd values, Ctrl-C.

Each case runs the command line in-process on files made in ``tmp_path`` and must end in one line
``jaxmoc: error: ...`` naming what is wrong, exit status 2, nothing written or deleted, within a
few seconds and a bounded memory (the time and the peak of Python's and NumPy's allocations are
asserted loosely: under 10 s and 1 GB). Unlike ``test_cli_errors``, the work may start: these
faults are found inside the readers and decoders, before anything is synthesized or solved.
"""

from __future__ import annotations

import bz2
import io
import hashlib
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import time
import tracemalloc
import unicodedata
import zlib

import numpy as np
import pytest

import jaxmoc
import jaxmoc.cli
from jaxmoc.bitstream import _SECTION_HEADER, assemble, replace_section, stored_sections
from jaxmoc.codec import BoundedSettings, CodecSettings, encode, encode_bounded
from jaxmoc.library import _FOOTER, library_bytes

from helpers import ROOT, line_is, with_line

WALK = jaxmoc.sample_path("walk")
RUN_AMC, RUN_ASF = jaxmoc.io.SAMPLES["run"]
CACHE = os.environ.get("JAXMOC_CACHE", str(ROOT / ".jax_cache"))
#: Loose bounds of every case: a refusal is quick and small, whatever the file claims.
SECONDS, BYTES = 10.0, 1 << 30


@pytest.fixture(scope="module")
def files():
    """A PGA/IK file of the walk (no IK run) and an error-bounded file of its first 128 frames."""
    walk = jaxmoc.load(WALK)
    pga = encode(walk, CodecSettings(geodesics=4, drop_levels=3, position_step_cm=2.0)).data
    bounded = encode_bounded(walk.slice(0, 128), BoundedSettings(2.0)).data
    return {"pga": pga, "bounded": bounded}


@pytest.fixture(autouse=True)
def cache(monkeypatch):
    monkeypatch.setenv("JAXMOC_CACHE", CACHE)  # main() turns the cache on: keep the tests' one


def _meta(data: bytes) -> dict:
    from jaxmoc.bitstream import unpack

    return json.loads(unpack(data)[b"META"][0].decode())


def forged(data: bytes, edit) -> bytes:
    """``data`` with its header changed by ``edit(meta)`` (in place, or returning JSON text), checksums made right."""
    meta = _meta(data)
    text = edit(meta)
    return replace_section(data, b"META", (text if isinstance(text, str) else json.dumps(meta)).encode())


def _put(tmp, name, data: bytes):
    p = tmp / name
    p.write_bytes(data)
    return p


def _walk_lines():
    lines = WALK.read_text().splitlines(keepends=True)
    start = next(i for i, line in enumerate(lines) if line.startswith("MOTION"))
    return lines, start


def _chain_bvh(depth: int, frames: int = 4) -> str:
    """A BVH of one chain ``depth`` joints deep (rotations only below the root)."""
    head = ["HIERARCHY", "ROOT j0", "{", "  OFFSET 0 0 0", "  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"]
    for j in range(1, depth):
        head += [f"JOINT j{j}", "{", "  OFFSET 0 1 0", "  CHANNELS 3 Zrotation Xrotation Yrotation"]
    head += ["End Site", "{", "  OFFSET 0 1 0", "}"] + ["}"] * depth
    row = " ".join(["0"] * (6 + 3 * (depth - 1)))
    return "\n".join(head + ["MOTION", f"Frames: {frames}", "Frame Time: 0.008333"] + [row] * frames) + "\n"


def _flat_bvh(joints: int, frames: int = 2) -> str:
    """A BVH of a root with ``joints - 1`` children, each with an End Site."""
    head = ["HIERARCHY", "ROOT j0", "{", "  OFFSET 0 0 0", "  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"]
    for j in range(1, joints):
        head += [f"  JOINT j{j}", "  {", "    OFFSET 0 1 0", "    CHANNELS 3 Zrotation Xrotation Yrotation",
                 "    End Site", "    {", "      OFFSET 0 1 0", "    }", "  }"]
    head += ["}"]
    row = " ".join(["0"] * (6 + 3 * (joints - 1)))
    return "\n".join(head + ["MOTION", f"Frames: {frames}", "Frame Time: 0.008333"] + [row] * frames) + "\n"


def _library_with_index(data: bytes, index: bytes) -> bytes:
    """Library bytes ``data`` with its index replaced by ``index`` (already zlib-compressed), footer made right."""
    offset, length, _, magic = _FOOTER.unpack(data[-_FOOTER.size:])
    body = data[:offset]
    return body + index + _FOOTER.pack(len(body), len(index), hashlib.sha256(index).digest(), magic)


def _index(data: bytes) -> dict:
    offset, length, _, _ = _FOOTER.unpack(data[-_FOOTER.size:])
    return json.loads(zlib.decompress(data[offset:offset + length]))


def _library_forged(data: bytes, edit) -> bytes:
    index = _index(data)
    edit(index)
    return _library_with_index(data, zlib.compress(json.dumps(index).encode(), 9))


def _two_clip_library(files) -> bytes:
    pga = files["pga"]
    other = forged(pga, lambda m: m.update(frame_time=1 / 60))  # another clip: other bytes, same skeleton
    return library_bytes([("a", "a.bvh", pga), ("b", "b.bvh", other)])


# Each case: (tmp_path, files) -> (argv, words the one line must hold: a str or a tuple of them)

# 3. a polish loop with nothing to polish, for ever
def c_polish_rounds_1e9(tmp, f):
    bad = _put(tmp, "w.jmoc", forged(f["pga"], lambda m: m["ik"].update(polish_rounds=10**9, refine_steps=0, key_steps=0)))
    return ["decompress", bad, tmp / "out.bvh"], (f"{bad} at byte", "IKOptions.polish_rounds must be an integer from 0 to 100")


# 4. decompression bombs
def c_pga_claims_ten_million_frames(tmp, f):
    def edit(m):
        m["frames"] = 10**7
        m["tracks"].update(levels=24, drop=24)

    bad = _put(tmp, "bomb.jmoc", forged(f["pga"], edit))
    return ["info", bad], (f"{bad} at byte", "10000000 frames", "a forged header")


def c_bounded_code_section_of_192_mb_of_zeros(tmp, f):
    records = stored_sections(forged(f["bounded"], lambda m: m.update(frames=2_000_000)))
    records = [(t, 3, bz2.compress(b"\0" * 1_000_000), 192_000_000) if t == b"CODE" else (t, m, s, r)
               for t, m, s, r in records]
    bad = _put(tmp, "bomb.jmoc", assemble(records, 2))
    return ["info", bad], (f"{bad} at byte", "claims 192000000 raw bytes", "decompression bomb")


def c_bounded_of_200000_frames_in_a_kilobyte(tmp, f):
    meta = _meta(f["bounded"])
    tracks = 1 + len(meta["tracks"]["steps"]["rotations"]) + len(meta["tracks"]["animated"])
    records = stored_sections(forged(f["bounded"], lambda m: m.update(frames=200_000)))
    raw = b"\0" * (200_000 * tracks * 3)
    records = [(t, 3, bz2.compress(raw), len(raw)) if t == b"CODE" else (t, m, s, r) for t, m, s, r in records]
    bad = _put(tmp, "bomb.jmoc", assemble(records, 2))
    assert len(bad.read_bytes()) < 2000
    return ["decompress", bad, tmp / "out.bvh"], (f"{bad} at byte", "decompression bomb")


# 5. a library index that inflates a thousand times
def c_library_index_bomb(tmp, f):
    data = library_bytes([("walk", "walk.bvh", f["pga"])])
    index = _index(data)
    text = json.dumps(index)[:-1] + ', "pad": [' + "{}," * 7_000_000 + "{}]}"
    bad = _put(tmp, "bomb.jmlib", _library_with_index(data, zlib.compress(text.encode(), 9)))
    return ["ls", bad], (f"{bad} at byte", "a forged index")


# 6. a skeleton too deep to compile
def c_bvh_chain_1500_deep(tmp, f):
    bad = tmp / "deep.bvh"
    bad.write_text(_chain_bvh(1500))
    return ["compress", bad, tmp / "out.jmoc"], (f"{bad}: the skeleton is 1500 joints deep", "up to 64 deep")


def c_jmoc_of_a_300_deep_skeleton(tmp, f):
    deep = jaxmoc.io.bvh.format_hierarchy(jaxmoc.io.bvh.parse_bvh(_chain_bvh(300), "deep.bvh").skeleton)
    bad = _put(tmp, "deep.jmoc", replace_section(f["pga"], b"SKEL", deep.encode()))
    return ["decompress", bad, tmp / "out.bvh"], (f"{bad} at byte", "300 joints deep")


# 7. a clip that does not move
def _static(tmp, frames):
    walk = jaxmoc.load(WALK)
    still = walk.replace(root_positions=np.repeat(walk.root_positions[:1], frames, 0),
                         rotations=np.repeat(walk.rotations[:1], frames, 0))
    p = tmp / "still.bvh"
    jaxmoc.save(still, p)
    return p


def c_static_clip_with_a_distortion_target(tmp, f):
    still = _static(tmp, 200)
    return (["compress", still, tmp / "out.jmoc", "--target-distortion", "5.1", "--representation", "pga"],
            (f"{still}: this clip barely moves", "distortion is undefined", "--max-error-cm"))


def c_one_frame_clip_with_a_distortion_target(tmp, f):
    still = _static(tmp, 1)
    return ["eval", still, "--target-distortion", "5.1"], (f"{still}: this clip barely moves", "undefined")


# 8. huge files, NUL bytes
def c_a_2_gb_file(tmp, f):
    big = tmp / "big.bvh"
    with open(big, "wb") as out:
        out.truncate(2 << 30)  # sparse: no disk used
    return ["info", big], (str(big), "2,147,483,648 bytes is more than jaxmoc reads")


def c_a_2_gb_jmoc(tmp, f):
    big = tmp / "big.jmoc"
    with open(big, "wb") as out:
        out.truncate(2 << 30)
    return ["decompress", big, tmp / "out.bvh"], (str(big), "more than jaxmoc reads")


def c_20_mb_of_nul_bytes(tmp, f):
    nul = _put(tmp, "nul.bvh", b"\0" * 20_000_000)
    return ["info", nul], (f"{nul}:1: control character U+0000",)


# 9. IK options outside what the header's validation saw
def _ik_case(field, value):
    def case(tmp, f):
        bad = _put(tmp, "w.jmoc", forged(f["pga"], lambda m: m["ik"].update({field: value})))
        return ["decompress", bad, tmp / "out.bvh"], (f"{bad} at byte", f"IKOptions.{field} must be")
    return case


c_ik_chunk_0 = _ik_case("chunk", 0)
c_ik_chunk_negative = _ik_case("chunk", -5)
c_ik_chunk_text = _ik_case("chunk", "abc")
c_ik_stride_text = _ik_case("stride", "x")
c_ik_polish_rounds_text = _ik_case("polish_rounds", "many")
c_ik_prior_nan = _ik_case("prior", float("nan"))  # 19: every frame decoded to the mean pose, silently
c_ik_rtol_zero = _ik_case("rtol", 0.0)


# 10. a bounded file's bound missing or a string
def c_bound_missing(tmp, f):
    bad = _put(tmp, "b.jmoc", forged(f["bounded"], lambda m: m.pop("bound_cm")))
    return ["info", bad], (f"{bad} at byte", "header is malformed", "bound_cm")


def c_bound_a_string(tmp, f):
    bad = _put(tmp, "b.jmoc", forged(f["bounded"], lambda m: m.update(bound_cm="2")))
    return ["info", bad], (f"{bad} at byte", "bad error bound '2'")


# 20. a negative bound printed as "within -5 cm"
def c_bound_negative(tmp, f):
    bad = _put(tmp, "b.jmoc", forged(f["bounded"], lambda m: m.update(bound_cm=-5)))
    return ["info", bad], (f"{bad} at byte", "bad error bound -5")


# 11, 16, 20. targets: zero, NaN, negative
def _target_case(flag, value):
    def case(tmp, f):
        walk = tmp / "walk.bvh"
        shutil.copyfile(WALK, walk)
        return ["compress", walk, tmp / "out.jmoc", flag, value], f"{flag} must be a positive number, got {float(value)!r}"
    return case


c_target_distortion_0 = _target_case("--target-distortion", "0")
c_target_distortion_nan = _target_case("--target-distortion", "nan")
c_target_distortion_negative = _target_case("--target-distortion", "-1")
c_max_end_joint_error_0 = _target_case("--max-end-joint-error-cm", "0")
c_max_error_inf = _target_case("--max-error-cm", "inf")


def c_eval_target_0(tmp, f):
    walk = tmp / "walk.bvh"
    shutil.copyfile(WALK, walk)
    return ["eval", walk, "--target-distortion", "0"], "--target-distortion must be a positive number"


# 12, 23. edit values
def _edit_case(*flags, words):
    def case(tmp, f):
        return ["edit", _put(tmp, "w.jmoc", f["pga"]), tmp / "out.jmoc", *flags], words
    return case


c_edit_move_abc = _edit_case("--move", "LeftHand", "abc", "0", "0", words="--move LeftHand abc 0 0: 'abc' is not a number")
c_edit_move_nan = _edit_case("--move", "LeftHand", "nan", "0", "0", words="nan cm is out of range")
c_edit_move_inf = _edit_case("--move", "LeftHand", "0", "inf", "0", words="inf cm is out of range")
c_edit_offset_root_1e300 = _edit_case("--offset-root", "1e300", "0", "0", words="--offset-root 1e300 0 0: 1e300 cm is out of range")
c_edit_blend_negative = _edit_case("--offset-root", "1", "0", "0", "--blend", "-5", words="--blend must be a whole number")


# 14. nothing left behind
def c_compress_into_a_new_folder_fails(tmp, f):
    lines, start = _walk_lines()
    bad = tmp / "bad.bvh"
    bad.write_text("".join(lines[: start + 600]))  # says 1247 frames, holds fewer (refused under --strict)
    return ["compress", "--strict", bad, "--output-dir", tmp / "newdir" / "sub"], f"{bad}:"


def c_unpack_fails_on_a_later_clip(tmp, f):
    data = bytearray(_two_clip_library(f))
    b = _index(bytes(data))["clips"][1]
    data[b["offset"] + b["length"] // 2] ^= 0x20  # clip b's bytes corrupt; clip a's fine
    lib = _put(tmp, "lib.jmlib", bytes(data))
    return ["unpack", lib, "-O", tmp / "out"], (f"{lib} at byte", "clip 'b'", "corrupt")


def c_unpack_a_skeleton_at_that_lies(tmp, f):
    lib = _put(tmp, "lib.jmlib", _library_forged(_two_clip_library(f), lambda i: i["clips"][1].update(skeleton_at=7)))
    return ["unpack", lib, "-O", tmp / "out"], ("clip 'b'", "puts its SKEL section at 7")


def c_unpack_an_index_format_that_lies(tmp, f):
    lib = _put(tmp, "lib.jmlib", _library_forged(_two_clip_library(f), lambda i: i["clips"][1].update(format="asf")))
    return ["unpack", lib, "-O", tmp / "out"], ("the index says clip 'b' has format 'asf'", "'bvh'")


# 15. errors that name the file
def c_2500_joints(tmp, f):  # the 5000, halved: reading the BVH is the case's cost, not the refusal
    bad = tmp / "wide.bvh"
    bad.write_text(_flat_bvh(2500))
    return ["compress", bad, tmp / "out.jmoc"], f"{bad}: 2500 joints is more than a .jmoc file holds"


# 17. messages that say what is wrong
def c_bvh_second_root(tmp, f):
    text = WALK.read_text()
    i = text.index("MOTION")
    bad = tmp / "two.bvh"
    bad.write_text(text[:i] + text[len("HIERARCHY\n"):i] + text[i:])
    return ["info", bad], (f"{bad}:", "a second ROOT")


def c_bvh_form_feed_in_a_name(tmp, f):
    text = WALK.read_text()
    line = line_is(text, "JOINT LeftHip")
    bad = tmp / "ff.bvh"
    bad.write_text(with_line(text, line, "\t\tJOINT Left\fHip"))
    return ["info", bad], f"{bad}:{line}: control character U+000C"


def c_bvh_escape_in_a_name(tmp, f):
    text = WALK.read_text()
    line = line_is(text, "JOINT LeftHip")
    bad = tmp / "esc.bvh"
    bad.write_text(with_line(text, line, "\t\tJOINT Left\x1b[31mHip\x07"))
    return ["info", bad, "--joints"], f"{bad}:{line}: control character U+001B"


def c_bounded_animated_root(tmp, f):
    bad = _put(tmp, "b.jmoc", forged(f["bounded"], lambda m: m["tracks"].update(animated=[0], translations=True)))
    return ["info", bad], (f"{bad} at byte", "animated joints out of range")


def c_model_variance_nan(tmp, f):
    def edit(m):
        m["model"]["variances"][0] = float("nan")

    bad = _put(tmp, "v.jmoc", forged(f["pga"], edit))
    return ["info", bad], (f"{bad} at byte", "variances must be finite")


# 19. PGA/IK steps that make any number
def c_pga_position_step_1e300(tmp, f):
    bad = _put(tmp, "s.jmoc", forged(f["pga"], lambda m: m["tracks"]["steps"].update(position=1e300)))
    return ["decompress", bad, tmp / "out.bvh"], (f"{bad} at byte", "out of range")


# 21. a library index that lies
def c_library_entry_pointing_at_another_clip(tmp, f):
    def swap(index):
        a, b = index["clips"]
        for key in ("offset", "length", "crc32"):
            b[key] = a[key]  # b's entry at a's bytes; a SHA-256 of b's bytes stays

    lib = _put(tmp, "lib.jmlib", _library_forged(_two_clip_library(f), swap))
    return ["unpack", lib, "--clip", "b", "-O", tmp / "out"], (f"{lib} at byte", "clip 'b'", "checksum mismatch")


def c_library_frames_that_lie(tmp, f):
    lib = _put(tmp, "lib.jmlib", _library_forged(_two_clip_library(f), lambda i: i["clips"][0].update(frames=99)))
    return ["unpack", lib, "-O", tmp / "out"], ("the index says clip 'a' has frames 99", "1247")


def _named(name):
    def case(tmp, f):
        lib = _put(tmp, "lib.jmlib", _library_forged(_two_clip_library(f), lambda i: i["clips"][1].update(name=name)))
        return ["ls", lib], (f"{lib} at byte", "clip name")
    return case


c_library_name_with_c1_control = _named("b\x9b31m")
c_library_name_with_bidi_override = _named("b\u202eevil")
def c_library_nfc_and_nfd_twins(tmp, f):
    def twins(index):
        index["clips"][0]["name"] = "café"
        index["clips"][1]["name"] = unicodedata.normalize("NFD", "café")

    lib = _put(tmp, "lib.jmlib", _library_forged(_two_clip_library(f), twins))
    return ["ls", lib], (f"{lib} at byte", "names a clip twice", "Unicode spellings")


def c_pack_target_nan(tmp, f):
    walk = tmp / "walk.bvh"
    shutil.copyfile(WALK, walk)
    return ["pack", walk, "-o", tmp / "lib.jmlib", "--target-distortion", "nan"], "--target-distortion must be a positive"


def c_demo_target_negative(tmp, f):
    return ["demo", "--output", tmp / "demo", "--target-distortion", "-1"], "--target-distortion must be a positive"


# 22. header values coerced
def _header_case(edit, *words, which="pga"):
    def case(tmp, f):
        bad = _put(tmp, "h.jmoc", forged(f[which], edit))
        return ["info", bad], (f"{bad} at byte", *words)
    return case


c_frames_a_string = _header_case(lambda m: m.update(frames="1247"), "absurd frame count '1247'")
c_frames_a_fraction = _header_case(lambda m: m.update(frames=1247.9), "absurd frame count 1247.9")
c_frame_time_1e_300 = _header_case(lambda m: m.update(frame_time=1e-300), "bad frame time")
c_cm_per_unit_1e300 = _header_case(lambda m: m.update(cm_per_unit=1e300), "bad unit")
c_duplicate_keys = _header_case(lambda m: json.dumps(m)[:-1] + ', "frames": 10}', "key 'frames' appears twice")
c_active_repeated = _header_case(lambda m: m["model"].update(active=[m["model"]["active"][0]] * len(m["model"]["active"])),
                                 "active joints repeated")
c_bounded_frames_a_string = _header_case(lambda m: m.update(frames="128"), "absurd frame count", which="bounded")


# 23. inputs
def _frame_time_case(value):
    def case(tmp, f):
        lines, start = _walk_lines()
        lines[start + 2] = f"Frame Time: {value}\n"
        bad = tmp / "ft.bvh"
        bad.write_text("".join(lines))
        return ["info", bad], (f"{bad}:{start + 3}: Frame Time:", "is not a frame time")
    return case


c_bvh_frame_time_1e_30 = _frame_time_case("1e-30")
c_bvh_frame_time_1e5 = _frame_time_case("1e5")


def _asf_case(old, new, words):
    def case(tmp, f):
        text = RUN_ASF.read_text()
        assert old in text
        asf, amc = tmp / "09.asf", tmp / "09_06_run.amc"
        asf.write_text(text.replace(old, new, 1))
        shutil.copyfile(RUN_AMC, amc)
        return ["info", amc, "--skeleton", asf], (f"{asf}:", words)
    return case


c_asf_dof_repeated = _asf_case("dof rx ry rz", "dof rx rx rz", "dof lists 'rx' twice")
c_asf_root_order_repeated = _asf_case("order TX TY TZ", "order TX TX TZ", "root order lists 'tx' twice")
c_asf_length_negative = _asf_case("length 2.5165", "length -2.5165", "bone length must be 0 or more")


def c_skeleton_given_for_a_bvh(tmp, f):
    walk = tmp / "walk.bvh"
    shutil.copyfile(WALK, walk)
    asf = tmp / "09.asf"
    shutil.copyfile(RUN_ASF, asf)
    return ["compress", walk, tmp / "out.jmoc", "--skeleton", asf], ("--skeleton", "no input is an AMC file")


def c_drop_levels_99(tmp, f):
    walk = tmp / "walk.bvh"
    shutil.copyfile(WALK, walk)
    return ["compress", walk, tmp / "out.jmoc", "--drop-levels", "99"], "--drop-levels must be a whole number from 0 to 8"


CASES = {name[2:].replace("_", "-"): case for name, case in dict(globals()).items() if name.startswith("c_")}


def _tree(root) -> dict:
    """Every path under ``root`` with its size and modification time (the big sparse files are
    not read): what must not change."""
    tree = {}
    for folder, dirs, names in os.walk(root):
        for name in dirs + names:
            p = os.path.join(folder, name)
            st = os.lstat(p)
            tree[os.path.relpath(p, root)] = (st.st_size, st.st_mtime_ns, st.st_mode)
    return tree


@pytest.mark.parametrize("case", CASES.values(), ids=CASES.keys())
def test_hostile_input_is_one_line_quickly_and_nothing_is_written(case, tmp_path, files, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    argv, named = case(tmp_path, files)
    before = _tree(tmp_path)
    capsys.readouterr()
    tracemalloc.start()
    start = time.perf_counter()
    try:
        code = jaxmoc.cli.main([str(a) for a in argv])
        seconds = time.perf_counter() - start
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    out, err = capsys.readouterr()
    assert code == 2, (out, err)
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert err.startswith("jaxmoc: error: ") and len(err) < 1100, err[:2000]
    for words in named if isinstance(named, tuple) else (named,):
        assert str(words) in err, err
    assert "Traceback" not in err and "\x1b" not in err and "\x07" not in err, err
    assert out == ""
    assert _tree(tmp_path) == before, "files changed"
    assert seconds < SECONDS and peak < BYTES, (seconds, peak)


def test_text_from_files_reaches_the_terminal_escaped(tmp_path, files, capsys):
    """``ls`` prints a clip's source as the library holds it, ANSI escapes and bells written as escapes."""
    lib = tmp_path / "lib.jmlib"
    lib.write_bytes(library_bytes([("walk", "walk\x1b[2J\x07.bvh", files["pga"])]))
    assert jaxmoc.cli.main(["ls", str(lib)]) == 0
    out, err = capsys.readouterr()
    assert "\x1b" not in out and "\x07" not in out and "walk\\x1b[2J\\x07.bvh" in out, out
    assert jaxmoc.cli.main(["ls", str(lib), "--json"]) == 0
    row = json.loads(capsys.readouterr().out)
    assert row["source"] == "walk\x1b[2J\x07.bvh"  # JSON keeps the text, escaped by JSON itself


def test_an_undefined_distortion_is_null_in_json():
    line = jaxmoc.cli._json_line({"file": "still.bvh", "distortion": float("nan"), "ratio": float("inf"), "frames": 1})
    assert json.loads(line) == {"file": "still.bvh", "distortion": None, "ratio": None, "frames": 1}


def test_the_distortion_of_a_still_clip_is_undefined(files):
    from jaxmoc.evaluation import measure

    walk = jaxmoc.load(WALK).slice(0, 128)
    still = walk.replace(root_positions=np.repeat(walk.root_positions[:1], 128, 0),
                         rotations=np.repeat(walk.rotations[:1], 128, 0))
    data = encode_bounded(still, BoundedSettings(2.0)).data
    assert np.isnan(measure(still, data, jaxmoc.codec.decode(data))["distortion"])


def test_a_still_clip_for_hours_is_refused_by_its_encoder_not_its_reader(monkeypatch):
    """The reader's ratio cap holds for the encoder too: it never writes a file a reader refuses."""
    from jaxmoc.codec import header

    monkeypatch.setattr(header, "MAX_RATIO", 10)
    with pytest.raises(jaxmoc.InvalidMotionError, match="this clip hardly moves.*compress it in shorter pieces"):
        header.check_packed_ratio(b"x" * 100, 1000, 31)


@pytest.mark.parametrize("call, words", [
    (lambda: jaxmoc.decompress(None), "expected the bytes of a .jmoc file (or its path), got NoneType"),
    (lambda: jaxmoc.decompress(123), "got int"),
    (lambda: jaxmoc.load(123), "expected the path of a file (a str or pathlib.Path), got int"),
    (lambda: jaxmoc.compress("x.bvh"), "expected a jaxmoc.Motion (read one with jaxmoc.load('x.bvh')), got str"),
    (lambda: jaxmoc.compress(None), "got NoneType"),
    (lambda: jaxmoc.compress(jaxmoc.load(WALK), target_distortion=0), "target_distortion must be a positive number"),
    (lambda: jaxmoc.compress(jaxmoc.load(WALK), drop_levels=99), "drop_levels must be a whole number from 0 to 8"),
    (lambda: jaxmoc.load(WALK, RUN_ASF), "a BVH file holds its own skeleton"),
])
def test_api_misuse_says_what_to_pass(call, words):
    start = time.perf_counter()
    with pytest.raises(jaxmoc.JaxmocError) as e:
        call()
    assert words in str(e.value) and time.perf_counter() - start < SECONDS


def test_decompress_takes_a_path_too(tmp_path, files):
    p = _put(tmp_path, "w.jmoc", files["bounded"])
    assert np.array_equal(jaxmoc.decompress(str(p)).rotations, jaxmoc.decompress(files["bounded"]).rotations)


def test_an_interrupt_swallowed_by_a_callback_still_stops_the_write(tmp_path):
    from jaxmoc.errors import INTERRUPTED

    INTERRUPTED.set()  # what the CLI's handler does, whether or not its exception reached anyone
    try:
        with pytest.raises(KeyboardInterrupt):
            jaxmoc.io.atomic_write(tmp_path / "out.jmoc", b"data")
    finally:
        INTERRUPTED.clear()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("after", [0.3, 1.5])
def test_ctrl_c_early_is_one_line_and_exit_130(tmp_path, after):
    """Ctrl-C while the command line imports JAX (0.3 s) or starts the encode (1.5 s)."""
    walk = tmp_path / "walk.bvh"
    shutil.copyfile(WALK, walk)
    env = dict(os.environ, JAXMOC_CACHE=CACHE)
    p = subprocess.Popen([sys.executable, "-m", "jaxmoc", "compress", str(walk), str(tmp_path / "out.jmoc"),
                          "--max-error-cm", "1"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                         cwd=tmp_path)
    time.sleep(after)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=180)  # an interrupt Python swallowed stops at the next trial or write
    assert p.returncode == 130, (p.returncode, err)
    assert err == "jaxmoc: interrupted\n", err
    assert sorted(q.name for q in tmp_path.iterdir()) == ["walk.bvh"]


def test_a_clip_named_in_nfd_reads_by_either_spelling(files):
    """A library packed where file names are NFD (macOS) reads, its clip found by the NFC name too."""
    nfd = unicodedata.normalize("NFD", "café")
    data = _library_forged(library_bytes([("walk", "walk.bvh", files["pga"])]),
                           lambda i: i["clips"][0].update(name=nfd))
    with jaxmoc.Library(io.BytesIO(data)) as lib:
        assert lib.names == [nfd] and lib.jmoc("café") == lib.jmoc(nfd) == files["pga"]


def test_a_library_without_per_clip_digests_still_reads(files):
    """Libraries written before the SHA-256 field read as before, each clip still checked against its header."""
    data = _two_clip_library(files)

    def strip(index):
        for entry in index["clips"] + index["skeletons"]:
            entry.pop("sha256")

    old = _library_forged(data, strip)
    with jaxmoc.Library(io.BytesIO(old)) as lib, jaxmoc.Library(io.BytesIO(data)) as new:
        assert lib.info("b").sha256 is None and new.info("b").sha256 is not None
        assert lib.jmoc("a") == new.jmoc("a") == files["pga"]
        lib.check("b")


def test_unpack_removes_what_it_wrote_when_a_later_write_fails(tmp_path, files, monkeypatch, capsys):
    """The disk fills at the second clip: the first clip's file and the folder made for them go."""
    import errno
    import types

    import jaxmoc.io

    walk = jaxmoc.load(WALK)
    monkeypatch.setattr(jaxmoc.Library, "decode", lambda self, name, frames=None: types.SimpleNamespace(motion=walk))
    real_save, calls = jaxmoc.io.save, []

    def save(motion, out, *args, **kwargs):
        calls.append(out)
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(out))
        return real_save(motion, out, *args, **kwargs)

    monkeypatch.setattr(jaxmoc.io, "save", save)
    lib = _put(tmp_path, "lib.jmlib", _two_clip_library(files))
    assert jaxmoc.cli.main(["unpack", str(lib), "-O", str(tmp_path / "new" / "out")]) == 2
    assert os.strerror(errno.ENOSPC) in capsys.readouterr().err
    assert len(calls) == 2 and sorted(p.name for p in tmp_path.iterdir()) == ["lib.jmlib"]
