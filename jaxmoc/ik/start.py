"""Where each frame's IK solve starts: small strategies behind one interface.

A strategy is called with ``solve(max_steps, t_start, frames) -> (t, status, steps)`` (the
vmapped, chunked LM over the clip's frames, or over the subset ``frames`` indexes, on NumPy
arrays), the frame count and ``k``, and returns ``(t_start, max_steps, extra_steps)`` for the main
solve of every frame: the start coordinates ``(T, k)``, that solve's step budget, and the steps
already spent per frame ``(T,)`` (or 0). Strategies work in NumPy: between compiled solves, every
eager JAX operation would compile a small program of its own in each new process. A vmapped solve runs until its slowest frame is done, so a good start for every
frame saves more than it costs.
"""

from __future__ import annotations

import equinox as eqx
import numpy as np

__all__ = ["StartStrategy", "ColdStart", "GivenStart", "CoarseToFine", "interpolate_keys"]


class StartStrategy(eqx.Module):
    """Interface: ``strategy(solve, n, k, segments=None) -> (t_start (n, k), max_steps,
    extra_steps)``; ``segments``: the ``(start, stop)`` frames of each clip when several are
    solved together (a strategy that looks across frames keeps within each)."""

    def __call__(self, solve, n: int, k: int, segments=None):
        raise NotImplementedError


class ColdStart(StartStrategy):
    """Every frame from ``t = 0`` (the mean pose) with ``max_steps``."""

    max_steps: int = eqx.field(static=True)

    def __call__(self, solve, n: int, k: int, segments=None):
        return np.zeros((n, k), np.float32), self.max_steps, 0


class GivenStart(StartStrategy):
    """Every frame from given coordinates ``t0 (T, k)`` with ``max_steps``."""

    t0: np.ndarray
    max_steps: int = eqx.field(static=True)

    def __call__(self, solve, n: int, k: int, segments=None):
        return np.asarray(self.t0, np.float32), self.max_steps, 0


class CoarseToFine(StartStrategy):
    """Every ``stride``-th frame (and the last) solved from ``t = 0`` with ``key_steps``, their
    coordinates interpolated linearly to every frame, then ``refine_steps`` for all frames.

    ``segments`` (``(start, stop)`` pairs covering the ``n`` frames, default one) are clips solved
    together: each has key frames of its own and interpolates between them alone, as it would
    solved apart, and every clip's key frames go in one solve."""

    stride: int = eqx.field(static=True)
    key_steps: int = eqx.field(static=True)
    refine_steps: int = eqx.field(static=True)

    def __call__(self, solve, n: int, k: int, segments=None):
        segments = [(0, n)] if segments is None else segments
        if [a for a, _ in segments] != [0] + [b for _, b in segments[:-1]] or segments[-1][1] != n:
            raise ValueError(f"segments must cover frames 0..{n} in order, got {segments}")
        per_clip = [start + np.unique(np.append(np.arange(0, stop - start, self.stride), stop - start - 1))
                    for start, stop in segments]
        keys = np.concatenate(per_clip)
        key_t, _, key_steps = solve(self.key_steps, np.zeros((len(keys), k), np.float32), keys)
        extra = np.zeros((n,), key_steps.dtype)
        extra[keys] = key_steps  # keys are unique
        start_t = np.empty((n, k), key_t.dtype)
        first = 0
        for (start, stop), clip_keys in zip(segments, per_clip):
            start_t[start:stop] = interpolate_keys(key_t[first : first + len(clip_keys)], clip_keys - start, stop - start)
            first += len(clip_keys)
        return start_t, self.refine_steps, extra


def interpolate_keys(key_t: np.ndarray, key_index: np.ndarray, n: int) -> np.ndarray:
    """Piecewise-linear interpolation of key-frame coordinates ``(K, k)`` to all ``n`` frames."""
    frames = np.arange(n)
    right = np.clip(np.searchsorted(key_index, frames, side="right"), 1, len(key_index) - 1)
    left = right - 1
    if len(key_index) == 1:
        return np.repeat(key_t[:1], n, axis=0)
    span = key_index[right] - key_index[left]
    w = np.clip((frames - key_index[left]) / span, 0.0, 1.0)[:, None].astype(key_t.dtype)
    return key_t[left] * (1 - w) + key_t[right] * w
