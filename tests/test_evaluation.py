"""The measures of a round trip (``jaxmoc.evaluation``), on decodes whose answer is known exactly."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxmoc
from jaxmoc.codec import CodecSettings, Decoded, encode, read_sections
from jaxmoc.evaluation import feet_points, measure
from jaxmoc.ik import IKResult


@pytest.fixture(scope="module")
def walk():
    motion = jaxmoc.load(jaxmoc.sample_path("walk")).slice(300, 600)
    return motion, encode(motion, CodecSettings(geodesics=6, drop_levels=3))


def as_decoded(motion, enc, status=0):
    """A Decoded of ``enc``'s file whose motion is ``motion`` (a decode with a known answer)."""
    t = motion.num_frames
    ik = IKResult(jnp.zeros((t, 6)), jnp.asarray(motion.rotations), jnp.full((t,), status), jnp.zeros(t),
                  jnp.full((t,), 5))
    meta = read_sections(enc.data)[1]
    return Decoded(motion, ik, tuple(enc.end_points), np.zeros((t, len(enc.end_points), 3)), 0.0, meta)


def test_a_perfect_decode_measures_zero_error_and_the_file_ratio(walk):
    motion, enc = walk
    report = measure(motion, enc.data, as_decoded(motion, enc))
    assert report["distortion"] == 0 and report["max_error_cm"] == 0 and report["jitter_cm"] == 0
    assert report["foot_skate_cm_per_s"] == pytest.approx(0, abs=1e-9)
    raw = 300 * motion.skeleton.num_channels * 4
    assert report["raw_bytes"] == raw and report["compressed_bytes"] == len(enc.data)
    assert report["ratio"] == pytest.approx(raw / len(enc.data))
    assert report["bits_per_frame"] == pytest.approx(8 * len(enc.data) / 300)
    assert report["ik_converged_fraction"] == 1.0 and report["ik_mean_steps"] == 5
    assert report["representation"] == "pga" and report["geodesics"] == 6 and report["drop_levels"] == 3


def test_a_rigid_shift_is_measured_as_that_shift_in_cm(walk):
    motion, enc = walk
    shift = 2.0 / motion.skeleton.cm_per_unit  # 2 cm up, in file units
    moved = motion.replace(root_positions=motion.root_positions + np.array([0.0, shift, 0.0]))
    report = measure(motion, enc.data, as_decoded(moved, enc, status=1))
    assert report["mean_error_cm"] == pytest.approx(2.0, rel=1e-5)
    assert report["max_error_cm"] == pytest.approx(2.0, rel=1e-5)
    assert report["end_joint_max_error_cm"] == pytest.approx(2.0, rel=1e-5)
    assert report["jitter_cm"] == pytest.approx(0.0, abs=1e-6)  # a constant shift has no second difference
    assert report["ik_converged_fraction"] == 0.0


def test_the_feet_are_the_two_lowest_end_points(walk):
    motion, enc = walk
    names = [motion.skeleton.point_names[p] for p in feet_points(motion, enc.end_points)]
    assert len(names) == 2 and all("Foot" in n or "Toe" in n for n in names), names
