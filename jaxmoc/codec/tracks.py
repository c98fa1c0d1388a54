"""Decoding groups of tracks in one pure JAX program: dequantized pyramid coefficients -> samples.

Jitted per shape, ``vmap``-able over clips of one length and skeleton, and differentiable in the
coefficients (a gradient with respect to a stored coefficient is how much each decoded sample moves).
"""

from __future__ import annotations

import functools

import jax

from .. import quaternions as quat
from ..pyramid import Pyramid, synthesize, synthesize_window

__all__ = ["synthesize_group", "synthesize_groups"]


def synthesize_group(coarse: jax.Array, details: tuple[jax.Array, ...], length: int, space: str,
                     frames: tuple[int, int] | None = None) -> jax.Array:
    """Tracks of one group from their coefficients (or only frames ``[a, b)`` of them, computing
    only the pyramid samples those frames need).

    Args:
        coarse: ``(B, n_L, 3)`` coarsest samples: positions, or rotation vectors ``log q``.
        details: per level, coarsest first, ``(B, n_odd, 3)`` details (tangent vectors).
        length: samples of each track.
        space: ``"euclidean"`` or ``"quaternion"``.

    Returns:
        ``(B, length, 3)`` positions or ``(B, length, 4)`` unit quaternions (``b - a`` samples
        with ``frames``).
    """
    if space == "quaternion":
        coarse = quat.exp(coarse)
    if frames is None:
        return jax.vmap(lambda c, d: synthesize(Pyramid(c, d, length, space)))(coarse, tuple(details))
    return jax.vmap(lambda c, d: synthesize_window(Pyramid(c, d, length, space), *frames))(coarse, tuple(details))


@functools.partial(jax.jit, static_argnames=("length", "spaces", "frames"))
def synthesize_groups(coarse: tuple, details: tuple, length: int, spaces: tuple[str, ...],
                      frames: tuple[int, int] | None = None) -> tuple:
    """:func:`synthesize_group` for several groups at once (one executable per clip shape and window)."""
    return tuple(synthesize_group(c, d, length, s, frames) for c, d, s in zip(coarse, details, spaces))
