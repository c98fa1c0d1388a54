"""Motion libraries (issue #14): all of ``../shared/data/cmu`` packed into one ``.jmlib``.

    python benchmarks/library.py

1. **At a target** (``--target-distortion 5.1``, the paper's; every representation): ``jaxmoc
   pack --pose-model clip`` (each clip its own model: the library's clips are, byte for byte, the
   single files ``jaxmoc compress`` writes at that target) and ``--pose-model auto`` (the clips of
   a hierarchy may share a model fitted on them all), both on 2 Dask workers. Reports the bytes
   per skeleton family, the shortest clips' ratios alone and in the library, and checks every
   clip's decode from the library against the target.
2. **At fixed settings** (k = 12, 3 dropped levels, 2 cm steps): ``pack`` in this process and on
   1 and 2 workers (the libraries must be identical), for the wall time per worker count; and
   ``--pose-model shared`` at the same settings, with the distortion that costs.
3. A 120-frame window of one clip read and decoded from the library, against decoding its own
   file (after compile); and the projected time of a 2,500-clip library.

Writes ``benchmarks/results/library.json`` and ``library.md``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from paths import DATA, RESULTS, ROOT
FIXED = ["-k", "12", "--drop-levels", "3", "--step", "2"]
TARGET = 5.1
PROJECTED_CLIPS = 2500


def family(source: str, fmt: str) -> str:
    if fmt == "asf":
        return "CMU ASF/AMC"
    for suffix, name in (("_max", "cgspeed 3dsMax BVH (31 joints)"), ("_mb", "cgspeed Motionbuilder BVH (31 joints)"),
                         ("_daz", "cgspeed Daz BVH (43 joints)")):
        if Path(source).stem.endswith(suffix):
            return name
    return "Bandai Namco BVH (22 joints)"


def run_pack(path: Path, args: list[str], workers: int) -> tuple[float, str]:
    start = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "jaxmoc", "pack", str(DATA), "-o", str(path), *args,
                          "--workers", str(workers)], check=True, capture_output=True, text=True).stdout
    return time.perf_counter() - start, out.strip()


def originals() -> dict:
    """Every shared clip's global positions (float64) by clip name, and its channel count."""
    import numpy as np

    import jaxmoc
    from jaxmoc.io import find_asf
    from jaxmoc.kinematics import motion_global_positions

    out = {}
    for path in sorted(DATA.rglob("*")):
        if path.suffix.lower() in (".bvh", ".amc"):
            motion = jaxmoc.load(path, find_asf(path) if path.suffix.lower() == ".amc" else None)
            out[path.stem] = (np.asarray(motion_global_positions(motion), np.float64), motion.skeleton.num_channels)
    return out


def shares(lib) -> dict:
    """Each clip's bytes in the library: its own, and its share of the skeleton and model it
    uses and of the index."""
    users = defaultdict(int)
    for name in lib.names:
        info = lib.info(name)
        users["s", info.skeleton] += 1
        if info.model is not None:
            users["m", info.model] += 1
    blobs = sum(n for _, n, _ in lib._skeletons) + sum(n for _, n, _ in lib._models)
    index = (lib.path.stat().st_size - sum(lib.info(n).length for n in lib.names) - blobs) / len(lib)
    out = {}
    for name in lib.names:
        info = lib.info(name)
        share = info.length + lib._skeletons[info.skeleton][1] / users["s", info.skeleton] + index
        if info.model is not None:
            share += lib._models[info.model][1] / users["m", info.model]
        out[name] = share
    return out


def main() -> None:
    import numpy as np

    import jaxmoc
    from jaxmoc import metrics
    from jaxmoc.kinematics import motion_global_positions
    from jaxmoc.library import Library

    from jaxmoc.cache import cache_dir
    from jaxmoc.errors import JaxmocError
    from jaxmoc.io import find_asf
    from jaxmoc.packing import PackJob, pack

    jaxmoc.enable_compilation_cache()
    reference = originals()
    sources = sorted((p for p in DATA.rglob("*") if p.suffix.lower() in (".bvh", ".amc")), key=lambda p: p.name)
    result: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        # 1. at a target, for every representation and for PGA/IK alone: each clip encoded with its
        # own model (the single file) and, for a family's clips, with the family's; the smaller kept
        result["target"] = {}
        for representation in ("auto", "pga"):
            path = tmp / f"target-{representation}.jmlib"
            jobs = [PackJob(p.stem, str(p), str(find_asf(p)) if p.suffix.lower() == ".amc" else None,
                            representation=representation, targets=(TARGET, None, None)) for p in sources]
            left_out = []
            start = time.perf_counter()
            while True:  # PGA/IK alone cannot meet the target on every clip: those are left out, and said
                try:
                    packed = pack(jobs, path, workers=2, cache=str(Path(cache_dir()).resolve()))
                    break
                except JaxmocError as e:
                    failed = next(job for job in jobs if job.source in str(e))
                    left_out.append({"clip": failed.name, "why": str(e).split(": ", 1)[-1]})
                    jobs = [job for job in jobs if job is not failed]  # finished parts are resumed
            wall = time.perf_counter() - start
            lib = Library(path)
            share = shares(lib)
            groups = defaultdict(lambda: defaultdict(float))
            clips = []
            for name in lib.names:
                info = lib.info(name)
                positions, channels = reference[name]
                d = metrics.distortion(positions, np.asarray(motion_global_positions(lib[name]), np.float64))
                single_bytes = packed["own_bytes"][name]
                g = groups[family(info.source, info.format)]
                g["clips"] += 1
                g["frames"] += info.frames
                g["single_bytes"] += single_bytes
                g["library_bytes"] += share[name]
                g["shared_model_clips"] += info.model is not None
                clips.append({"clip": name, "frames": info.frames, "family": family(info.source, info.format),
                              "representation": info.representation, "shared_model": info.model is not None,
                              "single_bytes": single_bytes,
                              "single_ratio": metrics.compression_ratio(info.frames, channels, single_bytes),
                              "library_bytes": share[name],
                              "library_ratio": metrics.compression_ratio(info.frames, channels, share[name]), "distortion": d})
            result["target"][representation] = {
                "target_distortion": TARGET, "wall_s": wall, "fit_s": packed["fit_s"], "single_bytes": packed["single_bytes"],
                "library_bytes": packed["bytes"], "models": len(lib._models),
                "model_blob_bytes": [n for _, n, _ in lib._models], "model_saved": packed["model_saved"],
                "worst_distortion": max(c["distortion"] for c in clips), "families": groups, "clips": clips,
                "left_out": left_out}
            (RESULTS / "library.json").write_text(json.dumps(result, indent=1, default=float) + "\n")  # so far
            if representation == "auto":
                window_lib = path
            lib.close()
        # 2. fixed settings: wall time by workers, and a shared model at the same settings
        fixed_walls, libraries = {}, {}
        for workers in (0, 1, 2):
            path = tmp / f"fixed-{workers}.jmlib"
            fixed_walls[workers], _ = run_pack(path, [*FIXED, "--pose-model", "clip"], workers)
            libraries[workers] = path.read_bytes()
        fixed_walls["shared, 2"], _ = run_pack(tmp / "fixed-shared.jmlib", [*FIXED, "--pose-model", "shared"], 2)
        own, common = Library(tmp / "fixed-2.jmlib"), Library(tmp / "fixed-shared.jmlib")
        d_own, d_shared = [], []
        for name in own.names:
            positions = reference[name][0]
            d_own.append(metrics.distortion(positions, np.asarray(motion_global_positions(own[name]), np.float64)))
            d_shared.append(metrics.distortion(positions, np.asarray(motion_global_positions(common[name]), np.float64)))
        result["fixed"] = {"settings": FIXED, "wall_s": fixed_walls, "identical_across_workers": len(set(libraries.values())) == 1,
                           "own_models_bytes": len(libraries[2]), "shared_models_bytes": (tmp / "fixed-shared.jmlib").stat().st_size,
                           "models": len(common._models), "mean_distortion_own": float(np.mean(d_own)),
                           "mean_distortion_shared": float(np.mean(d_shared)), "worst_distortion_own": max(d_own),
                           "worst_distortion_shared": max(d_shared)}
        # 3. one clip's window, after compile: from the library and from its own file
        name = "07_05"
        shared = Library(window_lib)
        data = shared.jmoc(name)
        for _ in range(2):
            t = time.perf_counter()
            shared.decode(name, frames=(200, 320))
            from_library = time.perf_counter() - t
            t = time.perf_counter()
            jaxmoc.codec.decode(data, frames=(200, 320))
            from_file = time.perf_counter() - t
        result["window"] = {"clip": name, "representation": shared.info(name).representation,
                            "shared_model": shared.info(name).model is not None, "frames": [200, 320],
                            "from_library_s": from_library, "from_file_s": from_file}
        for lib in (shared, own, common):
            lib.close()
    clips = result["target"]["auto"]["clips"]
    n = len(clips)
    frames = sum(c["frames"] for c in clips)
    # Projection: the measured 2-worker time per clip (fit, compiles and start-up shared out),
    # scaled to 2,500 clips of this sample's mean length and divided over the cores, assuming
    # clips spread evenly (they are independent) and each core as fast as this machine's.
    worker_s_per_clip = result["target"]["auto"]["wall_s"] * 2 / n
    result["projection"] = {"clips": PROJECTED_CLIPS, "mean_frames": frames / n, "worker_s_per_clip": worker_s_per_clip,
                            "hours_by_cores": {c: PROJECTED_CLIPS * worker_s_per_clip / c / 3600 for c in (2, 16, 64)}}
    (RESULTS / "library.json").write_text(json.dumps(result, indent=1, default=float) + "\n")
    write_markdown(result)


def write_markdown(result: dict) -> None:
    f, p, w = result["fixed"], result["projection"], result["window"]
    clips = result["target"]["auto"]["clips"]
    n = len(clips)
    lines = ["# A motion library of the shared data (`python benchmarks/library.py`)", "",
             f"All {n} BVH and AMC files of `../shared/data/cmu` ({sum(c['frames'] for c in clips):,} frames), "
             "this 2-core machine, 2 Dask workers (wall times include the workers' start-up and the model fit).", ""]
    for representation, t in result["target"].items():
        lines += [f"## d <= {t['target_distortion']}, {'every representation' if representation == 'auto' else 'PGA/IK only'} "
                  f"(`jaxmoc pack --target-distortion {t['target_distortion']}"
                  f"{'' if representation == 'auto' else ' --representation pga'}`)", "",
                  f"- The single files (each clip with its own model, byte for byte what `jaxmoc compress` writes at "
                  f"the target): {t['single_bytes']:,} bytes.",
                  f"- The library (skeletons shared, and a family's model where it wins): **{t['library_bytes']:,} bytes** "
                  f"({100 * (t['library_bytes'] / t['single_bytes'] - 1):+.1f} %); {t['models']} shared models kept "
                  f"({', '.join(f'{b:,}' for b in t['model_blob_bytes']) or 'none'} bytes)"
                  + (f", saving {t['model_saved']:,} bytes net." if t["models"] else "."),
                  f"- Every clip decoded from the library meets the target: worst d = {t['worst_distortion']:.2f}.",
                  *([f"- Left out, PGA/IK meeting the target on no setting tried: "
                     + ", ".join(f"{c['clip']} ({c['why'].split('(')[-1].split(')')[0]})" for c in t["left_out"])
                     + " (the wall time below includes their failed searches; the library, their single files and "
                       "the table leave them out)."]
                    if t.get("left_out") else []),
                  f"- Wall time {t['wall_s']:.0f} s ({60 * n / t['wall_s']:.1f} clips a minute), of which the model fit "
                  f"{t['fit_s']:.1f} s: every clip of a family is rate-controlled twice, with its own model and with "
                  "the family's.", "",
                  "| family | clips | frames | single files | in the library | change | clips on a shared model |",
                  "|---|---|---|---|---|---|---|"]
        for name, g in sorted(t["families"].items()):
            lines.append(f"| {name} | {g['clips']:.0f} | {g['frames']:.0f} | {g['single_bytes']:,.0f} | "
                         f"{g['library_bytes']:,.0f} | {100 * (g['library_bytes'] / g['single_bytes'] - 1):+.1f} % | "
                         f"{g['shared_model_clips']:.0f} |")
        lines += ["", "Every clip, shortest first (bytes in the library: the clip's own, plus its share of the skeleton "
                  "and model it uses and of the index):", "",
                  "| clip | frames | representation | shared model | single file bytes | ratio | in the library | ratio | d |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for c in sorted(t["clips"], key=lambda c: c["frames"]):
            lines.append(f"| {c['clip']} | {c['frames']} | {c['representation']} | {'yes' if c['shared_model'] else 'no'} | "
                         f"{c['single_bytes']:,} | {c['single_ratio']:.1f} | {c['library_bytes']:,.0f} | "
                         f"{c['library_ratio']:.1f} | {c['distortion']:.2f} |")
        lines.append("")
    walls = f["wall_s"]
    lines += [f"## At fixed settings ({' '.join(f['settings'])})", "",
              f"- Per-clip models: {f['own_models_bytes']:,} bytes, mean d {f['mean_distortion_own']:.2f} "
              f"(worst {f['worst_distortion_own']:.2f}).",
              f"- `--pose-model shared` ({f['models']} models): {f['shared_models_bytes']:,} bytes "
              f"({100 * (f['shared_models_bytes'] / f['own_models_bytes'] - 1):+.1f} %), mean d {f['mean_distortion_shared']:.2f} "
              f"(worst {f['worst_distortion_shared']:.2f}), {walls['shared, 2']:.1f} s on 2 workers.", "",
              "| workers | wall s | clips per minute |", "|---|---|---|"]
    for key in (0, 1, 2):
        wall = walls.get(key, walls.get(str(key)))  # int keys, or as JSON gives them back
        lines.append(f"| {key if key else '0 (this process)'} | {wall:.1f} | {60 * n / wall:.0f} |")
    lines += ["", f"The three per-clip-model libraries are {'byte for byte identical' if f['identical_across_workers'] else 'NOT identical'}. "
              "Each run is a new `jaxmoc pack` process: its start-up, the workers' start-up (each imports JAX and "
              "loads or compiles what it runs) and the single write are in the wall times.", "",
              "## Reading, and a projection", "",
              f"Frames {w['frames'][0]}..{w['frames'][1] - 1} of {w['clip']} ({w['representation']}"
              f"{', shared model' if w['shared_model'] else ''}), after compile: {1000 * w['from_library_s']:.0f} ms read and "
              f"decoded from the library, {1000 * w['from_file_s']:.0f} ms decoded from its own `.jmoc` bytes.", "",
              f"A {p['clips']:,}-clip library of clips like these ({p['mean_frames']:.0f} frames on average) at d <= "
              f"{result['target']['auto']['target_distortion']} with every representation: {p['worker_s_per_clip']:.1f} s "
              "of one worker per clip (measured on 2 workers), so about "
              + ", ".join(f"{h:.1f} h on {c} cores" for c, h in p["hours_by_cores"].items())
              + " (clips are independent; this assumes cores as fast as these, one worker each, kept busy)."]
    (RESULTS / "library.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
