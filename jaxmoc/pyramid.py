"""Interpolatory multiscale pyramids for curves in R^d and on the unit quaternions.

After Rahman et al. 2005 (DESIGN.md §3). Level ``l`` of a curve ``x_0 .. x_{N-1}`` keeps every
``2^l``-th sample. Going one level finer, every new (odd) sample is *predicted* from the coarser
samples by 4-point Deslauriers-Dubuc interpolation (weights -1/16, 9/16, 9/16, -1/16), done in the
tangent space at the coarse sample to its left: ``Exp_b(sum_m w_m Log_b(c_m))``. The *detail* is the
correction, a tangent vector at the prediction (``x - pred`` in R^d, ``log(pred^-1 x)`` on quaternions).

The ``"chordal"`` space (error-bounded files of format version 4) codes the finest
:data:`CHORDAL_LEVELS` levels of unit quaternions with no trigonometry: the prediction is the same
weighted sum taken in R^4 (each neighbour on the base's hemisphere) and projected back to the
sphere, and the detail is the Gibbs vector of ``pred^-1 x`` (:func:`jaxmoc.quaternions.gibbs`);
its coarser levels are coded as in the tangent space (:func:`level_space`). For samples a few
degrees apart the two agree to second order; a window's decode, which computes the finest levels
only, does three times less arithmetic and no trigonometry past the ``exp`` of its coarsest
samples.
Near the ends the prediction drops to quadratic, linear or constant, so any length ``N >= 1`` works
and a full pyramid reconstructs exactly.

Analysis runs from coarse to fine and predicts from the *reconstructed* coarser samples, so when
details are quantized (or levels dropped) the error of every sample is that of its own detail and
does not pile up across levels.

All functions take one track ``(N, D)``; ``jax.vmap`` runs many tracks at once. Shapes depend only
on ``N`` and the number of levels, so they are static under ``jit``. Without quantization the
transform is differentiable in the samples; rounding has zero gradient. Given NumPy arrays, the
same code runs in NumPy (no compilation: the encoder's analysis of one clip, and tests over every
length, use that).
"""

from __future__ import annotations

import functools
import math
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import quaternions as quat
from .errors import InvalidMotionError

__all__ = ["Pyramid", "analyze", "synthesize", "max_levels", "level_sizes", "drop_finest", "from_codes", "Space",
           "predict", "log_at", "exp_at", "interleave", "quantize", "odd_frames", "prepare", "quantize_coarsest",
           "span_sizes", "synthesize_span", "ROTATION_SPACES", "CHORDAL_LEVELS", "level_space"]

Space = Literal["euclidean", "quaternion", "chordal"]

#: The spaces whose samples are unit quaternions: the tangent-space predictor with rotation-vector
#: details, and the chordal predictor with Gibbs-vector details (see the module doc).
ROTATION_SPACES = ("quaternion", "chordal")

#: The levels the chordal space predicts chordally, the finest: its coarser levels are predicted in
#: the tangent space, as ``"quaternion"`` (their samples are far apart, where the chord strays from
#: the geodesic; a decoder synthesizes them once per clip, not per window).
CHORDAL_LEVELS = 4


def level_space(space: str, level: int) -> str:
    """The space level ``level``'s odd samples (0 = finest) are predicted and corrected in."""
    return "quaternion" if space == "chordal" and level >= CHORDAL_LEVELS else space


def max_levels(length: int) -> int:
    """The most levels a curve of ``length`` samples has (the coarsest level then has 1 sample)."""
    if length < 1:
        raise InvalidMotionError("a curve needs at least one sample")
    return int(math.ceil(math.log2(length))) if length > 1 else 0


def level_sizes(length: int, levels: int) -> list[int]:
    """Samples at levels ``0 .. levels`` (finest first): ``N, ceil(N/2), ...``."""
    if not 0 <= levels <= max_levels(length):
        raise ValueError(f"levels must be in 0..{max_levels(length)} for {length} samples, got {levels}")
    sizes = [length]
    for _ in range(levels):
        sizes.append((sizes[-1] + 1) // 2)
    return sizes


@functools.lru_cache(maxsize=1024)
def _stencil(coarse: int, odd: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(odd, 4)`` into the coarse samples and weights ``(odd, 4)`` predicting each odd sample.

    Odd sample ``m`` lies between coarse samples ``m`` and ``m + 1``. Cubic (4-point) inside,
    quadratic next to an end, linear when only 2 coarse samples exist, linear extrapolation past
    the last coarse sample (even ``N``), constant when only one sample exists.
    """
    idx = np.zeros((odd, 4), np.int32)
    w = np.zeros((odd, 4), np.float64)
    for m in range(odd):
        if m - 1 >= 0 and m + 2 < coarse:
            idx[m], w[m] = [m - 1, m, m + 1, m + 2], [-1 / 16, 9 / 16, 9 / 16, -1 / 16]
        elif m + 1 < coarse and coarse >= 3:
            if m == 0:
                idx[m, :3], w[m, :3] = [0, 1, 2], [3 / 8, 6 / 8, -1 / 8]
            else:
                idx[m, :3], w[m, :3] = [m - 1, m, m + 1], [-1 / 8, 6 / 8, 3 / 8]
        elif m + 1 < coarse:
            idx[m, :2], w[m, :2] = [m, m + 1], [0.5, 0.5]
        elif m - 1 >= 0:
            idx[m, :2], w[m, :2] = [m - 1, m], [-0.5, 1.5]
        else:
            idx[m, 0], w[m, 0] = m, 1.0
    idx.setflags(write=False)
    w.setflags(write=False)
    return idx, w


def log_at(space, base, x):
    """The detail reaching ``x`` from ``base``: ``x - base`` in R^d, ``log(base^-1 x)`` on
    quaternions, the Gibbs vector of ``base^-1 x`` in the chordal space."""
    if space == "euclidean":
        return x - base
    if space == "chordal":
        return quat.gibbs(quat.multiply(quat.conjugate(base), x))
    return quat.rminus(x, base)


def exp_at(space, base, v):
    """``base`` moved by the detail ``v`` (the inverse of :func:`log_at`, up to the sign of a
    quaternion)."""
    if space == "euclidean":
        return base + v
    if space == "chordal":
        xp = quat.array_namespace(base, v)
        half = xp.stack(quat.half_gibbs_parts(tuple(v[..., i] for i in range(3))), axis=-1)
        return quat.normalize(quat.multiply(base, half))
    return quat.rplus(base, v)


def predict(space: str, coarse: jax.Array, odd: int) -> jax.Array:
    """Predicted odd samples ``(odd, ..., D)`` from ``(K, ..., D)`` coarse samples (the middle axes
    are tracks coded together)."""
    idx, w = _stencil(coarse.shape[0], odd)
    return _predict_rows(space, coarse, idx, w, np.minimum(np.arange(odd), coarse.shape[0] - 1))


def _predict_rows(space: str, coarse: jax.Array, idx: np.ndarray, w: np.ndarray, base_index: np.ndarray) -> jax.Array:
    """Odd samples predicted from ``coarse`` with stencil rows ``idx``/``w`` ``(odd, 4)``, in the
    tangent space at ``coarse[base_index]``."""
    xp = quat.array_namespace(coarse)
    base = coarse[base_index]
    if space == "chordal":
        neighbours = coarse[idx]  # (odd, 4, ..., 4)
        weights = xp.asarray(w, dtype=coarse.dtype).reshape(w.shape + (1,) * (coarse.ndim - 1))
        facing = xp.sum(neighbours * base[:, None], axis=-1, keepdims=True) >= 0
        return quat.normalize(xp.sum(xp.where(facing, weights, -weights) * neighbours, axis=1))
    tangent = log_at(space, base[:, None], coarse[idx])  # (odd, 4, ..., D)
    # one track keeps its own contraction: the same arithmetic, to the bit, as files written before
    spec = "om,omd->od" if tangent.ndim == 3 else "om,om...->o..."
    return exp_at(space, base, xp.einsum(spec, xp.asarray(w, dtype=coarse.dtype), tangent))


def odd_frames(length: int, level: int) -> np.ndarray:
    """Indices into the finest level of level ``level``'s odd samples (its details): ``(2m + 1) 2^level``."""
    return np.arange(2**level, length, 2 ** (level + 1))


def interleave(coarse: jax.Array, odd: jax.Array, length: int) -> jax.Array:
    """One level finer: the coarse samples at even positions, ``odd`` between them, ``length`` in all."""
    xp = quat.array_namespace(coarse, odd)
    k = odd.shape[0]
    pairs = xp.stack([coarse[:k], odd], axis=1).reshape((2 * k,) + coarse.shape[1:])
    return xp.concatenate([pairs, coarse[k:]], axis=0)[:length]


#: Largest magnitude of a quantized value: more means an absurd value or step.
MAX_CODE = 2**40


def quantize(x, step):
    """``(integer codes, dequantized values)`` of ``x`` rounded to multiples of ``step``."""
    xp = quat.array_namespace(x)
    codes = xp.round(x / step)
    if xp is np and codes.size and not (np.all(np.isfinite(codes)) and np.abs(codes).max() <= MAX_CODE):
        raise InvalidMotionError(f"a value does not quantize at step {np.min(step):.3g} (it is not finite, or more than "
                                 f"{MAX_CODE:.0e} steps): check the motion's values and the steps")
    # NumPy codes (the encoder's) are int64 so no absurd value wraps; jax.numpy keeps its int32
    return codes.astype(np.int64 if xp is np else xp.int32), codes * step


def prepare(x, space: str):
    """Samples as :func:`analyze` codes them: quaternions normalised and made sign-continuous."""
    if space in ROTATION_SPACES:
        return quat.make_continuous(quat.normalize(x), axis=0)
    if space != "euclidean":
        raise ValueError(f"space must be 'euclidean', 'quaternion' or 'chordal', got {space!r}")
    return x


def quantize_coarsest(coarse, space: str, step):
    """``(codes, dequantized samples)`` of the coarsest level: positions as they are, rotations as
    rotation vectors ``log q``."""
    if space == "euclidean":
        return quantize(coarse, step)
    codes, rotvec = quantize(quat.log(coarse), step)
    return codes, quat.exp(rotvec)


class Pyramid(eqx.Module):
    """A curve as coarsest samples plus details, coarsest level first.

    Attributes:
        coarse: ``(n_L, D)`` samples of the coarsest level (points: positions or quaternions).
        details: per level from coarsest to finest, ``(n_odd, d)`` tangent vectors (``d = D`` in R^d,
            3 on quaternions); a dropped level holds zeros.
        length: ``N``, samples of the finest level (static).
        space: ``"euclidean"``, ``"quaternion"`` or ``"chordal"`` (static).
    """

    coarse: jax.Array
    details: tuple[jax.Array, ...]
    length: int = eqx.field(static=True)
    space: str = eqx.field(static=True)

    @property
    def levels(self) -> int:
        return len(self.details)


def analyze(
    x: jax.Array,
    levels: int | None = None,
    space: Space = "euclidean",
    *,
    drop: int = 0,
    coarse_step: float | None = None,
    detail_step: float | None = None,
):
    """Pyramid of one track ``(N, D)``, or of tracks ``(N, B, D)`` coded together; returns
    ``(pyramid, codes)``.

    Args:
        x: samples; unit quaternions ``(N, 4)`` in a rotation space (they are normalised and
            made sign-continuous first; a non-unit input is normalised, a zero one gives NaN).
            With tracks on a middle axis, the steps may be ``(B, 1)`` arrays, one per track.
        levels: number of detail levels, ``0 .. max_levels(N)`` (default: all).
        drop: the finest ``drop`` levels get no details (zeros): the paper's compression.
        coarse_step: quantization step of the coarsest samples (file units; radians of the
            rotation vector ``log q`` for quaternions), or ``None`` for none.
        detail_step: quantization step of the details, or ``None``.

    Returns:
        The (dequantized) pyramid, and when a step is given, the integer codes as
        ``(coarse_codes, detail_codes)`` (``None`` entries where that part is not quantized).
    """
    n = x.shape[0]
    levels = max_levels(n) if levels is None else levels
    sizes = level_sizes(n, levels)
    if not 0 <= drop <= levels:
        raise ValueError(f"drop must be in 0..{levels}, got {drop}")
    x = prepare(x, space)
    coarse_true = x[:: 2**levels]
    coarse_codes = None
    if coarse_step is None:
        coarse = coarse_true
    else:
        coarse_codes, coarse = quantize_coarsest(coarse_true, space, coarse_step)
    current = coarse
    details, detail_codes = [], []
    for level in range(levels - 1, -1, -1):
        fine = x[:: 2**level]
        odd_true = fine[1::2]
        here = level_space(space, level)
        pred = predict(here, current, odd_true.shape[0])
        if level < drop:
            d = quat.array_namespace(x).zeros(odd_true.shape[:-1] + (3 if space in ROTATION_SPACES else x.shape[-1],),
                                              x.dtype)
            codes = None
        else:
            d = log_at(here, pred, odd_true)
            codes = None
            if detail_step is not None:
                codes, d = quantize(d, detail_step)
        details.append(d)
        detail_codes.append(codes)
        current = interleave(current, exp_at(here, pred, d), sizes[level])
    pyramid = Pyramid(coarse, tuple(details), n, space)
    quantized = coarse_step is not None or detail_step is not None
    return pyramid, ((coarse_codes, tuple(detail_codes)) if quantized else None)


def synthesize(pyramid: Pyramid, finest: int = 0) -> jax.Array:
    """Rebuild the ``(N, D)`` track from its pyramid (exact inverse of a lossless :func:`analyze`).
    ``finest``: the level of a larger pyramid the samples are (its coarser levels alone given)."""
    sizes = level_sizes(pyramid.length, pyramid.levels)
    current = pyramid.coarse
    for i, d in enumerate(pyramid.details):
        level = pyramid.levels - 1 - i
        here = level_space(pyramid.space, level + finest)
        pred = predict(here, current, d.shape[0])
        current = interleave(current, exp_at(here, pred, d), sizes[level])
    return current


def window_ranges(length: int, levels: int, start: int, stop: int) -> list[tuple[int, int]]:
    """Per level, finest (0) to coarsest, the sample range ``[lo, hi)`` that frames
    ``[start, stop)`` of the finest level need: each level's odd samples are predicted from at
    most the coarse samples ``m - 1 .. m + 2``, its even samples are coarse samples."""
    if not 0 <= start < stop <= length:
        raise ValueError(f"frames [{start}, {stop}) are not inside 0..{length}")
    sizes = level_sizes(length, levels)
    ranges = [(start, stop)]
    for level in range(1, levels + 1):
        lo, hi = ranges[-1]
        ranges.append((max(0, lo // 2 - 1), min(sizes[level], (hi + 1) // 2 + 2)))
    return ranges


def synthesize_window(pyramid: Pyramid, start: int, stop: int) -> jax.Array:
    """Samples ``[start, stop)`` of :func:`synthesize`'s track, computing only the samples of each
    level that they need (the same arithmetic per sample, so the same values)."""
    xp = quat.array_namespace(pyramid.coarse, *pyramid.details)
    sizes = level_sizes(pyramid.length, pyramid.levels)
    ranges = window_ranges(pyramid.length, pyramid.levels, start, stop)
    lo, hi = ranges[-1]
    current = pyramid.coarse[lo:hi]
    for i, d in enumerate(pyramid.details):
        level = pyramid.levels - 1 - i
        (flo, fhi), (clo, chi) = ranges[level], ranges[level + 1]
        fine = np.arange(flo, fhi)
        even, odd = fine[fine % 2 == 0] // 2, fine[fine % 2 == 1] // 2
        idx, w = _stencil(sizes[level + 1], d.shape[0])
        neighbours = np.clip(idx[odd] - clo, 0, chi - clo - 1)  # zero-weight entries may fall outside
        here = level_space(pyramid.space, level)
        pred = _predict_rows(here, current, neighbours, w[odd], np.minimum(odd, sizes[level + 1] - 1) - clo)
        values = xp.concatenate([current[even - clo], exp_at(here, pred, d[odd])], axis=0)
        order = np.argsort(np.concatenate([np.flatnonzero(fine % 2 == 0), np.flatnonzero(fine % 2 == 1)]))
        current = values[order]
    return current


def span_sizes(window: int, levels: int) -> tuple[int, ...]:
    """Samples :func:`synthesize_span` computes per level, finest (0) to coarsest, for ``window``
    frames: even counts, ``window + 1`` or more at level 0 (the span starts on an even frame) and
    each coarser level half the finer one plus the stencil's reach (DESIGN.md §5b). They depend on
    the window and the level count alone, not on the clip or where the window starts."""
    sizes = [2 * ((window + 2) // 2)]
    for _ in range(levels):
        sizes.append(2 * ((sizes[-1] // 2 + 6) // 2))  # the finer span's half, its 3 shifts and 4 neighbours
    return tuple(sizes)  # coarse enough, every level takes one size (12 from 16 frames up)


def _stencil_weights(m: jax.Array, coarse: jax.Array, dtype) -> jax.Array:
    """:func:`_stencil`'s weights over coarse samples ``m - 1 .. m + 2`` for odd samples ``m``
    between ``coarse`` (a traced count) samples: ``(len(m), 4)``, the rule chosen by data (cubic,
    quadratic at the start or the end, linear, linear extrapolation, constant)."""
    cubic = (m >= 1) & (m + 2 < coarse)
    quadratic = ~cubic & (m + 1 < coarse) & (coarse >= 3)
    linear = ~cubic & ~quadratic & (m + 1 < coarse)
    extrapolate = ~cubic & ~quadratic & ~linear & (m >= 1)
    start = quadratic & (m == 0)
    end = quadratic & (m != 0)
    constant = ~(cubic | quadratic | linear | extrapolate)
    rules = [(cubic, (-1 / 16, 9 / 16, 9 / 16, -1 / 16)), (start, (0, 3 / 8, 6 / 8, -1 / 8)),
             (end, (-1 / 8, 6 / 8, 3 / 8, 0)), (linear, (0, 0.5, 0.5, 0)), (extrapolate, (-0.5, 1.5, 0, 0)),
             (constant, (0, 1, 0, 0))]
    return sum(jnp.where(rule[:, None], jnp.asarray(w, dtype), jnp.zeros((), dtype)) for rule, w in rules)


def _span_firsts(length, start, levels: int, xp):
    """Per level, finest first, the first sample of the span :func:`synthesize_rows` computes, and
    the samples per level of a clip of ``length`` frames."""
    counts = [(length + (2**level - 1)) >> level for level in range(levels + 1)]

    def even_floor(x):
        return x - (x & 1)

    # each level's span starts on an even sample (even and odd samples then alternate in a fixed
    # pattern) and one coarse sample left of what the finer span needs, so that the finer span's
    # first coarse neighbour sits 0, 1 or 2 samples into it: three static shifts, no gather
    firsts = [even_floor(xp.maximum(start, 0))]
    for _ in range(levels):
        firsts.append(even_floor(xp.maximum(firsts[-1] // 2 - 1, 0)))
    return firsts, counts


def span_rows(length, start, window: int, levels: int, offsets=None, xp=jnp):
    """The rows :func:`synthesize_rows` reads for frames ``[start, start + window)`` of a clip of
    ``length`` frames stored at ``offsets`` (see :func:`synthesize_span`): ``(coarse rows
    (W_L,), [detail rows (W_l / 2,) per level, coarsest first])``, int32, in NumPy or JAX
    (``xp``), and with leading batch axes where ``length``, ``start`` and ``offsets`` have them.
    Rows past the clip's samples repeat its last one (padding, never used for its frames)."""
    sizes = span_sizes(window, levels)
    length = xp.asarray(length, xp.int32)[..., None]
    start = xp.asarray(start, xp.int32)[..., None]
    offsets = (xp.zeros(length.shape[:-1] + (levels + 1,), xp.int32) if offsets is None
               else xp.asarray(offsets, xp.int32))
    firsts, counts = _span_firsts(length, start, levels, xp)
    coarse = offsets[..., :1] + xp.clip(firsts[levels] + xp.arange(sizes[levels]), 0, counts[levels] - 1)
    details = []
    for i in range(levels):
        level = levels - 1 - i
        m = firsts[level] // 2 + xp.arange(sizes[level] // 2)
        odd = counts[level] - counts[level + 1]
        details.append(offsets[..., i + 1 : i + 2] + xp.clip(m, 0, xp.maximum(odd - 1, 0)))
    return coarse.astype(xp.int32), [d.astype(xp.int32) for d in details]


def synthesize_span(coarse: jax.Array, details: tuple[jax.Array, ...], length, start, window: int, space: str,
                    offsets=None) -> jax.Array:
    """Samples ``[start, start + window)`` of :func:`synthesize`'s track(s), with the clip's
    length and the window's start as *data*: one traced program serves every clip length and
    start for a given ``window``, level count and array sizes (DESIGN.md §5b). Pure JAX,
    ``vmap``-able over windows and clips, differentiable in the coefficients.

    Args:
        coarse: ``(P, ..., D)`` coarsest-level samples (points: positions, or unit quaternions;
            tracks coded together on the middle axes), the clip's ``ceil(length / 2^L)`` first;
            other rows (padding, other clips) are never read as this clip's.
        details: per level, coarsest first, ``(Q_l, ..., d)`` details, the clip's odd samples first.
        length: the clip's frames ``N`` (an int or a traced int32 scalar).
        start: the window's first frame (int or traced); ``start + window`` may pass ``length``
            (the samples past it are padding, meaningless).
        window: frames returned (static).
        space: ``"euclidean"``, ``"quaternion"`` or ``"chordal"`` (static).
        offsets: optional ``(L + 1,)`` int32 rows where the clip starts in ``coarse`` (entry 0)
            and in each level's details (coarsest first): many clips stored end to end.

    Returns:
        ``(window, ..., D)`` samples: :func:`synthesize`'s arithmetic per sample (the same values
        to float rounding).
    """
    coarse_rows, detail_rows = span_rows(length, start, window, len(details), offsets)
    return synthesize_rows(jnp.take(coarse, coarse_rows, axis=0),
                           tuple(jnp.take(d, r, axis=0) for d, r in zip(details, detail_rows)),
                           length, start, window, space)


def synthesize_rows(coarse: jax.Array, details: tuple[jax.Array, ...], length, start, window: int,
                    space: str) -> jax.Array:
    """:func:`synthesize_span` from the rows :func:`span_rows` names, gathered already (the
    decoders gather them on the host, so that their programs do not depend on how many
    coefficients a store holds): ``coarse`` ``(W_L, ..., D)``, ``details`` per level coarsest
    first ``(W_l / 2, ..., d)``."""
    levels = len(details)
    sizes = span_sizes(window, levels)  # finest first
    length = jnp.asarray(length, jnp.int32)
    start = jnp.asarray(start, jnp.int32)
    firsts, counts = _span_firsts(length, start, levels, jnp)
    # computed on component-major arrays (D, n, ...) (see quaternions.product): XLA's CPU code runs
    # several times faster than on a trailing axis of 4
    current = jnp.moveaxis(coarse, -1, 0)

    def log_at_(space, base, x):
        if space == "quaternion":
            return jnp.stack(quat.rminus_parts(tuple(x), tuple(base)))
        return x - base

    def exp_at_(space, base, v):
        if space == "quaternion":
            return jnp.stack(quat.rplus_parts(tuple(base), tuple(v)))
        return base + v

    def predicted(space, neighbours, weights):
        """The odd samples' prediction from coarse neighbours ``m - 1 .. m + 2``: in the tangent
        space at ``m`` (the base's own tangent is zero: three logs, not four), or, in the chordal
        space, their weighted sum in R^4 each on the base's hemisphere (left unnormalised: the
        detail's product is normalised once)."""
        base = neighbours[1]
        if space == "chordal":
            out = weights[1][None] * base
            for k in (0, 2, 3):
                facing = jnp.sum(neighbours[k] * base, axis=0, keepdims=True) >= 0
                out = out + jnp.where(facing, weights[k][None], -weights[k][None]) * neighbours[k]
            return out
        return exp_at_(space, base, sum(weights[k][None] * log_at_(space, base, neighbours[k]) for k in (0, 2, 3)))

    def corrected(space, pred, d):
        """The odd samples: the prediction moved by their details ``d`` (component-major)."""
        if space == "chordal":
            return jnp.stack(quat.normalize_parts(quat.product(tuple(pred), quat.half_gibbs_parts(tuple(d)))))
        return exp_at_(space, pred, d)

    def finer(space, current, d, first, below, coarse_count):
        """One level finer: ``2 * len(d)`` samples from the span at ``below`` (``current``)."""
        half = d.shape[0]
        m = first // 2 + jnp.arange(half)  # the odd samples, and the coarse samples before them
        shift = first // 2 - below  # 0 (at the clip's start), 1 or 2
        padded = jnp.concatenate([current[:, :1], current], axis=1)  # neighbour m - 1 of sample 0 (weight 0)
        shifted = jnp.where(shift == 0, padded[:, : half + 4],
                            jnp.where(shift == 1, padded[:, 1 : half + 5], padded[:, 2 : half + 6]))
        neighbours = [shifted[:, k : k + half] for k in range(4)]  # coarse samples m - 1 .. m + 2
        base = neighbours[1]
        weights = _stencil_weights(m, coarse_count, coarse.dtype).T  # (4, half)
        weights = weights.reshape(weights.shape + (1,) * (coarse.ndim - 2))
        odd = corrected(space, predicted(space, neighbours, weights), jnp.moveaxis(d, -1, 0))
        return jnp.stack([base, odd], axis=2).reshape((base.shape[0], 2 * half) + base.shape[2:])

    def converged(level):
        """Whether the step making ``level`` keeps the spans' common coarse size, in and out."""
        return sizes[level] == sizes[level + 1] == sizes[-1]

    made = list(range(levels - 1, -1, -1))  # the levels each step makes, coarse to fine
    at = 0
    while at < levels:
        level = made[at]
        step_space = level_space(space, level)
        # a run of steps of one shape and one space: one scanned step (XLA compiles one body for them)
        run = 1
        while (at + run < levels and converged(level) and converged(made[at + run])
               and level_space(space, made[at + run]) == step_space):
            run += 1
        if run > 1:
            order = made[at : at + run]

            def step(current, level_data, step_space=step_space):
                return finer(step_space, current, *level_data), None

            current, _ = jax.lax.scan(step, current, (jnp.stack(details[at : at + run]),
                                                      jnp.stack([firsts[lv] for lv in order]),
                                                      jnp.stack([firsts[lv + 1] for lv in order]),
                                                      jnp.stack([counts[lv + 1] for lv in order])))
        else:
            current = finer(step_space, current, details[at], firsts[level], firsts[level + 1], counts[level + 1])
        at += run
    out = jnp.moveaxis(current, 0, -1)
    return jax.lax.dynamic_slice_in_dim(out, start - firsts[0], window, axis=0)


def drop_finest(pyramid: Pyramid, count: int) -> Pyramid:
    """The pyramid with the details of its finest ``count`` levels set to zero."""
    keep = pyramid.levels - count
    details = tuple(d if i < keep else d * 0 for i, d in enumerate(pyramid.details))
    return Pyramid(pyramid.coarse, details, pyramid.length, pyramid.space)


def _eager_exp(rotvecs: np.ndarray) -> np.ndarray:
    """JAX's float32 :func:`~jaxmoc.quaternions.exp` of NumPy rotation vectors ``(n, ..., 3)``,
    run op by op as earlier versions decoded them (the IK that follows starts from these bits), on
    rows padded to a power of two: JAX's eager elementwise operations give the same bits at any
    shape, so a process compiles them once a bucket of lengths, not once a length."""
    from .cache import length_bucket

    n = rotvecs.shape[0]
    padded = np.concatenate([rotvecs, np.zeros((length_bucket(n, 16) - n,) + rotvecs.shape[1:], rotvecs.dtype)])
    return np.asarray(quat.exp(jax.device_put(padded)))[:n]


def from_codes(
    coarse: jax.Array,
    detail_codes: tuple[jax.Array | None, ...],
    length: int,
    space: Space,
    coarse_step: float | None,
    detail_step: float | None,
    dimension: int = 3,
) -> Pyramid:
    """Rebuild a pyramid from stored codes (the decoder's side of :func:`analyze`).

    ``coarse`` holds integer codes when ``coarse_step`` is given (rotation vectors for quaternions),
    else the samples themselves. ``detail_codes`` lists levels coarsest first; ``None`` marks a
    dropped level. ``dimension`` is the tangent dimension of a dropped level's zeros.

    Values are dequantized in float32. JAX codes give a float32 JAX pyramid (traceable); NumPy
    codes the same values as a float64 NumPy pyramid, computed in NumPy but for the exponential of
    quaternion coarse samples (JAX's float32 ``exp``, so the values, and the IK decode that follows,
    are those of earlier versions bit for bit), so nothing else compiles in a new process.
    """
    numpy = quat.array_namespace(coarse, *(c for c in detail_codes if c is not None)) is np
    xp = np if numpy else jnp
    levels = len(detail_codes)
    sizes = level_sizes(length, levels)
    if coarse_step is not None:
        coarse = xp.asarray(coarse, xp.float32) * coarse_step
        if space in ROTATION_SPACES:
            coarse = _eager_exp(coarse) if numpy else quat.exp(coarse)
    else:
        coarse = xp.asarray(coarse, xp.float32)
    details = []
    for i, codes in enumerate(detail_codes):
        odd = sizes[levels - 1 - i] - sizes[levels - i]
        if codes is None:
            details.append(xp.zeros((odd, dimension), xp.float32))
        else:
            c = xp.asarray(codes, xp.float32)
            details.append(c * detail_step if detail_step is not None else c)
    if numpy:
        return Pyramid(np.asarray(coarse, np.float64), tuple(np.asarray(d, np.float64) for d in details), length, space)
    return Pyramid(jnp.asarray(coarse, jnp.float32), tuple(details), length, space)
