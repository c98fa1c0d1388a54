"""The codec end to end on every skeleton family, the file format, and corrupt files."""

import json
import struct
import subprocess
import sys
import zlib

import numpy as np
import pytest

import jaxmoc
from jaxmoc.bitstream import MAGIC, pack, unpack
from jaxmoc.codec import CodecSettings, decode, encode
from jaxmoc.errors import InvalidMotionError, JmocFormatError
from jaxmoc.ik import IKOptions
from jaxmoc.metrics import distortion
from jaxmoc.rate import choose_settings

# key and refinement stages share one compiled solve, and test_ik and test_editing share it too;
# the CLI tests use the defaults
IK = IKOptions(key_steps=20, refine_steps=20)

FAMILIES = [
    # (file, skeleton, frames used, k, end joints, distortion target)
    ("bvh/131_01_max.bvh", None, 500, 16, "merged", 7.5),  # the first 500 frames: a standing start, little spread
    ("bvh/05_11_pirouette_daz.bvh", None, 400, 16, "leaves", 5.1),
    ("asfamc/07_05.amc", "asfamc/07.asf", 400, 12, "merged", 5.1),
    ("noncmu/bandai_dataset-2_walk_elderly_004.bvh", None, 466, 8, "merged", 3.0),
]


@pytest.mark.parametrize("relative,skeleton,frames,k,ends,target", FAMILIES)
def test_round_trip_meets_the_target_on_every_family(relative, skeleton, frames, k, ends, target, load_data, tmp_path):
    m = load_data(relative, skeleton).slice(0, frames)
    base = CodecSettings(geodesics=k, end_joints=ends, ik=IK)
    chosen = choose_settings(m, target, None, base, fixed={"geodesics", "end_joints", "ik"})
    decoded = decode(chosen.encoded.data)
    out = decoded.motion
    assert out.num_frames == m.num_frames and out.frame_time == pytest.approx(m.frame_time)
    assert out.skeleton.same_hierarchy(m.skeleton)
    d = distortion(jaxmoc.global_positions(m), jaxmoc.global_positions(out))
    assert d <= target and d == pytest.approx(chosen.distortion, abs=1e-3)
    assert len(chosen.encoded.data) < 0.05 * m.num_frames * m.skeleton.num_channels * 4  # better than 20:1
    # the decoded motion writes back in its source format and reads back the same
    path = tmp_path / ("out.amc" if m.skeleton.source_format == "asf" else "out.bvh")
    written = jaxmoc.save(out, path)
    again = jaxmoc.load(written[-1], written[0] if len(written) == 2 else None)
    np.testing.assert_allclose(jaxmoc.global_positions(again), jaxmoc.global_positions(out), atol=1e-3)


@pytest.fixture(scope="module")
def walk_file(load_data):
    m = load_data("bvh/131_02_max.bvh").slice(0, 300)
    enc = encode(m, CodecSettings(drop_levels=2, ik=IK))
    return m, enc


def test_explicit_settings_are_honoured_and_bigger_steps_make_smaller_files(walk_file):
    m, enc = walk_file
    meta = json.loads(unpack(enc.data)[b"META"][0])
    assert meta["model"]["k"] == 12 and meta["tracks"]["drop"] == 2
    coarser = encode(m, CodecSettings(drop_levels=2, position_step_cm=2.0, root_step_cm=2.0, rotation_step_deg=2.0, ik=IK))
    assert len(coarser.data) < len(enc.data)


def test_file_holds_everything_decode_in_a_fresh_process(walk_file, tmp_path):
    m, enc = walk_file
    path = tmp_path / "walk.jmoc"
    path.write_bytes(enc.data)
    here = jaxmoc.global_positions(decode(enc.data).motion)
    script = ("import sys, numpy as np, jaxmoc; from jaxmoc.codec import decompress; "
              "from jaxmoc.cache import enable_compilation_cache; enable_compilation_cache(); "
              "m = decompress(open(sys.argv[1], 'rb').read()); np.save(sys.argv[2], jaxmoc.global_positions(m))")
    import os

    from helpers import ROOT

    env = dict(os.environ, JAXMOC_CACHE=os.environ.get("JAXMOC_CACHE", str(ROOT / ".jax_cache")))
    subprocess.run([sys.executable, "-c", script, str(path), str(tmp_path / "p.npy")], check=True, env=env)
    np.testing.assert_allclose(np.load(tmp_path / "p.npy"), here, atol=1e-4)


#: The sections an encoded file holds, in order (checked against the walk's file below).
SECTIONS = ("META", "SKEL", "CODE")
#: Where the file is cut: just after each field of the framing.
CUTS = (["after-magic", "after-version", "after-count"]
        + [f"after-{tag}-{field}" for tag in SECTIONS for field in ("tag", "method", "stored-length", "raw-length", "bytes")]
        + ["before-crc", "before-last-byte"])
#: One seed per bit flip, drawn at collection time from a fixed seed: the flip's byte and bit come
#: from it and the file's length inside the test.
FLIP_SEEDS = [int(s) for s in np.random.default_rng(0).integers(2**63, size=60)]


def section_bounds(data):
    """``{cut name: offset}`` of every field bound of the container (see :data:`CUTS`)."""
    bounds = {"after-magic": 4, "after-version": 6, "after-count": 8}
    pos = 8
    (count,) = struct.unpack_from("<H", data, 6)
    for _ in range(count):
        tag, _, stored, _ = struct.unpack_from("<4sBII", data, pos)
        name = tag.decode("ascii")
        for field, end in (("tag", pos + 4), ("method", pos + 5), ("stored-length", pos + 9), ("raw-length", pos + 13)):
            bounds[f"after-{name}-{field}"] = end
        pos += 13 + stored
        bounds[f"after-{name}-bytes"] = pos
    bounds.update({"before-crc": len(data) - 4, "before-last-byte": len(data) - 1})
    return bounds


def test_the_cuts_cover_every_section_bound(walk_file):
    _, enc = walk_file
    assert tuple(unpack(enc.data)) == tuple(s.encode() for s in SECTIONS)
    assert list(section_bounds(enc.data)) == CUTS


@pytest.mark.parametrize("cut", CUTS)
def test_file_cut_at_a_section_bound_gives_a_clear_error(walk_file, cut):
    _, enc = walk_file
    offset = section_bounds(enc.data)[cut]
    with pytest.raises(JmocFormatError):
        decode(enc.data[:offset])


@pytest.mark.parametrize("index", range(len(FLIP_SEEDS)))
def test_flipped_bit_gives_a_clear_error_with_its_offset(walk_file, index):
    _, enc = walk_file
    b = bytearray(enc.data)
    rng = np.random.default_rng(FLIP_SEEDS[index])
    i = int(rng.integers(len(b)))
    bit = int(rng.integers(8))
    b[i] ^= 1 << bit
    with pytest.raises(JmocFormatError) as info:
        decode(bytes(b))
    assert info.value.offset is not None, (i, bit)


def _future_version(data):
    future = bytearray(data)
    future[4:6] = struct.pack("<H", 9)
    future[-4:] = struct.pack("<I", zlib.crc32(bytes(future[:-4])))
    return bytes(future)


@pytest.mark.parametrize("corrupt,message", [
    (lambda data: b"JMOX" + data[4:], "magic"),
    (_future_version, "version 9"),
    (lambda data: b"", "empty"),
], ids=["wrong-magic", "future-version", "empty"])
def test_bad_framing_is_named(walk_file, corrupt, message):
    _, enc = walk_file
    with pytest.raises(JmocFormatError, match=message):
        decode(corrupt(enc.data))


FORGED = {
    "frames-1e9": (lambda m: m.update(frames=10**9), "frame count"),
    "k-1e6": (lambda m: m["model"].update(k=10**6), "geodesic"),
    "levels-40": (lambda m: m["tracks"].update(levels=40), "levels"),
    "end-point-1e6": (lambda m: m["tracks"].update(end_points=[10**6]), "end point"),
    "frames-times-4": (lambda m: m.update(frames=m["frames"] * 4), "fewer than"),
    "no-model": (lambda m: m.pop("model"), "malformed"),
}


@pytest.mark.parametrize("forgery", FORGED)
def test_forged_headers_with_valid_checksums_are_refused(walk_file, forgery):
    _, enc = walk_file
    sections = unpack(enc.data)
    change, message = FORGED[forgery]
    m = json.loads(sections[b"META"][0])
    change(m)
    forged = pack([(b"META", json.dumps(m).encode()), (b"SKEL", sections[b"SKEL"][0]), (b"CODE", sections[b"CODE"][0])])
    with pytest.raises(JmocFormatError, match=message):
        decode(forged)


def test_forged_skeleton_with_a_valid_checksum_is_refused(walk_file):
    _, enc = walk_file
    sections = unpack(enc.data)
    with pytest.raises(JmocFormatError, match="skeleton"):
        decode(pack([(b"META", sections[b"META"][0]), (b"SKEL", b"HIERARCHY\nROOT x\n{"), (b"CODE", sections[b"CODE"][0])]))


def _nan_rotation(m):
    bad = np.array(m.rotations[:10])
    bad[3, 4, 0] = np.nan
    jaxmoc.Motion(m.skeleton, m.frame_time, m.root_positions[:10], bad)


BAD_MOTIONS = {
    "nan-rotation": (_nan_rotation, "NaN"),
    "no-frames": (lambda m: jaxmoc.Motion(m.skeleton, m.frame_time, m.root_positions[:0], m.rotations[:0]),
                  "at least one frame"),
    "unknown-end-joint": (lambda m: encode(m.slice(0, 20), CodecSettings(end_joints=("NotAJoint",))),
                          "no joint or End Site"),
}


@pytest.mark.parametrize("case", BAD_MOTIONS)
def test_bad_motions_are_refused(load_data, case):
    m = load_data("bvh/131_02_max.bvh")
    build, message = BAD_MOTIONS[case]
    with pytest.raises(InvalidMotionError, match=message):
        build(m)


def test_describe_reads_the_header(walk_file):
    from jaxmoc.codec import describe

    _, enc = walk_file
    text = describe(enc.data)
    assert "300 at 120.000 fps" in text and "k = 12" in text


def test_the_papers_product_form_goes_through_the_codec(walk_file):
    from jaxmoc.codec import read

    m, enc = walk_file
    product = encode(m, CodecSettings(drop_levels=2, form="product", ik=IK))
    assert json.loads(unpack(product.data)[b"META"][0])["model"]["form"] == "product"
    assert read(product.data).model.form == "product"
    a = jaxmoc.global_positions(m)
    d_product = distortion(a, jaxmoc.global_positions(decode(product.data).motion))
    d_sum = distortion(a, jaxmoc.global_positions(decode(enc.data).motion))
    # the two forms agree to first order in t: the decodes are close, and neither is broken
    assert 0.5 * d_sum < d_product < 2.0 * d_sum, (d_product, d_sum)


def test_a_frame_window_of_a_pga_file_solves_those_frames(walk_file):
    m, enc = walk_file
    full = jaxmoc.global_positions(decode(enc.data).motion)
    window = decode(enc.data, frames=(0, 256)).motion  # 256 frames: the module's compiled solve
    assert window.num_frames == 256
    # the same trajectories and IK; coarse to fine from the window's start, within the IK's tolerance
    gap = np.linalg.norm(np.asarray(jaxmoc.global_positions(window)) - np.asarray(full)[:256], axis=-1)
    assert np.median(gap) * m.skeleton.cm_per_unit < 0.5
