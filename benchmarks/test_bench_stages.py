"""Speed of each stage (pytest-benchmark): ``python -m pytest benchmarks -q``.

Compile times are measured once per case and reported in ``extra_info`` (pytest-benchmark's
``--benchmark-json`` keeps them); the benchmarked call runs after compile.
"""

import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmoc
from jaxmoc.codec import CodecSettings, decode, encode
from jaxmoc.ik import IKOptions, solve_ik
from jaxmoc.kinematics import Kinematics, global_positions
from jaxmoc.pga import PoseModel
from jaxmoc.pyramid import analyze, synthesize

from helpers import data_file


def test_load_largest_bvh(benchmark):
    benchmark.pedantic(jaxmoc.load, args=(data_file("bvh/94_01_max.bvh"),), rounds=3)


def test_load_largest_amc(benchmark):
    benchmark.pedantic(jaxmoc.load, args=(data_file("asfamc/135_06.amc"), data_file("asfamc/135.asf")), rounds=3)


def test_fk_all_frames(benchmark, load_data):
    m = load_data("bvh/94_01_max.bvh")
    kin = Kinematics.from_skeleton(m.skeleton)
    root, rot = jnp.asarray(m.root_positions, jnp.float32), jnp.asarray(m.rotations, jnp.float32)
    start = time.perf_counter()
    global_positions(kin, root, rot).block_until_ready()
    benchmark.extra_info["compile_s"] = time.perf_counter() - start
    benchmark.extra_info["frames"] = m.num_frames
    benchmark(lambda: global_positions(kin, root, rot).block_until_ready())


def test_pga_fit(benchmark, load_data):
    m = load_data("bvh/94_01_max.bvh")
    PoseModel.fit(m, k=12)
    benchmark.pedantic(lambda: PoseModel.fit(m, k=12).mean.block_until_ready(), rounds=5)


def test_pyramid_analysis_and_synthesis_3600_frames(benchmark, load_data):
    """All tracks of a 3.6k-frame clip (5 end joints + root): NumPy path, as the codec uses it."""
    m = load_data("bvh/94_01_max.bvh")
    p = jaxmoc.global_positions(m)
    tracks = np.swapaxes(p[:, list(m.skeleton.default_end_points()) + [0]], 0, 1).astype(np.float64)

    def run():
        return [synthesize(analyze(t, 9, coarse_step=0.05, detail_step=0.05)[0]) for t in tracks]

    benchmark(run)


def test_pyramid_jitted_vmapped(benchmark, load_data):
    m = load_data("bvh/94_01_max.bvh")
    p = jaxmoc.global_positions(m)
    tracks = jnp.asarray(np.swapaxes(p[:, list(m.skeleton.default_end_points()) + [0]], 0, 1))
    fn = jax.jit(jax.vmap(lambda x: synthesize(analyze(x, 9, drop=2)[0])))
    start = time.perf_counter()
    fn(tracks).block_until_ready()
    benchmark.extra_info["compile_s"] = time.perf_counter() - start
    benchmark(lambda: fn(tracks).block_until_ready())


IK_CASES = [("bvh/131_02_max.bvh", 1000), ("bvh/94_01_max.bvh", 3600), ("bvh/14_19_daz.bvh", 1000),
            ("bvh/14_19_daz.bvh", 2727)]


@pytest.mark.parametrize("k", [4, 8, 12, 15])
@pytest.mark.parametrize("relative,frames", IK_CASES)
def test_ik_decode(benchmark, load_data, relative, frames, k):
    """IK from the clip's own end-joint positions (default options: coarse to fine)."""
    m = load_data(relative).slice(0, frames)
    model = PoseModel.fit(m, k=k)
    kin = Kinematics.from_skeleton(m.skeleton)
    ends = m.skeleton.default_end_points()
    targets = jaxmoc.global_positions(m)[:, list(ends)]

    def run():
        # NumPy results: the solve has finished when it returns
        return solve_ik(model, kin, ends, m.root_positions, m.rotations[:, 0], targets, height=m.skeleton.height())

    start = time.perf_counter()
    r = run()
    benchmark.extra_info["first_call_s"] = time.perf_counter() - start
    benchmark.extra_info["mean_steps"] = float(jnp.mean(r.steps))
    benchmark.extra_info["max_steps"] = int(jnp.max(r.steps))
    benchmark.extra_info["frames"] = m.num_frames
    result = benchmark.pedantic(run, rounds=3)
    benchmark.extra_info["ms_per_frame"] = benchmark.stats.stats.mean * 1000 / m.num_frames


def test_ik_scipy_frame_loop_baseline(benchmark, load_data):
    """The obvious alternative: scipy.optimize.least_squares frame by frame (numeric Jacobian of a jitted FK)."""
    from scipy.optimize import least_squares

    m = load_data("bvh/131_02_max.bvh").slice(0, 40)
    model = PoseModel.fit(load_data("bvh/131_02_max.bvh"), k=12)
    kin = Kinematics.from_skeleton(m.skeleton)
    ends = np.asarray(m.skeleton.default_end_points())
    targets = jaxmoc.global_positions(m)[:, ends]
    fk = jax.jit(lambda t, p, q: kin.positions(p, model.full_rotations(t, q))[ends])
    h = m.skeleton.height()
    root_p = np.asarray(m.root_positions, np.float32)
    root_q = np.asarray(m.rotations[:, 0], np.float32)

    def run():
        out = []
        for i in range(m.num_frames):
            f = lambda t: ((np.asarray(fk(t.astype(np.float32), root_p[i], root_q[i])) - targets[i]) / h).ravel()
            out.append(least_squares(f, np.zeros(12), method="lm", xtol=1e-4, ftol=1e-5).x)
        return out

    run()
    benchmark.pedantic(run, rounds=2)
    benchmark.extra_info["ms_per_frame"] = benchmark.stats.stats.mean * 1000 / m.num_frames


@pytest.mark.parametrize("relative", ["bvh/131_02_max.bvh", "bvh/94_01_max.bvh"])
def test_whole_decode_and_encode(benchmark, load_data, relative):
    m = load_data(relative)
    start = time.perf_counter()
    enc = encode(m, CodecSettings(drop_levels=3, position_step_cm=2.0, rotation_step_deg=1.0))
    benchmark.extra_info["encode_s_first"] = time.perf_counter() - start
    start = time.perf_counter()
    enc = encode(m, CodecSettings(drop_levels=3, position_step_cm=2.0, rotation_step_deg=1.0))
    benchmark.extra_info["encode_s"] = time.perf_counter() - start
    start = time.perf_counter()
    decode(enc.data)
    benchmark.extra_info["first_decode_s"] = time.perf_counter() - start
    benchmark.pedantic(lambda: decode(enc.data), rounds=3)
    benchmark.extra_info["decode_ms_per_frame"] = benchmark.stats.stats.mean * 1000 / m.num_frames
