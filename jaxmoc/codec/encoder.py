"""The encoder: Motion -> ``.jmoc`` bytes, as named stages (DESIGN.md §1).

1. **split** (:func:`~jaxmoc.codec.layout.split_motion`): the root chain keeps its rotations as
   tracks, every other joint goes to the pose model, animated inner translations become tracks;
2. **model**: PGA with ``k`` geodesics of the model joints, quantized (:mod:`~jaxmoc.codec.model`);
3. **tracks**: root position, root-chain rotations, animated translations and end-point global
   positions through multiscale pyramids, ``drop_levels`` finest levels dropped and the rest
   quantized closed-loop with one step per track kind;
4. **entropy**: the integers in :class:`~jaxmoc.codec.layout.Layout` order as zigzag varints, the
   skeleton as text, each section compressed losslessly (:mod:`jaxmoc.bitstream`).
"""

from __future__ import annotations

import dataclasses
import json
import time

import numpy as np

from ..bitstream import encode_varints, pack
from ..pga import PoseModel
from ..pyramid import analyze, max_levels
from ..skeleton import Motion
from .header import check_limits, skeleton_text
from .layout import Layout, default_levels, split_motion
from .model import quantize_model
from .settings import CodecSettings

__all__ = ["Encoded", "encode"]


@dataclasses.dataclass
class Encoded:
    """The result of :func:`encode`: the bytes, and what the encoder knows about them."""

    data: bytes
    settings: CodecSettings
    model: PoseModel
    end_points: tuple[int, ...]
    encode_s: float
    section_bytes: dict

    @property
    def representation(self) -> str:
        return "pga"

    def summary(self) -> str:
        """One line: what the encoder chose."""
        s = self.settings
        return (f"PGA/IK, k = {s.geodesics}, {s.end_joints} end joints, {s.drop_levels} dropped levels, steps "
                f"{s.position_step_cm:.2f} cm / {s.rotation_step_deg:.2f} deg")


def encode(motion: Motion, settings: CodecSettings = CodecSettings(), *, positions=None, full_model=None) -> Encoded:
    """Compress a motion with explicit settings (see :func:`jaxmoc.compress` for the usual entry point).

    ``positions`` (global positions ``(T, M, 3)``) and ``full_model`` (a PGA fit with at least
    ``k`` geodesics and the same joints) may be passed to save recomputing them across calls.
    """
    start = time.perf_counter()
    s = motion.skeleton
    frames = motion.num_frames
    split = split_motion(motion)
    end_points = s.end_points(settings.end_joints)
    check_limits(motion, len(end_points), settings.geodesics)
    if positions is None:
        from ..kinematics import motion_global_positions

        positions = np.asarray(motion_global_positions(motion), np.float64)
    if full_model is None or full_model.k < settings.geodesics:
        full_model = PoseModel.fit(motion, k=settings.geodesics, form=settings.form, joints=split.model_joints)
    model = full_model.truncate(settings.geodesics).with_form(settings.form)
    model_codes = quantize_model(model, settings.model_step, settings.mean_step_deg)

    levels = default_levels(frames) if settings.levels is None else settings.levels
    levels = min(levels, max_levels(frames))
    drop = min(settings.drop_levels, levels)
    layout = Layout.of(frames, levels, drop, len(split.model_joints), model.k, model_codes.active.size,
                       len(split.chain), len(split.animated), len(end_points))
    steps = settings.track_steps(s.cm_per_unit)
    samples = {  # (tracks, T, D) per group of the layout
        "root": motion.root_positions[None],
        "chain": np.swapaxes(motion.rotations[:, list(split.chain)], 0, 1),
        "translations": (None if not split.animated
                         else np.swapaxes(motion.joint_translations[:, list(split.animated)], 0, 1)),
        "ends": np.swapaxes(positions[:, list(end_points)], 0, 1),
    }
    track_codes = []
    for group in layout.groups:
        step = steps[group.step]
        for track in samples[group.name]:
            _, codes = analyze(np.asarray(track, np.float64), levels, group.space, drop=drop, coarse_step=step,
                               detail_step=step)
            track_codes.append(codes)
    codes = layout.flatten(model_codes.mean, model_codes.geodesics, track_codes)
    meta = {
        "frames": frames,
        "frame_time": motion.frame_time,
        "cm_per_unit": s.cm_per_unit,
        "format": s.source_format,
        "model": {"k": model.k, "form": settings.form, "joints": list(split.model_joints),
                  "active": model_codes.active.tolist(), "model_step": settings.model_step,
                  "mean_step_deg": settings.mean_step_deg, "variances": model_codes.variances.tolist()},
        "tracks": {"levels": levels, "drop": drop, "steps": steps, "chain": list(split.chain),
                   "animated": list(split.animated), "end_points": list(end_points),
                   "translations": motion.joint_translations is not None},
        "ik": dataclasses.asdict(settings.ik),
    }
    sections = [(b"META", json.dumps(meta, separators=(",", ":")).encode()),
                (b"SKEL", skeleton_text(split.skeleton).encode()), (b"CODE", encode_varints(codes))]
    data = pack(sections)
    return Encoded(data, settings, model, end_points, time.perf_counter() - start, {"total": len(data)})
