"""Decoding groups of tracks in one pure JAX program: dequantized pyramid coefficients -> samples.

Jitted per shape, ``vmap``-able over clips of one length and skeleton, and differentiable in the
coefficients (a gradient with respect to a stored coefficient is how much each decoded sample moves).
"""

from __future__ import annotations

import functools

import jax

from .. import quaternions as quat
from ..pyramid import Pyramid, synthesize

__all__ = ["synthesize_group", "synthesize_groups"]


def synthesize_group(coarse: jax.Array, details: tuple[jax.Array, ...], length: int, space: str) -> jax.Array:
    """Tracks of one group from their coefficients.

    Args:
        coarse: ``(B, n_L, 3)`` coarsest samples: positions, or rotation vectors ``log q``.
        details: per level, coarsest first, ``(B, n_odd, 3)`` details (tangent vectors).
        length: samples of each track.
        space: ``"euclidean"`` or ``"quaternion"``.

    Returns:
        ``(B, length, 3)`` positions or ``(B, length, 4)`` unit quaternions.
    """
    if space == "quaternion":
        coarse = quat.exp(coarse)
    return jax.vmap(lambda c, d: synthesize(Pyramid(c, d, length, space)))(coarse, tuple(details))


@functools.partial(jax.jit, static_argnames=("length", "spaces"))
def synthesize_groups(coarse: tuple, details: tuple, length: int, spaces: tuple[str, ...]) -> tuple:
    """:func:`synthesize_group` for several groups at once (one executable per clip shape)."""
    return tuple(synthesize_group(c, d, length, s) for c, d, s in zip(coarse, details, spaces))
