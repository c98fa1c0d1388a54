"""Shared pose models: the map-reduce fit, the ``MODL`` section (format version 3), and files
that use a model they do not own."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest

import jaxmoc
from jaxmoc import quaternions as quat
from jaxmoc.bitstream import assemble, replace_section, stored_sections, unpack
from jaxmoc.codec import CodecSettings, decode, describe, encode, read_sections
from jaxmoc.codec.layout import split_motion
from jaxmoc.codec.header import MODEL_SECTION, model_section, truncated_model_section
from jaxmoc.codec.model import quantize_model
from jaxmoc.errors import JaxmocError, JmocFormatError
from jaxmoc.packing import PackJob, _Runner, fit_shared_models
from jaxmoc.pga import PoseModel, fit_pga, tangent_moments

from helpers import data_file

SETTINGS = CodecSettings(geodesics=8, drop_levels=3, position_step_cm=2.0, root_step_cm=2.0)
#: Two subjects' ASF/AMC clips: one hierarchy (a family), two skeletons.
CLIPS = [("asfamc/07_02.amc", "asfamc/07.asf"), ("asfamc/09_06.amc", "asfamc/09.asf")]


@pytest.fixture(scope="module")
def clips():
    return [jaxmoc.load(data_file(amc), data_file(asf)) for amc, asf in CLIPS]


@pytest.fixture(scope="module")
def shared(clips):
    """The family model fitted by map-reduce over the two clips (in this process)."""
    jobs = [PackJob(f"clip{i}", str(data_file(amc)), str(data_file(asf))) for i, (amc, asf) in enumerate(CLIPS)]
    models = fit_shared_models(_Runner(), jobs, geodesics=16)
    assert set(models) == {"clip0", "clip1"} and models["clip0"] is models["clip1"]
    return models["clip0"]


def test_the_map_reduce_fit_is_the_fit_of_all_frames_at_once(clips, shared):
    """Statistics that add up give the model of the pooled frames: the same mean, variances and
    geodesics as PGA of the clips' frames concatenated (fitted in one piece, float32)."""
    joints = list(split_motion(clips[0]).model_joints)
    pooled = np.concatenate([np.asarray(m.rotations[:, joints], np.float32) for m in clips])
    mean, vectors, values = (np.asarray(x, np.float64) for x in fit_pga(pooled))
    assert np.abs(np.asarray(quat.rminus(np.asarray(shared.mean, np.float64), mean))).max() < 1e-4  # radians
    np.testing.assert_allclose(np.asarray(shared.variances), values[:16], rtol=2e-3, atol=1e-7)
    # leading geodesics with well-separated variances agree up to sign
    separated = [i for i in range(8) if min(abs(values[i] - values[j]) for j in range(16) if j != i) > 0.05 * values[i]]
    dots = np.abs(np.sum(np.asarray(shared.geodesics)[separated].reshape(len(separated), -1)
                         * vectors[separated].reshape(len(separated), -1), axis=1))
    assert len(separated) >= 3 and dots.min() > 0.999, dots


def test_tangent_moments_add_up_over_chunks(clips):
    """Chunked statistics of a clip equal those of its halves added (the reduce of the fit)."""
    joints = list(split_motion(clips[0]).model_joints)
    rotations = np.asarray(clips[0].rotations[:, joints], np.float32)
    mean = np.asarray(PoseModel.fit(clips[0], joints=tuple(joints)).mean)
    whole = tangent_moments(mean, rotations)
    halves = [tangent_moments(mean, part) for part in (rotations[:300], rotations[300:])]
    assert whole[2] == halves[0][2] + halves[1][2] == len(rotations)
    # the first moments are sums of tangent vectors about their own mean: near 0, where the float32
    # rounding of each frame's term (under a radian) is what is left, and it depends on how the frames are split
    np.testing.assert_allclose(whole[0], halves[0][0] + halves[1][0], rtol=1e-6,
                               atol=len(rotations) * np.finfo(np.float32).eps)
    np.testing.assert_allclose(whole[1], halves[0][1] + halves[1][1], rtol=1e-6, atol=1e-6)


@pytest.fixture(scope="module")
def own_and_shared(clips, shared):
    """One clip encoded with the shared model as its own (version 1) and as a shared one (version 3)."""
    motion = clips[0]
    as_own = encode(motion, SETTINGS, full_model=shared)
    as_shared = encode(motion, SETTINGS, shared_model=shared)
    return as_own, as_shared


def test_a_shared_model_file_decodes_as_the_same_model_owned(own_and_shared):
    as_own, as_shared = own_and_shared
    sections, meta = read_sections(as_shared.data)
    assert as_shared.data[4:6] == struct.pack("<H", 3) and MODEL_SECTION in sections
    assert meta["model"]["shared"] and meta["model"]["k"] == 8 and meta["model"]["stored_k"] == 16
    # the section, its 13-byte header included, is what a library shares
    stored = next(r[2] for r in stored_sections(as_shared.data) if r[0] == MODEL_SECTION)
    assert as_shared.shared_bytes == 13 + len(stored)
    a, b = decode(as_own.data).motion, decode(as_shared.data).motion
    assert np.array_equal(np.asarray(a.rotations), np.asarray(b.rotations))
    assert "in the shared model (its section holds 16 geodesics)" in describe(as_shared.data)


def test_a_model_section_cut_to_k_geodesics_is_the_model_cut_first(shared, own_and_shared):
    _, as_shared = own_and_shared
    payload = unpack(as_shared.data)[MODEL_SECTION][0]
    cut = truncated_model_section(payload, 8)
    joints = split_motion(jaxmoc.load(data_file(CLIPS[0][0]), data_file(CLIPS[0][1]))).model_joints
    assert cut == model_section(quantize_model(shared.truncate(8), SETTINGS.model_step, SETTINGS.mean_step_deg),
                                joints, SETTINGS.model_step, SETTINGS.mean_step_deg)
    smaller = replace_section(as_shared.data, MODEL_SECTION, cut)
    assert len(smaller) < len(as_shared.data)
    assert np.array_equal(np.asarray(decode(smaller).motion.rotations), np.asarray(decode(as_shared.data).motion.rotations))


def test_a_model_of_other_joints_is_refused(clips, shared):
    bvh = jaxmoc.load(data_file("bvh/05_11_pirouette_daz.bvh"))  # 43 joints
    with pytest.raises(JaxmocError, match="fit the model on clips of this skeleton"):
        encode(bvh, SETTINGS, shared_model=shared)
    with pytest.raises(JaxmocError, match="k = 20"):
        encode(clips[0], CodecSettings(geodesics=20), shared_model=shared)


def with_meta(data: bytes, change, version: int | None = None) -> bytes:
    """``data`` with its header's JSON changed (stored uncompressed), in container ``version``."""
    records = stored_sections(data)
    meta = json.loads(unpack(data)[b"META"][0])
    change(meta)
    payload = json.dumps(meta).encode()
    return assemble([(b"META", 0, payload, len(payload))] + records[1:], version or struct.unpack_from("<H", data, 4)[0])


@pytest.mark.parametrize("damage,message", [
    (lambda d: with_meta(d, lambda m: m["model"].update(k=17)), "k = 17 is not within the model section's 16"),
    (lambda d: with_meta(d, lambda m: None, version=2), "a version-2 header names a shared pose model"),
    (lambda d: assemble([r for r in stored_sections(d) if r[0] != MODEL_SECTION], 3), "section MODL is missing"),
    (lambda d: replace_section(d, MODEL_SECTION, b'{"k":16}'), "the model section has no header"),
    (lambda d: replace_section(d, MODEL_SECTION, unpack(d)[MODEL_SECTION][0][:-3]), "integer stream"),
    (lambda d: replace_section(d, MODEL_SECTION, b'{"k":16,"joints":[1]}\0'), "model section's header is malformed"),
    (lambda d: replace_section(d, MODEL_SECTION, b"[" * 100_000 + b"\0"), "model section's header is malformed"),
    (lambda d: with_meta(d, lambda m: m["model"].update(joints=[1, 2])), r"holds \['joints'\]: only the model section"),
])
def test_a_damaged_model_section_is_refused_with_its_offset(own_and_shared, damage, message):
    _, as_shared = own_and_shared
    with pytest.raises(JmocFormatError, match=message):
        decode(damage(as_shared.data))


def test_a_clip_the_shared_model_cannot_serve_keeps_its_own(clips, shared):
    """Where no file with the family's model meets the target, the clip's own model is used, even
    when only the shared one was asked for (``pose_model="shared"``)."""
    from jaxmoc.kinematics import motion_global_positions
    from jaxmoc.metrics import distortion
    from jaxmoc.packing import compress_job

    useless = PoseModel(shared.mean, shared.geodesics * 0, shared.variances, shared.total_variance, shared.joints)
    amc, asf = CLIPS[1]
    fixed = frozenset({"geodesics", "drop_levels", "end_joints"})
    job = PackJob("run", str(data_file(amc)), str(data_file(asf)), SETTINGS, fixed, "pga", (6.0, None, None))
    own, with_shared = compress_job(job, None, useless, own=False)
    assert with_shared is None and MODEL_SECTION not in unpack(own)
    d = distortion(np.asarray(motion_global_positions(clips[1]), np.float64),
                   np.asarray(motion_global_positions(decode(own).motion), np.float64))
    assert d <= 6.0
