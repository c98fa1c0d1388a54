"""Editing through stored trajectories: moved hands land, the rest stays, feet can be pinned."""

import numpy as np
import pytest

import jaxmoc
from jaxmoc import editing
from jaxmoc.codec import CodecSettings, encode, read
from jaxmoc.ik import IKOptions
from jaxmoc.metrics import foot_skate

IK = IKOptions(key_steps=20, refine_steps=20)  # as in test_codec and test_ik: the same compiled solve


@pytest.fixture(scope="module")
def walk(load_data):
    m = load_data("bvh/131_02_max.bvh").slice(0, 300)
    stored = read(encode(m, CodecSettings(drop_levels=2, ik=IK)).data)
    return m, stored, editing.apply(stored)


def test_moved_hands_land_and_the_rest_is_unchanged(walk):
    m, stored, before = walk
    cm = m.skeleton.cm_per_unit
    # both hands: the edit frees as many joints as pinning both feet, so both share one compiled solve
    offsets = {"LeftWrist": np.array([0.0, 4.0, 3.0]) / cm, "RightWrist": np.array([0.0, -3.0, 2.0]) / cm}
    edited = stored
    for name, offset in offsets.items():
        edited = editing.move_end_joint(edited, name, offset, frames=(100, 200), blend=20)
    after = editing.apply(edited)
    pa, pb = jaxmoc.global_positions(after), jaxmoc.global_positions(before)
    inside = slice(100, 200)
    for name, offset in offsets.items():
        hand = m.skeleton.point_names.index(name)
        target = edited.targets[:, list(stored.end_points).index(hand)]
        # in the range the hand is where it was asked to be (IK tolerance: a millimetre on average)
        miss = np.linalg.norm(pa[inside, hand] - target[inside], axis=-1) * cm
        assert miss.mean() < 0.1 and miss.max() < 0.5, name
        moved = (pa[inside, hand] - pb[inside, hand]).mean(axis=0)
        np.testing.assert_allclose(moved, offset, atol=0.1 * np.linalg.norm(offset))
    # outside the blend window nothing changes; bone lengths hold everywhere
    outside = np.r_[0:80, 220:300]
    assert np.abs(pa[outside] - pb[outside]).max() < 1e-4 * m.skeleton.height()
    parents = m.skeleton.point_parents
    bones = np.linalg.norm(pa[:, 1:] - pa[:, parents[1:]], axis=-1)
    np.testing.assert_allclose(bones, np.broadcast_to(np.linalg.norm(m.skeleton.point_offsets[1:], axis=-1), bones.shape),
                               atol=1e-4 * m.skeleton.height())


def test_pinning_feet_lowers_foot_skate(walk):
    m, stored, before = walk
    pinned = editing.apply(editing.pin_feet(stored))
    a = jaxmoc.global_positions(m)
    feet = [stored.end_points[i] for i in editing.feet(stored)]
    h = m.skeleton.height()
    skate_before = foot_skate(a[:, feet], jaxmoc.global_positions(before)[:, feet], 1, h, m.frame_time)
    skate_after = foot_skate(a[:, feet], jaxmoc.global_positions(pinned)[:, feet], 1, h, m.frame_time)
    assert skate_after < skate_before


def test_edit_errors_are_clear(walk):
    _, stored, _ = walk
    with pytest.raises(jaxmoc.JaxmocError, match="not a stored end joint"):
        editing.move_end_joint(stored, "Spine", [0, 1, 0])
    with pytest.raises(jaxmoc.JaxmocError, match="frame range"):
        editing.offset_root(stored, [0, 1, 0], frames=(250, 900))


def test_blend_weights_shape():
    w = editing.blend_weights(100, (30, 60), 10)
    assert w[:20].max() == 0 and w[30:60].min() == 1 and w[70:].max() == 0
    assert np.all(np.diff(w[20:31]) >= 0) and np.all(np.diff(w[59:71]) <= 0)
