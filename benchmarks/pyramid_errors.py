"""Pyramid reconstruction error on real end-joint and root tracks, per dropped level.

    python benchmarks/pyramid_errors.py

End-joint global positions (cm) and root orientation (degrees), mean / max, for 1..5 dropped
levels, without quantization and with the codec's default steps (0.5 cm, 0.5 degrees).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

import jaxmoc
from jaxmoc import quaternions as quat
from jaxmoc.pyramid import analyze, max_levels, synthesize

DATA = Path(os.environ.get("JAXMOC_DATA", Path(__file__).resolve().parents[2] / "shared" / "data" / "cmu"))
CLIPS = [("walk 131_02", "bvh/131_02_max.bvh"), ("dance 05_20", "bvh/05_20_mb.bvh"), ("karate 135_03", "bvh/135_03_empi_daz.bvh")]


def main():
    print("| clip | dropped | quantized | end joints mean / max (cm) | root orientation mean / max (deg) |")
    print("|---|---|---|---|---|")
    for name, rel in CLIPS:
        m = jaxmoc.load(DATA / rel)
        cm = m.skeleton.cm_per_unit
        p = jaxmoc.global_positions(m).astype(np.float64)
        ends = np.swapaxes(p[:, list(m.skeleton.default_end_points())], 0, 1)
        root = m.rotations[:, 0]
        levels = max_levels(m.num_frames) - 2
        for quantized in (False, True):
            for drop in range(1, 6):
                step_p = 0.5 / cm if quantized else None
                step_r = math.radians(0.5) if quantized else None
                e = np.concatenate([np.linalg.norm(synthesize(analyze(x, levels, drop=drop, coarse_step=step_p,
                                                                       detail_step=step_p)[0]) - x, axis=-1) for x in ends])
                r = synthesize(analyze(root, levels, "quaternion", drop=drop, coarse_step=step_r, detail_step=step_r)[0])
                angle = np.degrees(quat.geodesic_distance(r, root))
                print(f"| {name} | {drop} | {'0.5 cm / 0.5°' if quantized else 'no'} | {e.mean() * cm:.3f} / {e.max() * cm:.2f} | "
                      f"{angle.mean():.3f} / {angle.max():.2f} |")


if __name__ == "__main__":
    main()
