"""Table 1's clips at d <= 5.1 (and 7.1) with whichever representation wins.

    python benchmarks/bounded_table1.py [--clips 131_02,...]

For each clip of ``benchmarks/table1.py``: the error-bounded file with the loosest bound meeting
the distortion target (``jaxmoc.rate.choose_bound``: bytes, ratio, d, worst point), beside the
PGA/IK result already measured by ``table1.py`` (``benchmarks/results/table1.json``: the PGA/IK
codec writes the same bytes as when it was measured), and the winner. Writes
``benchmarks/results/bounded_table1.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import json
import time

from paths import DATA, RESULTS, ROOT


def main():
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from table1 import CLIPS

    import jaxmoc
    from jaxmoc.kinematics import reference_positions
    from jaxmoc.metrics import compression_ratio, position_errors
    from jaxmoc.rate import choose_bound

    parser = argparse.ArgumentParser()
    parser.add_argument("--clips", default=None, help="comma-separated name prefixes (default: all)")
    args = parser.parse_args()
    jaxmoc.enable_compilation_cache()
    pga = {r["file"]: r for r in json.loads((RESULTS / "table1.json").read_text())}
    out = RESULTS / "bounded_table1.json"
    results = json.loads(out.read_text()) if out.exists() else {}
    for name, relative, skeleton, _ in CLIPS:
        if args.clips and not any(name.startswith(c) for c in args.clips.split(",")):
            continue
        motion = jaxmoc.load(DATA / relative, None if skeleton is None else DATA / skeleton)
        reference = reference_positions(motion)
        row = {"name": name, "file": relative, "frames": motion.num_frames}
        for target in (5.1, 7.1):
            start = time.perf_counter()
            chosen = choose_bound(motion, target_distortion=target)
            decoded = jaxmoc.decompress(chosen.encoded.data)
            errors = position_errors(reference, reference_positions(decoded), motion.skeleton.cm_per_unit)
            size = len(chosen.encoded.data)
            bounded = {"bytes": size, "ratio": compression_ratio(motion.num_frames, motion.skeleton.num_channels, size),
                       "distortion": chosen.distortion, "bound_cm": chosen.encoded.settings.max_error_cm,
                       "max_error_cm": errors["max_cm"], "mean_error_cm": errors["mean_cm"],
                       "search_s": time.perf_counter() - start, "trials": len(chosen.trials)}
            p = pga.get(relative, {}).get(f"d{target}")
            if p is not None and "compressed_bytes" not in p:  # table1.py found no PGA/IK setting meeting it
                p = None
            winner = "bounded" if p is None or size < p["compressed_bytes"] else "pga"
            row[f"d{target}"] = {"bounded": bounded, "pga": p and {k: p[k] for k in ("compressed_bytes", "ratio",
                                                                                      "distortion", "max_error_cm")},
                                 "winner": winner}
        results[name] = row
        print(name, json.dumps(row)[:600], flush=True)
        out.write_text(json.dumps(results, indent=1))
    lines = ["# Table 1's clips at d <= 5.1 and 7.1: error-bounded against PGA/IK (`python benchmarks/bounded_table1.py`)",
             "", "| clip | frames | target | bounded: ratio (d, E, worst cm) | PGA/IK: ratio (d, worst cm) | winner |",
             "|---|---|---|---|---|---|"]
    for row in results.values():
        for target in (5.1, 7.1):
            r = row[f"d{target}"]
            b, p = r["bounded"], r["pga"]
            pga_text = "—" if p is None else f"{p['ratio']:.0f} ({p['distortion']:.2f}, {p['max_error_cm']:.1f})"
            lines.append(f"| {row['name']} | {row['frames']} | {target} | {b['ratio']:.0f} ({b['distortion']:.2f}, "
                         f"{b['bound_cm']:.2f}, {b['max_error_cm']:.2f}) | {pga_text} | {r['winner']} |")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
