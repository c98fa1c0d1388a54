"""Exceptions with the file and place named, so that the CLI can print one line and exit."""

from __future__ import annotations

import os

__all__ = ["JaxmocError", "MotionFormatError", "JmocFormatError", "InvalidMotionError"]


class JaxmocError(Exception):
    """Base class of every error jaxmoc raises on purpose (the CLI prints these without a traceback)."""


class _FileError(JaxmocError, ValueError):
    """An error at a place in a file: ``path``, ``where`` (a line or byte offset, or None), ``reason``."""

    unnamed = "<input>"

    def __init__(self, path: str | os.PathLike | None, where: int | None, message: str):
        self.path = None if path is None else os.fspath(path)
        self.reason = message
        place = self.path or self.unnamed
        if where is not None:
            place += self.place(where)
        super().__init__(f"{place}: {message}")


class MotionFormatError(_FileError):
    """A BVH, ASF or AMC file that cannot be read. ``line`` is 1-based."""

    def __init__(self, path, line: int | None, message: str):
        self.line = line
        super().__init__(path, line, message)

    @staticmethod
    def place(line: int) -> str:
        return f":{line}"


class JmocFormatError(_FileError):
    """A ``.jmoc`` file that is not valid. ``offset`` is the byte offset of the fault."""

    unnamed = "<bytes>"

    def __init__(self, path, offset: int | None, message: str):
        self.offset = offset
        super().__init__(path, offset, message)

    @staticmethod
    def place(offset: int) -> str:
        return f" at byte {offset}"


class InvalidMotionError(JaxmocError, ValueError):
    """Arrays that do not make a usable motion (NaNs, zero frames, mismatched shapes)."""
