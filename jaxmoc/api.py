"""The top-level entry points: compress, decompress, evaluate.

This module sits above rate control (:mod:`jaxmoc.rate`) and the codec (:mod:`jaxmoc.codec`) and
holds the one dispatch between them: a target (distortion, end-joint error) runs rate control,
no target encodes with the settings as given.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import os
import time

from .codec import CodecSettings, Encoded, decode, decompress, encode
from .codec.header import check_limits
from .codec.layout import split_motion
from .evaluation import measure
from .errors import JaxmocError
from .rate import PLANNED_TRIALS, OnTrial, choose_bound, choose_settings
from .skeleton import Motion

__all__ = ["REPRESENTATIONS", "check_target_values", "check_targets", "compress", "decompress", "encode_motion", "evaluate", "settings_with"]


def settings_with(settings: CodecSettings | None, overrides: dict) -> CodecSettings:
    """``settings`` (default :class:`CodecSettings`) with ``overrides`` (field: value) applied."""
    base = settings or CodecSettings()
    return dataclasses.replace(base, **overrides) if overrides else base


REPRESENTATIONS = ("auto", "pga", "bounded")


def encode_motion(motion: Motion, settings: CodecSettings | None = None, *, fixed=frozenset(),
                  target_distortion: float | None = None, max_error_cm: float | None = None,
                  max_end_joint_error_cm: float | None = None, representation: str = "auto",
                  on_trial: OnTrial | None = None, shared_model=None):
    """Encode ``motion``: the smallest file meeting the targets, or ``settings`` as they are.

    Targets (each measured on the real decode): ``target_distortion`` (DESIGN.md §4),
    ``max_error_cm`` (every joint and End Site, every frame) and ``max_end_joint_error_cm``.
    With a target, each representation that can meet it is searched (``"pga"``: rate control over
    PGA/IK settings, fields in ``fixed`` kept as in ``settings``; ``"bounded"``: error-bounded
    coding) and the smaller file wins; ``representation`` restricts the choice. A PGA/IK file is
    tried against a bound on every joint only when one probe at fine settings meets it (its worst
    point is usually far off). Without a target, ``settings`` are encoded as PGA/IK.

    ``on_trial(trial, planned)`` follows the searches' trials, numbered across both (see
    :data:`jaxmoc.rate.OnTrial`).

    ``shared_model`` (a :class:`~jaxmoc.pga.PoseModel` of clips of this skeleton, as a library
    shares it) replaces the clip's own pose model in PGA/IK files; files are then compared by
    their bytes less the shared model's (``shared_bytes``), what they cost in a library.

    Returns an :class:`~jaxmoc.codec.Encoded` or :class:`~jaxmoc.codec.BoundedEncoded` (both have
    ``data``, ``representation`` and ``encode_s``).
    """
    if not isinstance(motion, Motion):
        hint = f"jaxmoc.load({str(motion)!r})" if isinstance(motion, (str, os.PathLike)) else "jaxmoc.load(path)"
        raise JaxmocError(f"expected a jaxmoc.Motion (read one with {hint}), got {type(motion).__name__}")
    if representation not in REPRESENTATIONS:
        raise JaxmocError(f"representation must be one of {', '.join(REPRESENTATIONS)}, got {representation!r}")
    if settings is not None and not isinstance(settings, CodecSettings):
        raise JaxmocError(f"settings must be a jaxmoc.CodecSettings, got {type(settings).__name__}")
    settings = settings or CodecSettings()
    targets = dict(target_distortion=target_distortion, max_error_cm=max_error_cm,
                   max_end_joint_error_cm=max_end_joint_error_cm)
    check_limits(motion)  # a motion no file holds is refused before the targets' own checks
    check_targets(motion, **targets)
    if all(v is None for v in targets.values()):
        if representation == "bounded":
            raise JaxmocError("an error-bounded file needs a bound: give max_error_cm",
                              cli="an error-bounded file needs a bound: give --max-error-cm CM")
        return encode(motion, settings, shared_model=shared_model)
    candidates, refusals = [], []
    searches = [r for r in ("bounded", "pga") if representation in ("auto", r)]
    reported: dict[str, int] = {}  # trials each search has reported (a search that failed included)

    def follow(search: str):
        """``on_trial`` for one search: its trials numbered after those of the searches before it."""
        if on_trial is None:
            return None
        before = sum(reported.values())  # the searches run one after the other
        later = sum(PLANNED_TRIALS[r] for r in searches[searches.index(search) + 1:])

        def report(trial: dict, planned: int) -> None:
            reported[search] = trial["index"]
            on_trial({**trial, "index": before + trial["index"]}, before + planned + later)

        return report

    if representation in ("auto", "bounded"):
        try:
            candidates.append(choose_bound(motion, **targets, on_trial=follow("bounded")).encoded)
        except JaxmocError as e:
            if representation == "bounded":
                raise
            refusals.append(e)
    if representation == "auto" and candidates and shared_model is None and not _pga_could_be_smaller(
            motion, settings, set(fixed), len(candidates[0].data)):
        return candidates[0]  # the PGA/IK search cannot make a smaller file than the one in hand
    if representation == "pga" or (representation == "auto" and _pga_can_meet(motion, settings, max_error_cm, shared_model)):
        try:
            # a k whose smallest PGA/IK file is no smaller than the file in hand is not probed
            in_hand = min((len(c.data) - c.shared_bytes for c in candidates), default=None)
            pga = choose_settings(motion, target_distortion, max_end_joint_error_cm, settings, fixed=set(fixed),
                                  max_error_cm=max_error_cm, on_trial=follow("pga"), shared_model=shared_model,
                                  bytes_to_beat=in_hand).encoded
            if max_error_cm is None or _keeps_bound(motion, pga.data, max_error_cm):
                candidates.append(pga)
        except JaxmocError as e:
            if representation == "pga":
                raise
            refusals.append(e)
    if not candidates:
        raise refusals[0]
    return min(candidates, key=lambda e: len(e.data) - e.shared_bytes)


def check_target_values(**targets) -> None:
    """Refuse a target (``target_distortion=``, ...; None: not given) that is not a positive finite number."""
    from .errors import InvalidSettingsError

    for name, value in targets.items():
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (math.isfinite(value) and value > 0):
            flag = "--" + name.replace("_", "-")
            raise InvalidSettingsError(f"{name} must be a positive number, got {value!r}",
                                       cli=f"{flag} must be a positive number, got {value!r}")


def check_targets(motion: Motion, **targets) -> None:
    """Refuse, before any work, a target that is not a positive finite number, and a distortion
    target for a clip whose distortion is undefined (it does not move: DESIGN.md §4's denominator
    is about zero, see :func:`jaxmoc.metrics.spread_cm`)."""
    from .errors import InvalidMotionError
    from .kinematics import reference_positions
    from .metrics import MIN_SPREAD_CM, spread_cm

    check_target_values(**targets)
    if targets.get("target_distortion") is not None:
        spread = spread_cm(reference_positions(motion), motion.skeleton.cm_per_unit)
        if spread < MIN_SPREAD_CM:
            raise InvalidMotionError(
                f"this clip barely moves (its points spread {spread:.2g} cm about their mean, under {MIN_SPREAD_CM} cm): "
                "its distortion is undefined; give max_error_cm instead",
                cli=f"this clip barely moves (its points spread {spread:.2g} cm about their mean, under {MIN_SPREAD_CM} "
                    "cm): its distortion is undefined; give --max-error-cm CM instead")


def _keeps_bound(motion: Motion, data: bytes, max_error_cm: float, reference=None) -> bool:
    """Whether the file's decode keeps every point within the bound, measured as for error-bounded
    files (float64 FK, the decode tolerance kept in reserve); ``reference``: the motion's
    :func:`~jaxmoc.kinematics.reference_positions`, where already computed."""
    from .codec.bounded import DECODE_TOLERANCE_CM
    from .kinematics import reference_positions
    from .metrics import position_errors

    reference = reference_positions(motion) if reference is None else reference
    error = position_errors(reference, reference_positions(decode(data).motion), motion.skeleton.cm_per_unit)
    return error["max_cm"] <= max_error_cm - DECODE_TOLERANCE_CM


def _pga_could_be_smaller(motion: Motion, settings: CodecSettings, fixed: set, bytes_in_hand: int) -> bool:
    """Whether the PGA/IK search could write a file under ``bytes_in_hand`` (see
    :func:`jaxmoc.rate.smallest_pga_bytes`): where it could not, it is skipped, so a short clip,
    whose pose model alone outweighs its error-bounded file, compresses in a fraction of the time."""
    from .rate import smallest_pga_bytes

    smallest = smallest_pga_bytes(motion, settings, fixed)
    return smallest is None or smallest < bytes_in_hand


#: The PGA/IK probe against a bound on every point is not decoded where the pose model alone (the
#: clip's poses projected on it, no IK) leaves a point more than this many times the bound off:
#: on Table 1's ten clips the probe's worst point was 0.52-1.19 times the projection's (k = 12;
#: 4.4-69 cm), so at 4 times the probe would miss the bound by twice over. The probe's IK programs
#: take 1.3-1.5 s to load in a new process (1000-frame walk, 2026-12-24).
PROBE_SCREEN = 4.0


def _pga_can_meet(motion: Motion, settings: CodecSettings, max_error_cm: float | None, shared_model=None) -> bool:
    """Whether one PGA/IK decode at fine settings (with ``shared_model``, where given) keeps every
    point within ``max_error_cm`` (not decoded where :data:`PROBE_SCREEN` rules it out)."""
    from .codec.encoder import clip_model
    from .kinematics import reference_positions
    from .metrics import position_errors
    from .rate import projected_positions

    if not split_motion(motion).model_joints:  # a rigid object: nothing for a pose model
        return False
    if max_error_cm is None:
        return True
    model = clip_model(motion, settings, shared_model=shared_model)  # the probe's, as encode makes it
    reference = reference_positions(motion)
    kept = position_errors(reference, projected_positions(motion, model), motion.skeleton.cm_per_unit)
    if kept["max_cm"] > PROBE_SCREEN * max_error_cm:
        return False
    encoded = encode(motion, probe_settings(settings), positions=reference, full_model=model, shared_model=shared_model)
    return _keeps_bound(motion, encoded.data, max_error_cm, reference=reference)


def probe_settings(settings: CodecSettings) -> CodecSettings:
    """The PGA/IK probe against a bound on every point: ``settings`` at fine steps, dense end
    joints, no dropped levels."""
    return dataclasses.replace(settings, end_joints="dense", position_step_cm=0.2, root_step_cm=0.2,
                               rotation_step_deg=0.2, drop_levels=0)


def compress(motion: Motion, settings: CodecSettings | None = None, *, target_distortion: float | None = None,
             max_error_cm: float | None = None, max_end_joint_error_cm: float | None = None,
             representation: str = "auto", **overrides) -> bytes:
    """Compress a motion to ``.jmoc`` bytes.

    With a target (``target_distortion``; ``max_error_cm``, every joint and End Site in every
    frame; ``max_end_joint_error_cm``), the smallest file meeting it on this clip, measured on the
    actual decode (see :func:`encode_motion`); explicit ``overrides`` (``CodecSettings`` fields) are
    kept fixed. Otherwise the settings (default :class:`CodecSettings`, with ``overrides``
    applied) are used as they are.
    """
    return encode_motion(motion, settings_with(settings, overrides), fixed=set(overrides),
                         target_distortion=target_distortion, max_error_cm=max_error_cm,
                         max_end_joint_error_cm=max_end_joint_error_cm, representation=representation).data


def evaluate(motion: Motion, settings: CodecSettings | None = None, *, target_distortion: float | None = None,
             max_error_cm: float | None = None, max_end_joint_error_cm: float | None = None,
             representation: str = "auto", timing: bool = True, on_trial: OnTrial | None = None,
             **overrides) -> dict:
    """Compress and decompress in memory; return all measures (DESIGN.md §4) and timings.

    With a target, ``rate_control_s`` is the search's time; a chosen PGA/IK file is encoded once
    more so that ``encode_s`` is one encode's time (an error-bounded file's ``encode_s`` is its
    closed loop). With ``timing``, the decode runs twice: ``compile_s`` is the first decode's extra
    time (tracing and compiling, or loading from the persistent cache) and ``decode_ms_per_frame``
    the second's time per frame.
    """
    base = settings_with(settings, overrides)
    start = time.perf_counter()
    rate_s = 0.0
    targets = dict(target_distortion=target_distortion, max_error_cm=max_error_cm,
                   max_end_joint_error_cm=max_end_joint_error_cm)
    if any(v is not None for v in targets.values()):
        encoded = encode_motion(motion, base, fixed=set(overrides), representation=representation, on_trial=on_trial,
                                **targets)
        rate_s = time.perf_counter() - start
        if encoded.representation == "pga":
            encoded = encode(motion, encoded.settings)
    else:
        encoded = encode_motion(motion, base, representation=representation)
    t0 = time.perf_counter()
    decoded = decode(encoded.data)
    first = time.perf_counter() - t0
    result = measure(motion, encoded.data, decoded)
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
