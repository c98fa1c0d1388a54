"""BVH reader and writer.

Reads any channel order, position channels on any joint, End Sites, tabs, CRLF and odd spacing.
Writing keeps the hierarchy, names, channel layout and order of the skeleton it is given, so a file
read and written again has the same channels; angles come back from quaternions, each chosen as the
Euler solution nearest the previous frame's, so they stay continuous as in the source.
"""

from __future__ import annotations

import io
import os
import re

import numpy as np

from .. import quaternions as quat
from ..errors import UNSHOWN_BEYOND_C0, MotionFormatError, warn_format
from ..skeleton import (POSITION_CHANNELS, ROTATION_CHANNELS, Motion, Skeleton, cm_per_unit_of, frame_time_problem,
                        unit_guess)

__all__ = [
    "read_bvh", "write_bvh", "parse_bvh", "format_bvh", "parse_hierarchy", "format_hierarchy", "channel_values",
    "motion_from_channels", "project_to_channels", "project_joint", "rotation_axes", "keeps_rotation", "format_number",
]

KNOWN_CHANNELS = POSITION_CHANNELS + ROTATION_CHANNELS


def motion_from_channels(skeleton: Skeleton, frame_time: float, values: np.ndarray, offsets_as_rest=True) -> Motion:
    """Build a :class:`Motion` from a ``(T, C)`` array of BVH channel values (degrees, file units)."""
    t = values.shape[0]
    j = skeleton.num_joints
    rotations = np.empty((t, j, 4))
    translations = np.broadcast_to(skeleton.offsets, (t, j, 3)).copy()
    col = 0
    animated_non_root = False
    for joint, chans in enumerate(skeleton.channels):
        block = values[:, col : col + len(chans)]
        col += len(chans)
        q = np.tile([1.0, 0.0, 0.0, 0.0], (t, 1))
        for c, name in enumerate(chans):
            if name in POSITION_CHANNELS:
                translations[:, joint, "XYZ".index(name[0])] = block[:, c]
                animated_non_root |= joint != 0
            else:
                q = quat.multiply(q, quat.axis_rotation("XYZ".index(name[0]), np.deg2rad(block[:, c])))
        rotations[:, joint] = q
    return Motion(
        skeleton,
        frame_time,
        translations[:, 0],
        quat.make_continuous(rotations, axis=0),
        translations if animated_non_root else None,
    )


def channel_values(motion: Motion) -> np.ndarray:
    """``(T, C)`` BVH channel values of a motion in its skeleton's channel layout (degrees)."""
    skel = motion.skeleton
    t = motion.num_frames
    translations = motion.local_translations()
    cols = []
    for joint, chans in enumerate(skel.channels):
        if not chans:
            continue
        axes = "".join(c[0] for c in chans if c in ROTATION_CHANNELS)
        euler = np.rad2deg(quat.euler_track(motion.rotations[:, joint], axes)) if axes else None
        for name in chans:
            if name in POSITION_CHANNELS:
                cols.append(translations[:, joint, "XYZ".index(name[0])])
            else:
                cols.append(euler[:, axes.index(name[0])])
    return np.stack(cols, axis=1) if cols else np.zeros((t, 0))


_NUMBER = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$", re.ASCII)

#: Largest magnitude accepted for any number of a motion file (offsets, positions, lengths in file
#: units; angles in degrees or radians): far beyond any capture, far below what overflows later.
VALUE_LIMIT = 1e6
#: Most joints (and, separately, End Sites) a skeleton may have.
MAX_JOINTS = 100_000
#: Most joint-frames (frames x joints) a motion may hold: about 2.8 GB of float64 arrays.
MAX_JOINT_FRAMES = 50_000_000
#: Indentation of the written hierarchy stops growing at this depth, so that the text of a very
#: deep chain stays linear in its length (no real skeleton comes near it).
MAX_INDENT = 64


#: The largest file a reader reads into memory (a BVH of about a million frames of 31 joints):
#: beyond it, a file is refused from its size before a byte is read.
MAX_FILE_BYTES = 1 << 30


def check_file_size(path, size: int) -> None:
    """Refuse a file of ``size`` bytes over :data:`MAX_FILE_BYTES`, naming it."""
    if size > MAX_FILE_BYTES:
        raise MotionFormatError(path, None, f"{size:,} bytes is more than jaxmoc reads ({MAX_FILE_BYTES:,}); "
                                "split the file")


def read_text(path: str | os.PathLike, strict: bool = False) -> str:
    """The text of a motion file (UTF-8, a leading byte order mark dropped); read failures raise
    :class:`MotionFormatError` naming the file. A file over :data:`MAX_FILE_BYTES`
    is refused from its size before it is read.

    Text that is not UTF-8 (a Latin-1 comment or joint name, as older Windows tools write) is read
    as Windows-1252 (or, where that fails, Latin-1) with a :class:`~jaxmoc.errors.MotionFormatWarning` naming the first such byte; under
    ``strict`` it is refused. A binary file still fails: its control bytes are refused by line
    (:func:`text_lines`)."""
    try:
        with open(path, "rb") as f:
            check_file_size(path, os.fstat(f.fileno()).st_size)
            data = f.read()
        try:
            text = data.decode("utf-8", errors="strict")
        except UnicodeDecodeError as e:
            line = data.count(b"\n", 0, e.start) + 1
            body = data[3:] if data.startswith(b"\xef\xbb\xbf") else data
            try:  # Windows' own code page first: its 0x80-0x9f are letters and quotes, Latin-1's controls
                text, code = body.decode("cp1252"), "Windows-1252"
            except UnicodeDecodeError:
                text, code = body.decode("latin-1"), "Latin-1"
            warn_format(path, line, f"byte {e.start} (0x{data[e.start]:02x}) is not UTF-8: the file is read as {code}",
                        strict, refusal=f"not a text file (byte {e.start} is not UTF-8)")
    except MotionFormatError:
        raise
    except IsADirectoryError:
        raise MotionFormatError(path, None, "is a directory, not a file") from None
    except FileNotFoundError:
        raise MotionFormatError(path, None, "no such file") from None
    except OSError as e:
        raise MotionFormatError(path, None, f"cannot read: {e.strerror or e}") from None
    except MemoryError:
        raise MotionFormatError(path, None, "file too large to read") from None
    except ValueError:  # a NUL byte in the path
        raise MotionFormatError(os.fspath(path).replace("\0", "\\x00"), None, "not a usable path") from None
    return strip_bom(text)


def strip_bom(text: str) -> str:
    """``text`` without a leading UTF-8 byte order mark."""
    return text[1:] if text.startswith("\ufeff") else text


#: Characters no motion file holds: C0 and C1 controls but tab and line ends (Python would split
#: a line or a name at a form feed), line and paragraph separators, and bidirectional overrides.
_CONTROL = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f" + UNSHOWN_BEYOND_C0 + "]")


def text_lines(text: str, path) -> list[str]:
    """The lines of a motion file's text (a byte order mark dropped); a control character
    anywhere is an error naming its line."""
    text = strip_bom(text).rstrip("\x1a")  # a DOS end-of-file mark at the very end
    if (found := _CONTROL.search(text)) is not None:
        before = text[: found.start()]
        line = len(before.splitlines()) + (1 if not before or before[-1] in "\r\n" else 0)
        raise MotionFormatError(path, line, f"control character U+{ord(found.group()):04X} in the text: "
                                "a binary or damaged file, not motion capture")
    return text.splitlines()


def check_value(value: float, path, line: int, what: str) -> float:
    """``value`` if finite and within :data:`VALUE_LIMIT`, else a :class:`MotionFormatError`."""
    if not np.isfinite(value):
        raise MotionFormatError(path, line, f"{what}: {value!r} is not a finite number")
    if abs(value) > VALUE_LIMIT:
        raise MotionFormatError(path, line, f"{what}: {value:g} is out of range (more than {VALUE_LIMIT:g} in magnitude)")
    return value


def _float(token: str, path, line: int, what: str) -> float:
    if not _NUMBER.match(token):
        try:
            value = float(token)
        except ValueError:
            value = None
        if value is None or np.isfinite(value):
            raise MotionFormatError(path, line, f"{what}: {token!r} is not a number")
        raise MotionFormatError(path, line, f"{what}: {token!r} is not a finite number")
    value = float(token)
    if not np.isfinite(value):  # 1e400
        raise MotionFormatError(path, line, f"{what}: {token!r} is not a finite number")
    return check_value(value, path, line, what)


class _Lines:
    """Non-empty lines of a text as (1-based line number, tokens)."""

    def __init__(self, text: str, path):
        self.lines = text_lines(text, path)
        self.pos = 0

    def next(self):
        lines = self.lines
        while self.pos < len(lines):
            tokens = lines[self.pos].split()
            self.pos += 1
            if tokens:
                return self.pos, tokens
        return None, None

    @property
    def last(self) -> int:
        return len(self.lines)


def _parse_hierarchy(src: _Lines, path) -> Skeleton:
    """Read ``HIERARCHY`` up to the root's closing brace; a Skeleton with ``cm_per_unit`` 1."""
    if not any(l.strip() for l in src.lines):
        raise MotionFormatError(path, None, "empty file: expected a BVH 'HIERARCHY' section")
    lineno, tokens = src.next()
    if tokens[0].upper() != "HIERARCHY":
        raise MotionFormatError(path, lineno, f"expected 'HIERARCHY', found {tokens[0]!r}: is this a BVH file?")

    names, parents, offsets, channels = [], [], [], []
    name_lines: dict[str, int] = {}
    end_sites, end_parents = [], []
    stack: list[int | str] = []  # joint index, or "end" for an End Site block
    pending: tuple[str, int] | None = None  # ("joint" | "end", parent)
    lineno, tokens = src.next()
    while tokens is not None:
        key = tokens[0].upper()
        if key in ("ROOT", "JOINT"):
            if len(tokens) < 2:
                raise MotionFormatError(path, lineno, f"{tokens[0]} without a name")
            if key == "ROOT" and names:
                raise MotionFormatError(path, lineno, "a second ROOT: only one skeleton per file is supported")
            if key == "JOINT" and not stack:
                raise MotionFormatError(path, lineno, "JOINT outside of a ROOT block")
            if pending is not None:
                raise MotionFormatError(path, lineno, f"expected '{{' before {tokens[0]}")
            parent = -1 if key == "ROOT" else stack[-1]
            if parent == "end":
                raise MotionFormatError(path, lineno, "a JOINT inside an End Site block")
            if len(names) >= MAX_JOINTS:
                raise MotionFormatError(path, lineno, f"more than {MAX_JOINTS} joints")
            name = " ".join(tokens[1:])
            if name in name_lines:
                raise MotionFormatError(path, lineno, f"duplicate joint name {name!r} (first at line {name_lines[name]})")
            name_lines[name] = lineno
            names.append(name)
            parents.append(parent)
            offsets.append(None)
            channels.append(())
            pending = ("joint", len(names) - 1)
        elif key == "END":
            if not stack or stack[-1] == "end":
                raise MotionFormatError(path, lineno, "End Site outside of a joint")
            if pending is not None:
                raise MotionFormatError(path, lineno, "expected '{' before End Site")
            if len(end_sites) >= MAX_JOINTS:
                raise MotionFormatError(path, lineno, f"more than {MAX_JOINTS} End Sites")
            end_parents.append(stack[-1])
            end_sites.append(None)
            pending = ("end", len(end_sites) - 1)
        elif key == "{":
            if pending is None:
                raise MotionFormatError(path, lineno, "'{' without a ROOT, JOINT or End Site before it")
            stack.append(pending[1] if pending[0] == "joint" else "end")
            pending = None
        elif pending is not None:
            raise MotionFormatError(path, lineno, f"expected '{{', found {tokens[0]!r}")
        elif key == "}":
            if not stack:
                raise MotionFormatError(path, lineno, "unbalanced '}'")
            top = stack.pop()
            if top == "end":
                if end_sites[-1] is None:
                    raise MotionFormatError(path, lineno, "End Site without OFFSET")
            elif offsets[top] is None:
                raise MotionFormatError(path, lineno, f"joint {names[top]!r} has no OFFSET")
            if not stack:
                break
        elif key == "OFFSET":
            if not stack:
                raise MotionFormatError(path, lineno, "OFFSET outside of a joint")
            if len(tokens) != 4:
                raise MotionFormatError(path, lineno, f"OFFSET needs 3 numbers, found {len(tokens) - 1}")
            value = [_float(t, path, lineno, "OFFSET") for t in tokens[1:]]
            if stack[-1] == "end":
                end_sites[-1] = value
            else:
                offsets[stack[-1]] = value
        elif key == "CHANNELS":
            if not stack or stack[-1] == "end":
                raise MotionFormatError(path, lineno, "CHANNELS outside of a joint")
            try:
                count = int(tokens[1])
            except (IndexError, ValueError):
                raise MotionFormatError(path, lineno, "CHANNELS needs a count") from None
            if not 0 <= count <= len(KNOWN_CHANNELS):
                raise MotionFormatError(path, lineno, f"CHANNELS {count}: a joint has 0 to {len(KNOWN_CHANNELS)} channels")
            names_here = tuple(tokens[2:])
            if len(names_here) != count:
                raise MotionFormatError(path, lineno, f"CHANNELS says {count} but lists {len(names_here)}")
            for c in names_here:
                if c not in KNOWN_CHANNELS:
                    raise MotionFormatError(
                        path, lineno, f"unknown channel {c!r}; expected one of {', '.join(KNOWN_CHANNELS)}"
                    )
            if len(set(names_here)) != len(names_here):
                raise MotionFormatError(path, lineno, "a channel is listed twice")
            channels[stack[-1]] = names_here
        elif key == "MOTION":
            raise MotionFormatError(path, lineno, "MOTION before the hierarchy was closed (missing '}')")
        else:
            raise MotionFormatError(path, lineno, f"unexpected {tokens[0]!r} in the hierarchy")
        lineno, tokens = src.next()
    if stack or not names:
        raise MotionFormatError(path, src.last, "file ends inside the hierarchy (truncated?)")
    return Skeleton(
        names=tuple(names),
        parents=np.array(parents),
        offsets=np.array(offsets),
        channels=tuple(channels),
        end_sites=np.array(end_sites, dtype=np.float64).reshape(-1, 3),
        end_site_parents=np.array(end_parents, dtype=np.int64),
        cm_per_unit=1.0,
        source_format="bvh",
    )


def with_unit(skeleton: Skeleton, cm_per_unit, path=None) -> Skeleton:
    """``skeleton`` with its unit: ``cm_per_unit`` (a number or a name in
    :data:`jaxmoc.skeleton.UNITS`), or None to guess it from the height; where the height fits no
    unit for a human, CMU's is assumed with a :class:`~jaxmoc.errors.MotionFormatWarning` naming
    ``path``: a bound in centimetres is only as true as the unit."""
    cm = cm_per_unit_of(cm_per_unit)
    if cm is None:
        cm, name = unit_guess(skeleton.height())
        if name is None:
            warn_format(path, None, f"the skeleton's height, {skeleton.height():.4g} file units, fits no unit for a "
                        f"human's 1.2-2.5 m: CMU's {cm:.4g} cm per unit is assumed; give the unit "
                        "(--unit cm|mm|m|inch|cmu or --cm-per-unit X; cm_per_unit= in Python)")
    return skeleton.replace(cm_per_unit=float(cm))


def parse_hierarchy(text: str, path: str | os.PathLike | None = None, cm_per_unit: float | None = None) -> Skeleton:
    """Parse a BVH ``HIERARCHY`` block alone (no ``MOTION`` section), as :func:`format_hierarchy` writes it.

    ``path`` only names the file in error messages; ``cm_per_unit`` overrides the unit detected
    from the skeleton's height. Anything after the root's closing brace is an error.
    """
    src = _Lines(text, path)
    skeleton = _parse_hierarchy(src, path)
    lineno, tokens = src.next()
    if tokens is not None:
        raise MotionFormatError(path, lineno, f"unexpected {tokens[0]!r} after the hierarchy (a hierarchy alone expected)")
    return with_unit(skeleton, cm_per_unit, path)


def parse_bvh(text: str, path: str | os.PathLike | None = None, cm_per_unit: float | None = None,
              strict: bool = False) -> Motion:
    """Parse the text of a BVH file. ``path`` only names the file in error messages.

    A ``Frames:`` count that disagrees with the complete frame lines present, and lines after the
    last frame that are not frames, are what real exporters write: the frames present are read,
    with a :class:`~jaxmoc.errors.MotionFormatWarning` each. ``strict`` refuses such files."""
    src = _Lines(text, path)
    skeleton = _parse_hierarchy(src, path)
    lines = src.lines

    lineno, tokens = src.next()
    if tokens is not None and tokens[0].upper() == "ROOT":
        raise MotionFormatError(path, lineno, "a second ROOT: a BVH file holds one hierarchy, and this one has "
                                f"ended (its root {skeleton.names[0]!r} closed before this line)")
    if tokens is None or tokens[0].upper() != "MOTION":
        raise MotionFormatError(path, lineno or src.last, "expected 'MOTION' after the hierarchy")
    lineno, tokens = src.next()
    if tokens is None or tokens[0].rstrip(":").upper() != "FRAMES" or len(tokens) != 2:
        raise MotionFormatError(path, lineno or src.last, "expected 'Frames: N'")
    frames_line = lineno
    try:
        num_frames = int(tokens[1])
    except ValueError:
        raise MotionFormatError(path, lineno, f"Frames: {tokens[1]!r} is not an integer") from None
    if num_frames <= 0:
        raise MotionFormatError(path, lineno, f"Frames: {num_frames}; a motion needs at least one frame")
    lineno, tokens = src.next()
    if tokens is None or " ".join(tokens[:2]).rstrip(":").upper() != "FRAME TIME" or len(tokens) != 3:
        raise MotionFormatError(path, lineno or src.last, "expected 'Frame Time: SECONDS'")
    frame_time = _float(tokens[2], path, lineno, "Frame Time")
    if (why := frame_time_problem(frame_time)) is not None:
        raise MotionFormatError(path, lineno, f"Frame Time: {why}")

    # Count the frame lines before allocating anything for them.
    num_channels = skeleton.num_channels
    frame_rows = [i for i in range(src.pos, len(lines)) if lines[i].strip()]
    if not strict:
        frame_rows = _without_trailing_lines(frame_rows, lines, num_channels, path)
    found = len(frame_rows)
    if found != num_frames and (strict or not found):
        if found < num_frames:
            raise MotionFormatError(
                path, src.last, f"MOTION block truncated: 'Frames: {num_frames}' (line {frames_line}) declared "
                f"{num_frames} frames but the file has {found} frame lines",
            )
        raise MotionFormatError(
            path, frame_rows[num_frames] + 1, f"more frame lines than Frames: {num_frames} says: declared "
            f"{num_frames} frames but the file has {found} frame lines",
        )
    if found != num_frames:  # what exporters write (a count left from another take, frames appended): read what is there
        warn_format(path, frames_line, f"'Frames: {num_frames}' but the file has {found} complete frame lines: "
                    f"read those {found} (--strict refuses such a file)")
        num_frames = found
    if num_frames * skeleton.num_joints > MAX_JOINT_FRAMES:
        raise MotionFormatError(path, frames_line, f"{num_frames} frames of {skeleton.num_joints} joints is more "
                                f"than the {MAX_JOINT_FRAMES} joint-frames a motion may hold")

    values = np.empty((num_frames, num_channels))
    for frame, row in enumerate(frame_rows):
        lineno = row + 1
        line = lines[row]
        tokens = line.split()
        if len(tokens) != num_channels:
            raise MotionFormatError(
                path, lineno, f"frame {frame} has {len(tokens)} values; the hierarchy has {num_channels} channels"
            )
        # NumPy also takes '1_0', non-ASCII digits and 'inf'; the first two are no BVH numbers
        bad = None
        if not line.isascii() or "_" in line:
            bad = next((t for t in tokens if not _NUMBER.match(t)), None)
        if bad is None:
            try:
                values[frame] = np.array(tokens, dtype=np.float64)
            except ValueError:
                bad = next((t for t in tokens if not _NUMBER.match(t)), tokens[0])
        if bad is not None:
            raise MotionFormatError(path, lineno, f"frame {frame}: {bad!r} is not a number")
    ok = np.abs(values) <= VALUE_LIMIT  # False for NaN too
    if not ok.all():
        bad_frame, bad_col = (int(i) for i in np.argwhere(~ok)[0])
        v = values[bad_frame, bad_col]
        joint, chan = _channel_name(skeleton, bad_col)
        what = "a NaN or infinite value" if not np.isfinite(v) else f"{v:g}, out of range (more than {VALUE_LIMIT:g} in magnitude)"
        raise MotionFormatError(path, frame_rows[bad_frame] + 1, f"frame {bad_frame} holds {what} ({joint} {chan})")
    return motion_from_channels(with_unit(skeleton, cm_per_unit, path), frame_time, values)


def _without_trailing_lines(rows: list[int], lines: list[str], num_channels: int, path) -> list[int]:
    """``rows`` (indices of the non-empty lines after ``Frame Time``) less the lines after the last
    complete frame line (one with ``num_channels`` values), with a warning: a truncated last
    frame, or an exporter's trailing notes. A short line followed by complete frames is damage,
    not a trailer: it is kept, for the frame loop to refuse it by its line."""
    # the trailer: the lines after the last complete one (only they are split here; a short line
    # before that is refused by the frame loop, naming its line)
    complete = len(rows)
    while complete and len(lines[rows[complete - 1]].split()) != num_channels:
        complete -= 1
    rest = rows[complete:]
    # no complete frame at all (the hierarchy does not match the frames): the frame loop says so
    if not complete or not rest:
        return rows
    first = lines[rest[0]].split()
    warn_format(path, rest[0] + 1, f"{len(rest)} line{'s' if len(rest) > 1 else ''} after the last complete frame "
                f"{'are' if len(rest) > 1 else 'is'} not a frame (this one has {len(first)} values, the hierarchy "
                f"{num_channels} channels): ignored (--strict refuses such a file)")
    return rows[:complete]


def _channel_name(skeleton: Skeleton, column: int) -> tuple[str, str]:
    for name, chans in zip(skeleton.names, skeleton.channels):
        if column < len(chans):
            return name, chans[column]
        column -= len(chans)
    raise IndexError(column)


def read_bvh(path: str | os.PathLike, cm_per_unit: float | None = None, strict: bool = False) -> Motion:
    """Read a BVH file. ``cm_per_unit`` overrides the unit detected from the skeleton's height;
    ``strict`` refuses what :func:`parse_bvh` and :func:`read_text` would read with a warning."""
    return parse_bvh(read_text(path, strict), path, cm_per_unit, strict)


def format_number(x: float) -> str:
    """A value as BVH files here write it: 6 decimals, trailing zeros and point dropped, ``-0`` as ``0``."""
    s = f"{x:.6f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def format_hierarchy(skeleton: Skeleton) -> str:
    """The ``HIERARCHY`` block of a skeleton exactly as :func:`format_bvh` writes it (up to ``MOTION``).

    Joints are written depth first in index order, tab-indented (the indentation stops growing at
    depth :data:`MAX_INDENT`); :func:`parse_hierarchy` reads it back.
    """
    skel = skeleton
    out = io.StringIO()
    out.write("HIERARCHY\n")
    children: list[list[int]] = [[] for _ in range(skel.num_joints)]
    for i, p in enumerate(skel.parents[1:].tolist(), start=1):
        children[p].append(i)
    ends: list[list[int]] = [[] for _ in range(skel.num_joints)]
    for s, p in enumerate(skel.end_site_parents.tolist()):
        ends[p].append(s)

    # An explicit stack (a deep chain must not hit Python's recursion limit): a joint opens, its
    # children follow in order, then its brace closes.
    stack: list[tuple[int, int]] = [(0, 0)]  # (joint, depth); joint -1 - d closes at depth d
    while stack:
        j, depth = stack.pop()
        pad = "\t" * min(depth, MAX_INDENT)
        if j < 0:
            out.write(f"{pad}}}\n")
            continue
        out.write(f"{pad}{'ROOT' if j == 0 else 'JOINT'} {skel.names[j]}\n{pad}{{\n")
        out.write(f"{pad}\tOFFSET {' '.join(format_number(v) for v in skel.offsets[j])}\n")
        if skel.channels[j]:
            out.write(f"{pad}\tCHANNELS {len(skel.channels[j])} {' '.join(skel.channels[j])}\n")
        for s in ends[j]:
            out.write(f"{pad}\tEnd Site\n{pad}\t{{\n{pad}\t\tOFFSET {' '.join(format_number(v) for v in skel.end_sites[s])}\n{pad}\t}}\n")
        stack.append((-1, depth))
        stack.extend((c, depth + 1) for c in reversed(children[j]))
    return out.getvalue()


def format_bvh(motion: Motion) -> str:
    """The BVH text of a motion, in its skeleton's own hierarchy and channel layout."""
    out = io.StringIO()
    out.write(format_hierarchy(motion.skeleton))
    out.write(f"MOTION\nFrames: {motion.num_frames}\nFrame Time: {motion.frame_time:.8g}\n")
    values = channel_values(motion)
    for row in values:
        out.write(" ".join(format_number(v) for v in row))
        out.write("\n")
    return out.getvalue()


def write_bvh(motion: Motion, path: str | os.PathLike) -> None:
    """Write a motion as BVH (not atomic; :func:`jaxmoc.save` is)."""
    if motion.skeleton.source_format != "bvh":
        motion = as_bvh_layout(motion)
    with open(path, "w", newline="\n") as f:
        f.write(format_bvh(motion))


def as_bvh_layout(motion: Motion) -> Motion:
    """A motion from ASF/AMC with BVH channels: root XYZ positions + ZYX rotations, ZYX elsewhere."""
    skel = motion.skeleton
    chans = tuple(
        (POSITION_CHANNELS if j == 0 else ()) + ("Zrotation", "Yrotation", "Xrotation") for j in range(skel.num_joints)
    )
    return motion.replace(skeleton=skel.replace(channels=chans, source_format="bvh", asf=None))


def project_to_channels(motion: Motion) -> Motion:
    """The motion with each joint's rotation reduced to its rotation channels (what a BVH file holds).

    Only joints with fewer than three rotation channels change; see :func:`asfamc.project_to_dofs`.
    """
    skel = motion.skeleton
    partial = [j for j in range(skel.num_joints) if not keeps_rotation(skel, j)]
    if not partial:
        return motion
    rotations = motion.rotations.copy()
    for j in partial:
        rotations[:, j] = project_joint(skel, j, rotations[:, j])
    return motion.replace(rotations=quat.make_continuous(rotations, axis=0))


def rotation_axes(skeleton: Skeleton, j: int) -> str:
    """Joint ``j``'s rotation channels as axes in file order (``"ZXY"``; ``""`` for none)."""
    return "".join(c[0] for c in skeleton.channels[j] if c in ROTATION_CHANNELS)


def keeps_rotation(skeleton: Skeleton, j: int) -> bool:
    """Whether joint ``j`` holds all three rotation angles, so :func:`project_joint` leaves it as it is."""
    return len(rotation_axes(skeleton, j)) == 3


def project_joint(skeleton: Skeleton, j: int, q: np.ndarray) -> np.ndarray:
    """One joint's rotation track ``(T, 4)`` reduced to its rotation channels (unchanged with three)."""
    axes = rotation_axes(skeleton, j)
    if len(axes) == 3:  # keeps_rotation
        return q
    out = np.tile([1.0, 0.0, 0.0, 0.0], (q.shape[0], 1))
    if axes:
        angles = quat.euler_track(q, axes)
        for i, a in enumerate(axes):
            out = quat.multiply(out, quat.axis_rotation("XYZ".index(a), angles[:, i]))
    return out
