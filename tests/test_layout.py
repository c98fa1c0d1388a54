"""The file's track layout: one description that the encoder writes from and the reader reads from."""

import json

import numpy as np
import pytest

import jaxmoc
from jaxmoc.bitstream import decode_varints, unpack
from jaxmoc.codec import CodecSettings, encode, read
from jaxmoc.codec.layout import Layout, default_levels, split_motion
from jaxmoc.pyramid import level_sizes


def small_layout(animated=0, drop=1):
    return Layout.of(frames=37, levels=3, drop=drop, model_joints=5, geodesics=2, active=4, chain=2,
                     animated=animated, end_points=3)


@pytest.mark.parametrize("animated", [0, 2])
def test_groups_come_in_the_documented_order(animated):
    layout = small_layout(animated)
    names = [g.name for g in layout.groups]
    assert names == (["root", "chain", "translations", "ends"] if animated else ["root", "chain", "ends"])
    assert [g.space for g in layout.groups][:2] == ["euclidean", "quaternion"]
    assert layout.num_tracks == 1 + 2 + animated + 3


@pytest.mark.parametrize("drop", [0, 1, 3])
def test_count_matches_the_readme_formula(drop):
    layout = small_layout(drop=drop)
    sizes = level_sizes(37, 3)  # 37, 19, 10, 5
    odd = [sizes[2] - sizes[3], sizes[1] - sizes[2], sizes[0] - sizes[1]]  # coarsest detail level first
    tracks = 1 + 2 + 3
    expected = 5 * 3 + 2 * 4 * 3 + tracks * 3 * (sizes[3] + sum(odd[: 3 - drop]))
    assert layout.count() == expected


@pytest.mark.parametrize("drop", [0, 2])
def test_flatten_and_unflatten_are_inverse(drop):
    layout = small_layout(animated=1, drop=drop)
    rng = np.random.default_rng(3)
    mean = rng.integers(-50, 50, (5, 3))
    geodesics = rng.integers(-50, 50, (2, 4, 3))
    odd = layout.detail_sizes()
    tracks = [(rng.integers(-9, 9, (layout.coarse_size(), 3)),
               tuple(rng.integers(-9, 9, (n, 3)) for n in odd[: layout.levels - drop]) + (None,) * drop)
              for _ in range(layout.num_tracks)]
    flat = layout.flatten(mean, geodesics, tracks)
    assert flat.shape == (layout.count(),)
    mean2, geo2, tracks2 = layout.unflatten(flat)
    np.testing.assert_array_equal(mean2, mean)
    np.testing.assert_array_equal(geo2, geodesics)
    for (c, d), (c2, d2) in zip(tracks, tracks2):
        np.testing.assert_array_equal(c2, c)
        assert len(d2) == layout.levels
        for a, b in zip(d, d2):
            assert (a is None and b is None) or np.array_equal(a, b)


@pytest.mark.parametrize("animated", [0, 2])
def test_group_blocks_stack_each_groups_tracks_as_unflatten_gives_them(animated):
    layout = Layout.bounded(frames=37, levels=3, joints=4, animated=animated, rotation_space="chordal")
    codes = np.random.default_rng(5).integers(-99, 99, layout.count())
    _, _, tracks = layout.unflatten(codes)
    blocks = layout.group_blocks(codes)
    assert len(blocks) == len(layout.groups)
    first = 0
    for group, (coarse, details) in zip(layout.groups, blocks):
        members = tracks[first : first + group.count]
        first += group.count
        np.testing.assert_array_equal(coarse, np.stack([c for c, _ in members]))
        assert len(details) == layout.levels
        for level, d in enumerate(details):
            np.testing.assert_array_equal(d, np.stack([t[level] for _, t in members]))
    with pytest.raises(ValueError, match="without a pose model"):
        small_layout().group_blocks(np.zeros(small_layout().count(), np.int64))


def test_a_real_file_holds_exactly_the_integers_its_layout_implies():
    motion = jaxmoc.load(jaxmoc.sample_path("walk")).slice(0, 300)
    data = encode(motion, CodecSettings(geodesics=6, drop_levels=2)).data
    sections = unpack(data)
    meta = json.loads(sections[b"META"][0])
    split = split_motion(motion)
    layout = Layout.of(300, meta["tracks"]["levels"], 2, len(split.model_joints), 6, len(meta["model"]["active"]),
                       len(split.chain), len(split.animated), len(meta["tracks"]["end_points"]))
    assert meta["tracks"]["levels"] == default_levels(300)
    raw = sections[b"CODE"][0]
    codes = decode_varints(raw, layout.count())  # every byte used: a leftover byte would raise
    assert codes.size == layout.count()
    stored = read(data)
    assert stored.targets.shape == (300, len(meta["tracks"]["end_points"]), 3)
    assert stored.chain_rotations.shape == (300, len(split.chain), 4)
