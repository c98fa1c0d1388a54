"""The viewer page (``jaxmoc view``, ``plotting.view``): what it embeds, what it refuses, and how it
behaves in a real headless Chromium (``tests/browser.py``)."""

from __future__ import annotations

import base64
import gzip
import json
import re
import time

import numpy as np
import pytest

import jaxmoc
import jaxmoc.cli
from jaxmoc import metrics, viewer
from jaxmoc.codec import CodecSettings, encode
from jaxmoc.errors import InvalidMotionError, JmocFormatError, MotionFormatError
from jaxmoc.evaluation import measure
from jaxmoc.kinematics import reference_positions

import browser
from helpers import ROOT, line_is, with_line

WALK = jaxmoc.sample_path("walk")
RUN_AMC, RUN_ASF = jaxmoc.io.SAMPLES["run"]
#: The screenshot this module keeps (shown in the README).
SCREENSHOT = ROOT / "benchmarks" / "results" / "viewer_test.png"
BACKGROUND = np.array([29, 33, 40])
#: ColorBrewer RdYlBu, reversed: the page's error colours, low to high.
ERROR_STOPS = np.array([[44, 123, 182], [171, 217, 233], [255, 255, 191], [253, 174, 97], [215, 25, 28]], float)


def error_colours(n: int = 200) -> np.ndarray:
    t = np.linspace(0, len(ERROR_STOPS) - 1, n)
    i = np.minimum(t.astype(int), len(ERROR_STOPS) - 2)
    return ERROR_STOPS[i] + (t - i)[:, None] * (ERROR_STOPS[i + 1] - ERROR_STOPS[i])


def count_near(pixels: np.ndarray, colours: np.ndarray, within: float) -> int:
    flat = pixels.reshape(-1, 3).astype(float)
    flat = flat[np.abs(flat - BACKGROUND).sum(axis=1) > 30]  # not the background: fewer to compare
    d = np.linalg.norm(flat[:, None, :] - colours[None, :, :], axis=-1).min(axis=1)
    return int((d < within).sum())


def embedded(page: str) -> dict:
    """The page's data block, parsed as the page parses it."""
    block = re.search(r'<script type="application/json" id="jaxmoc-data">(.*?)</script>', page, re.S).group(1)
    return json.loads(block)


def positions_of(data: dict, track: int) -> np.ndarray:
    """``(T, P, 3)`` cm, Y up: the embedded positions, undone as the page's script undoes them."""
    raw = gzip.decompress(base64.b64decode(data["motions"][track]["positions"]))
    q = np.frombuffer(raw, "<i2").reshape(data["points"], 3, data["frames"]).astype(np.int64)
    for start in reversed(range(data["motions"][track]["order"])):  # undo each difference, last first
        q[..., start:] = np.cumsum(q[..., start:], axis=-1)
    return np.asarray(data["origin"]) + q.transpose(2, 0, 1) * data["step_cm"]


@pytest.fixture(scope="module")
def walk():
    return jaxmoc.load(WALK)


@pytest.fixture(scope="module")
def walk_jmoc(walk, tmp_path_factory):
    """The walk at the quick start's settings (k = 12, 3 dropped levels, 2 cm steps): a PGA/IK file."""
    path = tmp_path_factory.mktemp("viewer") / "walk.jmoc"
    path.write_bytes(encode(walk, CodecSettings(geodesics=12, drop_levels=3, position_step_cm=2.0, root_step_cm=2.0)).data)
    return path


@pytest.fixture(scope="module")
def compare_page(walk_jmoc, walk):
    return viewer.view(walk_jmoc, WALK)


def test_the_page_embeds_both_motions_to_the_step_and_the_worst_error_exactly(compare_page, walk_jmoc, walk):
    data = embedded(compare_page)
    decoded = jaxmoc.decompress(walk_jmoc.read_bytes())
    cm = walk.skeleton.cm_per_unit
    a, b = reference_positions(walk) * cm, reference_positions(decoded) * cm
    assert data["step_cm"] == 0.1 and data["frames"] == walk.num_frames == 1247
    assert [m["label"] for m in data["motions"]] == ["131_02_walk.bvh", "decoded"]
    for track, expected in ((0, a), (1, b)):  # Y up already: no axis change for these files
        assert np.abs(positions_of(data, track) - expected).max() <= 0.05 + 1e-9  # half a step
    err = np.linalg.norm(a - b, axis=-1)
    frame, point = np.unravel_index(np.argmax(err), err.shape)
    assert data["errors"]["max_cm"] == pytest.approx(err.max(), abs=1e-9)
    assert (data["errors"]["worst_frame"], data["errors"]["worst_point"]) == (frame, point)
    assert data["errors"]["scale_cm"] >= err.max()
    # the corner's figures are those `jaxmoc eval` reports for the same file
    figures = dict(data["figures"])
    m = measure(walk, walk_jmoc.read_bytes(), jaxmoc.codec.decode(walk_jmoc.read_bytes()))
    assert figures["d"] == f"{m['distortion']:.2f}"
    assert figures["error"] == f"max {m['max_error_cm']:.2f} cm, mean {m['mean_error_cm']:.2f} cm"
    assert figures["size"] == f"{m['compressed_bytes']} bytes, ratio {m['ratio']:.1f}:1"
    assert figures["representation"] == "pga"


def test_foot_contacts_are_the_originals(compare_page, walk):
    data = embedded(compare_page)
    p = reference_positions(walk) * walk.skeleton.cm_per_unit
    feet = sorted({run[0] for run in data["contacts"]})
    assert len(feet) == 2 and all("Toe" in walk.skeleton.point_names[f] or "Foot" in walk.skeleton.point_names[f]
                                  for f in feet)
    contact = metrics.contact_frames(p[:, feet], 1, walk.skeleton.height() * walk.skeleton.cm_per_unit, walk.frame_time)
    assert sum(stop - start for _, start, stop, _, _ in data["contacts"]) == contact.sum() > 0
    for foot, start, stop, x, z in data["contacts"]:
        assert contact[start:stop, feet.index(foot)].all()
        assert np.allclose([x, z], p[start:stop, foot][:, [0, 2]].mean(axis=0), atol=0.05)


def test_the_page_is_a_function_of_its_input_and_stays_small(walk_jmoc, compare_page):
    assert viewer.view(walk_jmoc, WALK) == compare_page  # byte for byte (gzip without a time stamp)
    assert len(compare_page.encode()) < 200_000  # 1247 frames, two motions (measured 128 KB)
    assert "http://" not in compare_page and "https://" not in compare_page  # nothing fetched


def test_text_from_files_cannot_leave_the_data_block(tmp_path):
    text = WALK.read_text()
    line = line_is(text, "JOINT LeftHip")
    hostile = "</script><svg/onload=alert(1)>&amp;"
    path = tmp_path / "hostile.bvh"
    path.write_text(with_line(text, line, f"\t\tJOINT {hostile}"))
    page = viewer.view(path, title="<b>title</b>")
    assert page.count("</script>") == 2  # the data block's and the script's own
    assert "<svg" not in page and "<b>title" not in page
    assert hostile in embedded(page)["names"]


def test_bad_inputs_are_refused_before_any_page(walk_jmoc, walk, tmp_path, monkeypatch):
    run = jaxmoc.load(RUN_AMC, RUN_ASF)
    with pytest.raises(InvalidMotionError, match="^original: 1000 frames, but .*walk.jmoc has 1247"):
        viewer.view(walk_jmoc, walk.slice(0, 1000))
    with pytest.raises(InvalidMotionError, match="131_02_walk.bvh: its joint 0 is 'Hips', .*09_06_run.amc's is 'root'"):
        viewer.view(RUN_AMC, WALK)
    with pytest.raises(InvalidMotionError, match="^original: its joint 0 is 'Hips', motion's is 'root'"):
        viewer.view(run, walk.slice(0, run.num_frames))
    with pytest.raises(InvalidMotionError, match="is a motion file"):
        viewer.view(walk_jmoc, walk_jmoc)
    with pytest.raises(InvalidMotionError, match="not .jmoc bytes"):
        viewer.view(walk_jmoc, walk_jmoc.read_bytes())
    with pytest.raises(InvalidMotionError, match="not inside the clip"):
        viewer.view(walk_jmoc, WALK, frames=(1000, 1300))
    corrupt = tmp_path / "corrupt.jmoc"
    data = bytearray(walk_jmoc.read_bytes())
    data[40] ^= 0xFF
    corrupt.write_bytes(bytes(data))
    with pytest.raises(JmocFormatError, match="corrupt.jmoc"):
        viewer.view(corrupt)
    truncated = tmp_path / "cut.bvh"
    truncated.write_text(WALK.read_text()[:5000])
    with pytest.raises(MotionFormatError, match="cut.bvh"):
        viewer.view(walk_jmoc, truncated, strict=True)
    far = walk.replace(skeleton=walk.skeleton.replace(offsets=walk.skeleton.offsets * 1e307))  # finite; FK overflows
    with np.errstate(over="ignore", invalid="ignore"), pytest.raises(InvalidMotionError, match="non-finite positions"):
        viewer.page(far)
    monkeypatch.setattr(viewer, "MAX_POINT_FRAMES", 1000)
    with pytest.raises(InvalidMotionError, match="too long for one page"):
        viewer.page(run)


def test_the_cli_writes_the_page_and_keeps_what_exists(walk_jmoc, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert jaxmoc.cli.main(["view", str(RUN_AMC), "--frames", "10", "100"]) == 0  # its ASF found beside it
    out = capsys.readouterr().out
    page = (tmp_path / "09_06_run.html").read_text()
    assert "09_06_run.html" in out and embedded(page)["frames"] == 90 and embedded(page)["first_frame"] == 10
    assert jaxmoc.cli.main(["view", str(RUN_AMC)]) == 2
    assert "--force" in capsys.readouterr().err
    assert (tmp_path / "09_06_run.html").read_text() == page
    assert jaxmoc.cli.main(["view", str(RUN_AMC), "--force"]) == 0
    assert embedded((tmp_path / "09_06_run.html").read_text())["frames"] == 141


# -- in a real browser ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def chromium():
    with browser.browser() as b:
        yield b


@pytest.fixture(scope="module")
def pages(compare_page, tmp_path_factory):
    folder = tmp_path_factory.mktemp("pages")
    paths = {"compare": folder / "compare.html", "plain": folder / "plain.html"}
    compare_page.save(paths["compare"])
    viewer.view(RUN_AMC, path=paths["plain"])
    return paths


def opened(chromium, path, **size):
    page = browser.Page(chromium, **size)
    page.open(path)
    assert page.tab.evaluate("window.jaxmocViewer.ready") is True, page.problems()
    assert page.tab.evaluate("document.body.dataset.state") == "ready"
    return page


def test_the_page_draws_moving_frames_with_no_console_error(chromium, pages):
    page = opened(chromium, pages["compare"])
    page.tab.evaluate("window.jaxmocViewer.setFrame(0)")
    first = page.canvas_pixels()
    page.tab.evaluate("window.jaxmocViewer.setFrame(600)")
    later = page.canvas_pixels()
    drawn = np.concatenate([error_colours(), [[154, 165, 184]]])  # the error colours and the original's grey
    for pixels in (first, later):
        assert pixels.shape == (594, 1200, 3)
        assert count_near(pixels, drawn, 12) > 1500  # two skeletons, not a blank canvas
    assert (np.abs(first.astype(int) - later.astype(int)).sum(axis=-1) > 30).sum() > 2000
    page.tab.keyboard.press("w")  # the worst frame, for the README's picture
    page.settled()
    page.tab.screenshot(path=str(SCREENSHOT))
    assert page.problems() == []


def test_the_scrubber_keys_and_play_move_the_frame(chromium, pages):
    page = opened(chromium, pages["compare"])
    tab = page.tab
    frame = lambda: tab.evaluate("window.jaxmocViewer.frame")  # noqa: E731
    tab.eval_on_selector("#scrubber", "s => { s.value = '321'; s.dispatchEvent(new Event('input')); }")
    assert frame() == 321 and tab.text_content("#frame-label").startswith("frame 321 ")
    tab.keyboard.press("ArrowRight")
    assert frame() == 322
    tab.keyboard.press("Shift+ArrowLeft")
    assert frame() == 312
    tab.keyboard.press("End")
    assert frame() == 1246 and tab.eval_on_selector("#scrubber", "s => s.value") == "1246"
    tab.keyboard.press("ArrowRight")  # wraps
    assert frame() == 0
    tab.keyboard.press("w")
    assert frame() == embedded(pages["compare"].read_text())["errors"]["worst_frame"]
    tab.click("#next")
    tab.keyboard.press("Home")
    tab.keyboard.press(" ")
    start = time.perf_counter()
    tab.wait_for_function("() => window.jaxmocViewer.frame >= 24", timeout=10_000)  # 0.2 s of the clip at 1x
    tab.keyboard.press(" ")
    assert not tab.evaluate("window.jaxmocViewer.playing")
    played = frame()
    assert played >= 24 and time.perf_counter() - start < 10
    tab.select_option("#speed", "2")
    assert tab.evaluate("window.jaxmocViewer.speed") == 2 and tab.evaluate("window.jaxmocViewer.frame") == played
    tab.keyboard.press("]")
    assert tab.evaluate("window.jaxmocViewer.speed") == 4
    tab.keyboard.press("Control+f")  # the browser's find, not the viewer's follow
    assert tab.is_checked("#follow")
    assert page.problems() == []


def test_error_colouring_appears_only_with_an_original(chromium, pages):
    compare = opened(chromium, pages["compare"])
    plain = opened(chromium, pages["plain"])
    for page in (compare, plain):
        page.tab.evaluate("window.jaxmocViewer.setFrame(60)")
    coloured = count_near(compare.canvas_pixels(), error_colours(), 6)
    neutral = count_near(plain.canvas_pixels(), error_colours(), 6)
    assert coloured > 1000 and neutral < 50, (coloured, neutral)
    assert compare.tab.is_visible("#legend") and not plain.tab.is_visible("#legend")
    assert compare.tab.text_content("#legend-high").endswith(" cm")
    side_by_side = compare.canvas_pixels()
    compare.tab.keyboard.press("o")
    assert compare.tab.evaluate("window.jaxmocViewer.overlay") is True
    assert (np.abs(side_by_side.astype(int) - compare.canvas_pixels().astype(int)).sum(axis=-1) > 30).sum() > 2000
    assert compare.problems() == [] and plain.problems() == []


def test_hostile_names_run_nothing_in_the_browser(chromium, tmp_path):
    text = WALK.read_text()
    hostile = "</script><svg/onload=alert(1)>"
    path = tmp_path / "hostile.bvh"
    path.write_text(with_line(text, line_is(text, "JOINT LeftHip"), f"\t\tJOINT {hostile}"))
    viewer.view(path, title=hostile, path=tmp_path / "hostile.html")
    page = opened(chromium, tmp_path / "hostile.html")
    assert page.tab.evaluate("document.querySelectorAll('svg').length") == 0
    assert page.tab.title().startswith(hostile)
    assert page.problems() == []


def test_the_notebook_form_plays_inside_its_frame(chromium, pages, tmp_path):
    host = tmp_path / "notebook.html"
    page_html = viewer.ViewerPage(pages["plain"].read_text())
    host.write_text(f"<!DOCTYPE html><html><body>{page_html._repr_html_()}</body></html>")
    page = browser.Page(chromium)
    page.open(host)
    frame = page.tab.frames[1]
    assert frame.evaluate("window.jaxmocViewer.ready") is True
    frame.evaluate("window.jaxmocViewer.setFrame(40)")
    assert frame.evaluate("document.body.dataset.frame") == "40"
    assert page.problems() == []
