"""The plotting helpers write real pictures headless (Agg)."""

import numpy as np

import jaxmoc
from jaxmoc import plotting


def test_every_helper_writes_a_png(tmp_path):
    m = jaxmoc.load(jaxmoc.sample_path("run"))
    p = jaxmoc.global_positions(m)
    noisy = p + np.random.default_rng(0).normal(scale=0.05, size=p.shape)
    names = m.skeleton.point_names
    plotting.skeleton_figure(m, m, frames=(0, 70), path=tmp_path / "skel.png")
    plotting.trajectories_figure(p, noisy, [names.index("lfoot"), names.index("head")], ["lfoot", "head"],
                                 m.frame_time, path=tmp_path / "traj.png")
    plotting.joint_error_figure(p, noisy, names, m.skeleton.cm_per_unit, path=tmp_path / "err.png")
    rows = [{"geodesics": 8, "ratio": r, "distortion": d, "end_max_cm": e} for r, d, e in [(50, 3, 2), (90, 5, 4)]]
    plotting.rate_distortion_figure(m, path=tmp_path / "rd.png", points=rows)
    for name in ("skel", "traj", "err", "rd"):
        data = (tmp_path / f"{name}.png").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
