"""The top-level entry points: compress, decompress, evaluate.

This module sits above rate control (:mod:`jaxmoc.rate`) and the codec (:mod:`jaxmoc.codec`) and
holds the one dispatch between them: a target (distortion, end-joint error) runs rate control,
no target encodes with the settings as given.
"""

from __future__ import annotations

import dataclasses
import time

from .codec import CodecSettings, Encoded, decode, decompress, encode
from .evaluation import measure
from .rate import choose_settings
from .skeleton import Motion

__all__ = ["compress", "decompress", "encode_motion", "evaluate", "settings_with"]


def settings_with(settings: CodecSettings | None, overrides: dict) -> CodecSettings:
    """``settings`` (default :class:`CodecSettings`) with ``overrides`` (field: value) applied."""
    base = settings or CodecSettings()
    return dataclasses.replace(base, **overrides) if overrides else base


def encode_motion(motion: Motion, settings: CodecSettings | None = None, *, fixed=frozenset(),
                  target_distortion: float | None = None, max_error_cm: float | None = None) -> Encoded:
    """Encode ``motion``: rate control when a target is given (fields in ``fixed`` kept as in
    ``settings``), else :func:`jaxmoc.codec.encode` with ``settings`` as they are."""
    settings = settings or CodecSettings()
    if target_distortion is None and max_error_cm is None:
        return encode(motion, settings)
    return choose_settings(motion, target_distortion, max_error_cm, settings, fixed=set(fixed)).encoded


def compress(motion: Motion, settings: CodecSettings | None = None, *, target_distortion: float | None = None,
             max_error_cm: float | None = None, **overrides) -> bytes:
    """Compress a motion to ``.jmoc`` bytes.

    With ``target_distortion`` (and/or ``max_error_cm`` on end joints), rate control picks the
    smallest file meeting it on this clip, measured on the actual decode (:mod:`jaxmoc.rate`);
    explicit ``overrides`` (``CodecSettings`` fields) are kept fixed. Otherwise the settings (default
    :class:`CodecSettings`, with ``overrides`` applied) are used as they are.
    """
    return encode_motion(motion, settings_with(settings, overrides), fixed=set(overrides),
                         target_distortion=target_distortion, max_error_cm=max_error_cm).data


def evaluate(motion: Motion, settings: CodecSettings | None = None, *, target_distortion: float | None = None,
             max_error_cm: float | None = None, timing: bool = True, **overrides) -> dict:
    """Compress and decompress in memory; return all measures (DESIGN.md §4) and timings.

    With a target, ``rate_control_s`` is the search's time and the chosen settings are encoded
    once more so that ``encode_s`` is one encode's time. With ``timing``, the decode runs twice:
    ``compile_s`` is the first decode's extra time (tracing and compiling the IK, or loading it from
    the persistent cache) and ``decode_ms_per_frame`` the second's time per frame.
    """
    base = settings_with(settings, overrides)
    start = time.perf_counter()
    rate_s = 0.0
    if target_distortion is not None or max_error_cm is not None:
        chosen = encode_motion(motion, base, fixed=set(overrides), target_distortion=target_distortion,
                               max_error_cm=max_error_cm)
        rate_s = time.perf_counter() - start
        base = chosen.settings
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
