"""Exceptions with the file and place named, so that the CLI can print one line and exit."""

from __future__ import annotations

import contextvars
import os
import threading

__all__ = ["JaxmocError", "MotionFormatError", "MotionFormatWarning", "warn_format", "JmocFormatError", "InvalidMotionError", "InvalidSettingsError",
           "INTERRUPTED", "UNSHOWN_BEYOND_C0", "check_interrupted", "exit_interrupted"]

#: What a terminal obeys rather than shows, beyond the C0 controls: DEL and the C1 controls, the
#: line and paragraph separators, the bidirectional controls (the body of a regex character
#: class; readers, clip names and the terminal each add the C0 controls they refuse).
UNSHOWN_BEYOND_C0 = "\x7f-\x9f\u2028\u2029\u202a-\u202e\u2066-\u2069"

#: Set by the command line's Ctrl-C handler. Python drops an exception raised inside a garbage
#: collector's callback (JAX has one), so an interrupt can vanish mid-run: every write checks this.
INTERRUPTED = threading.Event()


def exit_interrupted(signum=None, frame=None) -> None:
    """Say ``jaxmoc: interrupted`` and stop at once, with status 130: the command line's Ctrl-C
    handler while nothing can have been written (its start, its imports)."""
    import sys

    sys.stderr.write("jaxmoc: interrupted\n")
    os._exit(130)


def check_interrupted() -> None:
    """Raise :class:`KeyboardInterrupt` if Ctrl-C was pressed, even if its exception was swallowed."""
    if INTERRUPTED.is_set():
        raise KeyboardInterrupt


class JaxmocError(Exception):
    """Base class of every error jaxmoc raises on purpose (the CLI prints these without a traceback).

    ``cli``, when given, is the same message in the command line's words (``--force`` rather than
    ``force=True``); :meth:`for_cli` returns it, or the message.
    """

    def __init__(self, message: str = "", *, cli: str | None = None):
        super().__init__(message)
        self.cli_message = cli

    def for_cli(self) -> str:
        return self.cli_message or str(self)

    def __reduce__(self):
        # rebuilt from its message and fields, whatever the subclass's constructor takes, so that
        # an error raised on a Dask worker reaches the command line as itself (one line, no traceback)
        return _rebuilt_error, (type(self), str(self), dict(self.__dict__))


def _rebuilt_error(cls, message: str, fields: dict):
    error = cls.__new__(cls)
    Exception.__init__(error, message)
    error.__dict__.update(fields)
    return error


class _FileError(JaxmocError, ValueError):
    """An error at a place in a file: ``path``, ``where`` (a line or byte offset, or None), ``reason``."""

    unnamed = "<input>"

    def __init__(self, path: str | os.PathLike | None, where: int | None, message: str, *, cli: str | None = None):
        self.path = None if path is None else os.fspath(path)
        self.reason = message
        place = self.path or self.unnamed
        if where is not None:
            place += self.place(where)
        super().__init__(f"{place}: {message}", cli=None if cli is None else f"{place}: {cli}")


class MotionFormatError(_FileError):
    """A BVH, ASF or AMC file that cannot be read. ``line`` is 1-based."""

    def __init__(self, path, line: int | None, message: str, *, cli: str | None = None):
        self.line = line
        super().__init__(path, line, message, cli=cli)

    @staticmethod
    def place(line: int) -> str:
        return f":{line}"


class MotionFormatWarning(UserWarning):
    """A motion file read leniently (``strict=False``, the default): what was not as the format
    says, and what was done about it. ``str()`` names the file and line as errors do."""

    def __init__(self, path, line: int | None, message: str):
        self.path = None if path is None else os.fspath(path)
        self.line, self.reason = line, message
        place = (self.path or _FileError.unnamed) + ("" if line is None else f":{line}")
        super().__init__(f"{place}: {message}")


#: Where :func:`warn_format` also files ``(path, line, message)``, when set (in this thread or
#: task's context alone): a Dask worker's task sends them back with its result (jaxmoc.packing).
#: Python's ``warnings.catch_warnings`` would swap the whole process's filters, which the other
#: threads of a worker share.
FORMAT_WARNINGS: contextvars.ContextVar[list | None] = contextvars.ContextVar("jaxmoc_format_warnings", default=None)


def warn_format(path, line: int | None, message: str, strict: bool = False, *, refusal: str | None = None) -> None:
    """Warn that ``path`` (at ``line``) was read leniently, doing ``message``; under ``strict``
    raise :class:`MotionFormatError` with ``refusal`` instead (what is wrong, without what was done)."""
    import warnings

    if strict:
        refusal = refusal or message
        raise MotionFormatError(path, line, f"{refusal} (strict=True; without it the file is read, with a warning)",
                                cli=f"{refusal} (--strict; without it the file is read, with a warning)")
    collected = FORMAT_WARNINGS.get()
    if collected is not None:
        collected.append((None if path is None else os.fspath(path), line, message))
    warnings.warn(MotionFormatWarning(path, line, message), stacklevel=3)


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


class InvalidSettingsError(JaxmocError, ValueError):
    """Codec settings that cannot make a file (a step that is not positive, a negative level count)."""
