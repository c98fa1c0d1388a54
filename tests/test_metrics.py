"""jaxmoc.metrics against answers worked out by hand on small synthetic arrays (DESIGN.md §4)."""

import math

import numpy as np
import pytest

from jaxmoc import metrics


def random_positions(t=6, m=4, seed=0):
    return np.random.default_rng(seed).normal(size=(t, m, 3)) * 10.0


# -- distortion d = 100 ||A - A~||_F / ||A - E(A)||_F ----------------------------------------------

def test_distortion_is_zero_for_a_perfect_decode():
    a = random_positions()
    assert metrics.distortion(a, a.copy()) == 0.0


def test_distortion_is_100_for_the_per_column_mean():
    a = random_positions()
    mean = np.broadcast_to(a.mean(axis=0), a.shape)  # E(A): every row the mean over time
    assert metrics.distortion(a, mean) == pytest.approx(100.0, rel=1e-12)


def test_distortion_by_hand_one_point():
    # A: one point at x = 0 then x = 2; E(A) = (1, 0, 0); ||A - E(A)|| = sqrt(1 + 1)
    a = np.array([[[0.0, 0, 0]], [[2.0, 0, 0]]])
    b = np.array([[[0.0, 0, 0]], [[2.0, 0, 1]]])  # off by 1 in z on the second frame
    assert metrics.distortion(a, b) == pytest.approx(100 / math.sqrt(2), rel=1e-12)  # 70.71


def test_distortion_is_one_frobenius_norm_over_all_points_not_a_per_point_average():
    # joint 0 moves 4 units in x, joint 1 stands still; the error is all on the still joint.
    # ||A - E(A)|| = sqrt(2^2 + 2^2) (joint 0 only); ||A - A~|| = 3: d = 300 / sqrt(8) > 100.
    a = np.array([[[0.0, 0, 0], [5, 5, 5]], [[4.0, 0, 0], [5, 5, 5]]])
    b = a.copy()
    b[0, 1, 1] += 3.0
    assert metrics.distortion(a, b) == pytest.approx(300 / math.sqrt(8), rel=1e-12)  # 106.07


def test_distortion_is_unit_and_origin_free_and_symmetric_in_the_error_sign():
    a = random_positions(seed=1)
    b = a + np.random.default_rng(2).normal(size=a.shape) * 0.5
    d = metrics.distortion(a, b)
    assert 0 < d < 100
    assert metrics.distortion(a * 5.644, b * 5.644) == pytest.approx(d, rel=1e-12)
    assert metrics.distortion(a + 1000.0, b + 1000.0) == pytest.approx(d, rel=1e-9)
    assert metrics.distortion(a, 2 * a - b) == pytest.approx(d, rel=1e-12)  # error -e instead of e
    # (T, M, 3) and the T x 3M matrix are the same thing
    assert metrics.distortion(a.reshape(len(a), -1), b.reshape(len(b), -1)) == pytest.approx(d, rel=1e-12)


def test_distortion_of_a_motion_that_never_moves_is_undefined():
    still = np.ones((4, 2, 3))
    assert math.isnan(metrics.distortion(still, still))
    assert math.isnan(metrics.distortion(still, still + 0.1))
    # within a tenth of a millimetre of standing still (capture noise): undefined too, given the unit
    rng = np.random.default_rng(0)
    noisy = still + rng.normal(0, 0.004, still.shape)  # cm, 1 unit = 1 cm
    assert metrics.spread_cm(noisy, 1.0) < metrics.MIN_SPREAD_CM
    assert math.isnan(metrics.distortion(noisy, still, cm_per_unit=1.0))
    assert math.isfinite(metrics.distortion(noisy, still))  # without the unit, only exact stillness
    moving = still + np.arange(4.0)[:, None, None]
    assert metrics.spread_cm(moving, 2.0) == pytest.approx(2.0 * np.sqrt(3 * 1.25))


def test_distortion_refuses_mismatched_shapes():
    with pytest.raises(ValueError, match="shapes differ"):
        metrics.distortion(np.zeros((3, 2, 3)), np.zeros((3, 3, 3)))


# -- absolute errors -----------------------------------------------------------------------------

def test_position_errors_mean_and_max_in_units_and_cm():
    a = np.zeros((2, 3, 3))
    b = np.zeros((2, 3, 3))
    b[0, 0] = [3.0, 4.0, 0.0]   # 5 units
    b[1, 1] = [0.0, 0.0, -1.0]  # 1 unit
    b[1, 2] = [0.0, 2.0, 0.0]   # 2 units; the other three point-frames are exact
    e = metrics.position_errors(a, b, cm_per_unit=2.0)
    assert e["mean_units"] == pytest.approx(8 / 6, rel=1e-12)
    assert e["max_units"] == pytest.approx(5.0, rel=1e-12)
    assert e["mean_cm"] == pytest.approx(16 / 6, rel=1e-12)
    assert e["max_cm"] == pytest.approx(10.0, rel=1e-12)
    only = metrics.position_errors(a, b, cm_per_unit=2.0, points=[1, 2])
    assert only == pytest.approx({"mean_units": 0.75, "max_units": 2.0, "mean_cm": 1.5, "max_cm": 4.0}, rel=1e-12)


def test_position_errors_in_cmu_units():
    a = np.zeros((1, 1, 3))
    b = np.array([[[1.0, 0, 0]]])
    e = metrics.position_errors(a, b, cm_per_unit=2.54 / 0.45)
    assert e["max_cm"] == pytest.approx(5.6444, abs=1e-4)


# -- sizes and rates -----------------------------------------------------------------------------

def test_raw_bytes_and_ratio():
    assert metrics.raw_bytes(10, 6) == 240  # 10 frames x 6 channels x 4 bytes
    assert metrics.raw_bytes(1247, 96) == 478_848
    assert metrics.compression_ratio(10, 6, 48) == pytest.approx(5.0, rel=1e-12)
    assert metrics.compression_ratio(1247, 96, 2663) == pytest.approx(179.815, abs=1e-3)  # the README's demo row


def test_bits_per_frame_and_kbit_per_second():
    assert metrics.bits_per_frame(48, 10) == pytest.approx(38.4, rel=1e-12)  # 384 bits / 10 frames
    # 384 bits over 10 frames at 120 fps (1/12 s): 4608 bit/s
    assert metrics.kbit_per_second(48, 10, 1 / 120) == pytest.approx(4.608, rel=1e-12)
    assert metrics.kbit_per_second(1000, 30, 1 / 30) == pytest.approx(8.0, rel=1e-12)  # 8000 bits in 1 s


# -- jitter: mean |second difference of A~ - second difference of A| ------------------------------

def test_jitter_by_hand():
    a = np.zeros((4, 1, 3))
    b = a.copy()
    b[2, 0, 2] = 1.0  # one frame bumps 1 unit: second differences 1 then -2
    assert metrics.jitter(a, b) == pytest.approx(1.5, rel=1e-12)


def test_jitter_averages_over_points_and_frames():
    a = np.zeros((4, 2, 3))
    b = a.copy()
    b[2, 0] = [0.0, 3.0, 4.0]  # point 0: |Δ²| = 5, 10; point 1 exact: mean over 4 = 15 / 4
    assert metrics.jitter(a, b) == pytest.approx(3.75, rel=1e-12)


def test_jitter_ignores_constant_offsets_and_linear_drift():
    t = np.arange(20.0)
    a = np.stack([np.sin(t), t**2 / 10, np.cos(t)], -1)[:, None]
    drift = np.stack([0.3 * t + 2, -0.1 * t, 0 * t + 7], -1)[:, None]  # Δ² of a linear function is 0
    assert metrics.jitter(a, a + drift) == pytest.approx(0.0, abs=1e-12)
    assert metrics.jitter(a, a + 1.0) == pytest.approx(0.0, abs=1e-12)
    assert metrics.jitter(a[:2], a[:2] + 5.0) == 0.0  # fewer than three frames: no second difference


# -- contacts and foot skate ---------------------------------------------------------------------

HEIGHT = 100.0       # skeleton height, file units: contact = within 5 units of the lowest and under 15 units/s
FRAME_TIME = 0.1     # 10 fps


def stand_slide_lift(up_axis=1, creep=0.0):
    """``(30, 1, 3)``: frames 0-9 stand (creeping at ``creep`` units/s), 10-19 slide on the floor at
    20 units/s, 20-29 stand still 10 units up."""
    stand = creep * FRAME_TIME * np.arange(10)
    slide = stand[-1] + 2.0 * np.arange(1, 11)
    x = np.concatenate([stand, slide, np.full(10, slide[-1])])
    p = np.zeros((30, 1, 3))
    p[:, 0, [a for a in range(3) if a != up_axis][0]] = x
    p[20:, 0, up_axis] = 10.0
    return p


@pytest.mark.parametrize("up_axis", [1, 2])
def test_contact_frames_low_and_slow(up_axis):
    p = stand_slide_lift(up_axis)
    contact = metrics.contact_frames(p, up_axis, HEIGHT, FRAME_TIME)
    assert contact.shape == (30, 1) and contact.dtype == bool
    expected = np.zeros(30, bool)
    expected[:10] = True  # still and on the floor; sliding at 20 > 15 units/s; lifted 10 > 5 units
    assert np.array_equal(contact[:, 0], expected)
    # a higher speed limit lets the 20 units/s slide count; a higher height limit the lifted stand
    fast = metrics.contact_frames(p, up_axis, HEIGHT, FRAME_TIME, speed_limit=25.0)[:, 0]
    assert fast[:20].all() and not fast[20:].any()
    high = metrics.contact_frames(p, up_axis, HEIGHT, FRAME_TIME, height_limit=11.0)[:, 0]
    assert high[:10].all() and not high[10:20].any() and high[20:].all()
    # height is measured from the foot's own lowest point, wherever the floor is
    raised = p.copy()
    raised[..., up_axis] += 50.0
    assert np.array_equal(metrics.contact_frames(raised, up_axis, HEIGHT, FRAME_TIME), contact)


def test_contact_frames_limits_scale_with_the_height():
    p = stand_slide_lift()
    # a 200-unit skeleton: 30 units/s and 10 units; the lifted stand is at the limit (10 < 10 is false)
    contact = metrics.contact_frames(p, 1, 2 * HEIGHT, FRAME_TIME)[:, 0]
    assert contact[:20].all() and not contact[20:].any()


def test_foot_skate_is_the_added_horizontal_speed_over_the_original_contacts():
    a = stand_slide_lift(creep=1.0)  # the original creeps at 1 unit/s while standing (still a contact)
    assert metrics.contact_frames(a, 1, HEIGHT, FRAME_TIME)[:, 0].tolist() == [True] * 10 + [False] * 20
    b = a.copy()
    b[:10, 0, 0] = 4.0 * FRAME_TIME * np.arange(10)  # the decoded foot slides at 4 units/s instead
    b[10:, 0, 0] += b[9, 0, 0] - a[9, 0, 0]          # then follows the original, offset
    b[:10, 0, 1] += 2.0 * np.sin(np.arange(10))      # and bobs vertically: not skating
    assert metrics.foot_skate(a, b, 1, HEIGHT, FRAME_TIME) == pytest.approx(3.0, rel=1e-9)
    assert metrics.foot_skate(a, a, 1, HEIGHT, FRAME_TIME) == 0.0


def test_foot_skate_counts_only_contact_frames_of_each_foot():
    foot0 = stand_slide_lift()[:, 0]                 # contacts: frames 0-9
    foot1 = np.zeros((30, 3))                        # slides at 30 units/s, then stands: contacts 20-29
    foot1[:20, 0] = 3.0 * np.arange(20)
    foot1[20:, 0] = foot1[19, 0]
    a = np.stack([foot0, foot1], axis=1)
    contact = metrics.contact_frames(a, 1, HEIGHT, FRAME_TIME)
    assert contact[:, 0].tolist() == [True] * 10 + [False] * 20
    assert contact[:, 1].tolist() == [False] * 20 + [True] * 10
    b = a.copy()
    b[:10, 0, 2] = 0.5 * np.arange(10)              # foot 0 skates 5 units/s along z while standing
    b[:19, 1] += np.random.default_rng(3).normal(size=(19, 3)) * 50.0  # foot 1 thrashes off its contacts
    b[19:, 1, 2] = 0.2 * np.arange(11)              # and skates 2 units/s through its stand (frames 20-29)
    b[10:, 0] += np.random.default_rng(4).normal(size=(20, 3)) * 50.0  # foot 0 off its contacts: ignored
    # speeds are frame to frame, so frame 0 has none: foot 0 gives frames 1-9 at +5, foot 1 frames 20-29 at +2
    assert metrics.foot_skate(a, b, 1, HEIGHT, FRAME_TIME) == pytest.approx((9 * 5 + 10 * 2) / 19, rel=1e-9)


def test_foot_skate_degenerate_clips():
    lifted = np.zeros((10, 1, 3))
    lifted[:, 0, 0] = 3.0 * np.arange(10)  # always sliding at 30 units/s: never a contact
    assert metrics.foot_skate(lifted, lifted * 2, 1, HEIGHT, FRAME_TIME) == 0.0
    one = np.zeros((1, 1, 3))
    assert metrics.foot_skate(one, one + 1, 1, HEIGHT, FRAME_TIME) == 0.0
