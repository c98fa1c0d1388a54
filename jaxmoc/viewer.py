"""The viewer page (``jaxmoc view``, :func:`jaxmoc.plotting.view`): one self-contained HTML file
that plays a motion in 3D, with its original beside it or over it and the bones coloured by error.

The page needs nothing but a browser: its script and styles are inlined from ``data/viewer.js`` and
``data/viewer.html``, it draws with Canvas 2D (a skeleton is a few dozen lines a frame, so no WebGL
and no library), and the frames are embedded in it. It fetches nothing.

Embedded frame data (``format`` 1), in a ``<script type="application/json">`` block, every array
gzip-compressed (``mtime`` 0, so a page is a function of its input) and base64-encoded:

* ``positions`` of each motion: ``(P, 3, T)`` (each coordinate's track over time, which
  compresses best) in centimetres, Y up, as integers of ``step_cm`` about ``origin``, differenced
  along time ``order`` times (1 or 2; the first ``order`` frames as far as they go), int16
  little-endian. ``step_cm`` is 0.1 cm unless the clip spans more than 16 m from its centre.
* ``errors`` (with an original only): the largest error, where it is, and the colour scale. The
  page colours each point by its distance to the original's computed from the embedded positions
  (each coordinate within half a step, so the distance within ``sqrt(3) * step_cm`` of the float64
  figure: 1.7 mm at the usual step); the figures shown are jaxmoc's own, in float64.
* ``contacts``: the original's foot contacts (low and slow, :func:`jaxmoc.metrics.contact_frames`)
  as runs ``[foot, start, stop, x, z]``.

Everything embedded is validated first (finite positions, one skeleton, equal frame counts); text
from the files (names, titles) goes through JSON with ``<``, ``>`` and ``&`` escaped, and the
page shows it as text, never as markup.
"""

from __future__ import annotations

import base64
import dataclasses
import gzip
import html
import json
import math
import re
from importlib import resources
from pathlib import Path

import numpy as np

from . import metrics
from .errors import InvalidMotionError
from .skeleton import Motion, Skeleton

__all__ = ["ViewerPage", "page", "view", "VIEWER_FORMAT", "MAX_POINT_FRAMES"]

VIEWER_FORMAT = 1
#: Points x frames of one motion a page may hold: about 52,000 frames of a 38-point skeleton (7
#: minutes at 120 fps, some 3 MB of page a motion). A longer clip is shown a window at a time (``--frames``).
MAX_POINT_FRAMES = 2_000_000
#: Smallest position step embedded, cm.
POSITION_STEP_CM = 0.1
#: Integer range of the quantized positions, so that their time differences fit int16.
_HALF_RANGE = 16_000


class ViewerPage(str):
    """The page's HTML (a ``str``). In a notebook it shows inline (in an ``<iframe>``, so that its
    script and styles stay its own); :meth:`save` writes it."""

    def save(self, path, force: bool = False, inputs=()) -> Path:
        """Write the page atomically to ``path`` (refused if it exists, unless ``force``)."""
        from .io import atomic_write

        atomic_write(path, str(self), force, inputs=inputs)
        return Path(path)

    def _repr_html_(self) -> str:
        return (f'<iframe srcdoc="{html.escape(str(self), quote=True)}" style="width:100%;height:560px;border:0" '
                'sandbox="allow-scripts"></iframe>')


def _packed(array: np.ndarray) -> str:
    return base64.b64encode(gzip.compress(np.ascontiguousarray(array).tobytes(), 9, mtime=0)).decode("ascii")


def _json_for_script(value) -> str:
    """JSON that cannot end its ``<script>`` block or open markup, whatever text it carries."""
    text = json.dumps(value, separators=(",", ":"), ensure_ascii=False, allow_nan=False)
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def _y_up(positions: np.ndarray, up_axis: int) -> np.ndarray:
    """Positions in a right-handed Y-up frame (the page's): Z-up ``(x, y, z)`` becomes ``(x, z, -y)``."""
    if up_axis == 1:
        return positions
    if up_axis == 2:
        return np.stack([positions[..., 0], positions[..., 2], -positions[..., 1]], axis=-1)
    if up_axis == 0:
        return np.stack([-positions[..., 1], positions[..., 0], positions[..., 2]], axis=-1)
    raise InvalidMotionError(f"up_axis must be 0, 1 or 2, got {up_axis!r}")


def _step_for(extent_cm: float) -> float:
    """The position step: 0.1 cm, or coarser (3 significant digits) when the clip spans more than
    ``_HALF_RANGE`` steps from its centre."""
    step = max(POSITION_STEP_CM, extent_cm / _HALF_RANGE)
    if step > POSITION_STEP_CM:
        digits = 2 - int(np.floor(np.log10(step)))
        step = float(np.ceil(step * 10**digits) / 10**digits)
    return step


def _quantized(positions_cm: np.ndarray, origin: np.ndarray, step: float) -> tuple[np.ndarray, int]:
    """``(P, 3, T)`` int16 time differences of ``(T, P, 3)`` positions as integers of ``step`` about
    ``origin``, and their order: second differences (smaller, so they compress to about a fifth
    less) where they fit int16, first differences otherwise (a clip that jumps)."""
    q = np.rint((positions_cm - origin) / step).astype(np.int64).transpose(1, 2, 0)
    first = np.diff(q, axis=-1, prepend=np.zeros_like(q[..., :1]))  # |q| <= _HALF_RANGE: fits int16
    second = first.copy()
    second[..., 2:] = np.diff(first[..., 1:], axis=-1)
    limit = np.iinfo(np.int16).max
    if np.abs(second).max(initial=0) <= limit:
        return second.astype("<i2"), 2
    return first.astype("<i2"), 1


def _track(label: str, positions_cm: np.ndarray, origin: np.ndarray, step: float) -> dict:
    deltas, order = _quantized(positions_cm, origin, step)
    return {"label": label, "order": order, "positions": _packed(deltas)}


def _check_length(frames: int, points: int, label: str) -> None:
    if frames * points > MAX_POINT_FRAMES:
        text = (f"{label}: {frames} frames of {points} points is too long for one page "
                f"(at most {MAX_POINT_FRAMES} point-frames a motion); view a window of it with ")
        raise InvalidMotionError(text + "frames=(start, stop)", cli=text + "--frames START STOP")


def _checked_positions(motion: Motion, positions: np.ndarray, label: str, up_axis: int) -> np.ndarray:
    """``motion``'s float64 global ``positions`` (file units) in cm, Y up, refused if not finite."""
    p = positions * motion.skeleton.cm_per_unit
    if not np.all(np.isfinite(p)):
        frame = int(np.flatnonzero(~np.isfinite(p).all(axis=(1, 2)))[0])
        raise InvalidMotionError(f"{label}: frame {frame} has non-finite positions; nothing to draw")
    return _y_up(p, up_axis)


def _check_original(skeleton: Skeleton, frames: int, original_skeleton: Skeleton, original_frames: int,
                    label: str, original_label: str) -> None:
    """An original must have the skeleton (names, tree, channels) and frame count of what it is compared with."""
    if not original_skeleton.same_hierarchy(skeleton):
        raise InvalidMotionError(f"{original_label}: {_skeleton_difference(original_skeleton, skeleton, label)}; "
                                 "compare a motion with the one it was made from")
    if original_frames != frames:
        raise InvalidMotionError(f"{original_label}: {original_frames} frames, but {label} has {frames}; "
                                 "compare a motion with the one it was made from")


def _skeleton_difference(mine: Skeleton, theirs: Skeleton, their_label: str) -> str:
    """Where two skeletons that are not the same hierarchy first differ, in words."""
    for j, (a, b) in enumerate(zip(mine.names, theirs.names)):
        if a != b:
            return f"its joint {j} is {a!r}, {their_label}'s is {b!r}"
    if mine.num_joints != theirs.num_joints:
        return f"it has {mine.num_joints} joints, {their_label} {theirs.num_joints}"
    return f"its joints are linked or animated differently from {their_label}'s"


def _contact_runs(positions_cm: np.ndarray, motion: Motion) -> list[list]:
    """``[foot, start, stop, x, z]`` for every run of frames a foot of ``motion`` is on the ground;
    ``positions_cm`` are its positions in the page's frame (Y up, cm)."""
    from .evaluation import feet_points

    s = motion.skeleton
    ends = list(s.default_end_points())
    if len(ends) < 2:
        return []
    feet = feet_points(motion, ends, 1, positions_cm)
    contact = metrics.contact_frames(positions_cm[:, feet], 1, s.height() * s.cm_per_unit, motion.frame_time)
    runs = []
    for i, foot in enumerate(feet):
        for start, stop in metrics.contact_runs(contact[:, i]):
            x, z = positions_cm[start:stop, foot][:, [0, 2]].mean(axis=0)
            runs.append([int(foot), start, stop, round(float(x), 1), round(float(z), 1)])
    return runs


def _nice_ceiling(value: float) -> float:
    """The smallest of 1, 2, 2.5, 5 times a power of ten at or above ``value`` (a legend's top)."""
    if value <= 0:
        return 1.0
    power = 10 ** np.floor(np.log10(value))
    for m in (1, 2, 2.5, 5):
        if m * power >= value * (1 - 1e-9):
            return float(m * power)
    return float(10 * power)


def page(motion: Motion, original: Motion | None = None, *, figures=None, title: str = "",
         labels=("decoded", "original"), up_axis: int = 1, first_frame: int = 0,
         error_scale_cm: float | None = None) -> ViewerPage:
    """The viewer page of ``motion``, and of ``original`` beside it with the errors coloured.

    Args:
        motion: what to play (a decode, or any motion).
        original: the motion it should match (same skeleton and frames), or None.
        figures: ``(label, text)`` pairs shown in the page's corner (ratio, d, ...).
        title: the page's title.
        labels: names of ``motion`` and ``original`` in the page.
        up_axis: the files' up axis (1: Y, the CMU and BVH convention; 2: Z).
        first_frame: the clip frame number of the first frame shown (a window's start).
        error_scale_cm: the error at the top of the colour scale (default: the largest error,
            rounded up to 1, 2, 2.5 or 5 times a power of ten); larger errors take its colour.
    """
    from .kinematics import reference_positions

    _check_scale(error_scale_cm)
    if int(first_frame) != first_frame or first_frame < 0:
        raise InvalidMotionError(f"first_frame must be a frame number (0 or more), got {first_frame!r}")
    label, original_label = labels
    _check_length(motion.num_frames, motion.skeleton.num_points, label)
    if original is not None:
        _check_original(motion.skeleton, motion.num_frames, original.skeleton, original.num_frames, label, original_label)
    return _page(motion, original, reference_positions(motion), None if original is None else reference_positions(original),
                 figures=figures, title=title, labels=labels, up_axis=up_axis, first_frame=first_frame,
                 error_scale_cm=error_scale_cm)


def _page(motion: Motion, original: Motion | None, positions: np.ndarray, original_positions: np.ndarray | None, *,
          figures, title, labels, up_axis, first_frame, error_scale_cm) -> ViewerPage:
    """:func:`page` once its arguments are checked, from both motions' float64 global positions."""
    label, original_label = labels
    a = _checked_positions(motion, positions, label, up_axis)
    tracks = [(label, a)]
    b = None
    if original is not None:
        b = _checked_positions(original, original_positions, original_label, up_axis)
        tracks = [(original_label, b), (label, a)]
    reference = b if b is not None else a
    s = motion.skeleton
    every = np.concatenate([t.reshape(-1, 3) for _, t in tracks])
    low, high = every.min(axis=0), every.max(axis=0)
    origin = np.round((low + high) / 2, 1)
    step = _step_for(float(np.abs(every - origin).max()))
    data = {
        "format": VIEWER_FORMAT,
        "title": title,
        "frames": int(motion.num_frames),
        "first_frame": int(first_frame),
        "frame_time": float(motion.frame_time),
        "points": int(s.num_points),
        "parents": [int(p) for p in s.point_parents],
        "names": list(s.point_names),
        "height_cm": float(s.height() * s.cm_per_unit),
        "floor_cm": float(reference[..., 1].min()),
        "bounds_cm": [[float(v) for v in low], [float(v) for v in high]],
        "origin": [float(v) for v in origin],
        "step_cm": step,
        "motions": [_track(name, t, origin, step) for name, t in tracks],
        "contacts": _contact_runs(reference, original if original is not None else motion),
        "errors": None,
        "figures": [[str(k), str(v)] for k, v in (figures or [])],
    }
    if b is not None:
        err = np.linalg.norm(a - b, axis=-1)  # cm, float64, before quantization
        worst = np.unravel_index(int(np.argmax(err)), err.shape)
        data["errors"] = {
            "max_cm": float(err.max()),
            "scale_cm": float(error_scale_cm) if error_scale_cm is not None else _nice_ceiling(float(err.max())),
            "worst_frame": int(worst[0]),
            "worst_point": int(worst[1]),
        }
    return ViewerPage(_fill_template(title or label, _json_for_script(data)))


def _check_scale(error_scale_cm) -> None:
    if error_scale_cm is not None and not (np.isfinite(error_scale_cm) and error_scale_cm > 0):
        raise InvalidMotionError(f"the error scale must be a positive number of cm, got {error_scale_cm!r}",
                                 cli=f"--error-scale must be a positive number of cm, got {error_scale_cm!r}")


def _fill_template(title: str, data_json: str) -> str:
    folder = resources.files("jaxmoc") / "data"
    template = (folder / "viewer.html").read_text("utf-8")
    script = (folder / "viewer.js").read_text("utf-8")
    parts = {"TITLE": html.escape(title), "SCRIPT": script.replace("</", "<\\/"), "DATA": data_json}
    return re.sub(r"\{\{(TITLE|SCRIPT|DATA)\}\}", lambda m: parts[m.group(1)], template)


# -- from files -------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _Source:
    """A viewer input read and checked, not yet decoded: a motion (whole clip), or ``.jmoc`` bytes
    with their header. ``label`` names it in errors (the path as given), ``name`` in the page."""

    label: str
    name: str
    skeleton: Skeleton
    frames: int
    motion: Motion | None = None
    data: bytes | None = None
    meta: dict | None = None
    path: Path | None = None  # the file, when there is one

    @property
    def where(self) -> str | None:
        """What errors about its bytes name: the path as given, or None for bytes in memory."""
        return None if self.path is None else self.label


def _read(source, skeleton, role: str = "motion", reading: dict | None = None) -> _Source:
    """``source`` read and checked; ``role`` names an in-memory motion ("motion" or "original"),
    and an original may not be a ``.jmoc``; ``reading`` (:func:`jaxmoc.load`'s ``cm_per_unit`` and
    ``strict``) is how a BVH or AMC file is read."""
    from .codec import read_sections
    from .codec.header import read_skeleton
    from .io import check_input, load, read_input_bytes

    if isinstance(source, Motion):
        return _Source(role, role, source.skeleton, source.num_frames, motion=source)
    if isinstance(source, (bytes, bytearray)):
        if role == "original":
            raise InvalidMotionError("the original to compare with is a motion (a Motion, or a .bvh or .amc file), "
                                     "not .jmoc bytes")
        data, label, path = bytes(source), "<.jmoc bytes>", None
    else:
        path = check_input(source)
        label = str(source)
        if path.suffix.lower() != ".jmoc":
            motion = load(path, skeleton if path.suffix.lower() == ".amc" else None, **(reading or {}))
            return _Source(label, path.name, motion.skeleton, motion.num_frames, motion=motion)
        if role == "original":
            raise InvalidMotionError(f"{label}: the original to compare with is a motion file (.bvh, or .amc with its .asf)")
        data = read_input_bytes(path)
    sections, meta = read_sections(data, None if path is None else label)
    return _Source(label, "motion" if path is None else path.name, read_skeleton(sections, meta, label),
                   int(meta["frames"]), data=data, meta=meta, path=path)


def _figures(shown: Motion, source: _Source, window, positions: np.ndarray,
             original_positions: np.ndarray | None) -> list[tuple[str, str]]:
    """The corner's figures: the file's, and the errors against the original where there is one
    (from both motions' float64 global positions)."""
    s = shown.skeleton
    rows = [("file", source.name)]
    if source.meta is not None:
        meta = source.meta
        bound = f", E = {meta['bound_cm']:g} cm" if meta.get("bound_cm") else ""
        ratio = metrics.compression_ratio(source.frames, s.num_channels, len(source.data))
        rows += [("representation", meta["representation"] + bound), ("size", f"{len(source.data)} bytes, ratio {ratio:.1f}:1")]
    shown_frames = f"{window[0]}..{window[1] - 1} of {source.frames}" if window else f"{source.frames}"
    rows.append(("frames", f"{shown_frames} at {shown.frame_rate:.4g} fps, {s.num_points} points"))
    if original_positions is not None:
        a, b = original_positions, positions
        err = metrics.position_errors(a, b, s.cm_per_unit)
        d = metrics.distortion(a, b, s.cm_per_unit)
        rows.append(("d", (f"{d:.2f}" if math.isfinite(d) else "undefined (the original does not move)")
                     + (" (these frames)" if window else "")))
        rows.append(("error", f"max {err['max_cm']:.2f} cm, mean {err['mean_cm']:.2f} cm"))
    return rows


def view(source, compare=None, *, skeleton=None, frames: tuple[int, int] | None = None, path=None,
         force: bool = False, title: str | None = None, error_scale_cm: float | None = None,
         cm_per_unit: float | str | None = None, strict: bool = False) -> ViewerPage:
    """The viewer page of a ``.jmoc``, BVH or AMC file (or a Motion, or ``.jmoc`` bytes), with
    ``compare`` (the original it was made from: a BVH/AMC path or a Motion) beside it and the
    errors coloured.

    ``skeleton`` is the ASF of an AMC input or original (found beside the AMC otherwise);
    ``frames`` ``(start, stop)`` shows a window; ``path`` also writes the page (``force`` to
    replace it); ``error_scale_cm`` tops the colour scale (see :func:`page`). In a notebook the
    returned page displays inline. BVH and AMC files are read with ``cm_per_unit`` and ``strict``
    (see :func:`jaxmoc.load`). Everything is checked (files,
    skeletons, frame counts) before a ``.jmoc`` is decoded.
    """
    from .codec import decode
    from .codec.bounded import check_frames
    from .kinematics import reference_positions

    _check_scale(error_scale_cm)
    reading = {"cm_per_unit": cm_per_unit, "strict": strict}
    shown = _read(source, skeleton, reading=reading)
    window = check_frames(frames, shown.frames) if frames is not None else None
    _check_length(window[1] - window[0] if window else shown.frames, shown.skeleton.num_points, shown.label)
    original = None
    if compare is not None:
        reference = _read(compare, skeleton, "original", reading)
        _check_original(shown.skeleton, shown.frames, reference.skeleton, reference.frames, shown.label, reference.label)
        original = reference.motion if window is None else reference.motion.slice(*window)
    if shown.data is not None:
        motion = decode(shown.data, shown.where, frames=window).motion
    else:
        motion = shown.motion if window is None else shown.motion.slice(*window)
    labels = ("decoded" if shown.data is not None else shown.name, reference.name if compare is not None else "original")
    positions = reference_positions(motion)  # float64 FK once, for the figures and the page
    original_positions = None if original is None else reference_positions(original)
    result = _page(motion, original, positions, original_positions,
                   figures=_figures(motion, shown, window, positions, original_positions), title=title or shown.name,
                   labels=labels, up_axis=1, first_frame=window[0] if window else 0, error_scale_cm=error_scale_cm)
    if path is not None:
        given = [p for p in (source, compare, skeleton) if isinstance(p, (str, Path))]
        result.save(path, force, inputs=given)  # never over one of its inputs, even with force
    return result
