"""The error-bounded encoder's rounding toward zero: the per-frame error tracker is exact, and the
rounding spends the bound without breaking it."""

import numpy as np
import pytest

import jaxmoc
from jaxmoc import quaternions as quat
from jaxmoc.codec import BoundedSettings, encode_bounded, read_sections
from jaxmoc.codec.bounded import stored_steps
from jaxmoc.codec.budget import FrameErrors
from jaxmoc.errors import InvalidSettingsError
from jaxmoc.kinematics import Kinematics, reference_positions


@pytest.fixture(scope="module")
def walk():
    return jaxmoc.load(jaxmoc.sample_path("walk"))


@pytest.mark.parametrize("with_translations", [False, True], ids=["offsets", "animated translations"])
def test_the_tracker_agrees_with_forward_kinematics_after_any_changes(walk, with_translations):
    """Random changes of single tracks (proposed at every frame or at some), each taken at random
    frames: the tracked positions and errors are those of FK of the changed motion, and each
    proposal's frame error is what FK would give."""
    rng = np.random.default_rng(0)
    s = walk.skeleton
    frames = np.arange(0, 400, 7)
    kinematics = Kinematics.from_skeleton(s, np.float64)
    root = np.asarray(walk.root_positions[frames], np.float64).copy()
    rotations = np.asarray(walk.rotations[frames], np.float64).copy()
    translations = None
    if with_translations:
        scale = rng.uniform(0.9, 1.1, (len(frames), s.num_joints, 1))
        translations = np.asarray(s.offsets, np.float64) * scale
    reference = kinematics.positions(root + rng.normal(size=root.shape), rotations, translations)
    errors = FrameErrors(s, reference, root, rotations, translations)
    kinds = ["root", "rotation"] + (["translation"] if with_translations else [])
    for _ in range(120):
        kind, joint = kinds[rng.integers(len(kinds))], int(rng.integers(1, s.num_joints))
        rows = None if rng.random() < 0.5 else np.flatnonzero(rng.random(len(frames)) < 0.5)  # some frames only
        at = np.arange(len(frames)) if rows is None else rows
        if kind == "root":
            new = root + rng.normal(size=root.shape)
            proposal, target = errors.propose_root(new[at], rows), root
        elif kind == "rotation":
            joint = int(rng.integers(0, s.num_joints))
            new = quat.rplus(rotations[:, joint], rng.normal(scale=0.1, size=(len(frames), 3)))
            proposal, target = errors.propose_rotation(joint, new[at], rows), rotations[:, joint]
        else:
            new = translations[:, joint] + rng.normal(size=(len(frames), 3))
            proposal, target = errors.propose_translation(joint, new[at], rows), translations[:, joint]
        moved_root, moved_rotations = root.copy(), rotations.copy()
        moved_translations = None if translations is None else translations.copy()
        if kind == "root":
            moved_root = new
        elif kind == "rotation":
            moved_rotations[:, joint] = new
        else:
            moved_translations[:, joint] = new
        moved = kinematics.positions(moved_root, moved_rotations, moved_translations)
        expected = np.linalg.norm(moved - reference, axis=-1).max(axis=1)[at]
        np.testing.assert_allclose(proposal.frame_error, expected, rtol=0, atol=1e-9)
        take = rng.random(len(at)) < 0.5
        errors.accept(proposal, take)
        target[at[take]] = new[at[take]]
    positions = kinematics.positions(root, rotations, translations)
    np.testing.assert_allclose(errors.positions, positions, rtol=0, atol=1e-9)
    np.testing.assert_allclose(errors.frame_errors(), np.linalg.norm(positions - reference, axis=-1).max(axis=1),
                               rtol=0, atol=1e-9)


@pytest.fixture(scope="module")
def rounded_and_plain(walk):
    clip = walk.slice(0, 300)
    reference = reference_positions(clip)
    return clip, reference, {
        name: encode_bounded(clip, BoundedSettings(1.0, **kw), reference=reference)
        for name, kw in (("plain", {"rounding_passes": ()}), ("rounded", {}), ("depth 2", {"rounding_depths": (2,)}),
                         ("depth 3", {"rounding_depths": (3,)}), ("depth 4", {"rounding_depths": (4,)}))
    }


def test_rounding_toward_zero_makes_smaller_files_that_keep_the_bound(rounded_and_plain):
    clip, reference, files = rounded_and_plain
    for name, encoded in files.items():
        decoded = reference_positions(jaxmoc.decompress(encoded.data))
        worst = np.sqrt(np.max(np.sum((decoded - reference) ** 2, axis=-1))) * clip.skeleton.cm_per_unit
        assert worst <= 1.0, name
    sizes = {name: len(e.data) for name, e in files.items()}
    assert sizes["rounded"] < 0.9 * sizes["plain"], sizes
    # the depth search keeps the smallest of the depths it may try (the sizes here are unimodal in depth)
    assert sizes["rounded"] == min(sizes[f"depth {d}"] for d in (2, 3, 4)), sizes


def test_the_header_holds_the_steps_the_codes_were_made_with(rounded_and_plain):
    """The steps in the file are the 3-significant-digit steps the encoder quantized with, so the
    encoder's closed loop measured what the decoder computes."""
    clip, reference, files = rounded_and_plain
    meta = read_sections(files["rounded"].data)[1]
    steps = meta["tracks"]["steps"]
    every = [steps["root"], *steps["rotations"], *steps["translations"]]
    assert every == [float(f"{x:.3g}") for x in every]
    np.testing.assert_array_equal(stored_steps(every), every)


@pytest.mark.parametrize("change", [{"rounding_passes": (0.0,)}, {"rounding_passes": (1.5,)}, {"rounding_depths": ()},
                                    {"rounding_depths": (-1,)}, {"rounding_depths": (1.5,)}], ids=str)
def test_rounding_settings_that_cannot_encode_are_refused(change):
    with pytest.raises(InvalidSettingsError, match="rounding"):
        BoundedSettings(1.0, **change)


def _tracks_of(clip, settings):
    """What :func:`encode_bounded` codes a clip with: its tracks, the skeleton read back, the
    analytic steps, the bound (file units), the reference and the offsets of animated translations."""
    from jaxmoc.codec.bounded import DECODE_TOLERANCE_CM, _Tracks, analytic_steps
    from jaxmoc.codec.header import parse_skeleton_text, skeleton_text
    from jaxmoc.codec.layout import default_levels, split_motion
    from jaxmoc.pyramid import max_levels

    split = split_motion(clip)
    skeleton = parse_skeleton_text(skeleton_text(split.skeleton), split.skeleton.source_format,
                                   split.skeleton.cm_per_unit, None, 0)
    bound = (settings.max_error_cm - DECODE_TOLERANCE_CM) / clip.skeleton.cm_per_unit
    position, rotations = analytic_steps(skeleton, bound, settings.position_share, split.animated,
                                         clip.joint_translations)
    steps = np.concatenate([[position], rotations, [position] * len(split.animated)])
    levels = min(default_levels(clip.num_frames), max_levels(clip.num_frames))
    tracks = _Tracks(clip, skeleton, split.animated, levels, settings.rotation_space)
    offsets = None if clip.joint_translations is None else np.asarray(skeleton.offsets, np.float64)
    return tracks, skeleton, steps, bound, reference_positions(clip), offsets


@pytest.mark.parametrize("name", ["walk", "run"])
def test_rounding_every_depth_at_once_gives_each_depths_codes(name):
    """The encoder rounds its depths as one stack of frames; each frame's rounding is its own, so
    every depth's codes are those of that depth rounded alone. The run's ASF bones of one or two
    dofs reduce their rotations by unwrapped Euler angles, which follow the rows given: each
    coding's frames are reduced apart."""
    clip = jaxmoc.load(jaxmoc.sample_path(name)).slice(1, 201)
    settings = BoundedSettings(1.0)
    tracks, skeleton, steps, bound, reference, offsets = _tracks_of(clip, settings)
    assert name == "walk" or not all(tracks.three_angles)  # the run exercises the Euler reduction
    depths = (2, 3, 4)
    together = tracks.code_within(steps, settings.rounding_passes, depths, bound, reference, skeleton, offsets)
    for depth in depths:
        alone = tracks.code_within(steps, settings.rounding_passes, (depth,), bound, reference, skeleton, offsets)[depth]
        for ((coarse_a, details_a), rec_a), ((coarse_b, details_b), rec_b) in zip(together[depth], alone):
            np.testing.assert_array_equal(coarse_a, coarse_b)
            for a, b in zip(details_a, details_b):
                np.testing.assert_array_equal(a, b)
            np.testing.assert_array_equal(rec_a, rec_b)


def test_a_reduction_to_fewer_angles_of_stacked_codings_is_each_codings_own():
    run = jaxmoc.load(jaxmoc.sample_path("run")).slice(1, 101)
    tracks = _tracks_of(run, BoundedSettings(1.0))[0]
    joint = tracks.three_angles.index(False)  # a bone of fewer than three dofs
    samples = np.asarray(run.rotations[:, joint], np.float64)
    halves = samples[:60], -samples[20:]  # two codings' frames; the second starts far from the first's end
    apart = np.concatenate([tracks._reconstruction(joint + 1, h) for h in halves])
    np.testing.assert_array_equal(tracks._reconstruction(joint + 1, np.concatenate(halves), [60, 80]), apart)
