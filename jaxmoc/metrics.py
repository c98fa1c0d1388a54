"""The error and rate measures of DESIGN.md §4, stated once and used everywhere.

* distortion ``d = 100 ||A - A~||_F / ||A - E(A)||_F`` on the ``T x 3M`` matrix of global positions of
  every joint and End Site, ``E(A)`` the per-column mean over time (Karni and Gotsman);
* compression ratio = raw bytes / compressed bytes, raw = frames x source channels x 4 (float32);
* absolute errors in cm (and file units), jitter, foot-skate.
"""

from __future__ import annotations

import numpy as np

from .quaternions import array_namespace

__all__ = [
    "MIN_SPREAD_CM",
    "spread_cm",
    "distortion",
    "distortion_array",
    "position_errors",
    "raw_bytes",
    "compression_ratio",
    "bits_per_frame",
    "kbit_per_second",
    "jitter",
    "foot_skate",
    "contact_frames",
    "contact_runs",
    "lowest_points",
]


def distortion_array(original, decoded):
    """The distortion formula on NumPy or JAX arrays ``(T, M, 3)`` (traceable, differentiable):
    ``100 ||A - A~|| / ||A - E(A)||`` with no guard for a motionless ``A``."""
    xp = array_namespace(original, decoded)
    a = original.reshape(original.shape[0], -1)
    b = decoded.reshape(a.shape)
    return 100.0 * xp.linalg.norm(a - b) / xp.linalg.norm(a - xp.mean(a, axis=0, keepdims=True))


#: Below this spread (RMS distance of the points from their mean over time, in cm: a tenth of a
#: millimetre, under any capture's noise) a clip does not move and its distortion is undefined.
MIN_SPREAD_CM = 0.01


def spread_cm(positions: np.ndarray, cm_per_unit: float) -> float:
    """RMS over frames and points of ``A - E(A)`` for ``(T, M, 3)`` positions in file units, in cm:
    the distortion's denominator per point and frame."""
    a = np.asarray(positions, np.float64)
    return float(np.sqrt(np.mean(np.sum((a - a.mean(axis=0)) ** 2, axis=-1))) * cm_per_unit)


def distortion(original: np.ndarray, decoded: np.ndarray, cm_per_unit: float | None = None) -> float:
    """``100 ||A - A~|| / ||A - E(A)||`` for ``(T, M, 3)`` global positions (any unit), in float64.

    Undefined (NaN) for an original that does not move: zero spread, or with ``cm_per_unit``
    given a spread under :data:`MIN_SPREAD_CM` (see :func:`spread_cm`)."""
    a = np.asarray(original, np.float64).reshape(len(original), -1)
    b = np.asarray(decoded, np.float64).reshape(len(decoded), -1)
    if a.shape != b.shape:
        raise ValueError(f"shapes differ: {a.shape} vs {b.shape}")
    still = (np.linalg.norm(a - a.mean(axis=0, keepdims=True)) == 0 if cm_per_unit is None
             else spread_cm(original, cm_per_unit) < MIN_SPREAD_CM)
    return float("nan") if still else float(distortion_array(a, b))


def position_errors(original: np.ndarray, decoded: np.ndarray, cm_per_unit: float, points=None) -> dict:
    """Mean and max per-point Euclidean error, in cm and in file units (optionally over ``points``)."""
    a, b = np.asarray(original, np.float64), np.asarray(decoded, np.float64)
    if points is not None:
        a, b = a[:, points], b[:, points]
    e = np.linalg.norm(a - b, axis=-1)
    return {"mean_units": float(e.mean()), "max_units": float(e.max()),
            "mean_cm": float(e.mean() * cm_per_unit), "max_cm": float(e.max() * cm_per_unit)}


def raw_bytes(num_frames: int, num_channels: int) -> int:
    """The uncompressed size of DESIGN.md §4: frames x channels x 4 bytes (float32)."""
    return int(num_frames) * int(num_channels) * 4


def compression_ratio(num_frames: int, num_channels: int, compressed_bytes: int) -> float:
    return raw_bytes(num_frames, num_channels) / float(compressed_bytes)


def bits_per_frame(compressed_bytes: int, num_frames: int) -> float:
    return 8.0 * compressed_bytes / num_frames


def kbit_per_second(compressed_bytes: int, num_frames: int, frame_time: float) -> float:
    return 8.0 * compressed_bytes / (num_frames * frame_time) / 1000.0


def jitter(original: np.ndarray, decoded: np.ndarray) -> float:
    """Mean ``|second difference of A~ - second difference of A|`` per point and frame (file units)."""
    a, b = np.asarray(original, np.float64), np.asarray(decoded, np.float64)
    if len(a) < 3:
        return 0.0
    return float(np.mean(np.linalg.norm(np.diff(b, 2, axis=0) - np.diff(a, 2, axis=0), axis=-1)))


def contact_frames(positions: np.ndarray, up_axis: int, height: float, frame_time: float,
                   speed_limit: float | None = None, height_limit: float | None = None) -> np.ndarray:
    """``(T, F)`` bool: frames where each of ``F`` foot tracks ``(T, F, 3)`` is on the ground.

    A foot is in contact when it is low (within ``height_limit``, default 5 % of the skeleton
    height, of its lowest point in the clip) and slow (horizontal speed under ``speed_limit``,
    default 15 % of the height per second).
    """
    p = np.asarray(positions, np.float64)
    speed_limit = 0.15 * height if speed_limit is None else speed_limit
    height_limit = 0.05 * height if height_limit is None else height_limit
    horizontal = [a for a in range(3) if a != up_axis]
    velocity = np.zeros(p.shape[:2])
    velocity[1:] = np.linalg.norm(np.diff(p[..., horizontal], axis=0), axis=-1) / frame_time
    velocity[0] = velocity[1] if len(p) > 1 else 0.0
    low = p[..., up_axis] - p[..., up_axis].min(axis=0, keepdims=True) < height_limit
    return low & (velocity < speed_limit)


def contact_runs(contact: np.ndarray) -> list[tuple[int, int]]:
    """``(start, stop)`` of every run of True in a ``(T,)`` contact track (stop exclusive)."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], np.asarray(contact).astype(np.int8), [0]])))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


def foot_skate(original: np.ndarray, decoded: np.ndarray, up_axis: int, height: float, frame_time: float) -> float:
    """Mean horizontal speed (file units per second) of decoded feet over the original's contact frames.

    ``original`` and ``decoded`` are ``(T, F, 3)`` foot tracks. The original's own speed in those
    frames is subtracted, so the figure is the skating the codec *added* (0 is perfect; it can be
    slightly negative).
    """
    a, b = np.asarray(original, np.float64), np.asarray(decoded, np.float64)
    if len(a) < 2:
        return 0.0
    contact = contact_frames(a, up_axis, height, frame_time)[1:]
    if not contact.any():
        return 0.0
    horizontal = [x for x in range(3) if x != up_axis]
    speed_a = np.linalg.norm(np.diff(a[..., horizontal], axis=0), axis=-1) / frame_time
    speed_b = np.linalg.norm(np.diff(b[..., horizontal], axis=0), axis=-1) / frame_time
    return float(np.mean(speed_b[contact]) - np.mean(speed_a[contact]))


def foot_slide(feet: np.ndarray, contact: np.ndarray, frame_time: float, up_axis: int = 1) -> float:
    """How far feet slide while on the ground (file units per second): over every contact run of
    ``contact`` ``(T, F)`` of two frames or more, the horizontal distance between a foot's
    ``feet`` ``(T, F, 3)`` position at the run's first and last frame, summed and divided by the
    runs' total duration. Jitter within a run cancels: what is left is the foot's slide."""
    p = np.asarray(feet, np.float64)
    horizontal = [a for a in range(3) if a != up_axis]
    distance = duration = 0.0
    for f in range(p.shape[1]):
        for start, stop in contact_runs(contact[:, f]):
            if stop - start >= 2:
                distance += float(np.linalg.norm(p[stop - 1, f, horizontal] - p[start, f, horizontal]))
                duration += (stop - 1 - start) * frame_time
    return distance / duration if duration else 0.0


def lowest_points(positions: np.ndarray, count: int = 2, up_axis: int = 1) -> list[int]:
    """Columns of ``(T, P, 3)`` positions lowest on average along ``up_axis``, lowest first: given
    the end points' paths, the feet."""
    heights = np.asarray(positions)[:, :, up_axis].mean(axis=0)
    return [int(i) for i in np.argsort(heights, kind="stable")[:count]]
