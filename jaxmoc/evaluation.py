"""The measures of one round trip: what ``jaxmoc eval`` and :func:`jaxmoc.evaluate` report."""

from __future__ import annotations

import numpy as np

from . import metrics
from .codec import Decoded, settings_of
from .ik.options import CONVERGED
from .kinematics import motion_global_positions, reference_positions
from .skeleton import Motion

__all__ = ["measure", "feet_points"]


def feet_points(motion: Motion, end_points, up_axis: int = 1, positions=None) -> list[int]:
    """The two end points lowest on average along ``up_axis``: the feet."""
    p = np.asarray(motion_global_positions(motion)) if positions is None else positions
    return [end_points[i] for i in metrics.lowest_points(p[:, list(end_points)], 2, up_axis)]


def measure(motion: Motion, data: bytes, decoded: Decoded, original_positions=None, up_axis: int = 1) -> dict:
    """Every measure of DESIGN.md §4 for one round trip (timings excluded): ``data`` the file's
    bytes, ``decoded`` its decode. Errors are float64 FK of both motions (the promise of an
    error-bounded file is on these)."""
    s = motion.skeleton
    a = reference_positions(motion) if original_positions is None else np.asarray(original_positions, np.float64)
    b = reference_positions(decoded.motion)
    cm = s.cm_per_unit
    all_err = metrics.position_errors(a, b, cm)
    meta = decoded.meta
    bounded = meta["representation"] == "bounded"
    ends = list(s.default_end_points() if bounded else decoded.end_points)
    end_err = metrics.position_errors(a, b, cm, ends)
    feet = feet_points(motion, ends, up_axis, a)
    size = len(data)
    result = {
        "representation": meta["representation"],
        "frames": motion.num_frames,
        "frame_rate": motion.frame_rate,
        "joints": s.num_joints,
        "points": s.num_points,
        "channels": s.num_channels,
        "raw_bytes": metrics.raw_bytes(motion.num_frames, s.num_channels),
        "compressed_bytes": size,
        "ratio": metrics.compression_ratio(motion.num_frames, s.num_channels, size),
        "bits_per_frame": metrics.bits_per_frame(size, motion.num_frames),
        "kbit_per_s": metrics.kbit_per_second(size, motion.num_frames, motion.frame_time),
        "distortion": metrics.distortion(a, b, s.cm_per_unit),  # NaN (undefined) for a clip that does not move
        "mean_error_cm": all_err["mean_cm"],
        "max_error_cm": all_err["max_cm"],
        "end_joint_mean_error_cm": end_err["mean_cm"],
        "end_joint_max_error_cm": end_err["max_cm"],
        "jitter_cm": metrics.jitter(a, b) * cm,
        "foot_skate_cm_per_s": metrics.foot_skate(a[:, feet], b[:, feet], up_axis, s.height(), motion.frame_time) * cm,
    }
    if bounded:
        result.update(bound_cm=meta["bound_cm"], geodesics=None)
        return result
    settings = settings_of(meta)
    result.update({
        "geodesics": settings.geodesics,
        "end_joints": [s.point_names[e] for e in ends],
        "drop_levels": settings.drop_levels,
        "position_step_cm": settings.position_step_cm,
        "rotation_step_deg": settings.rotation_step_deg,
        "ik_converged_fraction": float(np.mean(np.asarray(decoded.ik.status) == CONVERGED)),
        "ik_mean_steps": float(np.mean(np.asarray(decoded.ik.steps))),
        "ik_max_steps": int(np.max(np.asarray(decoded.ik.steps))),
    })
    return result
