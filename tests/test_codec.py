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


def section_bounds(data):
    offsets = [4, 6, 8]
    pos = 8
    (count,) = struct.unpack_from("<H", data, 6)
    for _ in range(count):
        _, _, stored, _ = struct.unpack_from("<4sBII", data, pos)
        offsets += [pos + 4, pos + 5, pos + 9, pos + 13]
        pos += 13 + stored
        offsets.append(pos)
    return offsets + [len(data) - 4, len(data) - 1]


def test_corrupt_files_give_clear_errors(walk_file):
    _, enc = walk_file
    data = enc.data
    for cut in section_bounds(data):
        with pytest.raises(JmocFormatError):
            decode(data[:cut])
    rng = np.random.default_rng(0)
    for _ in range(60):
        b = bytearray(data)
        i = int(rng.integers(len(b)))
        b[i] ^= 1 << int(rng.integers(8))
        with pytest.raises(JmocFormatError) as info:
            decode(bytes(b))
        assert info.value.offset is not None
    with pytest.raises(JmocFormatError, match="magic"):
        decode(b"JMOX" + data[4:])
    future = bytearray(data)
    future[4:6] = struct.pack("<H", 9)
    future[-4:] = struct.pack("<I", zlib.crc32(bytes(future[:-4])))
    with pytest.raises(JmocFormatError, match="version 9"):
        decode(bytes(future))
    with pytest.raises(JmocFormatError, match="empty"):
        decode(b"")


def test_forged_headers_with_valid_checksums_are_refused(walk_file):
    _, enc = walk_file
    sections = unpack(enc.data)
    meta = json.loads(sections[b"META"][0])

    def rebuilt(change):
        m = json.loads(json.dumps(meta))
        change(m)
        return pack([(b"META", json.dumps(m).encode()), (b"SKEL", sections[b"SKEL"][0]), (b"CODE", sections[b"CODE"][0])])

    for change, message in [
        (lambda m: m.update(frames=10**9), "frame count"),
        (lambda m: m["model"].update(k=10**6), "geodesic"),
        (lambda m: m["tracks"].update(levels=40), "levels"),
        (lambda m: m["tracks"].update(end_points=[10**6]), "end point"),
        (lambda m: m.update(frames=meta["frames"] * 4), "fewer than"),
        (lambda m: m.pop("model"), "malformed"),
    ]:
        with pytest.raises(JmocFormatError, match=message):
            decode(rebuilt(change))
    with pytest.raises(JmocFormatError, match="skeleton"):
        decode(pack([(b"META", sections[b"META"][0]), (b"SKEL", b"HIERARCHY\nROOT x\n{"), (b"CODE", sections[b"CODE"][0])]))


def test_bad_motions_are_refused(load_data):
    m = load_data("bvh/131_02_max.bvh")
    bad = np.array(m.rotations[:10])
    bad[3, 4, 0] = np.nan
    with pytest.raises(InvalidMotionError, match="NaN"):
        jaxmoc.Motion(m.skeleton, m.frame_time, m.root_positions[:10], bad)
    with pytest.raises(InvalidMotionError, match="at least one frame"):
        jaxmoc.Motion(m.skeleton, m.frame_time, m.root_positions[:0], m.rotations[:0])
    with pytest.raises(InvalidMotionError, match="no joint or End Site"):
        encode(m.slice(0, 20), CodecSettings(end_joints=("NotAJoint",)))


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
