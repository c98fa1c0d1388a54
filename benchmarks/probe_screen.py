"""What the pose model alone keeps of a clip, against the PGA/IK probe's decode.

    python benchmarks/probe_screen.py

For each clip of ``benchmarks/table1.py``: the worst point (cm) of the clip with its inner joints
projected on its own pose model (k = 12, true root, no IK: :func:`jaxmoc.rate.projected_positions`),
and of the PGA/IK probe that ``jaxmoc.api`` runs against a bound on every point (fine steps,
dense end joints, its IK decode), and their ratio. ``jaxmoc.api.PROBE_SCREEN`` rests on it: the
probe is skipped where the projection misses the bound that many times over. Writes
``benchmarks/results/probe_screen.json`` and ``.md``.
"""

from __future__ import annotations

import json
import sys
import time

from paths import DATA, RESULTS, ROOT


def main():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from table1 import CLIPS

    import jaxmoc
    from jaxmoc.api import PROBE_SCREEN, probe_settings
    from jaxmoc.codec import CodecSettings, decode, encode
    from jaxmoc.codec.encoder import clip_model
    from jaxmoc.kinematics import reference_positions
    from jaxmoc.metrics import position_errors
    from jaxmoc.rate import projected_positions

    jaxmoc.enable_compilation_cache()
    settings = CodecSettings()
    probe = probe_settings(settings)
    rows = []
    for name, relative, skeleton, _ in CLIPS:
        motion = jaxmoc.load(DATA / relative, None if skeleton is None else DATA / skeleton)
        reference, cm = reference_positions(motion), motion.skeleton.cm_per_unit
        model = clip_model(motion, settings)  # the model the API's screen projects on
        start = time.perf_counter()
        projection = position_errors(reference, projected_positions(motion, model), cm)["max_cm"]
        screen_s = time.perf_counter() - start
        start = time.perf_counter()
        decoded = decode(encode(motion, probe, positions=reference, full_model=model).data).motion
        probe_s = time.perf_counter() - start
        worst = position_errors(reference, reference_positions(decoded), cm)["max_cm"]
        rows.append({"name": name, "frames": motion.num_frames, "projection_max_cm": projection,
                     "probe_max_cm": worst, "ratio": worst / projection, "screen_s": screen_s, "probe_s": probe_s})
        print(json.dumps(rows[-1]), flush=True)
    (RESULTS / "probe_screen.json").write_text(json.dumps(rows, indent=1))
    ratios = [r["ratio"] for r in rows]
    lines = ["# The pose model alone against the PGA/IK probe (`python benchmarks/probe_screen.py`)", "",
             f"k = {settings.geodesics}; probe: fine steps (0.2 cm, 0.2 deg), dense end joints, IK decode. The probe "
             f"is skipped where the projection's worst point exceeds {PROBE_SCREEN:g} x the bound "
             f"(`jaxmoc.api.PROBE_SCREEN`). Probe / projection: {min(ratios):.2f}-{max(ratios):.2f}. Times include "
             "each program's first call in this process.", "",
             "| clip | frames | projection worst cm | probe worst cm | probe / projection | projection s | probe s |",
             "|---|---|---|---|---|---|---|"]
    lines += [f"| {r['name']} | {r['frames']} | {r['projection_max_cm']:.2f} | {r['probe_max_cm']:.2f} | "
              f"{r['ratio']:.2f} | {r['screen_s']:.2f} | {r['probe_s']:.2f} |" for r in rows]
    (RESULTS / "probe_screen.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
