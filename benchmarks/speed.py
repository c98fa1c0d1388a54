"""Speed a user feels (issue #13): start-up of a new process, rate control, IK, many files per call.

    python benchmarks/speed.py [--part startup|rate|ik|files ...]

Writes ``benchmarks/results/speed.json`` and ``speed.md``. Every figure is a wall-clock time on
this machine; "after compile" means a second run in the same process (the first compiles, or
loads from the caches). Start-up and many-file runs are real ``jaxmoc`` processes, each with its
own cache folder so that "cold" means an empty one.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from paths import DATA, RESULTS, ROOT
TABLE1 = json.loads((RESULTS / "table1.json").read_text())


def jaxmoc_cli(*args, cache: Path) -> tuple[float, subprocess.CompletedProcess]:
    env = dict(os.environ, JAXMOC_CACHE=str(cache))
    start = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "jaxmoc", *map(str, args)], capture_output=True, text=True, env=env)
    wall = time.perf_counter() - start
    if r.returncode:
        raise SystemExit(f"jaxmoc {' '.join(map(str, args))} failed: {r.stderr}")
    return wall, r


def startup(work: Path) -> dict:
    """``jaxmoc decompress`` of a 1000-frame file (the walk's first 1000 frames, k = 12) in a new
    process: cold (empty caches), warm compilation cache without stored programs (what the
    previous version had at best), and warm with both."""
    import jaxmoc

    clip = work / "walk1000.bvh"
    jaxmoc.save(jaxmoc.load(jaxmoc.sample_path("walk")).slice(0, 1000), clip)
    cache = work / "cache"
    jmoc = work / "walk1000.jmoc"
    jaxmoc_cli("compress", clip, jmoc, "-k", 12, "--drop-levels", 3, cache=cache)
    shutil.rmtree(cache, ignore_errors=True)
    out = work / "out.bvh"
    rows = {}
    rows["cold_s"], _ = jaxmoc_cli("decompress", jmoc, out, "--force", cache=cache)
    shutil.rmtree(cache / "executables")
    rows["warm_xla_cache_only_s"], _ = jaxmoc_cli("decompress", jmoc, out, "--force", cache=cache)
    walls = [jaxmoc_cli("decompress", jmoc, out, "--force", cache=cache)[0] for _ in range(3)]
    rows["warm_s"] = min(walls)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import jaxmoc.cli, jaxmoc.codec"], check=True)
    rows["import_s"] = time.perf_counter() - t0
    rows["stored_program_bytes"] = sum(p.stat().st_size for p in (cache / "executables").glob("*.jmx"))
    return rows


def rate(clips: list[dict], previous: list[dict]) -> list[dict]:
    """PGA/IK rate control to d <= 5.1 on the Table-1 clips, after compile, against table1.json
    and against the previous run of this benchmark (``previous``: its rows, the trials and bytes
    of the search before the current one)."""
    before_rows = {r["clip"]: r for r in previous}
    import jaxmoc
    from jaxmoc.rate import choose_settings

    jaxmoc.enable_compilation_cache()
    rows = []
    for entry in clips:
        if not entry.get("d5.1", {}).get("compressed_bytes"):
            continue  # PGA/IK did not reach d <= 5.1 on this clip (the Bandai dance)
        path = DATA / entry["file"]
        motion = jaxmoc.load(path, DATA / entry["skeleton"]) if entry.get("skeleton") else jaxmoc.load(path)
        t0 = time.perf_counter()
        choose_settings(motion, 5.1, None)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        chosen = choose_settings(motion, 5.1, None)
        after = time.perf_counter() - t0
        before = entry["d5.1"]["compressed_bytes"]
        last = before_rows.get(entry["name"], {})
        rows.append({"clip": entry["name"], "frames": motion.num_frames, "first_s": first, "after_compile_s": after,
                     "s_per_1000_frames": 1000 * after / motion.num_frames, "trials": len(chosen.trials),
                     "decodes": sum(t["decoded"] for t in chosen.trials),
                     "previous": {k: last[k] for k in ("trials", "decodes", "bytes", "after_compile_s") if k in last},
                     "bytes": len(chosen.encoded.data), "table1_bytes": before,
                     "size_change": len(chosen.encoded.data) / before - 1, "distortion": chosen.distortion,
                     "was_s": entry["d5.1"].get("rate_control_s")})
        print(rows[-1], flush=True)
    return rows


def ik() -> list[dict]:
    """IK decode at k = 12 on 31-joint clips, whole clip, after compile; the whole decode
    (pyramids + IK + FK) of a file of the same clip; and the scipy frame loop in the same run."""
    import jax
    from scipy.optimize import least_squares

    import jaxmoc
    from jaxmoc.codec import CodecSettings, decode, encode
    from jaxmoc.ik import solve_ik
    from jaxmoc.kinematics import Kinematics
    from jaxmoc.pga import PoseModel

    jaxmoc.enable_compilation_cache()
    rows = []
    for relative in ("bvh/131_02_max.bvh", "bvh/94_01_max.bvh"):
        m = jaxmoc.load(DATA / relative)
        model = PoseModel.fit(m, k=12)
        kin = Kinematics.from_skeleton(m.skeleton)
        ends = m.skeleton.default_end_points()
        targets = jaxmoc.global_positions(m)[:, list(ends)]

        def run():
            return solve_ik(model, kin, ends, m.root_positions, m.rotations[:, 0], targets, height=m.skeleton.height())

        run()
        solve_s = min(_timed(run) for _ in range(5))
        data = encode(m, CodecSettings(geodesics=12, drop_levels=3, position_step_cm=2.0, rotation_step_deg=1.0)).data
        decode(data)
        decode_s = min(_timed(lambda: decode(data)) for _ in range(5))
        rows.append({"clip": relative, "frames": m.num_frames, "joints": m.skeleton.num_joints,
                     "ik_ms_per_frame": 1000 * solve_s / m.num_frames,
                     "whole_decode_ms_per_frame": 1000 * decode_s / m.num_frames})
        print(rows[-1], flush=True)
    # the obvious alternative, as in benchmarks/test_bench_stages.py: scipy's LM frame by frame
    m = jaxmoc.load(DATA / "bvh/131_02_max.bvh")
    model = PoseModel.fit(m, k=12)
    m = m.slice(0, 40)
    kin = Kinematics.from_skeleton(m.skeleton)
    ends = np.asarray(m.skeleton.default_end_points())
    targets = jaxmoc.global_positions(m)[:, ends]
    fk = jax.jit(lambda t, p, q: kin.positions(p, model.full_rotations(t, q))[ends])
    h = m.skeleton.height()
    root_p, root_q = np.asarray(m.root_positions, np.float32), np.asarray(m.rotations[:, 0], np.float32)

    def scipy_loop():
        for i in range(m.num_frames):
            f = lambda t: ((np.asarray(fk(t.astype(np.float32), root_p[i], root_q[i])) - targets[i]) / h).ravel()
            least_squares(f, np.zeros(12), method="lm", xtol=1e-4, ftol=1e-5)

    scipy_loop()
    rows.append({"clip": "scipy least_squares frame loop (131_02, 40 frames)", "frames": 40, "joints": 31,
                 "ik_ms_per_frame": 1000 * min(_timed(scipy_loop) for _ in range(2)) / 40})
    print(rows[-1], flush=True)
    return rows


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def files(work: Path) -> dict:
    """20 files compressed (fixed settings: no trial decodes) and decompressed in one call each,
    against one call per file, warm caches for both (the one-call run first warms them)."""
    inputs = sorted((DATA / "bvh").glob("*.bvh")) + sorted((DATA / "asfamc").glob("*.amc")) + \
        sorted((DATA / "noncmu").glob("*.bvh"))
    inputs = inputs[:20]
    cache = work / "cache-files"
    flags = ["-k", 12, "--drop-levels", 3]
    one = work / "one"
    jaxmoc_cli("compress", *inputs, "-O", work / "warmup", *flags, cache=cache)
    jaxmoc_cli("decompress", *sorted((work / "warmup").iterdir()), "-O", work / "warmup-out", cache=cache)
    row = {"files": len(inputs), "frames": 0}
    row["compress_one_call_s"], _ = jaxmoc_cli("compress", *inputs, "-O", one, *flags, cache=cache)
    (work / "each").mkdir()
    (work / "each-out").mkdir()
    row["compress_call_per_file_s"] = sum(jaxmoc_cli("compress", p, work / "each" / f"{p.stem}.jmoc", *flags,
                                                     cache=cache)[0] for p in inputs)
    jmocs = sorted(one.iterdir())
    row["decompress_one_call_s"], _ = jaxmoc_cli("decompress", *jmocs, "-O", work / "one-out", cache=cache)
    row["decompress_call_per_file_s"] = sum(
        jaxmoc_cli("decompress", j, _out(work / "each-out", j), cache=cache)[0] for j in jmocs)
    import jaxmoc

    row["frames"] = sum(jaxmoc.load(p).num_frames for p in inputs)
    print(row, flush=True)
    return row


def _out(folder: Path, jmoc: Path) -> Path:
    from jaxmoc.codec import read_sections

    fmt = read_sections(jmoc.read_bytes())[1]["format"]
    return folder / (jmoc.stem + (".amc" if fmt == "asf" else ".bvh"))


def write_markdown(results: dict) -> None:
    lines = ["# Speed a user feels (benchmarks/speed.py)", "",
             "Wall-clock times on the 2-core development CPU (jax " + results["jax"] + ").", ""]
    if "startup" in results:
        s = results["startup"]
        lines += ["## Start-up: `jaxmoc decompress` of a 1000-frame file (k = 12) in a new process", "",
                  "| caches | wall s |", "|---|---|",
                  f"| cold (empty cache folder) | {s['cold_s']:.1f} |",
                  f"| warm compilation cache, no stored programs (the solve is traced) | {s['warm_xla_cache_only_s']:.1f} |",
                  f"| warm, stored programs (best of 3) | {s['warm_s']:.2f} |", "",
                  f"Importing `jaxmoc.cli` and `jaxmoc.codec` alone: {s['import_s']:.2f} s. Stored programs: "
                  f"{s['stored_program_bytes'] / 1e3:.0f} KB.", ""]
    if "rate" in results:
        lines += ["## PGA/IK rate control to d ≤ 5.1, after compile, against `table1.json`", "",
                  "`previous`: the run of this benchmark before this one (trials = decodes there).", "",
                  "| clip | frames | trials | decodes | s | s / 1000 frames | bytes | change vs table1 | d | "
                  "previous: decodes, s, bytes | table1 s |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in results["rate"]:
            was = f"{r['was_s']:.1f}" if r.get("was_s") else "—"
            p = r.get("previous", {})
            before = (f"{p.get('decodes', p.get('trials'))}, {p['after_compile_s']:.1f}, {p['bytes']}" if p else "—")
            lines.append(f"| {r['clip']} | {r['frames']} | {r['trials']} | {r['decodes']} | {r['after_compile_s']:.1f} | "
                         f"{r['s_per_1000_frames']:.1f} | {r['bytes']} | "
                         f"{100 * r['size_change']:+.1f} % | {r['distortion']:.2f} | {before} | {was} |")
        lines.append("")
    if "ik" in results:
        lines += ["## IK decode at k = 12, whole clip, after compile (best of 5)", "",
                  "| clip | frames | joints | IK ms/frame | whole decode ms/frame |", "|---|---|---|---|---|"]
        for r in results["ik"]:
            whole = f"{r['whole_decode_ms_per_frame']:.3f}" if "whole_decode_ms_per_frame" in r else "—"
            lines.append(f"| {r['clip']} | {r['frames']} | {r['joints']} | {r['ik_ms_per_frame']:.3f} | {whole} |")
        lines.append("")
    if "files" in results:
        f = results["files"]
        lines += [f"## {f['files']} files ({f['frames']} frames) in one call, against one call per file (warm caches)", "",
                  "| command | one call s | one call per file s | per file, one call | per file, a call each |",
                  "|---|---|---|---|---|"]
        for verb in ("compress", "decompress"):
            one, each = f[f"{verb}_one_call_s"], f[f"{verb}_call_per_file_s"]
            lines.append(f"| {verb} | {one:.1f} | {each:.1f} | {one / f['files']:.2f} | {each / f['files']:.2f} |")
        lines.append("")
    (RESULTS / "speed.md").write_text("\n".join(lines))


def main() -> None:
    import jax

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", nargs="+", choices=("startup", "rate", "ik", "files"),
                        default=["startup", "rate", "ik", "files"])
    args = parser.parse_args()
    path = RESULTS / "speed.json"
    results = json.loads(path.read_text()) if path.exists() else {}
    results["jax"] = jax.__version__
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        if "startup" in args.part:
            results["startup"] = startup(work)
        if "rate" in args.part:
            results["rate"] = rate(TABLE1, results.get("rate", []))
        if "ik" in args.part:
            results["ik"] = ik()
        if "files" in args.part:
            results["files"] = files(work)
    path.write_text(json.dumps(results, indent=1))
    write_markdown(results)


if __name__ == "__main__":
    main()
