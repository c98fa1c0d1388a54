"""Exceptions with the file and place named, so that the CLI can print one line and exit."""

from __future__ import annotations

import os

__all__ = ["JaxmocError", "MotionFormatError", "JmocFormatError", "InvalidMotionError"]


class JaxmocError(Exception):
    """Base class of every error jaxmoc raises on purpose (the CLI prints these without a traceback)."""


class MotionFormatError(JaxmocError, ValueError):
    """A BVH, ASF or AMC file that cannot be read. Names the file and the 1-based line."""

    def __init__(self, path: str | os.PathLike | None, line: int | None, message: str):
        self.path = None if path is None else os.fspath(path)
        self.line = line
        self.reason = message
        where = self.path or "<input>"
        if line is not None:
            where = f"{where}:{line}"
        super().__init__(f"{where}: {message}")


class JmocFormatError(JaxmocError, ValueError):
    """A ``.jmoc`` file that is not valid. Names the file and the byte offset."""

    def __init__(self, path: str | os.PathLike | None, offset: int | None, message: str):
        self.path = None if path is None else os.fspath(path)
        self.offset = offset
        self.reason = message
        where = self.path or "<bytes>"
        if offset is not None:
            where = f"{where} at byte {offset}"
        super().__init__(f"{where}: {message}")


class InvalidMotionError(JaxmocError, ValueError):
    """Arrays that do not make a usable motion (NaNs, zero frames, mismatched shapes)."""
