"""A progress bar with elapsed time and ETA, for the command line.

Drawn on stderr, and only when stderr is a terminal (never into a log or a pipe) and the user did
not ask for quiet; stdout (tables, ``--json``) is never touched. The library reports progress
through plain callbacks (``on_trial`` of :func:`jaxmoc.api.encode_motion`); this is the shell's
drawing of them.
"""

from __future__ import annotations

import sys
import time

__all__ = ["Progress"]

WIDTH = 24


def _clock(seconds: float) -> str:
    seconds = int(round(max(seconds, 0.0)))
    return f"{seconds // 60}:{seconds % 60:02d}" if seconds < 3600 else f"{seconds // 3600}h{seconds % 3600 // 60:02d}"


class Progress:
    """One progress line: ``label [#####-----] done/total note  0:12, about 0:40 left``.

    Args:
        label: what is being done.
        total: units of work expected (may be revised by :meth:`update`); None shows a count only.
        stream: where to draw (default stderr).
        enabled: draw at all (default: when ``stream`` is a terminal).
    """

    def __init__(self, label: str, total: float | None = None, stream=None, enabled: bool | None = None):
        self.label, self.total, self.done, self.note = label, total, 0.0, ""
        self.stream = stream if stream is not None else sys.stderr
        isatty = getattr(self.stream, "isatty", None)
        self.enabled = bool(isatty and isatty()) if enabled is None else enabled
        self.start = time.perf_counter()
        self._width = 0

    def line(self) -> str:
        """The line as it would be drawn now."""
        elapsed = time.perf_counter() - self.start
        parts = [self.label]
        if self.total:
            fraction = min(self.done / self.total, 1.0)
            filled = int(round(WIDTH * fraction))
            parts.append(f"[{'#' * filled}{'-' * (WIDTH - filled)}] {self.done:g}/{self.total:g}")
        elif self.done:
            parts.append(f"{self.done:g}")
        if self.note:
            parts.append(self.note)
        timing = _clock(elapsed)
        if self.total and 0 < self.done < self.total:
            timing += f", about {_clock(elapsed * (self.total - self.done) / self.done)} left"
        return "  ".join(parts) + "  " + timing

    def update(self, done: float | None = None, total: float | None = None, note: str | None = None) -> None:
        """Set the work done (default: one more unit), the expected total and the note; redraw."""
        self.done = self.done + 1 if done is None else done
        if total is not None:
            self.total = max(total, self.done)
        if note is not None:
            self.note = note
        self._draw()

    def print(self, text: str, file=None) -> None:
        """Print ``text`` (to stdout by default) above the bar, which is redrawn below it."""
        self.clear()
        print(text, file=file or sys.stdout, flush=True)
        self._draw()

    def clear(self) -> None:
        """Erase the drawn line (a result is about to be printed on the terminal)."""
        if self.enabled and self._width:
            self.stream.write("\r" + " " * self._width + "\r")
            self.stream.flush()
            self._width = 0

    def close(self, note: str | None = None) -> None:
        """Draw the final line and end it (nothing when not drawing)."""
        if note is not None:
            self.note = note
        if self.enabled:
            self._draw()
            self.stream.write("\n")
            self.stream.flush()

    def _draw(self) -> None:
        if not self.enabled:
            return
        text = self.line()
        pad = max(0, self._width - len(text))
        self._width = len(text)
        self.stream.write("\r" + text + " " * pad)
        self.stream.flush()
