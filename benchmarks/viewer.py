"""The viewer page (issue #15): size, build time, load time and draw time in headless Chromium.

    python benchmarks/viewer.py

For the bundled walk (1247 frames, 31 joints) and a 3144-frame, 43-joint Indian dance
(``94_xx_indian04_daz.bvh``), each compressed at the quick start's settings (k = 12, 3 dropped
levels, 2 cm steps) and shown against its original, and for the original alone: page bytes, the
time ``jaxmoc.viewer.view`` takes (decode included, after compile), Chromium's load time (from
navigation to the frames decoded, median of 5 fresh tabs) and the time one frame takes to draw
(median over 300 frames). Writes ``benchmarks/results/viewer.json``, ``viewer.md`` and the
picture ``viewer.png`` (the dance against its decode at its worst frame, colours up to 20 cm).
"""

from __future__ import annotations

import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from paths import DATA, RESULTS, ROOT
sys.path.insert(0, str(ROOT / "tests"))  # the tests' browser helper: one way of driving Chromium

CLIPS = {"131_02 walk": None, "94_xx Indian dance": DATA / "bvh" / "94_xx_indian04_daz.bvh"}


def load_ms(chromium, path, runs: int = 5) -> float:
    import browser

    times = []
    for _ in range(runs):
        page = browser.Page(chromium)
        start = time.perf_counter()
        page.open(path)
        assert page.tab.evaluate("window.jaxmocViewer.ready") is True, page.problems()
        times.append(1000 * (time.perf_counter() - start))
        assert page.problems() == [], page.problems()
        page.tab.close()
    return statistics.median(times)


def draw_ms(chromium, path) -> float:
    import browser

    page = browser.Page(chromium)
    page.open(path)
    page.tab.evaluate("window.jaxmocViewer.ready")
    ms = page.tab.evaluate("""() => {
        const v = window.jaxmocViewer, times = [];
        for (let i = 0; i < 300; i++) {
            const t = performance.now();
            v.setFrame((i * 7) % v.frames);
            times.push(performance.now() - t);
        }
        times.sort((a, b) => a - b);
        return times[150];
    }""")
    page.tab.close()
    return ms


def main() -> None:
    import jaxmoc
    import browser
    from jaxmoc import viewer
    from jaxmoc.codec import CodecSettings, encode

    jaxmoc.enable_compilation_cache()
    settings = CodecSettings(geodesics=12, drop_levels=3, position_step_cm=2.0, root_step_cm=2.0)
    rows = []
    with tempfile.TemporaryDirectory() as tmp, browser.browser() as chromium:
        tmp = Path(tmp)
        for name, source in CLIPS.items():
            source = jaxmoc.sample_path("walk") if source is None else source
            motion = jaxmoc.load(source)
            jmoc = tmp / f"{source.stem}.jmoc"
            jmoc.write_bytes(encode(motion, settings).data)
            viewer.view(jmoc, source)  # compiles the decode (or loads it from the caches)
            for kind, args in (("decoded vs original", (jmoc, source)), ("original alone", (source,))):
                start = time.perf_counter()
                page = viewer.view(*args)
                build_s = time.perf_counter() - start
                path = tmp / f"{source.stem}-{len(args)}.html"
                page.save(path)
                rows.append({"clip": name, "page": kind, "frames": motion.num_frames, "points": motion.skeleton.num_points,
                             "bytes": len(page.encode()), "build_s": round(build_s, 2),
                             "load_ms": round(load_ms(chromium, path), 1), "draw_ms": round(draw_ms(chromium, path), 2)})
                print(rows[-1], flush=True)
        dance = tmp / "94_xx_indian04_daz-scaled.html"
        viewer.view(tmp / "94_xx_indian04_daz.jmoc", CLIPS["94_xx Indian dance"], error_scale_cm=20, path=dance)
        page = browser.Page(chromium)
        page.open(dance)
        page.tab.evaluate("window.jaxmocViewer.ready")
        page.tab.keyboard.press("w")
        page.settled()
        page.tab.screenshot(path=str(RESULTS / "viewer.png"))
    (RESULTS / "viewer.json").write_text(json.dumps(rows, indent=1) + "\n")
    lines = ["# Viewer pages (`python benchmarks/viewer.py`)", "",
             "Headless Chromium (Debian's), this 2-core machine. `build` is `jaxmoc.viewer.view` after compile "
             "(decode, FK of both motions, packing); `load` from navigation to the frames decoded (median of 5 "
             "fresh tabs); `draw` one frame (median of 300).", "",
             "| clip | page | frames | points | bytes | build (s) | load (ms) | draw (ms/frame) |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['clip']} | {r['page']} | {r['frames']} | {r['points']} | {r['bytes']:,} | {r['build_s']} | "
                     f"{r['load_ms']} | {r['draw_ms']} |")
    (RESULTS / "viewer.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
