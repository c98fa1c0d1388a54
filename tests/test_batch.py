"""Batch decoding (jaxmoc.batch, jaxmoc.codec.programs): windows, program counts, the library
sampler, and decodes across XLA's CPU code paths. (Batches against per-file decodes on every
family are in test_bounded.py, beside its encoded families.)"""

import numpy as np
import pytest

import jaxmoc
from jaxmoc.codec import BoundedSettings, decode, encode_bounded
from jaxmoc.kinematics import reference_positions

from helpers import ROOT
from test_bounded import _distortion, _programs, _same_rotations

#: The closed loop's shortest search: these tests compare decodes, not file sizes.
QUICK = dict(search_steps=0, track_factors=(), rounding_passes=())


@pytest.fixture(scope="module")
def encoded():
    """The walk and the run at 1 cm: ``{(name, 1.0): (motion, None, BoundedEncoded)}``."""
    walk = jaxmoc.load(jaxmoc.sample_path("walk"))
    run = jaxmoc.load(*jaxmoc.io.SAMPLES["run"])
    return {(name, 1.0): (m, None, encode_bounded(m, BoundedSettings(1.0, **QUICK))) for name, m in
            (("walk", walk), ("run", run))}


@pytest.fixture(scope="module")
def walk_cuts():
    """The walk cut to ten lengths (129..256 and 257..512 frames: 6 and 7 pyramid levels),
    error-bounded at 2 cm with the closed loop's shortest search."""
    walk = jaxmoc.load(jaxmoc.sample_path("walk"))
    quick = BoundedSettings(2.0, **QUICK)
    lengths = [130, 151, 199, 230, 256, 300, 333, 400, 471, 512]
    return walk, lengths, [encode_bounded(walk.slice(0, n), quick).data for n in lengths]


def test_windows_and_clip_lengths_build_one_program_per_bucket(encoded, walk_cuts):
    """50 random windows of one clip, and ten clips of different lengths and pyramid levels, equal
    the same frames of the whole decode and build one program each at most."""
    _, _, enc = encoded["walk", 1.0]
    whole = jaxmoc.decompress(enc.data)
    clips = jaxmoc.ClipSet([enc.data])
    starts = np.random.default_rng(0).integers(0, whole.num_frames - 64 + 1, 50)
    before = _programs()
    windows = clips.windows(np.zeros(50, int), starts, 64, positions=True)
    reference = reference_positions(whole)
    for b, start in enumerate(starts):
        _same_rotations(windows["rotations"][b], whole.rotations[start : start + 64])
        assert np.abs(windows["positions"][b] - reference[start : start + 64]).max() * whole.skeleton.cm_per_unit < 1e-4
    assert _programs() - before <= 1  # one program for every window of this length and batch
    walk, lengths, files = walk_cuts
    before = _programs()
    decoded = [jaxmoc.decompress(data) for data in files]
    assert [m.num_frames for m in decoded] == lengths
    assert _programs() - before <= 1  # one tile program for every length (the encoder built it)
    # 6 and 7 pyramid levels, one store: the programs synthesize 4, the coarser ones are the store's
    clip_set = jaxmoc.ClipSet(files)
    assert len({id(clip_set._bounded[i][0]) for i in range(len(files))}) == 1
    batch = jaxmoc.decode_batch(files)
    for i, m in enumerate(decoded):
        _same_rotations(batch["rotations"][i, : lengths[i]], m.rotations)
        # past its end a clip repeats its last frame
        np.testing.assert_array_equal(batch["root"][i, lengths[i] :], np.broadcast_to(
            batch["root"][i, lengths[i] - 1], batch["root"][i, lengths[i] :].shape))


def test_a_window_may_not_leave_its_clip(encoded):
    _, _, enc = encoded["walk", 1.0]
    clips = jaxmoc.ClipSet([enc.data])
    for start in (-1, 1247 - 63):
        with pytest.raises(jaxmoc.JaxmocError, match="not inside the clip's 0..1247"):
            clips.windows([0], [start], 64)
    with pytest.raises(jaxmoc.JaxmocError, match="one skeleton"):
        jaxmoc.decode_batch([enc.data, encoded["run", 1.0][2].data])
    with pytest.raises(jaxmoc.JaxmocError, match=".jmoc bytes or a path"):
        jaxmoc.decode_batch([None])


@pytest.fixture(scope="module")
def library_of_cuts(walk_cuts, tmp_path_factory):
    from jaxmoc.library import write_library

    _, lengths, files = walk_cuts
    path = tmp_path_factory.mktemp("library") / "cuts.jmlib"
    write_library(path, [(f"cut{n}", f"cut{n}.bvh", data) for n, data in zip(lengths, files)])
    return path


def test_library_windows_and_the_sampler(library_of_cuts, walk_cuts):
    """Library.windows decodes what each clip's file decodes; the sampler is deterministic for a
    seed, covers every clip and never crosses a clip's end."""
    _, lengths, files = walk_cuts
    lib = jaxmoc.Library(library_of_cuts)
    # 32 windows: the batch size the sampler below uses, so one program serves both
    windows = lib.windows(["cut130", "cut512"] * 16, [66, 448] * 16, 64)
    _same_rotations(windows["rotations"][0], jaxmoc.decompress(files[0]).rotations[66:130])
    _same_rotations(windows["rotations"][1], jaxmoc.decompress(files[-1]).rotations[448:512])
    sampler = jaxmoc.WindowSampler(lib, 64, 32, seed=7, batches=12)
    again = jaxmoc.WindowSampler(library_of_cuts, 64, 32, seed=7, batches=12, prefetch=0)
    batches = list(sampler)
    assert len(batches) == 12
    seen = set()
    for i, (batch, other) in enumerate(zip(batches, again)):
        for key in ("rotations", "root", "clip", "start"):
            np.testing.assert_array_equal(batch[key], other[key])
        assert batch["rotations"].shape == (32, 64, 31, 4) and batch["root"].shape == (32, 64, 3)
        frames = np.asarray(lengths)[batch["clip"]]
        assert np.all(batch["start"] >= 0) and np.all(batch["start"] + 64 <= frames)
        seen |= set(batch["clip"].tolist())
    assert seen == set(range(len(lengths)))
    np.testing.assert_array_equal(sampler[3]["start"], batches[3]["start"])  # random access: the same batch
    assert not np.array_equal(jaxmoc.WindowSampler(lib, 64, 32, seed=8)[0]["start"], batches[0]["start"])
    b = batches[0]  # a window is its clip's frames
    clip = int(b["clip"][0])
    _same_rotations(b["rotations"][0], jaxmoc.decompress(files[clip]).rotations[b["start"][0] : b["start"][0] + 64])


#: What the decoder promises of a PGA/IK decode on another CPU: every point within this (cm).
PGA_IK_REPRODUCIBLE_CM = 0.01

ISA_SCRIPT = """
import sys, numpy as np, jaxmoc
from jaxmoc.codec import decode
out = {}
for name in sys.argv[2:]:
    m = decode(open(name, "rb").read()).motion
    out[name] = np.asarray(jaxmoc.global_positions(m), np.float64) * m.skeleton.cm_per_unit
np.savez(sys.argv[1], *[out[n] for n in sys.argv[2:]])
"""


def test_decodes_agree_across_cpu_code_paths(encoded, tmp_path):
    """The same files decoded under XLA's SSE4.2 code path with XLA's default fusion emitters (a
    subprocess) and this machine's own (AVX2 or wider, with the emitters jaxmoc selects,
    :data:`jaxmoc.COMPILE_FLAG`, in this process): error-bounded within 1e-4 cm at every point,
    PGA/IK (the version-1 fixture) within 0.01 cm."""
    import os
    import subprocess
    import sys

    bounded = tmp_path / "walk.jmoc"
    bounded.write_bytes(encoded["walk", 1.0][2].data)
    pga = ROOT / "tests" / "data" / "v1_walk_256.jmoc"
    from importlib.metadata import version

    flags = "--xla_cpu_max_isa=SSE4_2"
    if version("jaxlib").startswith(jaxmoc._COMPILE_FLAG_JAXLIB):  # a jaxlib that knows the emitters' flag
        flags += " --xla_cpu_use_fusion_emitters=true"
    env = dict(os.environ, XLA_FLAGS=flags)
    out = tmp_path / "sse.npz"
    subprocess.run([sys.executable, "-c", ISA_SCRIPT, str(out), str(bounded), str(pga)], env=env, check=True,
                   timeout=600)
    other = np.load(out)
    here = [np.asarray(jaxmoc.global_positions(m), np.float64) * m.skeleton.cm_per_unit
            for m in (decode(bounded.read_bytes()).motion, decode(pga.read_bytes()).motion)]
    assert np.abs(other["arr_0"] - here[0]).max() < 1e-4
    # the IK solves in float64 (jaxmoc.ik.solve.SOLVE_DTYPE): every point of the PGA/IK decode
    # within 0.01 cm (measured 3.4e-5 cm; in float32 it was 2.6-3 cm, the IK's null space)
    assert np.linalg.norm(other["arr_1"] - here[1], axis=-1).max() < PGA_IK_REPRODUCIBLE_CM


def test_pga_ik_clips_are_solved_together_as_each_alone(monkeypatch):
    """PGA/IK clips of one skeleton structure share their IK solves (``reconstruct_many``): each
    frame with its own clip's pose model, bone lengths and height, each clip's key frames its own.
    The version-1 fixture (256 frames) and its first 200 frames with the geodesics in another order
    and bones 10 % longer (another model, skeleton and height, the same structure) go through one
    joint solve and decode as each does alone; a batch of PGA/IK files gives each file's decode."""
    import dataclasses

    from jaxmoc.codec.decoder import read, reconstruct, reconstruct_many
    from jaxmoc.ik import solve as ik_solve
    from jaxmoc.ik import solve_ik_clips

    joint_solves = []

    def counted(models, *args, **kwargs):
        joint_solves.append(len(models))
        return solve_ik_clips(models, *args, **kwargs)

    monkeypatch.setattr(ik_solve, "solve_ik_clips", counted)
    data = (ROOT / "tests" / "data" / "v1_walk_256.jmoc").read_bytes()
    stored = read(data)
    model = stored.model
    other_model = dataclasses.replace(model, geodesics=np.asarray(model.geodesics)[::-1],
                                      variances=np.asarray(model.variances)[::-1])
    longer = stored.skeleton.replace(offsets=stored.skeleton.offsets * 1.1, end_sites=stored.skeleton.end_sites * 1.1)
    # 129-256 frames: alone, each solves in the program of the fixture's own decode (test_bounded)
    clips = [stored, dataclasses.replace(stored.window(0, 200), model=other_model, skeleton=longer)]
    together = reconstruct_many(clips)
    assert joint_solves == [2]
    for clip, (motion, result) in zip(clips, together):
        alone, alone_result = reconstruct(clip)
        assert motion.num_frames == clip.root_positions.shape[0]
        cm = clip.skeleton.cm_per_unit
        gap = np.linalg.norm(reference_positions(motion) - reference_positions(alone), axis=-1).max() * cm
        assert gap < 1e-4, gap
        assert np.array_equal(result.status, alone_result.status) and np.array_equal(result.steps, alone_result.steps)
        np.testing.assert_allclose(result.t, alone_result.t, atol=1e-4)
    batch = jaxmoc.decode_batch([data, data[:]], positions=True)
    assert joint_solves == [2, 2]
    motion = decode(data).motion
    for i in range(2):
        _same_rotations(batch["rotations"][i], motion.rotations)
        assert np.abs(batch["positions"][i] - reference_positions(motion)).max() * motion.skeleton.cm_per_unit < 1e-3
    frames = [np.zeros((5, 3))] * 2
    for change, match in ((dict(root_positions=[np.zeros((2, 3))] * 2, root_rotations=[np.zeros((2, 4))] * 2,
                                targets=[np.zeros((2, 1, 3))] * 2), "more than 2 frames"),
                          (dict(root_positions=[np.zeros((5, 3)), np.zeros((6, 3))]), "differ in length"),
                          (dict(translations=[np.zeros((5, 2, 3)), None]), "every clip or for none")):
        arguments = dict(root_positions=frames, root_rotations=[np.zeros((5, 4))] * 2,
                         targets=[np.zeros((5, 1, 3))] * 2, translations=None) | change
        with pytest.raises(ValueError, match=match):
            solve_ik_clips([model] * 2, [None] * 2, (), heights=[1.0] * 2, **arguments)
