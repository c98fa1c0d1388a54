"""Motion libraries (issue #14, first step): all of ``../shared/data/cmu`` packed into one ``.jmlib``.

    python benchmarks/library.py

Packs every BVH and AMC file of the shared data at fixed settings (k = 12, 3 dropped levels,
2 cm steps) with ``jaxmoc pack`` in this process and on local Dask clusters of 1 and 2 workers
(checking that the three libraries are identical), and reports the library's bytes against the sum
of the single ``.jmoc`` files per skeleton family, the pack's wall time, and the time to read and
decode a 120-frame window of one clip from the library against decoding it from its own file
(both after compile). Writes ``benchmarks/results/library.json`` and ``library.md``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("JAXMOC_DATA", ROOT.parent / "shared" / "data" / "cmu"))
RESULTS = ROOT / "benchmarks" / "results"
SETTINGS = ["-k", "12", "--drop-levels", "3", "--step", "2"]


def family(source: str, fmt: str) -> str:
    if fmt == "asf":
        return "CMU ASF/AMC"
    for suffix, name in (("_max", "cgspeed 3dsMax BVH (31 joints)"), ("_mb", "cgspeed Motionbuilder BVH (31 joints)"),
                         ("_daz", "cgspeed Daz BVH (43 joints)")):
        if Path(source).stem.endswith(suffix):
            return name
    return "Bandai Namco BVH (22 joints)"


def main() -> None:
    import jaxmoc
    from jaxmoc.library import Library

    jaxmoc.enable_compilation_cache()
    with tempfile.TemporaryDirectory() as tmp:
        walls, libraries = {}, {}
        for workers in (0, 1, 2):  # this process; a local Dask cluster of 1 and of 2 worker processes
            lib_path = Path(tmp) / f"cmu-{workers}.jmlib"
            start = time.perf_counter()
            subprocess.run([sys.executable, "-m", "jaxmoc", "pack", str(DATA), "-o", str(lib_path), *SETTINGS,
                            "--workers", str(workers), "-q"], check=True)
            walls[workers] = time.perf_counter() - start
            libraries[workers] = lib_path.read_bytes()
        identical = len(set(libraries.values())) == 1
        pack_s = walls[0]
        lib = Library(lib_path)
        groups = defaultdict(lambda: {"clips": 0, "frames": 0, "library_bytes": 0, "single_bytes": 0})
        for name in lib.names:
            info = lib.info(name)
            g = groups[family(info.source, info.format)]
            g["clips"] += 1
            g["frames"] += info.frames
            g["library_bytes"] += info.length
            g["single_bytes"] += len(lib.jmoc(name))
        skeleton_bytes = sum(length for _, length, _ in lib._skeletons)
        # the shortest clips' ratios: alone, and in the library (its bytes, plus its share of the
        # skeleton it uses and of the index)
        from jaxmoc.codec import read_sections
        from jaxmoc.codec.header import read_skeleton
        from jaxmoc.metrics import compression_ratio

        users = defaultdict(int)
        for name in lib.names:
            users[lib.info(name).skeleton] += 1
        index_share = (lib_path.stat().st_size - sum(lib.info(n).length for n in lib.names) - skeleton_bytes) / len(lib)
        short = []
        for name in sorted(lib.names, key=lambda n: lib.info(n).frames)[:5]:
            info = lib.info(name)
            data = lib.jmoc(name)
            sections, meta = read_sections(data)
            channels = read_skeleton(sections, meta, None).num_channels
            share = info.length + lib._skeletons[info.skeleton][1] / users[info.skeleton] + index_share
            short.append({"clip": name, "frames": info.frames, "single_bytes": len(data), "library_bytes": round(share),
                          "single_ratio": compression_ratio(info.frames, channels, len(data)),
                          "library_ratio": compression_ratio(info.frames, channels, share)})
        total = lib_path.stat().st_size
        single = sum(g["single_bytes"] for g in groups.values())
        # one clip's 120-frame window: from the library, and from its own file (after compile)
        name = "07_05"
        data = lib.jmoc(name)
        for _ in range(2):
            t = time.perf_counter()
            lib.decode(name, frames=(200, 320))
            from_library = time.perf_counter() - t
            t = time.perf_counter()
            jaxmoc.codec.decode(data, frames=(200, 320))
            from_file = time.perf_counter() - t
        result = {"clips": len(lib), "library_bytes": total, "single_bytes": single, "skeleton_blob_bytes": skeleton_bytes,
                  "skeletons": len(lib._skeletons), "pack_s": pack_s, "pack_s_by_workers": walls,
                  "identical_across_workers": identical, "families": groups, "short_clips": short,
                  "window": {"clip": name, "frames": [200, 320], "from_library_s": from_library, "from_file_s": from_file}}
        lib.close()
    (RESULTS / "library.json").write_text(json.dumps(result, indent=1) + "\n")
    lines = ["# A motion library of the shared data (`python benchmarks/library.py`)", "",
             f"All {result['clips']} BVH and AMC files of `../shared/data/cmu`, `jaxmoc pack` at fixed settings "
             f"({' '.join(SETTINGS)}), this 2-core machine: {pack_s:.0f} s wall in one process (compiles included). "
             f"Library: {total:,} bytes against {single:,} for the single `.jmoc` files "
             f"({100 * (total / single - 1):+.1f} %); {result['skeletons']} distinct skeletons "
             f"({skeleton_bytes:,} bytes stored once).", "",
             "| family | clips | frames | clip bytes in the library | single files | change |", "|---|---|---|---|---|---|"]
    for name, g in sorted(groups.items()):
        lines.append(f"| {name} | {g['clips']} | {g['frames']} | {g['library_bytes']:,} | {g['single_bytes']:,} | "
                     f"{100 * (g['library_bytes'] / g['single_bytes'] - 1):+.1f} % |")
    lines += ["", "The shortest clips, alone and in the library (their bytes there: the clip's own, its share of "
              "the skeleton it uses and of the index):", "",
              "| clip | frames | single file bytes | ratio | in the library bytes | ratio |", "|---|---|---|---|---|---|"]
    for r in short:
        lines.append(f"| {r['clip']} | {r['frames']} | {r['single_bytes']} | {r['single_ratio']:.1f} | "
                     f"{r['library_bytes']} | {r['library_ratio']:.1f} |")
    per_clip = {w: walls[w] / result["clips"] for w in walls}
    lines += ["", "| workers | wall s | clips per minute | s per clip |", "|---|---|---|---|"]
    for w, wall in walls.items():
        lines.append(f"| {w if w else '0 (this process)'} | {wall:.1f} | {60 * result['clips'] / wall:.0f} | {per_clip[w]:.2f} |")
    lines += ["", f"The three libraries are {'byte for byte identical' if identical else 'NOT identical'}. "
              "Each run is a new `jaxmoc pack` process: its start-up, the workers' start-up (each imports JAX and "
              "loads or compiles what it runs) and the single write are in the wall times."]
    w = result["window"]
    lines += ["", "Clip bytes exclude the shared skeletons and the index (both in the library total).", "",
              f"Frames {w['frames'][0]}..{w['frames'][1] - 1} of {w['clip']}, after compile: "
              f"{1000 * w['from_library_s']:.0f} ms read and decoded from the library, "
              f"{1000 * w['from_file_s']:.0f} ms decoded from its own `.jmoc` bytes."]
    (RESULTS / "library.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
