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

from . import quaternions as quat
from .errors import MotionFormatError
from .skeleton import POSITION_CHANNELS, ROTATION_CHANNELS, Motion, Skeleton, detect_cm_per_unit

__all__ = ["read_bvh", "write_bvh", "parse_bvh", "format_bvh", "channel_values", "motion_from_channels"]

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
                q = quat.multiply(q, quat._axis_quaternion("XYZ".index(name[0]), np.deg2rad(block[:, c])))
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


_NUMBER = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


def _float(token: str, path, line: int, what: str) -> float:
    try:
        value = float(token)
    except ValueError:
        raise MotionFormatError(path, line, f"{what}: {token!r} is not a number") from None
    if not np.isfinite(value):
        raise MotionFormatError(path, line, f"{what}: {token!r} is not a finite number")
    return value


def parse_bvh(text: str, path: str | os.PathLike | None = None, cm_per_unit: float | None = None) -> Motion:
    """Parse the text of a BVH file. ``path`` only names the file in error messages."""
    lines = text.splitlines()
    if not any(l.strip() for l in lines):
        raise MotionFormatError(path, None, "empty file: expected a BVH 'HIERARCHY' section")
    pos = 0

    def next_line():
        nonlocal pos
        while pos < len(lines):
            tokens = lines[pos].split()
            pos += 1
            if tokens:
                return pos, tokens
        return None, None

    lineno, tokens = next_line()
    if tokens[0].upper() != "HIERARCHY":
        raise MotionFormatError(path, lineno, f"expected 'HIERARCHY', found {tokens[0]!r}: is this a BVH file?")

    names, parents, offsets, channels = [], [], [], []
    end_sites, end_parents = [], []
    stack: list[int | str] = []  # joint index, or "end" for an End Site block
    pending: tuple[str, int] | None = None  # ("joint" | "end", parent)
    lineno, tokens = next_line()
    while tokens is not None:
        key = tokens[0].upper()
        if key in ("ROOT", "JOINT"):
            if len(tokens) < 2:
                raise MotionFormatError(path, lineno, f"{tokens[0]} without a name")
            if key == "ROOT" and names:
                raise MotionFormatError(path, lineno, "a second ROOT: only one skeleton per file is supported")
            if key == "JOINT" and not stack:
                raise MotionFormatError(path, lineno, "JOINT outside of a ROOT block")
            parent = -1 if key == "ROOT" else stack[-1]
            if parent == "end":
                raise MotionFormatError(path, lineno, "a JOINT inside an End Site block")
            names.append(" ".join(tokens[1:]))
            parents.append(parent)
            offsets.append(None)
            channels.append(())
            pending = ("joint", len(names) - 1)
        elif key == "END":
            if not stack or stack[-1] == "end":
                raise MotionFormatError(path, lineno, "End Site outside of a joint")
            end_parents.append(stack[-1])
            end_sites.append(None)
            pending = ("end", len(end_sites) - 1)
        elif key == "{":
            if pending is None:
                raise MotionFormatError(path, lineno, "'{' without a ROOT, JOINT or End Site before it")
            stack.append(pending[1] if pending[0] == "joint" else "end")
            pending = None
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
        lineno, tokens = next_line()
    if stack or not names:
        raise MotionFormatError(path, len(lines), "file ends inside the hierarchy (truncated?)")

    lineno, tokens = next_line()
    if tokens is None or tokens[0].upper() != "MOTION":
        raise MotionFormatError(path, lineno or len(lines), "expected 'MOTION' after the hierarchy")
    lineno, tokens = next_line()
    if tokens is None or tokens[0].rstrip(":").upper() != "FRAMES" or len(tokens) != 2:
        raise MotionFormatError(path, lineno or len(lines), "expected 'Frames: N'")
    try:
        num_frames = int(tokens[1])
    except ValueError:
        raise MotionFormatError(path, lineno, f"Frames: {tokens[1]!r} is not an integer") from None
    if num_frames <= 0:
        raise MotionFormatError(path, lineno, f"Frames: {num_frames}; a motion needs at least one frame")
    lineno, tokens = next_line()
    if tokens is None or " ".join(tokens[:2]).rstrip(":").upper() != "FRAME TIME" or len(tokens) != 3:
        raise MotionFormatError(path, lineno or len(lines), "expected 'Frame Time: SECONDS'")
    frame_time = _float(tokens[2], path, lineno, "Frame Time")
    if frame_time <= 0:
        raise MotionFormatError(path, lineno, f"Frame Time must be positive, got {frame_time}")

    num_channels = sum(len(c) for c in channels)
    values = np.empty((num_frames, num_channels))
    frame_lines = np.empty(num_frames, np.int64)
    for frame in range(num_frames):
        lineno, tokens = next_line()
        frame_lines[frame] = lineno or 0
        if tokens is None:
            raise MotionFormatError(
                path, len(lines), f"MOTION block truncated: Frames says {num_frames}, found {frame}"
            )
        if len(tokens) != num_channels:
            raise MotionFormatError(
                path, lineno, f"frame {frame} has {len(tokens)} values; the hierarchy has {num_channels} channels"
            )
        try:
            values[frame] = np.array(tokens, dtype=np.float64)
        except ValueError:
            bad = next(t for t in tokens if not _NUMBER.match(t))
            raise MotionFormatError(path, lineno, f"frame {frame}: {bad!r} is not a number") from None
    if not np.isfinite(values).all():
        bad_frame = int(np.nonzero(~np.isfinite(values).all(axis=1))[0][0])
        raise MotionFormatError(path, int(frame_lines[bad_frame]), f"frame {bad_frame} holds a NaN or infinite value")
    lineno, tokens = next_line()
    if tokens is not None:
        raise MotionFormatError(path, lineno, f"more frame lines than Frames: {num_frames} says")

    skeleton = Skeleton(
        names=tuple(names),
        parents=np.array(parents),
        offsets=np.array(offsets),
        channels=tuple(channels),
        end_sites=np.array(end_sites, dtype=np.float64).reshape(-1, 3),
        end_site_parents=np.array(end_parents, dtype=np.int64),
        cm_per_unit=1.0,
        source_format="bvh",
    )
    cm = cm_per_unit if cm_per_unit is not None else detect_cm_per_unit(skeleton.height())
    skeleton = skeleton.replace(cm_per_unit=float(cm))
    return motion_from_channels(skeleton, frame_time, values)


def read_bvh(path: str | os.PathLike, cm_per_unit: float | None = None) -> Motion:
    """Read a BVH file. ``cm_per_unit`` overrides the unit detected from the skeleton's height."""
    try:
        with open(path, "r", encoding="utf-8", errors="strict") as f:
            text = f.read()
    except UnicodeDecodeError as e:
        raise MotionFormatError(path, None, f"not a text file (byte {e.start} is not UTF-8)") from None
    return parse_bvh(text, path, cm_per_unit)


def _fmt(x: float) -> str:
    s = f"{x:.6f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def format_bvh(motion: Motion) -> str:
    """The BVH text of a motion, in its skeleton's own hierarchy and channel layout."""
    skel = motion.skeleton
    out = io.StringIO()
    out.write("HIERARCHY\n")
    children: dict[int, list[int]] = {i: [] for i in range(skel.num_joints)}
    for i, p in enumerate(skel.parents[1:], start=1):
        children[int(p)].append(i)
    ends: dict[int, list[int]] = {i: [] for i in range(skel.num_joints)}
    for s, p in enumerate(skel.end_site_parents):
        ends[int(p)].append(s)

    def write_joint(j: int, depth: int):
        pad = "\t" * depth
        out.write(f"{pad}{'ROOT' if j == 0 else 'JOINT'} {skel.names[j]}\n{pad}{{\n")
        out.write(f"{pad}\tOFFSET {' '.join(_fmt(v) for v in skel.offsets[j])}\n")
        if skel.channels[j]:
            out.write(f"{pad}\tCHANNELS {len(skel.channels[j])} {' '.join(skel.channels[j])}\n")
        for s in ends[j]:
            out.write(f"{pad}\tEnd Site\n{pad}\t{{\n{pad}\t\tOFFSET {' '.join(_fmt(v) for v in skel.end_sites[s])}\n{pad}\t}}\n")
        for c in children[j]:
            write_joint(c, depth + 1)
        out.write(f"{pad}}}\n")

    write_joint(0, 0)
    out.write(f"MOTION\nFrames: {motion.num_frames}\nFrame Time: {motion.frame_time:.8g}\n")
    values = channel_values(motion)
    for row in values:
        out.write(" ".join(_fmt(v) for v in row))
        out.write("\n")
    return out.getvalue()


def write_bvh(motion: Motion, path: str | os.PathLike) -> None:
    """Write a motion as BVH (not atomic; :func:`jaxmoc.save` is)."""
    if motion.skeleton.source_format != "bvh":
        motion = _as_bvh_layout(motion)
    with open(path, "w", newline="\n") as f:
        f.write(format_bvh(motion))


def _as_bvh_layout(motion: Motion) -> Motion:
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
    partial = [j for j, ch in enumerate(skel.channels) if sum(c in ROTATION_CHANNELS for c in ch) < 3]
    if not partial:
        return motion
    rotations = motion.rotations.copy()
    for j in partial:
        axes = "".join(c[0] for c in skel.channels[j] if c in ROTATION_CHANNELS)
        q = np.tile([1.0, 0.0, 0.0, 0.0], (motion.num_frames, 1))
        if axes:
            angles = quat.euler_track(rotations[:, j], axes)
            for i, a in enumerate(axes):
                q = quat.multiply(q, quat._axis_quaternion("XYZ".index(a), angles[:, i]))
        rotations[:, j] = q
    return motion.replace(rotations=quat.make_continuous(rotations, axis=0))
