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

from ..errors import InvalidMotionError, InvalidSettingsError
from ..bitstream import encode_varints, pack, section_size
from ..pga import PoseModel
from ..pyramid import analyze, max_levels
from ..skeleton import Motion
from .header import MODEL_SECTION, check_limits, check_packed_ratio, model_section, skeleton_text
from .layout import Layout, default_levels, split_motion
from .model import model_fields, quantize_model
from .settings import CodecSettings

__all__ = ["Encoded", "encode", "check_pose_to_model"]


def check_pose_to_model(motion: Motion) -> None:
    """Refuse PGA/IK for a motion with no joint below its root chain (a rigid object, a prop, a
    camera): there is no pose to model; an error-bounded file holds it."""
    if not split_motion(motion).model_joints:
        name = motion.skeleton.names[0]
        raise InvalidMotionError(
            f"{name!r} has no joint below its root chain to model (a rigid object, a prop or a camera): "
            "PGA/IK needs inner joints; compress it error-bounded: give max_error_cm",
            cli=f"{name!r} has no joint below its root chain to model (a rigid object, a prop or a camera): "
                "PGA/IK needs inner joints; compress it error-bounded: give --max-error-cm CM")


@dataclasses.dataclass
class Encoded:
    """The result of :func:`encode`: the bytes, and what the encoder knows about them."""

    data: bytes
    settings: CodecSettings
    model: PoseModel
    end_points: tuple[int, ...]
    encode_s: float
    section_bytes: dict
    #: bytes of the file (a ``MODL`` section, its framing included) that a library stores once
    #: for every clip sharing them: the clip's own cost there is ``len(data) - shared_bytes``
    shared_bytes: int = 0

    @property
    def representation(self) -> str:
        return "pga"

    def summary(self) -> str:
        """One line: what the encoder chose."""
        s = self.settings
        return (f"PGA/IK, k = {s.geodesics}, {s.end_joints} end joints, {s.drop_levels} dropped levels, steps "
                f"{s.position_step_cm:.2f} cm / {s.rotation_step_deg:.2f} deg")


def clip_model(motion: Motion, settings: CodecSettings, full_model: PoseModel | None = None,
               shared_model: PoseModel | None = None) -> PoseModel:
    """The pose model a PGA/IK file of ``motion`` uses: ``settings.geodesics`` geodesics in
    ``settings.form`` of ``shared_model`` (checked: it must cover the clip's joints with enough
    geodesics), else of ``full_model`` (a fit of the clip with at least that many), else of a fit now."""
    joints = split_motion(motion).model_joints
    if shared_model is not None:
        if shared_model.joints != joints or shared_model.k < settings.geodesics:
            raise InvalidSettingsError(f"the shared pose model covers joints {shared_model.joints[:3]}... with "
                                       f"{shared_model.k} geodesics; this clip needs its joints {joints[:3]}... "
                                       f"and k = {settings.geodesics}: fit the model on clips of this skeleton")
        full_model = shared_model
    elif full_model is None or full_model.k < settings.geodesics:
        full_model = PoseModel.fit(motion, k=settings.geodesics, form=settings.form, joints=joints)
    return full_model.truncate(settings.geodesics).with_form(settings.form)


def encode(motion: Motion, settings: CodecSettings = CodecSettings(), *, positions=None, full_model=None,
           shared_model: PoseModel | None = None) -> Encoded:
    """Compress a motion with explicit settings (see :func:`jaxmoc.compress` for the usual entry point).

    ``positions`` (global positions ``(T, M, 3)``) and ``full_model`` (a PGA fit with at least
    ``k`` geodesics and the same joints) may be passed to save recomputing them across calls.

    ``shared_model``, a model of the same joints fitted elsewhere (a library's, see
    :mod:`jaxmoc.packing`) with at least ``k`` geodesics, is used instead of the clip's own and
    written whole, all its geodesics, in a ``MODL`` section (format version 3) that is the same
    in every file using it; the file uses its first ``k``.
    """
    start = time.perf_counter()
    s = motion.skeleton
    frames = motion.num_frames
    end_points = s.end_points(settings.end_joints)
    check_limits(motion, len(end_points), settings.geodesics)  # before any work
    split = split_motion(motion)
    check_pose_to_model(motion)
    if positions is None:
        from ..kinematics import reference_positions

        positions = reference_positions(motion)
    model = clip_model(motion, settings, full_model, shared_model)
    own = shared_model is None  # the model's codes head the code section; a shared model has a section of its own
    # quantized once: the file's k geodesics, or the shared model's whole for its section
    model_codes = quantize_model(model if own else shared_model, settings.model_step, settings.mean_step_deg)

    levels = default_levels(frames) if settings.levels is None else settings.levels
    levels = min(levels, max_levels(frames))
    drop = min(settings.drop_levels, levels)
    layout = Layout.of(frames, levels, drop, len(split.model_joints), model.k, model_codes.active.size,
                       len(split.chain), len(split.animated), len(end_points), model_in_code=own)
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
    codes = layout.flatten(model_codes.mean if own else (), model_codes.geodesics if own else (), track_codes)
    model_meta = {"k": model.k, "form": settings.form}
    model_meta.update(model_fields(model_codes, split.model_joints, settings.model_step, settings.mean_step_deg) if own
                      else {"shared": True})
    meta = {
        "frames": frames,
        "frame_time": motion.frame_time,
        "cm_per_unit": s.cm_per_unit,
        "format": s.source_format,
        "model": model_meta,
        "tracks": {"levels": levels, "drop": drop, "steps": steps, "chain": list(split.chain),
                   "animated": list(split.animated), "end_points": list(end_points),
                   "translations": motion.joint_translations is not None},
        "ik": dataclasses.asdict(settings.ik),
    }
    sections = [(b"META", json.dumps(meta, separators=(",", ":")).encode()),
                (b"SKEL", skeleton_text(split.skeleton).encode()), (b"CODE", encode_varints(codes))]
    if not own:
        sections.insert(2, (MODEL_SECTION, model_section(model_codes, split.model_joints, settings.model_step,
                                                         settings.mean_step_deg)))
    data = check_packed_ratio(pack(sections, 1 if own else 3), motion.num_frames, split.skeleton.num_joints)
    shared_bytes = 0 if own else section_size(data, MODEL_SECTION)
    return Encoded(data, settings, model, end_points, time.perf_counter() - start, {"total": len(data)}, shared_bytes)
