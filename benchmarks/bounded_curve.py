"""The error-bounded rate–error curve on the five ACL clips of DESIGN.md §5, ACL's points beside it.

    python benchmarks/bounded_curve.py [--clips 131_02,05_20] [--out benchmarks/results/bounded_curve.json]

For each clip: error-bounded files at E = 0.01 ... 20 cm and at each of ACL's measured max errors
(so the comparison is at equal or lower max error): bytes, whole-file ratio, coded-track ratio
(the CODE section's stored bytes alone, as ACL's sizes are), d, mean and max error (every joint and
End Site, float64 FK against the source), encode s and decode µs/frame (after compile, best of 3).
Writes the JSON, a Markdown table beside it, and ``bounded_curve.png`` (ratio against max error,
log axes, ACL and the paper marked). One process per clip keeps XLA's code memory in bounds:
``for c in 131_02 94_01 05_20 14_19 135_03; do python benchmarks/bounded_curve.py --clips $c; done``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from paths import DATA, ROOT
BOUNDS = (0.01, 0.1, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0)

# DESIGN.md §5: ACL v2.1.0's whole curve, (float32-channel ratio, max error cm over all joints,
# End Sites not included), measured on FK of ACL's decoded transforms against the original in float64
ACL = {
    "131_02": ("bvh/131_02_max.bvh", [(4.74, 0.012), (8.12, 0.109), (14.41, 0.594), (20.13, 0.985), (23.73, 1.94),
                                      (30.75, 4.97), (26.28, 5.61), (32.30, 12.3), (39.83, 20.4)]),
    "94_01": ("bvh/94_01_max.bvh", [(4.31, 0.014), (6.85, 0.122), (12.70, 0.622), (17.96, 1.13), (22.18, 2.09),
                                    (29.41, 5.04), (24.92, 5.98), (27.32, 11.4), (33.32, 25.8)]),
    "05_20": ("bvh/05_20_mb.bvh", [(4.09, 0.012), (6.14, 0.113), (8.87, 0.578), (13.74, 1.19), (19.84, 1.98),
                                   (28.31, 4.56), (21.59, 5.81), (26.75, 10.3), (32.50, 17.6)]),
    "14_19": ("bvh/14_19_daz.bvh", [(7.78, 0.011), (12.22, 0.117), (32.61, 1.10), (39.22, 2.05), (51.52, 4.91)]),
    "135_03": ("bvh/135_03_empi_daz.bvh", [(8.46, 0.012), (14.99, 0.113), (34.45, 1.16), (40.50, 2.05), (52.56, 6.0)]),
}


def measure(motion, reference, bound):
    from jaxmoc.codec import BoundedSettings, decode, encode_bounded
    from jaxmoc.kinematics import reference_positions
    from jaxmoc.metrics import compression_ratio, distortion, position_errors

    enc = encode_bounded(motion, BoundedSettings(bound), reference=reference)
    decode(enc.data)  # compile
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        decoded = decode(enc.data).motion
        times.append(time.perf_counter() - t0)
    b = reference_positions(decoded)
    errors = position_errors(reference, b, motion.skeleton.cm_per_unit)
    frames, channels = motion.num_frames, motion.skeleton.num_channels
    code_stored = _stored_length(enc.data, b"CODE")
    return {
        "bound_cm": bound, "bytes": len(enc.data), "code_bytes": code_stored,
        "ratio": compression_ratio(frames, channels, len(enc.data)),
        "code_ratio": compression_ratio(frames, channels, code_stored),
        "distortion": distortion(reference, b), "mean_error_cm": errors["mean_cm"], "max_error_cm": errors["max_cm"],
        "representation": "bounded", "scale": enc.scale, "encode_s": enc.encode_s,
        "decode_us_per_frame": 1e6 * min(times) / frames,
    }


def _stored_length(data: bytes, tag: bytes) -> int:
    """The stored (compressed) length of one section of a container, from its section header."""
    import struct

    (count,) = struct.unpack_from("<H", data, 6)
    pos = 8
    for _ in range(count):
        t, _, stored, _ = struct.unpack_from("<4sBII", data, pos)
        if t == tag:
            return stored
        pos += 13 + stored
    raise KeyError(tag)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--clips", default=",".join(ACL))
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "bounded_curve.json"))
    parser.add_argument("--report-only", action="store_true", help="rewrite the table and plot from the JSON")
    args = parser.parse_args()
    out = Path(args.out)
    if args.report_only:
        results = json.loads(out.read_text())
        write_markdown(results, out.with_suffix(".md"))
        write_plot(results, out.with_suffix(".png"))
        return
    import jaxmoc
    from jaxmoc.kinematics import reference_positions

    jaxmoc.enable_compilation_cache()
    results = json.loads(out.read_text()) if out.exists() else {}
    for name in args.clips.split(","):
        relative, acl = ACL[name]
        motion = jaxmoc.load(DATA / relative)
        reference = reference_positions(motion)
        rows = [measure(motion, reference, e) for e in BOUNDS]
        at_acl = []
        for acl_ratio, acl_error in acl:
            row = measure(motion, reference, acl_error)
            row.update(acl_ratio=acl_ratio, acl_max_error_cm=acl_error, vs_acl=row["code_ratio"] / acl_ratio,
                       vs_acl_whole_file=row["ratio"] / acl_ratio)
            at_acl.append(row)
        results[name] = {"file": relative, "frames": motion.num_frames, "joints": motion.skeleton.num_joints,
                         "curve": rows, "at_acl": at_acl}
        print(name, json.dumps(at_acl, indent=None)[:2000], flush=True)
        out.write_text(json.dumps(results, indent=1))
    write_markdown(results, out.with_suffix(".md"))
    write_plot(results, out.with_suffix(".png"))


def write_markdown(results, path):
    lines = ["# Error-bounded coding: rate–error curve on the ACL clips (`python benchmarks/bounded_curve.py`)", "",
             "Max error over every joint and End Site, every frame (float64 FK against the source); ratio on the",
             "float32-channel baseline (DESIGN.md §4): whole file, and coded tracks alone (the CODE section, as",
             "ACL's sizes are). ACL's points from DESIGN.md §5 (its max error leaves End Sites out).", ""]
    for name, r in results.items():
        lines += [f"## {name} ({r['file']}, {r['frames']} frames, {r['joints']} joints)", "",
                  "| E cm | bytes | ratio (file) | ratio (coded) | d | mean cm | max cm | encode s | decode µs/frame |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for row in r["curve"]:
            lines.append(f"| {row['bound_cm']:g} | {row['bytes']} | {row['ratio']:.1f} | {row['code_ratio']:.1f} | "
                         f"{row['distortion']:.3f} | {row['mean_error_cm']:.3f} | {row['max_error_cm']:.3f} | "
                         f"{row['encode_s']:.2f} | {row['decode_us_per_frame']:.1f} |")
        lines += ["", "| ACL max cm | ACL ratio | jaxmoc max cm | jaxmoc ratio (coded) | × ACL | ratio (file) | × ACL (file) |",
                  "|---|---|---|---|---|---|---|"]
        for row in r["at_acl"]:
            lines.append(f"| {row['acl_max_error_cm']:g} | {row['acl_ratio']:.2f} | {row['max_error_cm']:.3f} | "
                         f"{row['code_ratio']:.1f} | {row['vs_acl']:.2f} | {row['ratio']:.1f} | "
                         f"{row['vs_acl_whole_file']:.2f} |")
        lines.append("")
    path.write_text("\n".join(lines) + "\n")


def write_plot(results, path):
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    fig, ax = plt.subplots(figsize=(7, 5))
    for i, (name, r) in enumerate(results.items()):
        color = f"C{i}"
        ax.plot([row["max_error_cm"] for row in r["curve"]], [row["code_ratio"] for row in r["curve"]], "o-",
                color=color, label=f"jaxmoc {name}")
        acl = ACL[name][1]
        ax.plot([e for _, e in acl], [q for q, _ in acl], "x--", color=color, alpha=0.6, label=f"ACL {name}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("max error over every joint and End Site, every frame (cm)")
    ax.set_ylabel("compression ratio (coded tracks, float32 channels)")
    ax.axhline(182, color="k", linestyle=":", linewidth=1)
    ax.text(0.011, 190, "the paper: 1:182 at d = 5.1 (whole file, no bound on any joint)", fontsize=7)
    ax.set_title("Error-bounded coding against ACL (crosses: ACL v2.1.0)")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
