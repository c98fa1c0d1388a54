"""A folder of short clips of one skeleton, compressed in one call (issue #23): wall time and
programs built, with an empty cache and with a warm one.

    python benchmarks/compress_folder.py [--clips 100]

The clips are cut from the bundled walk (31 joints, 120 fps) at seeded random starts, 100 to 300
frames each, and written as BVH. Each run is a new process, ``jaxmoc compress DIR/*.bvh -O OUT
--max-error-cm 1`` as a user types it, run through :func:`jaxmoc.cli.main` so that the process can
count what it built: XLA compilations (``jax.monitoring``'s backend-compile events less its
persistent-cache hits) and jaxmoc's stored programs (:class:`jaxmoc.cache.ExecutableStats`).
Writes ``benchmarks/results/compress_folder.json`` and ``compress_folder.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from paths import RESULTS, ROOT

#: run in the new process: the CLI's own main, then what it built, as JSON on the last line
COUNTING_RUN = """
import json, sys, time
start = time.perf_counter()
import jax
compiles, hits = [], []
# the backend-compile event times a compile or a persistent-cache load alike; a load also records a hit
jax.monitoring.register_event_duration_secs_listener(
    lambda event, seconds, **kw: compiles.append(seconds) if event == "/jax/core/compile/backend_compile_duration" else None)
jax.monitoring.register_event_listener(
    lambda event, **kw: hits.append(1) if event == "/jax/compilation_cache/cache_hits" else None)
from jaxmoc.cli import main
from jaxmoc.cache import ExecutableStats
status = main(sys.argv[1:])
print(json.dumps({"status": status, "seconds_in_process": time.perf_counter() - start, "xla_compiles": len(compiles) - len(hits),
                  "xla_cache_loads": len(hits), "xla_compile_or_load_s": sum(compiles), "programs_built": ExecutableStats.built,
                  "programs_loaded": ExecutableStats.loaded}))
"""


def make_clips(folder: Path, count: int, seed: int = 0) -> list[int]:
    """``count`` BVH clips of the bundled walk in ``folder``; returns their frame counts."""
    import jaxmoc

    walk = jaxmoc.load(jaxmoc.sample_path("walk"))
    rng = np.random.default_rng(seed)
    lengths = rng.integers(100, 301, count)
    for i, n in enumerate(lengths):
        start = int(rng.integers(1, walk.num_frames - n))  # frame 0 is the T-pose
        jaxmoc.save(walk.slice(start, start + int(n)), folder / f"walk_{i:03d}.bvh")
    return [int(n) for n in lengths]


def compress_folder(folder: Path, out: Path, cache: Path) -> dict:
    env = dict(os.environ, JAXMOC_CACHE=str(cache))
    files = sorted(str(p) for p in folder.glob("*.bvh"))
    start = time.perf_counter()
    run = subprocess.run([sys.executable, "-c", COUNTING_RUN, "compress", *files, "-O", str(out), "--max-error-cm", "1"],
                         capture_output=True, text=True, env=env)
    wall = time.perf_counter() - start
    if run.returncode:
        raise SystemExit(run.stderr[-2000:])
    result = json.loads(run.stdout.strip().splitlines()[-1])
    result["wall_s"] = wall
    result["bytes"] = sum(p.stat().st_size for p in out.glob("*.jmoc"))
    result["files"] = len(list(out.glob("*.jmoc")))
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", type=int, default=100)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "clips").mkdir()
        lengths = make_clips(tmp / "clips", args.clips)
        cache = tmp / "cache"
        results = {"clips": args.clips, "frames": sum(lengths), "shortest": min(lengths), "longest": max(lengths),
                   "raw_bvh_bytes": sum(p.stat().st_size for p in (tmp / "clips").glob("*.bvh"))}
        results["empty_cache"] = compress_folder(tmp / "clips", tmp / "out1", cache)
        results["warm_cache"] = compress_folder(tmp / "clips", tmp / "out2", cache)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "compress_folder.json").write_text(json.dumps(results, indent=1))
    write_markdown(results)
    print(json.dumps(results, indent=1))


def write_markdown(r: dict) -> None:
    from jaxmoc.cache import MIN_CACHED_COMPILE_S

    rows = []
    for label, key in (("empty cache", "empty_cache"), ("warm cache", "warm_cache")):
        x = r[key]
        rows.append(f"| {label} | {x['wall_s']:.1f} | {x['wall_s'] / r['clips']:.2f} | "
                    f"{x['wall_s'] / r['frames'] * 1000:.2f} | {x['xla_compiles']} | {x['xla_cache_loads']} | "
                    f"{x['programs_built']} built, {x['programs_loaded']} loaded | {x['bytes']} |")
    text = "\n".join([
        "# A folder of short clips, one skeleton, one call (benchmarks/compress_folder.py)", "",
        "2-core CPU, jax 0.10.2. `jaxmoc compress DIR/*.bvh -O OUT --max-error-cm 1` in a new process, "
        f"{r['clips']} clips of the bundled walk (31 joints), {r['shortest']}-{r['longest']} frames, "
        f"{r['frames']} frames in all ({r['raw_bvh_bytes']} bytes of BVH).", "",
        "| cache | wall s | s per clip | s per 1000 frames | XLA compilations | loaded from JAX's cache | stored programs | bytes out |",
        "|---|---|---|---|---|---|---|---|", *rows, "",
        "XLA compilations count the backend compiles the process ran; a program JAX's persistent cache "
        f"answered is counted apart (jaxmoc keeps programs that took at least {MIN_CACHED_COMPILE_S} s to compile); "
        "stored programs are jaxmoc's exported executables (the IK solve, the error-bounded decode).", ""])
    (RESULTS / "compress_folder.md").write_text(text)


if __name__ == "__main__":
    main()
