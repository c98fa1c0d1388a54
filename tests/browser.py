"""A real headless browser for page tests: Debian's Chromium driven by Playwright.

``.ci/run`` installs both (``apt-get install chromium``; ``playwright`` is in the ``dev`` extra,
used without its own browser download). Outside CI a missing browser skips the page tests; under
CI it fails them (see :func:`helpers.in_ci`).
"""

from __future__ import annotations

import base64
import contextlib
import io
import os
import shutil

import numpy as np
import pytest

from helpers import in_ci

#: Flags for a sandboxed CI machine with no network (the probe's set: without the background
#: networking flags Chromium keeps trying, and failing, to reach Google's hosts).
CHROMIUM_FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                  "--disable-sync", "--no-first-run", "--disable-quic"]


def chromium_path() -> str | None:
    return os.environ.get("JAXMOC_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")


def missing(reason: str):
    if in_ci():
        pytest.fail(f"{reason} (CI needs it: .ci/run installs chromium and the dev extra)")
    pytest.skip(reason)


@contextlib.contextmanager
def browser():
    """A launched Chromium (Playwright ``Browser``), closed at the end."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        missing("playwright is not installed: pip install -e '.[dev]'")
    path = chromium_path()
    if path is None:
        missing("no chromium on PATH: apt-get install chromium")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=path, args=CHROMIUM_FLAGS)
        try:
            yield b
        finally:
            b.close()


class Page:
    """A browser tab that records every console message, page error and dialog."""

    def __init__(self, browser, width: int = 1200, height: int = 640):
        self.tab = browser.new_page(viewport={"width": width, "height": height})
        self.console: list[tuple[str, str]] = []
        self.errors: list[str] = []
        self.dialogs: list[str] = []
        self.tab.on("console", lambda m: self.console.append((m.type, m.text)))
        self.tab.on("pageerror", lambda e: self.errors.append(str(e)))
        self.tab.on("dialog", lambda d: (self.dialogs.append(d.message), d.dismiss()))

    def open(self, path) -> None:
        self.tab.goto(f"file://{os.path.abspath(path)}")

    def problems(self) -> list:
        """Console errors and warnings, uncaught errors and dialogs: a clean page has none."""
        return [m for m in self.console if m[0] in ("error", "warning")] + self.errors + self.dialogs

    def settled(self) -> None:
        """The tab in front (a hidden tab draws nothing and may drop its canvas) and two animation
        frames gone by, so that what a key or a click asked for has been drawn."""
        self.tab.bring_to_front()
        self.tab.evaluate("() => new Promise(done => requestAnimationFrame(() => requestAnimationFrame(done)))")

    def canvas_pixels(self, selector: str = "#view") -> np.ndarray:
        """``(H, W, 3)`` uint8 pixels of a canvas as drawn (not what covers it), once :meth:`settled`."""
        from PIL import Image

        self.settled()
        url = self.tab.eval_on_selector(selector, "c => c.toDataURL('image/png')")
        data = base64.b64decode(url.split(",", 1)[1])
        return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))
