"""Error-bounded coding: every joint and End Site within E cm in every frame, asserted exactly."""

import json
import struct
import zlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmoc
from jaxmoc.bitstream import container_version, pack, unpack
from jaxmoc.codec import BoundedSettings, decode, decode_bounded, encode_bounded, read_sections
from jaxmoc.codec.bounded import analytic_steps, lever_arms, motion_of, read_bounded
from jaxmoc.codec.programs import TrackStore, decode_windows, whole_clip
from jaxmoc.errors import InvalidMotionError, InvalidSettingsError, JmocFormatError
from jaxmoc.kinematics import reference_positions
from jaxmoc.skeleton import Motion

from helpers import ROOT

# (name, file, skeleton, frames): the bundled sample (31-joint CMU BVH), a 43-joint BVH, ASF/AMC
# (the bundled run), and a BVH from another studio (a placeholder root above an animated Hips)
FAMILIES = [
    ("walk", None, None, None),
    ("bvh/14_19_daz.bvh", "bvh/14_19_daz.bvh", None, 300),
    ("run", None, None, None),
    ("noncmu/bandai_dataset-2_walk_elderly_004.bvh", "noncmu/bandai_dataset-2_walk_elderly_004.bvh", None, None),
]
BOUNDS = [0.1, 1.0, 5.0]


def clip(name, relative, skeleton, frames, load_data):
    if name == "walk":
        return jaxmoc.load(jaxmoc.sample_path("walk"))
    if name == "run":
        return jaxmoc.load(*jaxmoc.io.SAMPLES["run"])
    m = load_data(relative, skeleton)
    return m if frames is None else m.slice(0, frames)


def worst_error_cm(a, b, cm, axis=None):
    return np.sqrt(np.max(np.sum((a - b) ** 2, axis=-1), axis=axis)) * cm


@pytest.fixture(scope="module")
def encoded(load_data):
    """Every family at every bound, encoded once: ``{(name, E): (motion, reference, BoundedEncoded)}``."""
    out = {}
    for name, relative, skeleton, frames in FAMILIES:
        m = clip(name, relative, skeleton, frames, load_data)
        ref = reference_positions(m)
        for bound in BOUNDS:
            out[name, bound] = (m, ref, encode_bounded(m, BoundedSettings(bound), reference=ref))
    return out


@pytest.mark.parametrize("bound", BOUNDS)
@pytest.mark.parametrize("name", [f[0] for f in FAMILIES])
def test_every_point_of_every_frame_is_within_the_bound(encoded, name, bound):
    m, ref, enc = encoded[name, bound]
    decoded = jaxmoc.decompress(enc.data)  # the public decoder, as a user reads the file
    assert decoded.skeleton.same_hierarchy(m.skeleton) and decoded.num_frames == m.num_frames
    errors = worst_error_cm(ref, reference_positions(decoded), m.skeleton.cm_per_unit, axis=1)  # per frame
    assert errors.max() <= bound, (name, bound, errors.max())
    assert errors[0] <= bound  # the T-pose first frame of the cgspeed files too
    assert errors.max() == pytest.approx(enc.measured_max_error_cm, rel=1e-9)
    # a bound is not a loose promise: the encoder spends it
    assert errors.max() > 0.5 * bound


def test_bigger_bounds_make_smaller_files(encoded):
    for name, *_ in FAMILIES:
        sizes = [len(encoded[name, b][2].data) for b in BOUNDS]
        assert sizes[0] > sizes[1] > sizes[2], (name, sizes)


def test_a_cut_between_two_clips_stays_within_the_bound():
    """A discontinuity (the walk's frame 600 followed by frame 100) is coded like any frame."""
    walk = jaxmoc.load(jaxmoc.sample_path("walk"))
    a, b = walk.slice(300, 600), walk.slice(100, 400)
    joined = Motion(walk.skeleton, walk.frame_time, np.concatenate([a.root_positions, b.root_positions]),
                    np.concatenate([a.rotations, b.rotations]))
    ref = reference_positions(joined)
    enc = encode_bounded(joined, BoundedSettings(1.0), reference=ref)
    errors = worst_error_cm(ref, reference_positions(decode_bounded(enc.data)), walk.skeleton.cm_per_unit, axis=1)
    assert errors.max() <= 1.0 and errors[298:302].max() <= 1.0


def test_lever_arms_on_a_chain_with_known_lengths():
    # root -> A (offset 0) -> B (offset 2) -> End Site (offset 3): a straight chain
    text = """HIERARCHY
ROOT A
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT B
  {
    OFFSET 0 2 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    End Site
    {
      OFFSET 0 3 0
    }
  }
}
MOTION
Frames: 1
Frame Time: 0.01
0 0 0 0 0 0 0 0 0
"""
    skel = jaxmoc.io.bvh.parse_bvh(text).skeleton
    arms, counts = lever_arms(skel)
    np.testing.assert_allclose(arms, [5.0, 3.0])  # A moves the End Site 2 + 3 away, B moves it 3 away
    np.testing.assert_array_equal(counts, [2, 2])  # the End Site has two rotating joints above it
    position_step, steps = analytic_steps(skel, 1.0, 0.1, ())
    # equal shares: theta_j = 0.9 / (2 L_j), step = 2 theta / sqrt(3)
    np.testing.assert_allclose(steps, 2 * 0.9 / (2 * np.array([5.0, 3.0])) / np.sqrt(3))
    assert position_step == pytest.approx(2 * 0.1 / np.sqrt(3))


def test_float32_decode_agrees_with_the_encoders_float64_reconstruction(encoded):
    m, ref, enc = encoded["walk", 0.1]
    stored = read_bounded(*read_sections(enc.data))
    coarse = np.asarray(stored.coarse[1], np.float64)
    details = tuple(np.asarray(d, np.float64) for d in stored.details[1])
    float64 = np.stack(list(_synthesize_numpy(coarse, details, m.num_frames, stored.layout.groups[1].space)), axis=1)  # (T, J, 4)
    float32 = whole_clip(stored)["rotations"]  # the decoder's program (every joint of the walk has 3 channels)
    # the same rotations to 1e-5 rad (1e-3 cm on a 1 m lever): the bound survives another machine
    from jaxmoc import quaternions as quat

    as64 = quat.normalize(float32.astype(np.float64))
    assert np.max(quat.geodesic_distance(float64, as64)) < 1e-5


def _synthesize_numpy(coarse, details, length, space):
    from jaxmoc import quaternions as quat
    from jaxmoc.pyramid import Pyramid, synthesize

    for i in range(coarse.shape[0]):
        yield synthesize(Pyramid(quat.exp(coarse[i]), tuple(d[i] for d in details), length, space))


def test_the_decoder_vmaps_over_clips_and_differentiates_in_the_coefficients(encoded):
    from jaxmoc.pyramid import synthesize_span

    _, _, enc = encoded["run", 1.0]
    stored = read_bounded(*read_sections(enc.data))
    store = TrackStore.of([stored])
    n = stored.layout.frames
    starts = jnp.array([0, n - 16], jnp.int32)
    # the pure decode of two windows (vmapped over them), jitted as a user would
    two = jax.jit(lambda a: decode_windows(a, store.rows, store.lengths, jnp.zeros_like(starts), starts,
                                           structure=store.structure, window=16))(store.arrays)
    whole = whole_clip(stored)
    for start, rotations in zip((0, n - 16), np.asarray(two["rotations"])):  # each window, the same frames
        _same_rotations(rotations, whole["rotations"][start : start + 16])
    # differentiable in the stored coefficients: one joint's rotation track, both windows
    coarse = jnp.asarray(store.arrays["coarse"][1][:, 3:4])
    details = tuple(jnp.asarray(d[:, 3:4]) for d in store.arrays["details"][1])

    def moved(c):
        return jnp.sum(jax.vmap(lambda s: synthesize_span(jaxmoc.quaternions.exp(c), details, n, s, 16,
                                                          stored.layout.groups[1].space))(starts)[..., 1])

    g = np.asarray(jax.jit(jax.grad(moved))(coarse))
    assert np.all(np.isfinite(g)) and np.any(g != 0)


def test_the_file_is_version_4_and_says_what_it_is(encoded):
    _, _, enc = encoded["walk", 1.0]
    assert container_version(enc.data) == 4
    meta = json.loads(unpack(enc.data)[b"META"][0])
    assert meta["representation"] == "bounded" and meta["bound_cm"] == 1.0
    assert meta["tracks"]["rotation_space"] == "chordal"
    assert "error-bounded" in jaxmoc.codec.describe(enc.data)
    with pytest.raises(JmocFormatError, match="error-bounded"):
        jaxmoc.codec.read(enc.data)  # no trajectories to edit or solve


def _distortion(a, b):
    a, b = a.reshape(len(a), -1), b.reshape(len(b), -1)
    return 100 * np.linalg.norm(a - b) / np.linalg.norm(a - a.mean(axis=0))


def test_the_version_4_error_bounded_fixture_decodes_as_when_written():
    """The walk's first 200 frames at 1 cm in format version 4 (tests/data, written 2026-12-24),
    and their decode then: a later decoder must give the same motion, within what the decoder
    promises across machines (1e-4 cm), and so within the bound."""
    data = (ROOT / "tests" / "data" / "v4_walk_200_bounded.jmoc").read_bytes()
    expected = np.load(ROOT / "tests" / "data" / "v4_walk_200_bounded_decoded.npz")["positions"]
    assert container_version(data) == 4
    decoded = decode_bounded(data)
    positions = np.asarray(jaxmoc.global_positions(decoded))
    assert worst_error_cm(positions, expected, decoded.skeleton.cm_per_unit) <= 1e-4
    walk = jaxmoc.load(jaxmoc.sample_path("walk")).slice(0, 200)
    assert worst_error_cm(positions, reference_positions(walk), decoded.skeleton.cm_per_unit) <= 1.0


def test_decoding_an_error_bounded_file_never_imports_the_ik_solver(tmp_path):
    """A new process that decodes an error-bounded file and writes its BVH leaves optimistix and
    lineax unimported: they take 0.3-0.8 s to import, and such a file has no IK."""
    import os
    import subprocess
    import sys

    script = ("import sys, jaxmoc; jaxmoc.enable_compilation_cache(); m = jaxmoc.decompress(sys.argv[1]); "
              "jaxmoc.save(m, sys.argv[2]); "
              "print(sorted(n for n in ('optimistix', 'lineax', 'jaxmoc.ik.solve') if n in sys.modules), m.num_frames)")
    # the run's own caches (tests/conftest.py), so the subprocess loads the decoding program
    env = dict(os.environ, JAXMOC_CACHE=os.environ.get("JAXMOC_CACHE", str(ROOT / ".jax_cache")))
    out = subprocess.run([sys.executable, "-c", script, str(ROOT / "tests" / "data" / "v4_walk_200_bounded.jmoc"),
                          str(tmp_path / "decoded.bvh")], capture_output=True, text=True, timeout=300, env=env)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["[]", "200"] and (tmp_path / "decoded.bvh").stat().st_size > 0, out.stdout


def test_the_version_2_error_bounded_fixture_decodes_as_before():
    """An error-bounded file written before format version 4 (tests/data: the walk's first 200
    frames at 1 cm, rotations in the tangent-space "quaternion" space), written and decoded by the
    code of commit 5a5f41f, decodes to that decode within what the decoder promises across
    machines (1e-4 cm), and within its bound; the encoder still writes that version when asked for
    that space."""
    data = (ROOT / "tests" / "data" / "v2_walk_200_bounded.jmoc").read_bytes()
    expected = np.load(ROOT / "tests" / "data" / "v2_walk_200_bounded_decoded.npz")["positions"]
    assert container_version(data) == 2
    decoded = decode_bounded(data)
    cm = decoded.skeleton.cm_per_unit
    positions = np.asarray(jaxmoc.global_positions(decoded))
    assert worst_error_cm(positions, expected, cm) <= 1e-4
    walk = jaxmoc.load(jaxmoc.sample_path("walk")).slice(0, 200)
    assert worst_error_cm(positions, reference_positions(walk), cm) <= 1.0
    again = encode_bounded(walk, BoundedSettings(1.0, rotation_space="quaternion")).data
    assert container_version(again) == 2 and unpack(again)[b"CODE"][0] == unpack(data)[b"CODE"][0]  # the same codes


def test_the_version_1_fixture_decodes_as_before():
    """A PGA/IK file written by the version-1 codec (tests/data; the walk's first 256 frames), and
    its decode at that time. The stored trajectories decode exactly; the IK's inner joints were
    solved in float32 then, on one machine, whose rounding picked its poses in the IK's null space
    (other poses with the same end points, up to 4 cm apart): today's float64 solve, the same on
    every CPU (test_batch), is held to what the codec promises of them, the distortion and the
    worst point against the original."""
    data = (ROOT / "tests" / "data" / "v1_walk_256.jmoc").read_bytes()
    expected = np.load(ROOT / "tests" / "data" / "v1_walk_256_decoded.npz")["positions"]
    assert container_version(data) == 1
    decoded = decode(data)
    assert decoded.meta["representation"] == "pga"
    positions = np.asarray(jaxmoc.global_positions(decoded.motion))
    cm = decoded.motion.skeleton.cm_per_unit
    np.testing.assert_allclose(positions[:, 0], expected[:, 0], atol=1e-4)  # the root: a stored trajectory
    original = reference_positions(jaxmoc.load(jaxmoc.sample_path("walk")))[:256]
    assert _distortion(original, positions) == pytest.approx(_distortion(original, expected), abs=0.1)
    worst = np.linalg.norm(original - positions, axis=-1).max() * cm
    assert worst == pytest.approx(np.linalg.norm(original - expected, axis=-1).max() * cm, abs=0.5)
    # the end joints land where the stored trajectories put them, on any CPU, to the solve's reach
    ends = list(decoded.end_points)
    assert np.linalg.norm(positions[:, ends] - expected[:, ends], axis=-1).max() * cm < 0.5


def corrupt_cases(data):
    sections = unpack(data)
    meta = json.loads(sections[b"META"][0])

    def forged(change, version=container_version(data)):
        m = json.loads(json.dumps(meta))
        change(m)
        return pack([(b"META", json.dumps(m).encode()), (b"SKEL", sections[b"SKEL"][0]), (b"CODE", sections[b"CODE"][0])],
                    version=version)

    flipped = bytearray(data)
    flipped[len(data) // 2] ^= 0x10
    return {
        "truncated": (data[: len(data) // 2], "checksum|truncated"),
        "bit flip": (bytes(flipped), "checksum"),
        "more frames than codes": (forged(lambda m: m.update(frames=m["frames"] * 4)), "fewer than"),
        "unknown representation": (forged(lambda m: m.update(representation="wavelet")), "unknown representation"),
        "a step missing": (forged(lambda m: m["tracks"]["steps"]["rotations"].pop()), "step counts"),
        "a zero step": (forged(lambda m: m["tracks"]["steps"].update(root=0.0)), "steps"),
        "no steps": (forged(lambda m: m["tracks"].pop("steps")), "malformed"),
        "animated joint out of range": (forged(lambda m: m["tracks"].update(animated=[10**6], translations=True)
                                               or m["tracks"]["steps"].update(translations=[0.1])), "animated"),
        "frames overflowing an integer": (forged(lambda m: m.update(frames=1e400)), "absurd frame count"),
        "an animated index that is not a whole number": (forged(lambda m: m["tracks"].update(animated=[1.5], translations=True)
                                                                or m["tracks"]["steps"].update(translations=[0.1])),
                                                         "malformed|animated|fewer"),
        "a step that makes coefficients out of range": (forged(lambda m: m["tracks"]["steps"].update(root=1e300)),
                                                        "out of range"),
        "an unknown rotation space": (forged(lambda m: m["tracks"].update(rotation_space="euler")),
                                       "unknown rotation space"),
        "a version-2 header naming a rotation space": (forged(lambda m: None, version=2), "version-2 header names a rotation"),
        "v1 header naming a representation": (pack([(b"META", json.dumps(meta).encode()), (b"SKEL", sections[b"SKEL"][0]),
                                                     (b"CODE", sections[b"CODE"][0])], version=1), "version-1"),
    }


CORRUPT = ["truncated", "bit flip", "more frames than codes", "unknown representation", "a step missing", "a zero step",
           "no steps", "animated joint out of range", "frames overflowing an integer",
           "an animated index that is not a whole number", "a step that makes coefficients out of range",
           "an unknown rotation space", "a version-2 header naming a rotation space", "v1 header naming a representation"]


@pytest.mark.parametrize("case", CORRUPT)
def test_corrupt_error_bounded_files_are_refused_in_one_line(encoded, case):
    _, _, enc = encoded["walk", 5.0]
    data, message = corrupt_cases(enc.data)[case]
    with pytest.raises(JmocFormatError, match=message) as info:
        decode(data)
    assert "\n" not in str(info.value)
    with pytest.raises(JmocFormatError):  # `jaxmoc info` validates as a decoder does
        jaxmoc.codec.describe(data)


@pytest.mark.parametrize("bound", [0.0, -1.0, float("nan"), float("inf"), 1e-5])
def test_a_bound_that_is_not_a_positive_number_is_refused(bound):
    with pytest.raises(InvalidSettingsError, match="positive"):
        BoundedSettings(bound)


@pytest.mark.parametrize("change", [{"levels": -1}, {"levels": 2.5}, {"max_scale": 0.0}, {"track_factors": (0.0,)},
                                    {"search_steps": -1}, {"position_share": 1.0}], ids=str)
def test_settings_that_cannot_encode_are_refused(change):
    with pytest.raises(InvalidSettingsError):
        BoundedSettings(1.0, **change)


def test_rotations_that_are_not_unit_quaternions_are_refused():
    walk = jaxmoc.load(jaxmoc.sample_path("walk")).slice(0, 32)
    with pytest.raises(InvalidMotionError, match="unit quaternions"):
        encode_bounded(walk.replace(rotations=walk.rotations * 1.01), BoundedSettings(1.0))


def test_a_bound_finer_than_float32_holds_far_from_the_origin_is_refused_not_looped():
    walk = jaxmoc.load(jaxmoc.sample_path("walk")).slice(0, 16)
    far = walk.replace(root_positions=walk.root_positions + 3e5 + 0.37)
    with pytest.raises(InvalidMotionError, match="finer than float32"):
        encode_bounded(far, BoundedSettings(0.0002))


def test_a_skeleton_of_no_height_encodes():
    text = """HIERARCHY
ROOT A
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  End Site
  {
    OFFSET 0 0 0
  }
}
MOTION
Frames: 3
Frame Time: 0.01
0 0 0 0 0 0
1 0 0 10 0 0
2 0 0 20 0 0
"""
    motion = jaxmoc.io.bvh.parse_bvh(text)
    enc = encode_bounded(motion, BoundedSettings(0.5))
    assert worst_error_cm(reference_positions(motion), reference_positions(decode_bounded(enc.data)),
                          motion.skeleton.cm_per_unit) <= 0.5


@pytest.mark.parametrize("name", ["walk", "run"])
def test_each_decode_has_a_skeleton_of_its_own(encoded, name):
    """A process parses a skeleton text once (``header._parsed_skeleton``): every decode still
    gets arrays (and ASF extras) of its own, equal to those of a fresh parse."""
    from jaxmoc.codec import header

    data = encoded[name, 1.0][2].data
    hits = header._parsed_skeleton.cache_info().hits
    first, second = jaxmoc.decompress(data).skeleton, jaxmoc.decompress(data).skeleton
    assert header._parsed_skeleton.cache_info().hits >= hits + 1  # the second decode's parse was kept
    for field in ("parents", "offsets", "end_sites", "end_site_parents"):
        a, b = getattr(first, field), getattr(second, field)
        assert np.array_equal(a, b) and not np.shares_memory(a, b)
    first.offsets[1] += 1.0
    assert not np.array_equal(first.offsets, jaxmoc.decompress(data).skeleton.offsets)
    if name == "run":  # ASF: the axis frames and dofs are the decode's own too
        bone = next(j for j, dofs in enumerate(first.asf["dofs"]) if j and dofs)
        first.asf["dofs"][bone].clear()
        first.asf["axis_quaternions"][bone] = 0.0
        fresh = jaxmoc.decompress(data).skeleton.asf
        assert fresh["dofs"][bone] and np.any(fresh["axis_quaternions"][bone])


@pytest.mark.parametrize("frames", [(0, 1), (600, 640), (1200, 1247)])
def test_a_frame_window_decodes_those_frames_as_the_whole_clip_does(encoded, frames):
    m, ref, enc = encoded["walk", 1.0]
    window = jaxmoc.decompress(enc.data, frames=frames)
    assert window.num_frames == frames[1] - frames[0]
    a = reference_positions(window)
    b = reference_positions(jaxmoc.decompress(enc.data))[frames[0] : frames[1]]
    assert np.abs(a - b).max() * m.skeleton.cm_per_unit < 1e-4  # float32: another fusion order
    assert worst_error_cm(ref[frames[0] : frames[1]], a, m.skeleton.cm_per_unit) <= 1.0


def test_the_window_computes_only_the_samples_it_needs():
    from jaxmoc.pyramid import level_sizes, window_ranges

    ranges = window_ranges(1247, 9, 600, 610)
    sizes = level_sizes(1247, 9)
    assert ranges[0] == (600, 610)
    assert all(hi - lo <= 10 for lo, hi in ranges)  # about half the finer range plus the stencil, never the level
    assert all(0 <= lo < hi <= n for (lo, hi), n in zip(ranges, sizes))


@pytest.mark.parametrize("frames", [(5, 5), (-1, 3), (0, 10**6), ("a", 3)])
def test_a_window_outside_the_clip_is_refused(encoded, frames):
    _, _, enc = encoded["walk", 1.0]
    with pytest.raises(InvalidMotionError, match="frames"):
        jaxmoc.decompress(enc.data, frames=frames)


# -- batch decoding: programs that do not depend on the clip (jaxmoc.codec.programs, jaxmoc.batch)

def _same_rotations(a, b, atol=2e-5):
    """``a`` and ``b`` ``(..., 4)`` the same rotations (q and -q alike)."""
    assert np.abs(np.abs(np.sum(a * b, axis=-1)) - 1).max() < atol


def _programs():
    from jaxmoc.cache import ExecutableStats

    return ExecutableStats.built + ExecutableStats.loaded


@pytest.mark.parametrize("name", [f[0] for f in FAMILIES])
def test_batch_decoding_equals_per_file_decoding(encoded, name):
    """Every family (ASF dofs projected in the program, animated translations, End Sites): the
    batch's rotations, root and FK positions are the per-file decode's, for three files at once."""
    files = [encoded[name, bound][2].data for bound in BOUNDS]
    batch = jaxmoc.decode_batch(files, positions=True)
    for i, data in enumerate(files):
        motion = jaxmoc.decompress(data)
        n = motion.num_frames
        assert batch["frames"][i] == n and batch["rotations"].shape[1] == n
        _same_rotations(batch["rotations"][i], motion.rotations)
        cm = motion.skeleton.cm_per_unit
        assert np.abs(batch["root"][i] - motion.root_positions).max() * cm < 1e-4
        reference = reference_positions(motion)
        # FK in float32 in the program (float64 for the reference): a few ulps of the motion's extent
        float32_fk = 1e-4 + 4 * np.finfo(np.float32).eps * np.abs(reference).max() * cm
        assert np.abs(batch["positions"][i] - reference).max() * cm < float32_fk




def test_a_rotation_track_whose_decode_strays_from_the_closed_loop_is_found():
    """Joint 2 decoded 0.01 rad off at one frame (float32 rounding is about 1e-6 rad): only its
    track (joint j is track j + 1) is named."""
    from jaxmoc.codec.bounded import STRAY_ANGLE, _stray_tracks
    from jaxmoc.quaternions import axis_rotation, multiply

    walk = jaxmoc.load(jaxmoc.sample_path("walk")).slice(0, 8)
    ours = [np.asarray(walk.root_positions, np.float64)] + [np.asarray(walk.rotations[:, j], np.float64)
                                                            for j in range(walk.skeleton.num_joints)]
    rotations = np.array(walk.rotations, np.float64)
    rotations[5, 2] = multiply(rotations[5, 2], np.asarray(axis_rotation(0, np.array(0.01))))
    rotations[3, 4] = multiply(rotations[3, 4], np.asarray(axis_rotation(1, np.array(0.1 * STRAY_ANGLE))))
    assert _stray_tracks(walk.replace(rotations=rotations), ours) == [3]
    assert _stray_tracks(walk, ours) == []


def test_a_joint_whose_steps_reach_half_turns_still_keeps_the_bound(tmp_path):
    """A 161-frame cut of the walk, through BVH text: at 2 and 5 cm the thumb's steps (its lever
    is 4 cm) grow to 1-2 rad, where the decoder's float32 prediction could flip between nearly
    opposite neighbours and leave the closed loop's by a half turn. The encoder refused it
    ("finer than float32 decoding holds"); now that track takes finer steps, and the bound holds."""
    path = tmp_path / "cut.bvh"
    jaxmoc.save(jaxmoc.load(jaxmoc.sample_path("walk")).slice(428, 589), path)
    motion = jaxmoc.load(path)
    for bound in (2.0, 5.0):
        data = jaxmoc.compress(motion, max_error_cm=bound, representation="bounded")
        error = np.linalg.norm(reference_positions(jaxmoc.decompress(data)) - reference_positions(motion), axis=-1)
        assert error.max() * motion.skeleton.cm_per_unit <= bound


# -- a raw store: clips so short that their float32 values take fewer bytes than codes and steps --

@pytest.fixture(scope="module")
def raw_store(load_data):
    """One frame of a MotionBuilder BVH (many joints at rest: its values compress below its
    per-joint steps and codes) at 1 cm: ``(motion, reference, raw encoding, coded encoding)``."""
    m = load_data("bvh/05_20_mb.bvh").slice(0, 1)
    ref = reference_positions(m)
    raw = encode_bounded(m, BoundedSettings(1.0), reference=ref)
    coded = encode_bounded(m, BoundedSettings(1.0, raw_store=False), reference=ref)
    return m, ref, raw, coded


def test_a_clip_whose_codes_cost_more_than_its_values_is_stored_raw(raw_store):
    m, ref, raw, coded = raw_store
    assert raw.raw and not coded.raw
    assert container_version(raw.data) == 5 and container_version(coded.data) == 4
    assert len(raw.data) < len(coded.data)
    meta = json.loads(unpack(raw.data)[b"META"][0])
    assert meta["tracks"]["values"] == "float32" and meta["tracks"]["levels"] == 0 and "steps" not in meta["tracks"]
    decoded = jaxmoc.decompress(raw.data)
    cm = m.skeleton.cm_per_unit
    # float32 values of float64 tracks: far inside any bound the encoder accepts
    assert worst_error_cm(reference_positions(decoded), ref, cm) <= 1e-4
    assert raw.measured_max_error_cm <= 1e-4
    assert "stored raw" in raw.summary() and "stored raw" in jaxmoc.codec.describe(raw.data)
    batch = jaxmoc.decode_batch([raw.data, coded.data], positions=True)
    _same_rotations(batch["rotations"][0], decoded.rotations)
    assert np.abs(batch["positions"][0] - ref).max() * cm <= 1e-4


def _walk_raw_store(frames: int) -> tuple:
    """A raw store of the walk's first ``frames`` as the encoder writes one (whatever its size
    against the coded file's): ``(motion, bytes)``."""
    from jaxmoc.codec.bounded import _Tracks, _pack_raw
    from jaxmoc.codec.layout import split_motion

    walk = jaxmoc.load(jaxmoc.sample_path("walk")).slice(0, frames)
    split = split_motion(walk)
    tracks = _Tracks(walk, split.skeleton, split.animated, 0, "chordal")
    return walk, _pack_raw(walk, split.skeleton, split.animated, tracks.raw_values(), 1.0, 0.0)


def test_a_raw_store_of_many_frames_decodes_in_windows_and_batches():
    """A raw store of 40 frames (which the encoder would code): windows, whole clips and batches
    decode its values, by the programs that decode the coded files of its skeleton."""
    from jaxmoc.codec.programs import TrackStore

    walk, data = _walk_raw_store(40)
    ref, cm = reference_positions(walk), walk.skeleton.cm_per_unit
    whole = jaxmoc.decompress(data)
    assert worst_error_cm(reference_positions(whole), ref, cm) <= 1e-4
    window = jaxmoc.decompress(data, frames=(7, 30))
    assert np.array_equal(window.rotations, whole.rotations[7:30])
    rows = jaxmoc.decode_batch([data, data], starts=[3, 20], length=16)
    _same_rotations(rows["rotations"][0], whole.rotations[3:19])
    _same_rotations(rows["rotations"][1], whole.rotations[20:36])
    clip = jaxmoc.decode_batch([data])
    _same_rotations(clip["rotations"][0], whole.rotations)
    # one store with a coded file of the walk of no pyramid level (4 frames): the same structure,
    # so the same programs
    coded = encode_bounded(walk.slice(0, 4), BoundedSettings(5.0, raw_store=False)).data
    stored = [read_bounded(*read_sections(d)) for d in (data, coded)]
    assert len(TrackStore.group(stored)) == 1


def _raw_corrupt_cases(data):
    sections = unpack(data)
    meta = json.loads(sections[b"META"][0])
    code = sections[b"CODE"][0]

    def forged(change=lambda m: None, code=code, version=5):
        m = json.loads(json.dumps(meta))
        change(m)
        return pack([(b"META", json.dumps(m).encode()), (b"SKEL", sections[b"SKEL"][0]), (b"CODE", code)],
                    version=version)

    nan = bytearray(code)
    nan[4:8] = struct.pack("<f", float("nan"))
    huge = bytearray(code)
    huge[4:8] = struct.pack("<f", 3e38)
    return {
        "values cut short": (forged(code=code[:-4]), "holds .* bytes, not the"),
        "a value that is not finite": (forged(code=bytes(nan)), "not finite or out of range"),
        "a value out of range": (forged(code=bytes(huge)), "not finite or out of range"),
        "more frames than values": (forged(lambda m: m.update(frames=m["frames"] * 4)), "not the"),
        "ten million frames": (forged(lambda m: m.update(frames=10**7)), "cannot fit"),
        "pyramid levels": (forged(lambda m: m["tracks"].update(levels=1)), "raw store has pyramid levels"),
        "steps beside the values": (forged(lambda m: m["tracks"].update(steps={"root": 0.1})), "steps"),
        "a rotation space": (forged(lambda m: m["tracks"].update(rotation_space="chordal")), "rotation space"),
        "unknown values": (forged(lambda m: m["tracks"].update(values="float16")), "unknown track values"),
        "null values": (forged(lambda m: m["tracks"].update(values=None)), "unknown track values"),
        "a version-4 header storing values": (forged(version=4), "version-4 header stores float32"),
    }


RAW_CORRUPT = ["values cut short", "a value that is not finite", "a value out of range", "more frames than values",
               "ten million frames", "pyramid levels", "steps beside the values", "a rotation space", "unknown values",
               "null values", "a version-4 header storing values"]


@pytest.fixture(scope="module")
def walk_raw_store():
    return _walk_raw_store(2)[1]


@pytest.mark.parametrize("case", RAW_CORRUPT)
def test_corrupt_raw_stores_are_refused_in_one_line(walk_raw_store, case):
    data, message = _raw_corrupt_cases(walk_raw_store)[case]
    with pytest.raises(JmocFormatError, match=message) as info:
        decode(data)
    assert "\n" not in str(info.value)
    with pytest.raises(JmocFormatError):
        jaxmoc.codec.describe(data)
