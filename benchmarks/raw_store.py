"""Short clips: the coded error-bounded file against the raw store (format version 5).

    python benchmarks/raw_store.py

For 1, 2, 4 and 8 frames of five clips (three skeletons of 22-43 joints, CMU and another
studio) at 0.01, 0.1 and 1 cm: the bytes of the coded file (the raw store never tried), of the
raw store, and what the encoder wrote (the smaller of the two that keeps the bound). Writes
``benchmarks/results/raw_store.json`` and ``.md``.
"""

from __future__ import annotations

import json

from paths import DATA, RESULTS, ROOT
CLIPS = ["bvh/131_02_max.bvh", "bvh/05_20_mb.bvh", "bvh/60_01_salsa_daz.bvh",
         "noncmu/bandai_dataset-2_walk_elderly_004.bvh", "bvh/131_01_max.bvh"]
FRAMES, BOUNDS = (1, 2, 4, 8), (0.01, 0.1, 1.0)


def main():
    import jaxmoc
    from jaxmoc.bitstream import section_size
    from jaxmoc.codec import BoundedSettings, bounded, encode_bounded
    from jaxmoc.codec.layout import split_motion
    from jaxmoc.kinematics import reference_positions

    jaxmoc.enable_compilation_cache()
    rows = []
    for name in CLIPS:
        whole = jaxmoc.load(DATA / name)
        for frames in FRAMES:
            motion = whole.slice(0, frames)
            split, reference = split_motion(motion), reference_positions(motion)
            values = bounded._Tracks(motion, split.skeleton, split.animated, 0, "chordal").raw_values()
            payload = bounded.RAW_VALUE_BYTES * sum(v.size for v in values)
            for bound in BOUNDS:
                written = encode_bounded(motion, BoundedSettings(bound), reference=reference)
                coded = encode_bounded(motion, BoundedSettings(bound, raw_store=False), reference=reference)
                # the raw store as the encoder writes it, whether or not it is tried
                pack = lambda error: bounded._pack_raw(motion, split.skeleton, split.animated, values, bound, error)
                raw = pack(bounded.max_error_cm(reference, bounded.decode_bounded(pack(0.0))))
                rows.append({"clip": name, "joints": motion.skeleton.num_joints, "frames": frames, "bound_cm": bound,
                             "coded_bytes": len(coded.data), "raw_store_bytes": len(raw),
                             "raw_values_kept": (section_size(raw, b"CODE") - 13) / payload,
                             "written_bytes": len(written.data), "stored_raw": written.raw,
                             "tried": payload <= bounded.RAW_TRY_FACTOR * len(coded.data), "measured_cm": written.measured_max_error_cm})
                print(rows[-1], flush=True)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "raw_store.json").write_text(json.dumps(rows, indent=1))
    raw = [r for r in rows if r["stored_raw"]]
    lines = ["# Short clips: coded file against raw store", "",
             f"{len(rows)} encodes ({len(CLIPS)} clips x frames {FRAMES} x bounds {BOUNDS} cm); "
             f"{len(raw)} written as raw stores. Raw-store bytes are the file the encoder writes (header, "
             "skeleton, values), as the coded file's are. 'kept': the raw store's compressed CODE section over "
             f"its values' bytes ({min(r['raw_values_kept'] for r in rows):.0%}-"
             f"{max(r['raw_values_kept'] for r in rows):.0%}). 'tried': the encoder builds the raw store (its "
             f"values at most {bounded.RAW_TRY_FACTOR} times the coded file's bytes).", "",
             "| clip | joints | frames | bound cm | coded B | raw store B | kept | tried | written B | stored raw |",
             "|---|---:|---:|---:|---:|---:|---:|---|---:|---|"]
    lines += [f"| {r['clip']} | {r['joints']} | {r['frames']} | {r['bound_cm']:g} | {r['coded_bytes']} | "
              f"{r['raw_store_bytes']} | {r['raw_values_kept']:.0%} | {'yes' if r['tried'] else ''} | "
              f"{r['written_bytes']} | {'yes' if r['stored_raw'] else ''} |" for r in rows]
    (RESULTS / "raw_store.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
