"""Skeleton and Motion: unit detection, heights, end joints, hierarchy queries, validation."""

import numpy as np
import pytest

from jaxmoc.errors import InvalidMotionError
from jaxmoc.skeleton import CM_PER_UNIT_CMU, Motion, Skeleton, detect_cm_per_unit

R3 = ("Zrotation", "Yrotation", "Xrotation")
P6 = ("Xposition", "Yposition", "Zposition") + R3


def chain_skeleton(**changes):
    """root -> A -> B, B with two End Sites; the root sits 40 units below the body."""
    fields = dict(names=("root", "A", "B"), parents=[-1, 0, 1],
                  offsets=[[0, -40, 0], [0, 50, 0], [3, 0, 0]], channels=(P6, R3, R3),
                  end_sites=[[0, -25, 0], [1, 0, 0]], end_site_parents=[2, 2], cm_per_unit=1.0)
    fields.update(changes)
    return Skeleton(**fields)


@pytest.fixture(scope="module")
def walk(load_data):
    return load_data("bvh/131_02_max.bvh")  # the bundled 131_02_walk.bvh: byte-identical


# -- units and height ----------------------------------------------------------------------------

def test_cmu_unit_is_one_over_045_inch():
    assert CM_PER_UNIT_CMU == pytest.approx(2.54 / 0.45, rel=1e-15)
    assert CM_PER_UNIT_CMU == pytest.approx(5.644, abs=1e-3)


@pytest.mark.parametrize("height,cm", [
    (30.0, 2.54 / 0.45),  # CMU: a 1.7 m person is ~30 units of 5.644 cm
    (24.27, 2.54 / 0.45), # the walk's rest-pose extent
    (20.0, 2.54 / 0.45),  # lower edge of the CMU band
    (170.0, 1.0),         # centimetres
    (1.75, 100.0),        # metres
    (68.0, 2.54),         # inches
    (1750.0, 0.1),        # millimetres
    (5.0, 2.54 / 0.45),   # no human-sized reading: CMU's unit
    (10_000.0, 2.54 / 0.45),
])
def test_detect_cm_per_unit(height, cm):
    assert detect_cm_per_unit(height) == pytest.approx(cm, rel=1e-12)


def test_height_leaves_the_root_out():
    s = chain_skeleton()
    rest = s.rest_positions()
    # root (0,-40,0), A (0,10,0), B (3,10,0), End Sites (3,-15,0) and (4,10,0)
    np.testing.assert_allclose(rest, [[0, -40, 0], [0, 10, 0], [3, 10, 0], [3, -15, 0], [4, 10, 0]])
    assert s.height() == pytest.approx(25.0)  # y from -15 to 10; 50 with the root


def test_loaded_clips_are_read_in_cmu_units(walk, load_data):
    run = load_data("asfamc/09_06.amc", "asfamc/09.asf")
    for m in (walk, run):
        h = m.skeleton.height()
        assert 20 <= h < 45, h
        assert m.skeleton.cm_per_unit == pytest.approx(CM_PER_UNIT_CMU)
        assert 120 < h * m.skeleton.cm_per_unit < 200  # 137 cm and 173 cm rest-pose extents
    assert walk.skeleton.height() == pytest.approx(24.267, abs=1e-3)


# -- hierarchy queries ---------------------------------------------------------------------------

def test_point_names_and_parents():
    s = chain_skeleton()
    assert s.num_joints == 3 and s.num_points == 5 and s.num_channels == 12
    assert s.point_names == ("root", "A", "B", "B_end", "B_end2")  # a second End Site on B: "_end2"
    assert s.point_parents.tolist() == [-1, 0, 1, 2, 2]
    np.testing.assert_allclose(s.point_offsets[3:], [[0, -25, 0], [1, 0, 0]])
    assert s.index("B") == 2
    with pytest.raises(KeyError, match="joints are: root, A, B"):
        s.index("C")


def test_walk_points_and_children(walk):
    s = walk.skeleton
    assert (s.num_joints, s.num_points, s.num_channels) == (31, 38, 96)  # 6 + 30 x 3 channels
    names = s.point_names
    assert names[31:] == ("LeftToe_end", "RightToe_end", "Head_end", "LFingers_end", "LThumb_end",
                          "RFingers_end", "RThumb_end")
    kids = s.children()
    by_name = lambda i: [names[k] for k in kids[s.index(i)]]
    assert by_name("Hips") == ["LHipJoint", "RHipJoint", "lowerback"]
    assert by_name("Chest2") == ["lowerneck", "LeftCollar", "RightCollar"]
    assert by_name("LeftWrist") == ["lhand", "LThumb"]
    assert by_name("LeftToe") == ["LeftToe_end"]
    assert all(kids[i] == [] for i in range(31, 38))  # End Sites are leaves
    every_child = sorted(c for k in kids for c in k)
    assert every_child == list(range(1, 38))  # every point but the root has exactly one parent
    for p, k in enumerate(kids):
        assert all(s.point_parents[c] == p for c in k)


def test_default_end_points_of_the_walk(walk):
    s = walk.skeleton
    names = [s.point_names[i] for i in s.default_end_points()]
    # The feet: the toe End Sites, the lowest points, which touch the ground.
    # The head: its End Site (the top of the head).
    # The hands: each hand's fingers and thumb End Sites lie within 0.15 heights of the wrist, so
    # they merge into the joint where their branches meet, the wrist (lhand/LThumb both hang from it).
    assert names == ["LeftWrist", "RightWrist", "LeftToe_end", "RightToe_end", "Head_end"]
    # no merging: every leaf, fingers and thumbs included
    unmerged = [s.point_names[i] for i in s.default_end_points(merge_radius=0.0)]
    assert unmerged == list(s.point_names[31:])


def test_default_end_points_of_the_run(load_data):
    s = load_data("asfamc/09_06.amc", "asfamc/09.asf").skeleton
    # the same families in ASF names: wrists (fingers and thumbs merged), toes, head
    assert [s.point_names[i] for i in s.default_end_points()] == ["lwrist", "rwrist", "ltoes_end", "rtoes_end", "head_end"]


def test_root_chain():
    names = ("joint_Root", "Hips", "Spine", "LeftLeg")
    s = Skeleton(names, [-1, 0, 1, 1], np.zeros((4, 3)), (P6, P6, R3, R3), np.zeros((0, 3)), [], 1.0)
    assert s.root_chain() == (0,)
    # a placeholder root whose single child carries the body's position (the Bandai files)
    assert s.root_chain(np.array([False, True, False, False])) == (0, 1)
    assert s.root_chain(np.array([True, False, False, False])) == (0,)
    # down a single-child path, to the deepest animated joint on it
    deep = Skeleton(("r", "a", "b", "c", "d"), [-1, 0, 1, 2, 2], np.zeros((5, 3)), (P6, R3, P6, R3, R3),
                    np.zeros((0, 3)), [], 1.0)
    assert deep.root_chain(np.array([True, False, True, False, False])) == (0, 1, 2)
    assert deep.root_chain(np.array([True, True, False, False, False])) == (0, 1)
    # a root with two children is its own chain, whatever is animated below
    branching = Skeleton(("r", "a", "b"), [-1, 0, 0], np.zeros((3, 3)), (P6, P6, R3), np.zeros((0, 3)), [], 1.0)
    assert branching.root_chain(np.array([True, True, False])) == (0,)


def test_root_chain_of_the_walk_is_its_root(walk):
    assert walk.skeleton.root_chain(walk.skeleton.has_position_channels()) == (0,)


def test_same_hierarchy():
    s = chain_skeleton()
    assert s.same_hierarchy(chain_skeleton(offsets=np.ones((3, 3))))  # offsets may differ
    assert s.same_hierarchy(chain_skeleton(end_sites=np.zeros((2, 3)), cm_per_unit=5.0))
    assert not s.same_hierarchy(chain_skeleton(names=("root", "A", "C")))
    assert not s.same_hierarchy(chain_skeleton(parents=[-1, 0, 0]))
    assert not s.same_hierarchy(chain_skeleton(channels=(P6, R3, R3[::-1])))
    assert not s.same_hierarchy(chain_skeleton(end_site_parents=[2, 1]))


def test_same_hierarchy_of_real_skeletons(walk, load_data):
    s = walk.skeleton
    assert s.same_hierarchy(s.replace(offsets=s.offsets * 2))
    assert not s.same_hierarchy(load_data("asfamc/09_06.amc", "asfamc/09.asf").skeleton)


@pytest.mark.parametrize("changes,match", [
    (dict(names=(), parents=[], offsets=np.zeros((0, 3)), channels=()), "at least one joint"),
    (dict(parents=[-1, 0]), "one entry per joint"),
    (dict(channels=(P6, R3)), "one entry per joint"),
    (dict(parents=[0, 0, 1]), "root"),
    (dict(parents=[-1, 2, 0]), "parent before its child"),
    (dict(parents=[-1, -1, 1]), "parent before its child"),
    (dict(end_site_parents=[2]), "same length"),
])
def test_invalid_skeletons(changes, match):
    with pytest.raises(InvalidMotionError, match=match):
        chain_skeleton(**changes)


# -- Motion validation ---------------------------------------------------------------------------

def still_motion(frames=4, **changes):
    s = chain_skeleton()
    rot = np.zeros((frames, 3, 4))
    rot[..., 0] = 1.0
    fields = dict(skeleton=s, frame_time=1 / 120, root_positions=np.zeros((frames, 3)), rotations=rot)
    fields.update(changes)
    return Motion(**fields)


def test_a_valid_motion():
    m = still_motion(4)
    assert m.num_frames == 4
    assert m.frame_rate == pytest.approx(120.0) and m.duration == pytest.approx(4 / 120)
    tr = m.local_translations()
    np.testing.assert_allclose(tr[:, 1:], np.broadcast_to(m.skeleton.offsets[1:], (4, 2, 3)))
    np.testing.assert_allclose(tr[:, 0], 0.0)
    assert m.slice(1, 3).num_frames == 2


def with_value(field, value):
    """Arrays of a valid 4-frame motion with one entry of ``field`` (frame 1) set to ``value``."""
    rot = np.zeros((4, 3, 4))
    rot[..., 0] = 1.0
    arrays = {"rotations": rot, "root_positions": np.zeros((4, 3))}
    arrays[field][1, 0] = value
    return arrays


@pytest.mark.parametrize("changes,match", [
    (with_value("rotations", np.nan), "NaN"),
    (with_value("rotations", np.inf), "NaN or infinite"),
    (with_value("root_positions", np.nan), "NaN"),
    (dict(rotations=np.zeros((0, 3, 4)), root_positions=np.zeros((0, 3))), "at least one frame"),
    (dict(rotations=np.zeros((4, 2, 4))), r"rotations must be \(T, 3, 4\)"),
    (dict(rotations=np.zeros((4, 3, 3))), r"rotations must be \(T, 3, 4\)"),
    (dict(rotations=np.zeros((4, 12))), r"rotations must be \(T, 3, 4\)"),
    (dict(root_positions=np.zeros((5, 3))), r"root_positions must be \(4, 3\)"),
    (dict(root_positions=np.zeros((4, 2))), r"root_positions must be \(4, 3\)"),
    (dict(frame_time=0.0), "frame_time: 0 s is not a frame time"),
    (dict(frame_time=float("nan")), "frame_time: nan s is not a frame time"),
    (dict(frame_time=1e-30), "not a frame time"),
    (dict(frame_time=1e5), "not a frame time"),
    (dict(frame_time="0.01"), "not a number of seconds"),
    (dict(joint_translations=np.zeros((4, 2, 3))), r"joint_translations must be \(4, 3, 3\)"),
    (dict(joint_translations=np.full((4, 3, 3), np.nan)), "NaN"),
])
def test_invalid_motions(changes, match):
    with pytest.raises(InvalidMotionError, match=match):
        still_motion(4, **changes)


def test_end_point_presets_on_the_bundled_walk():
    import jaxmoc

    s = jaxmoc.load(jaxmoc.sample_path("walk")).skeleton
    leaves = s.leaves()
    assert all(not s.children()[i] for i in leaves) and len(leaves) == len(s.end_sites)  # the walk's leaves are its End Sites
    assert s.end_points("leaves") == leaves
    assert s.end_points("merged") == s.default_end_points() and set(s.end_points("merged")) <= set(leaves) | set(range(s.num_joints))
    dense = s.end_points("dense")
    assert set(leaves) < set(dense) and 0 not in dense  # adds the middle of each limb, never the root
    names = [s.point_names[i] for i in dense if i not in leaves]
    assert any("Leg" in n or "Knee" in n for n in names), names  # knees are limb middles
    assert s.end_points("Head, lhand") == tuple(sorted((s.index("Head"), s.index("lhand"))))
    assert s.end_points(("Head",)) == (s.index("Head"),)
    with pytest.raises(InvalidMotionError, match="no joint or End Site named 'Nope'"):
        s.end_points("Nope")
