"""The pose model's ceiling: explained variance and projection distortion per clip family.

    python benchmarks/pga_table.py

k for 90 / 95 / 99 % explained variance; distortion d of the motion rebuilt from the true root and
PGA-projected poses (no trajectory coding, no IK) for k = 4, 8, 12, 15, in the sum form and the
paper's product form (its coordinates refined by 10 fixed-point steps); fit time after compile.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import jaxmoc
from jaxmoc.kinematics import Kinematics, global_positions
from jaxmoc.metrics import distortion
from jaxmoc.pga import PoseModel

DATA = Path(os.environ.get("JAXMOC_DATA", Path(__file__).resolve().parents[2] / "shared" / "data" / "cmu"))
CLIPS = [("CMU 31 (3dsMax BVH) walk 131_02", "bvh/131_02_max.bvh", None),
         ("CMU 31 (Motionbuilder BVH) dance 05_20", "bvh/05_20_mb.bvh", None),
         ("CMU 43 (Daz BVH) laugh 14_19", "bvh/14_19_daz.bvh", None),
         ("CMU ASF/AMC karate 135_06", "asfamc/135_06.amc", "asfamc/135.asf"),
         ("Bandai 22 walk", "noncmu/bandai_dataset-2_walk_elderly_004.bvh", None)]


def main():
    print("| clip | frames | k for 90 / 95 / 99 % | d sum form, k = 4 / 8 / 12 / 15 | d product form, k = 4 / 8 / 12 / 15 | fit s |")
    print("|---|---|---|---|---|---|")
    for name, rel, skel in CLIPS:
        m = jaxmoc.load(DATA / rel, None if skel is None else DATA / skel)
        PoseModel.fit(m)
        start = time.perf_counter()
        full = PoseModel.fit(m)
        full.mean.block_until_ready()
        fit_s = time.perf_counter() - start
        ev = np.asarray(full.explained_variance())
        ks = [int(np.searchsorted(ev, v - 1e-7) + 1) for v in (0.9, 0.95, 0.99)]
        a = jaxmoc.global_positions(m)
        kin = Kinematics.from_skeleton(m.skeleton)
        rot = jnp.asarray(m.rotations, jnp.float32)
        root = jnp.asarray(m.root_positions, jnp.float32)
        tr = None if m.joint_translations is None else jnp.asarray(m.joint_translations, jnp.float32)
        cells = {}
        for form in ("sum", "product"):
            ds = []
            for k in (4, 8, 12, 15):
                model = full.truncate(k).with_form(form)
                inner = model.project(rot[:, 1:], refine_steps=10 if form == "product" else 0)
                b = np.asarray(global_positions(kin, root, rot.at[:, 1:].set(inner), tr))
                ds.append(f"{distortion(a, b):.2f}")
            cells[form] = " / ".join(ds)
        print(f"| {name} | {m.num_frames} | {' / '.join(map(str, ks))} | {cells['sum']} | {cells['product']} | {fit_s:.3f} |")


if __name__ == "__main__":
    main()
