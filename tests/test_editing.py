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


# -- error-bounded files: the decoded motion edited by IK on the edited joints' chains ----------


@pytest.fixture(scope="module")
def bounded_walk(tmp_path_factory):
    """The bundled walk's first 300 frames as an error-bounded file at 1 cm, and its decode."""
    walk = jaxmoc.load(jaxmoc.sample_path("walk")).slice(0, 300)
    path = tmp_path_factory.mktemp("bounded_edit") / "walk.jmoc"
    path.write_bytes(jaxmoc.compress(walk, max_error_cm=1.0, representation="bounded"))
    return path, jaxmoc.decompress(path.read_bytes())


def _outside(skeleton, chains):
    """The points not below the top joint of any of ``chains``: what an edit of them leaves alone."""
    tops, parents, outside = {c[-1] for c in chains}, skeleton.point_parents, []
    for p in range(len(parents)):
        a = p
        while a >= 0 and a not in tops:
            a = int(parents[a])
        if a < 0:
            outside.append(p)
    return outside


def test_pinning_the_feet_of_an_error_bounded_file_keeps_the_bound_and_lowers_the_slide(bounded_walk, tmp_path, capsys):
    """``jaxmoc edit --pin-feet`` on an error-bounded file: the feet held by leg IK (toe, ankle, knee,
    hip), encoded again at the file's bound; every point outside the legs within that bound of the
    input's decode; the edit itself stops the feet sliding, and the new file keeps the pinned feet
    within the bound of where they were pinned (what is left of the slide is that bound's noise:
    up to 2 E between a contact's first and last frames)."""
    from jaxmoc.cli import main

    from jaxmoc.metrics import contact_frames, foot_slide

    path, before = bounded_walk
    out = tmp_path / "pinned.jmoc"
    capsys.readouterr()
    assert main(["edit", str(path), str(out), "--pin-feet"]) == 0
    said = capsys.readouterr().out
    after = jaxmoc.decompress(out.read_bytes())
    s, cm = before.skeleton, before.skeleton.cm_per_unit
    pb, pa = jaxmoc.global_positions(before), jaxmoc.global_positions(after)
    feet = editing._feet(s, pb, 1)
    outside = _outside(s, [editing.chain_of(s, f) for f in feet])
    assert len(outside) == s.num_points - 2 * 5  # the legs: hip, knee, ankle, toe and the toe's End Site
    assert np.linalg.norm(pa[:, outside] - pb[:, outside], axis=-1).max() * cm <= 1.0
    contact = contact_frames(pb[:, feet], 1, s.height(), before.frame_time)
    slide = [foot_slide(p[:, feet], contact, before.frame_time) * cm for p in (pb, pa)]
    pinned = jaxmoc.global_positions(editing.edit_motion(before, editing.MotionEdit(pin_feet=True)))
    assert foot_slide(pinned[:, feet], contact, before.frame_time) * cm < 0.3 * slide[0]
    on_ground = np.linalg.norm(pa[:, feet] - pinned[:, feet], axis=-1)[contact]
    assert on_ground.size and on_ground.max() * cm <= 1.0
    # the command says what it changed: bytes and slide, before and after
    assert f"{path.stat().st_size} -> {out.stat().st_size} bytes" in said
    assert f"feet slide on the ground {slide[0]:.2f} -> {slide[1]:.2f} cm/s" in said, said


def test_a_moved_point_of_an_error_bounded_file_lands_and_the_rest_stays(bounded_walk, tmp_path):
    """``--move`` to a BVH (no re-encode): on the edited frames the wrist is where it was sent; every
    point outside its arm's chain is exactly where the input's decode put it; bones keep their length."""
    path, before = bounded_walk
    s, cm = before.skeleton, before.skeleton.cm_per_unit
    edit = editing.MotionEdit(moves=(("LeftWrist", (0.0, 10.0 / cm, 0.0)),), frames=(100, 200), blend=10)
    edited = editing.edit_motion(before, edit)
    pb, pe = jaxmoc.global_positions(before), jaxmoc.global_positions(edited)
    wrist = s.point_names.index("LeftWrist")
    points, targets, weights, _ = editing.edit_targets(before, edit, pb.astype(np.float64))
    touched = weights[:, 0] > 0
    assert touched.sum() == 100 + 2 * 9 and np.all(weights[100:200, 0] == 1)
    assert np.linalg.norm(pe[touched, wrist] - targets[touched, 0], axis=-1).max() * cm < 0.01
    np.testing.assert_allclose((pe[150, wrist] - pb[150, wrist]) * cm, [0, 10, 0], atol=0.01)
    outside = _outside(s, [editing.chain_of(s, wrist)])
    np.testing.assert_allclose(pe[:, outside], pb[:, outside], atol=1e-5)
    np.testing.assert_allclose(pe[~touched], pb[~touched], atol=1e-5)  # frames the edit leaves alone
    def bones(p):
        return np.linalg.norm(p[:, 1 : s.num_joints] - p[:, s.parents[1:]], axis=-1)

    np.testing.assert_allclose(bones(pe), bones(pb), atol=1e-4)


def test_impossible_edits_of_an_error_bounded_file_are_one_line(bounded_walk, tmp_path, capsys):
    from jaxmoc.cli import main

    path, _ = bounded_walk
    for args, words in ((["--move", "Nope", "0", "1", "0"], f"{path}: 'Nope' is not a joint or End Site"),
                        (["--move", "Hips", "0", "1", "0"], "no joint above it"),
                        (["--pin-feet", "--max-error-cm", "0"], "--max-error-cm must be a positive number"),
                        (["--pin-feet", "--max-error-cm", "2", "--output-as-bvh"], "is the edited motion itself")):
        capsys.readouterr()
        out = tmp_path / ("x.bvh" if "--output-as-bvh" in args else "x.jmoc")
        assert main(["edit", str(path), str(out), *[a for a in args if a != "--output-as-bvh"]]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("jaxmoc: error: ") and words in err[0], err
        assert not out.exists()
