"""Pictures (matplotlib, the ``plot`` extra): skeletons, trajectories, rate-distortion, per-joint error;
and :func:`view`, the interactive viewer page (:mod:`jaxmoc.viewer`, no matplotlib needed).

Every helper takes arrays or motions and returns the matplotlib ``Figure``; ``path`` writes it (PNG
or anything matplotlib saves) atomically, refusing to overwrite unless ``force``. Outside a Jupyter
kernel the Agg backend is used, so they work headless; a notebook keeps its own (inline) backend.
"""

from __future__ import annotations

import io as _io

import numpy as np

from .errors import JaxmocError
from .viewer import view

__all__ = ["skeleton_figure", "trajectories_figure", "rate_distortion_figure", "joint_error_figure",
           "PAPER_POINTS", "view"]

#: Tournier et al. 2009, Table 1: (label, distortion, ratio).
PAPER_POINTS = [("paper: slow walk", 5.1, 182), ("paper: varied", 7.1, 118), ("paper: breakdance", 5.1, 97)]


def _plt():
    try:
        import sys

        import matplotlib

        if "ipykernel" not in sys.modules:  # a notebook keeps its inline backend; elsewhere, headless
            matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # pragma: no cover
        raise JaxmocError("plotting needs matplotlib: pip install 'jaxmoc[plot]'") from None
    return plt


def _save(fig, path, force):
    if path is not None:
        from .io import atomic_write

        buffer = _io.BytesIO()
        fig.savefig(buffer, format=str(path).rsplit(".", 1)[-1], dpi=110, bbox_inches="tight")
        atomic_write(path, buffer.getvalue(), force)
    return fig


def skeleton_figure(original, decoded=None, frames=(0,), path=None, force=False, up_axis: int = 1):
    """Stick figures of a motion (and its decode beside it) at ``frames``, seen from the side."""
    plt = _plt()
    from .kinematics import motion_global_positions

    motions = [("original", original)] + ([("decoded", decoded)] if decoded is not None else [])
    fig, axes = plt.subplots(1, len(motions), figsize=(4 * len(motions), 4), squeeze=False)
    horizontal = [a for a in range(3) if a != up_axis][0]
    for ax, (title, motion) in zip(axes[0], motions):
        p = np.asarray(motion_global_positions(motion))
        parents = motion.skeleton.point_parents
        for f in frames:
            for i, par in enumerate(parents):
                if par >= 0:
                    ax.plot(p[f, [par, i], horizontal], p[f, [par, i], up_axis], "-", lw=1.5)
        ax.set_title(f"{title}, frames {list(frames)}")
        ax.set_aspect("equal")
    return _save(fig, path, force)


def trajectories_figure(original, decoded, points, names=None, frame_time=1.0, path=None, force=False):
    """Each coordinate of ``points`` over time: original ``(T, M, 3)`` solid, decoded dashed."""
    plt = _plt()
    fig, axes = plt.subplots(len(points), 1, figsize=(9, 2.2 * len(points)), squeeze=False, sharex=True)
    t = np.arange(original.shape[0]) * frame_time
    for ax, p, name in zip(axes[:, 0], points, names or [str(p) for p in points]):
        for c, color in zip(range(3), ("tab:red", "tab:green", "tab:blue")):
            ax.plot(t, original[:, p, c], color=color, lw=1.2)
            ax.plot(t, decoded[:, p, c], color=color, lw=1.0, ls="--")
        ax.set_ylabel(name)
    axes[-1, 0].set_xlabel("seconds")
    return _save(fig, path, force)


def joint_error_figure(original, decoded, names, cm_per_unit=1.0, path=None, force=False):
    """Mean position error of every point, in cm, as a bar chart."""
    plt = _plt()
    err = np.linalg.norm(np.asarray(original) - np.asarray(decoded), axis=-1).mean(axis=0) * cm_per_unit
    fig, ax = plt.subplots(figsize=(max(6, 0.25 * len(names)), 3.5))
    ax.bar(range(len(names)), err)
    ax.set_xticks(range(len(names)), names, rotation=90, fontsize=7)
    ax.set_ylabel("mean error (cm)")
    return _save(fig, path, force)


def rate_distortion_points(motion, geodesics=(6, 8, 12, 16), scales=(1.0, 3.0, 8.0), drop_levels=3, ik=None):
    """Real round trips over a grid of settings: list of dicts (ratio, distortion, max end error cm).

    Quantization steps are ``0.5 * scale`` cm (and degrees); ``ik`` (an :class:`~jaxmoc.ik.IKOptions`)
    defaults to 10 key and 10 refinement steps, one compiled solve per k.
    """
    from .codec import CodecSettings, decode, encode
    from .ik import IKOptions

    ik = IKOptions(key_steps=10, refine_steps=10) if ik is None else ik
    from .kinematics import motion_global_positions
    from .metrics import compression_ratio, distortion, position_errors

    a = np.asarray(motion_global_positions(motion))
    rows = []
    for k in geodesics:
        for s in scales:
            settings = CodecSettings(geodesics=k, drop_levels=drop_levels, position_step_cm=0.5 * s, root_step_cm=0.5 * s,
                                     rotation_step_deg=0.5 * s, ik=ik)
            enc = encode(motion, settings)
            dec = decode(enc.data)
            b = np.asarray(motion_global_positions(dec.motion))
            rows.append({"geodesics": k, "scale": s, "bytes": len(enc.data),
                         "ratio": compression_ratio(motion.num_frames, motion.skeleton.num_channels, len(enc.data)),
                         "distortion": distortion(a, b),
                         "end_max_cm": position_errors(a, b, motion.skeleton.cm_per_unit, list(dec.end_points))["max_cm"]})
    return rows


def rate_distortion_figure(motion, path=None, force=False, points=None, **grid):
    """Ratio against distortion and against end-joint max error, with the paper's points marked."""
    plt = _plt()
    rows = points if points is not None else rate_distortion_points(motion, **grid)
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    for k in sorted({r["geodesics"] for r in rows}):
        sel = sorted((r for r in rows if r["geodesics"] == k), key=lambda r: r["ratio"])
        left.plot([r["distortion"] for r in sel], [r["ratio"] for r in sel], "o-", label=f"k = {k}")
        right.plot([r["end_max_cm"] for r in sel], [r["ratio"] for r in sel], "o-", label=f"k = {k}")
    for label, d, ratio in PAPER_POINTS:
        left.plot(d, ratio, "k*", ms=10)
        left.annotate(label, (d, ratio), fontsize=7, xytext=(4, 4), textcoords="offset points")
    left.set_xlabel("distortion d")
    right.set_xlabel("end-joint max error (cm)")
    for ax in (left, right):
        ax.set_ylabel("compression ratio")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    return _save(fig, path, force)
