"""Batch decoding as a product (issue #22): random windows from a library, µs per frame, start-up,
and how many programs a whole data set builds.

    python benchmarks/batch_decode.py [--part windows|startup|programs|pga ...]

Writes ``benchmarks/results/batch_decode.json`` and ``batch_decode.md``. Wall-clock times on this
machine, after compile unless said otherwise. The library is the three 31-joint CMU walks and
dances of ``../shared/data/cmu/bvh`` (``*_max.bvh``), error-bounded at 1 cm, built once into
``~/.cache/jaxmoc/bench`` (delete it to rebuild).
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

from paths import DATA, RESULTS, ROOT
WORK = Path.home() / ".cache" / "jaxmoc" / "bench"
CLIPS = ["bvh/131_01_max.bvh", "bvh/131_02_max.bvh", "bvh/94_01_max.bvh"]
LENGTH, BATCH = 64, 256


def best(fn, repeat=7):
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def library() -> Path:
    import jaxmoc
    from jaxmoc.library import write_library

    path = WORK / "walks_1cm.jmlib"
    if path.exists():
        return path
    WORK.mkdir(parents=True, exist_ok=True)
    clips = []
    for relative in CLIPS:
        data = jaxmoc.compress(jaxmoc.load(DATA / relative), max_error_cm=1.0, representation="bounded")
        clips.append((Path(relative).stem, Path(relative).name, data))
    write_library(path, clips)
    return path


def windows_part() -> dict:
    import jaxmoc

    path = library()
    lib = jaxmoc.Library(path)
    out = {"library_bytes": path.stat().st_size, "clips": len(lib),
           "frames": int(sum(lib.info(n).frames for n in lib.names))}
    sampler = jaxmoc.WindowSampler(lib, LENGTH, BATCH, seed=0, prefetch=0, batches=20)
    start = time.perf_counter()
    sampler[0]
    out["first_batch_s"] = time.perf_counter() - start
    i = iter(range(1, 10**6))
    seconds = best(lambda: sampler[next(i)], repeat=10)
    out["windows_per_s"] = BATCH / seconds
    out["batch_ms"] = seconds * 1e3
    out["us_per_frame_batch"] = seconds / (BATCH * LENGTH) * 1e6
    prefetching = jaxmoc.WindowSampler(lib, LENGTH, BATCH, seed=1, prefetch=2, batches=20)
    start = time.perf_counter()
    count = sum(1 for _ in prefetching)
    out["windows_per_s_prefetch_loop"] = count * BATCH / (time.perf_counter() - start)
    name = lib.names[0]
    lib.windows([name], [0], LENGTH)  # the one-window program
    j = iter(range(1, 10**6))
    out["one_window_ms"] = best(lambda: lib.windows([name], [next(j) % 500], LENGTH), repeat=20) * 1e3
    # whole clip, one file
    data = lib.jmoc(name)
    frames = lib.info(name).frames
    jaxmoc.decompress(data)
    out["whole_clip_frames"] = frames
    out["us_per_frame_whole_clip"] = best(lambda: jaxmoc.decompress(data)) / frames * 1e6
    # the synthesis alone: the same clip from a loaded ClipSet (its store made), and every clip at once
    one = jaxmoc.ClipSet([data])
    one.whole()
    out["us_per_frame_whole_clip_synthesis"] = best(lambda: one.whole()) / frames * 1e6
    every = lib.clip_set()
    every.whole()
    out["us_per_frame_every_clip_batch"] = best(lambda: every.whole()) / out["frames"] * 1e6
    # the floor: the decoded clips as one float32 .npy memory map, windows gathered
    clip_set = lib.clip_set()
    whole = clip_set.whole()
    with tempfile.TemporaryDirectory() as tmp:
        flat = np.concatenate([np.concatenate([whole["rotations"][c, : whole["frames"][c]].reshape(whole["frames"][c], -1),
                                               whole["root"][c, : whole["frames"][c]]], axis=1)
                               for c in range(len(lib))]).astype(np.float32)
        np.save(Path(tmp) / "flat.npy", flat)
        mapped = np.load(Path(tmp) / "flat.npy", mmap_mode="r")
        rng = np.random.default_rng(0)
        starts = np.concatenate([[0], np.cumsum(whole["frames"])[:-1]])

        def gather():
            c = rng.integers(0, len(lib), BATCH)
            s = starts[c] + rng.integers(0, whole["frames"][c] - LENGTH + 1)
            return mapped[s[:, None] + np.arange(LENGTH)]

        out["npy_memmap_windows_per_s"] = BATCH / best(gather, repeat=20)
    # BVH parsed for every window (the text reader, then the window cut)
    parse = best(lambda: jaxmoc.load(DATA / CLIPS[0]), repeat=3)
    out["bvh_parse_s"] = parse
    out["bvh_windows_per_s"] = 1 / parse
    return out


def _process(code: str, cache: Path, env_extra=None) -> float:
    env = dict(os.environ, JAXMOC_CACHE=str(cache), **(env_extra or {}))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    if r.returncode:
        raise SystemExit(r.stderr)
    return float(r.stdout.strip().splitlines()[-1])


def startup_part() -> dict:
    """New processes: the first decode of a new clip length with a warm cache, of a new skeleton
    with an empty one, and a warm ``jaxmoc decompress`` of a 1000-frame file."""
    import jaxmoc

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        walk = jaxmoc.load(jaxmoc.sample_path("walk"))
        quick = dict(max_error_cm=1.0, representation="bounded")
        files = {}
        for n in (1000, 777, 555):  # 777 and 555: lengths no process has decoded (buckets of 1000 and 777: 1024)
            files[n] = tmp / f"walk{n}.jmoc"
            files[n].write_bytes(jaxmoc.compress(walk.slice(0, n), **quick))
        cache = tmp / "cache"
        # the decode alone: jaxmoc's modules are imported first (importing them is start-up: below)
        timed = ("import time, jaxmoc, jaxmoc.api; jaxmoc.enable_compilation_cache(); data = open({path!r}, 'rb').read(); "
                 "t = time.perf_counter(); jaxmoc.decompress(data); print(time.perf_counter() - t)")
        out["new_skeleton_empty_cache_s"] = _process(timed.format(path=str(files[1000])), cache)
        out["new_length_warm_cache_s"] = _process(timed.format(path=str(files[777])), cache)
        out["new_length_other_bucket_warm_cache_s"] = _process(timed.format(path=str(files[555])), cache)
        env = dict(os.environ, JAXMOC_CACHE=str(cache))
        walls = []
        for i in range(3):
            start = time.perf_counter()
            subprocess.run([sys.executable, "-m", "jaxmoc", "decompress", str(files[1000]), str(tmp / f"o{i}.bvh")],
                           check=True, env=env, capture_output=True)
            walls.append(time.perf_counter() - start)
        out["cli_decompress_1000_frames_warm_s"] = min(walls)
        out["import_jaxmoc_api_s"] = min(_process("import time; t = time.perf_counter(); import jaxmoc.api; "
                                                  "print(time.perf_counter() - t)", cache) for _ in range(3))
        walls = []
        for _ in range(3):  # the floor of any jax program: a new Python that imports jax
            start = time.perf_counter()
            subprocess.run([sys.executable, "-c", "import jax"], check=True, env=env)
            walls.append(time.perf_counter() - start)
        out["python_import_jax_wall_s"] = min(walls)
    return out


def programs_part() -> dict:
    """Every clip of ``../shared/data/cmu`` error-bounded (the closed loop's shortest search: the
    programs do not depend on the bound), decoded whole and at 50 random windows of 64 frames."""
    import jaxmoc
    from jaxmoc.cache import ExecutableStats
    from jaxmoc.codec import BoundedSettings, encode_bounded

    files = []
    at_start = ExecutableStats.built + ExecutableStats.loaded
    for path in sorted(DATA.rglob("*.bvh")) + sorted(DATA.rglob("*.amc")):
        if path.suffix == ".amc":
            asf = next((a for a in [path.with_name(path.stem.split("_")[0] + ".asf")] +
                        sorted(path.parent.glob("*.asf")) if a.exists() and path.stem.startswith(a.stem)), None)
            motion = jaxmoc.load(path, skeleton=asf)
        else:
            motion = jaxmoc.load(path)
        quick = BoundedSettings(2.0, search_steps=0, track_factors=(), rounding_passes=())
        files.append((path.relative_to(DATA).as_posix(), encode_bounded(motion, quick).data, motion.num_frames))
    before = ExecutableStats.built + ExecutableStats.loaded
    start = time.perf_counter()
    clip_set = jaxmoc.ClipSet([d for _, d, _ in files], [n for n, _, _ in files])
    rng = np.random.default_rng(0)
    for i, (_, data, frames) in enumerate(files):
        jaxmoc.decompress(data)
        clip_set.windows(np.full(50, i), rng.integers(0, frames - LENGTH + 1, 50), LENGTH)
    structures = {clip_set._bounded[i][0].structure for i in range(len(files))}
    return {"clips": len(files), "frames": int(sum(f for *_, f in files)),
            "skeleton_hierarchies": len(set(clip_set.hierarchy)), "structures": len(structures),
            "programs": ExecutableStats.built + ExecutableStats.loaded - before,
            "programs_encoding": before - at_start,
            "seconds": time.perf_counter() - start}


def pga_part() -> dict:
    """PGA/IK files (k = 12, default settings): ten cuts of the bundled walk of 150-330 frames,
    decoded one by one (``jaxmoc.decompress``) and as one batch (``ClipSet.whole``: their IK solved
    together), after compile."""
    import jaxmoc
    from jaxmoc.codec import CodecSettings, encode

    walk = jaxmoc.load(jaxmoc.sample_path("walk"))
    lengths = [150 + 20 * i for i in range(10)]
    files = [encode(walk.slice(40 * i, 40 * i + n), CodecSettings(geodesics=12)).data for i, n in enumerate(lengths)]
    frames = sum(lengths)
    for data in files:
        jaxmoc.decompress(data)
    jaxmoc.ClipSet(files).whole()
    one_by_one = best(lambda: [jaxmoc.decompress(d) for d in files], repeat=3)
    together = best(lambda: jaxmoc.ClipSet(files).whole(), repeat=3)  # a new ClipSet: nothing kept
    return {"clips": len(files), "frames": frames, "one_by_one_s": one_by_one, "together_s": together,
            "one_by_one_ms_per_frame": one_by_one / frames * 1e3, "together_ms_per_frame": together / frames * 1e3}


PARTS = {"windows": windows_part, "startup": startup_part, "programs": programs_part, "pga": pga_part}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", nargs="*", choices=list(PARTS), default=list(PARTS))
    args = parser.parse_args()
    import jaxmoc

    jaxmoc.enable_compilation_cache()
    path = RESULTS / "batch_decode.json"
    results = json.loads(path.read_text()) if path.exists() else {}
    for part in args.part:
        results[part] = PARTS[part]()
        print(part, json.dumps(results[part], indent=1))
        path.write_text(json.dumps(results, indent=1))
    write_markdown(results)


def write_markdown(r: dict) -> None:
    lines = ["# Batch decoding (benchmarks/batch_decode.py)", "",
             "2-core CPU, jax " + __import__("jax").__version__ + "; after compile unless said.", ""]
    if "windows" in r:
        w = r["windows"]
        lines += [f"Library: {w['clips']} 31-joint CMU clips, {w['frames']} frames, error-bounded at 1 cm, "
                  f"{w['library_bytes']} bytes.", "",
                  "| what | figure |", "|---|---|",
                  f"| random {LENGTH}-frame windows, batches of {BATCH} (rotations, root) | {w['windows_per_s']:.0f} windows/s "
                  f"({w['batch_ms']:.1f} ms a batch, {w['us_per_frame_batch']:.2f} µs/frame) |",
                  f"| the same through the sampler's prefetch thread | {w['windows_per_s_prefetch_loop']:.0f} windows/s |",
                  f"| one window alone | {w['one_window_ms']:.2f} ms |",
                  f"| one whole clip ({w['whole_clip_frames']} frames, `jaxmoc.decompress`: read, synthesize, a Motion) | "
                  f"{w['us_per_frame_whole_clip']:.2f} µs/frame |",
                  f"| the same clip's synthesis alone (`ClipSet.whole`, its store made) | "
                  f"{w['us_per_frame_whole_clip_synthesis']:.2f} µs/frame |",
                  f"| every clip of the library at once (`ClipSet.whole`) | {w['us_per_frame_every_clip_batch']:.2f} µs/frame |",
                  f"| first batch of a process (compile or cache) | {w['first_batch_s']:.2f} s |",
                  f"| floor: the decoded clips as a float32 `.npy` memory map | {w['npy_memmap_windows_per_s']:.0f} windows/s |",
                  f"| parsed from BVH (one parse a window: {w['bvh_parse_s'] * 1e3:.0f} ms) | {w['bvh_windows_per_s']:.1f} windows/s |",
                  ""]
    if "startup" in r:
        s = r["startup"]
        lines += ["| start-up (new processes) | s |", "|---|---|",
                  f"| first decode, new skeleton, empty cache | {s['new_skeleton_empty_cache_s']:.2f} |",
                  f"| first decode, new clip length, warm cache (same bucket) | {s['new_length_warm_cache_s']:.2f} |",
                  f"| first decode, new clip length, warm cache (another bucket) | {s['new_length_other_bucket_warm_cache_s']:.2f} |",
                  f"| `jaxmoc decompress` of a 1000-frame file, warm cache, wall | {s['cli_decompress_1000_frames_warm_s']:.2f} |",
                  f"| importing `jaxmoc.api` (not in the decodes above) | {s['import_jaxmoc_api_s']:.2f} |",
                  f"| floor: `python -c 'import jax'`, wall | {s['python_import_jax_wall_s']:.2f} |", ""]
    if "programs" in r:
        p = r["programs"]
        lines += [f"Every clip of `../shared/data/cmu` ({p['clips']} clips, {p['frames']} frames, "
                  f"{p['skeleton_hierarchies']} skeletons, {p['structures']} decoding structures), encoded "
                  f"error-bounded, built **{p.get('programs_encoding', '?')} programs** (the encoder's decode checks), "
                  f"then decoded whole and at 50 random {LENGTH}-frame windows each built **{p['programs']} more** "
                  f"({p['seconds']:.0f} s).", ""]
    if "pga" in r:
        g = r["pga"]
        lines += [f"PGA/IK files (k = 12): {g['clips']} cuts of the walk, {g['frames']} frames: decoded one by one "
                  f"{g['one_by_one_s']:.2f} s ({g['one_by_one_ms_per_frame']:.3f} ms/frame), as one batch, their IK "
                  f"solved together, {g['together_s']:.2f} s ({g['together_ms_per_frame']:.3f} ms/frame).", ""]
    (RESULTS / "batch_decode.md").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
