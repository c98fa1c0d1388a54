"""The paper's Table 1 on our CMU clips, beside generic baselines and ACL.

    python benchmarks/table1.py [--out benchmarks/results/table1.json] [--clips walk,dance,...]

For each clip: rate control at d <= 5.1 and d <= 7.1 (DESIGN.md §4 metric, measured on the actual
decode), decode ms/frame (after compile); the baselines a user would otherwise pick (lzma on the
raw float32 channels; 0.01 degree / 0.01 unit quantization + frame deltas + lzma); and jaxmoc at the
distortion ACL reached at its 1-cm-class setting (DESIGN.md §5), beside ACL's ratio.
Prints a Markdown table; writes all numbers to the JSON file.
"""

from __future__ import annotations

import argparse
import json
import lzma
import sys
import time
from pathlib import Path

import numpy as np

from paths import DATA, ROOT

CLIPS = [
    # name, file, skeleton, kind
    ("131_02 walk", "bvh/131_02_max.bvh", None, "walk"),
    ("131_01 walk", "bvh/131_01_max.bvh", None, "walk"),
    ("07_05 slow walk", "asfamc/07_05.amc", "asfamc/07.asf", "walk"),
    ("14_19 laugh", "bvh/14_19_daz.bvh", None, "varied"),
    ("135_03 karate", "bvh/135_03_empi_daz.bvh", None, "varied"),
    ("135_06 karate", "asfamc/135_06.amc", "asfamc/135.asf", "varied"),
    ("05_20 modern dance", "bvh/05_20_mb.bvh", None, "dance"),
    ("94_01 Indian dance", "bvh/94_01_max.bvh", None, "dance"),
    ("acrobat backflip", "asfamc/acrobat_backflip.amc", "asfamc/acrobat_backflip.asf", "acrobatic"),
    ("Bandai dance", "noncmu/bandai_dataset-1_dance-short_normal_001.bvh", None, "non-CMU"),
]
# DESIGN.md §5: ACL at its 1-cm-class precision: ratio and distortion on the float32 baseline
ACL = {"bvh/131_02_max.bvh": (26.3, 2.21), "bvh/94_01_max.bvh": (24.9, 1.59), "bvh/05_20_mb.bvh": (21.6, 1.28),
       "bvh/14_19_daz.bvh": (32.6, 0.59), "bvh/135_03_empi_daz.bvh": (34.5, 0.17)}
PAPER = [("slow walk (paper)", 6179, 5.1, 182), ("varied, fixed feet (paper)", None, 7.1, 118),
         ("breakdance (paper)", None, 5.1, 97)]


def baselines(motion):
    from jaxmoc.io.bvh import channel_values

    if motion.skeleton.source_format == "asf":
        from jaxmoc.io.bvh import as_bvh_layout

        motion = as_bvh_layout(motion)
    values = channel_values(motion)
    raw = values.astype(np.float32).tobytes()
    q = np.round(values / 0.01).astype(np.int64)
    deltas = np.concatenate([q[:1], np.diff(q, axis=0)]).astype(np.int32).tobytes()
    return len(raw) / len(lzma.compress(raw, preset=9)), len(raw) / len(lzma.compress(deltas, preset=9))


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "table1.json"))
    parser.add_argument("--clips", help="comma-separated clip files (default: all)")
    parser.add_argument("--targets", default="d5.1,d7.1,acl", help="which columns to measure (default all)")
    args = parser.parse_args(argv)
    import jaxmoc
    from jaxmoc.cache import enable_compilation_cache
    from jaxmoc.api import evaluate

    enable_compilation_cache()
    clips = [c for c in CLIPS if not args.clips or c[1] in args.clips.split(",")]
    rows = []
    previous = {r["file"]: r for r in json.loads(Path(args.out).read_text())} if Path(args.out).exists() else {}
    for name, rel, skel, kind in clips:
        motion = jaxmoc.load(DATA / rel, None if skel is None else DATA / skel)
        row = {"name": name, "file": rel, "kind": kind, "frames": motion.num_frames, "joints": motion.skeleton.num_joints}
        row["lzma_ratio"], row["quant_delta_lzma_ratio"] = baselines(motion)
        targets = [("d5.1", 5.1), ("d7.1", 7.1)] + ([("acl", ACL[rel][1])] if rel in ACL else [])
        targets = [t for t in targets if t[0] in args.targets.split(",")]
        for key, target in targets:
            start = time.perf_counter()
            try:
                result = evaluate(motion, target_distortion=target)
            except jaxmoc.JaxmocError as e:
                result = {"error": str(e)}
            result["search_s"] = time.perf_counter() - start
            row[key] = result
            print(f"{name} {key}: " + (result.get("error") or
                  f"ratio {result['ratio']:.1f} d {result['distortion']:.2f} k {result['geodesics']} "
                  f"{result['decode_ms_per_frame']:.3f} ms/frame"), file=sys.stderr, flush=True)
        rows.append({**previous.get(rel, {}), **row})
        previous.pop(rel, None)
    rows += list(previous.values())
    order = [c[1] for c in CLIPS]
    rows.sort(key=lambda r: order.index(r["file"]) if r["file"] in order else len(order))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(rows, indent=1, default=str))
    print(markdown(rows))


def markdown(rows):
    lines = ["| sequence | frames | k | ratio at d ≤ 5.1 (d) | ratio at d ≤ 7.1 (d) | decode ms/frame | lzma | 0.01 quant+Δ+lzma | ACL 1-cm class: ratio / d | jaxmoc at ACL's d |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        def cell(key):
            x = r.get(key, {})
            return "—" if not x or "error" in x else f"{x['ratio']:.0f} ({x['distortion']:.2f})"
        d5 = r.get("d5.1", {})
        acl = ACL.get(r["file"])
        lines.append(
            f"| {r['name']} | {r['frames']} | {d5.get('geodesics', '—')} | {cell('d5.1')} | {cell('d7.1')} | "
            f"{d5.get('decode_ms_per_frame', float('nan')):.3f} | {r['lzma_ratio']:.1f} | {r['quant_delta_lzma_ratio']:.1f} | "
            f"{f'{acl[0]} / {acl[1]}' if acl else '—'} | {cell('acl') if acl else '—'} |")
    for name, frames, d, ratio in PAPER:
        lines.append(f"| {name} | {frames or '—'} | — | {ratio if d == 5.1 else '—'} | {ratio if d == 7.1 else '—'} | 19–52 | — | — | — | — |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
