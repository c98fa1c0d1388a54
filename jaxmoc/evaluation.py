"""Round trips and their measures: what ``jaxmoc eval`` and :func:`jaxmoc.evaluate` report."""

from __future__ import annotations

import time

import numpy as np

from . import metrics
from .codec import CodecSettings, Decoded, Encoded, decode, encode
from .ik import CONVERGED
from .kinematics import motion_global_positions
from .skeleton import Motion

__all__ = ["measure", "evaluate", "feet_points"]


def feet_points(motion: Motion, end_points, up_axis: int = 1, positions=None) -> list[int]:
    """The two end points lowest on average along ``up_axis``: the feet."""
    p = np.asarray(motion_global_positions(motion)) if positions is None else positions
    heights = p[:, list(end_points), up_axis].mean(axis=0)
    return [end_points[i] for i in np.argsort(heights)[:2]]


def measure(motion: Motion, encoded: Encoded, decoded: Decoded, original_positions=None, up_axis: int = 1) -> dict:
    """Every measure of DESIGN.md §4 for one round trip (timings excluded)."""
    s = motion.skeleton
    a = np.asarray(motion_global_positions(motion)) if original_positions is None else original_positions
    b = np.asarray(motion_global_positions(decoded.motion))
    cm = s.cm_per_unit
    all_err = metrics.position_errors(a, b, cm)
    ends = list(decoded.end_points)
    end_err = metrics.position_errors(a, b, cm, ends)
    feet = feet_points(motion, ends, up_axis, a)
    size = len(encoded.data)
    return {
        "frames": motion.num_frames,
        "frame_rate": motion.frame_rate,
        "joints": s.num_joints,
        "points": s.num_points,
        "channels": s.num_channels,
        "geodesics": encoded.settings.geodesics,
        "end_joints": [s.point_names[e] for e in ends],
        "drop_levels": encoded.settings.drop_levels,
        "position_step_cm": encoded.settings.position_step_cm,
        "rotation_step_deg": encoded.settings.rotation_step_deg,
        "raw_bytes": metrics.raw_bytes(motion.num_frames, s.num_channels),
        "compressed_bytes": size,
        "ratio": metrics.compression_ratio(motion.num_frames, s.num_channels, size),
        "bits_per_frame": metrics.bits_per_frame(size, motion.num_frames),
        "kbit_per_s": metrics.kbit_per_second(size, motion.num_frames, motion.frame_time),
        "distortion": metrics.distortion(a, b),
        "mean_error_cm": all_err["mean_cm"],
        "max_error_cm": all_err["max_cm"],
        "end_joint_mean_error_cm": end_err["mean_cm"],
        "end_joint_max_error_cm": end_err["max_cm"],
        "jitter_cm": metrics.jitter(a, b) * cm,
        "foot_skate_cm_per_s": metrics.foot_skate(a[:, feet], b[:, feet], up_axis, s.height(), motion.frame_time) * cm,
        "ik_converged_fraction": float(np.mean(np.asarray(decoded.ik.status) == CONVERGED)),
        "ik_mean_steps": float(np.mean(np.asarray(decoded.ik.steps))),
        "ik_max_steps": int(np.max(np.asarray(decoded.ik.steps))),
    }


def evaluate(motion: Motion, settings: CodecSettings | None = None, *, target_distortion: float | None = None,
             max_error_cm: float | None = None, timing: bool = True, **overrides) -> dict:
    """Compress and decompress in memory; return all measures (DESIGN.md §4) and timings.

    With ``timing``, the decode runs twice: ``compile_s`` is the first decode's extra time (tracing
    and compiling the IK, or loading it from the persistent cache) and ``decode_ms_per_frame`` the
    second's time per frame.
    """
    import dataclasses

    base = settings or CodecSettings()
    if overrides:
        base = dataclasses.replace(base, **overrides)
    start = time.perf_counter()
    if target_distortion is not None or max_error_cm is not None:
        from .rate import choose_settings

        chosen = choose_settings(motion, target_distortion, max_error_cm, base, fixed=set(overrides))
        encoded = chosen.encoded
        rate_s = time.perf_counter() - start
        encoded = encode(motion, encoded.settings)
    else:
        rate_s = 0.0
        encoded = encode(motion, base)
    t0 = time.perf_counter()
    decoded = decode(encoded.data)
    first = time.perf_counter() - t0
    result = measure(motion, encoded, decoded)
    result["encode_s"] = encoded.encode_s
    result["rate_control_s"] = rate_s
    if timing:
        t0 = time.perf_counter()
        decode(encoded.data)
        second = time.perf_counter() - t0
        result["decode_ms_per_frame"] = 1000.0 * second / motion.num_frames
        result["compile_s"] = max(0.0, first - second)
    else:
        result["decode_ms_per_frame"] = 1000.0 * first / motion.num_frames
        result["compile_s"] = None
    return result
