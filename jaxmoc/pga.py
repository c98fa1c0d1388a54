"""Principal Geodesic Analysis of inner-joint rotations (DESIGN.md §3): the pose model.

A pose of the ``n`` inner joints (every joint but the root) is a point of SO(3)^n. The model is the
intrinsic mean ``mu`` and ``k`` principal geodesics ``v_j`` (orthonormal in R^{3n}, leading
eigenvectors of the second moment of the tangent vectors ``log(mu^-1 q)`` at the mean), and a pose
is rebuilt from ``k`` coordinates ``t`` as

* ``"product"`` (the paper's form): ``p(t) = mu . exp(t_1 v_1) . exp(t_2 v_2) ... exp(t_k v_k)``;
* ``"sum"``: ``p(t) = mu . exp(sum_j t_j v_j)``, cheaper, equal to first order in ``t``.

Everything here is a pure function of arrays: jit-, vmap- and grad-able in the mean, the
geodesics and ``t``.
"""

from __future__ import annotations

from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import quaternions as quat
from .cache import executable, length_bucket
from .errors import InvalidMotionError
from .skeleton import Motion

__all__ = ["PoseModel", "intrinsic_mean", "tangent_vectors", "fit_pga", "fit_pga_padded", "tangent_moments", "MOMENT_CHUNK"]

Form = Literal["product", "sum"]


@jax.jit
def intrinsic_mean(rotations: jax.Array, tolerance: float = 1e-6, max_iterations: int = 50,
                   weights: jax.Array | None = None) -> jax.Array:
    """Karcher mean per joint of ``(T, n, 4)`` rotations -> ``(n, 4)``.

    Starts from the sign-aligned chordal mean and iterates ``mu <- mu exp(mean_t log(mu^-1 q_t))``
    until the largest step is below ``tolerance`` radians or ``max_iterations`` is reached. Sign
    flips (``q`` vs ``-q``) in the input do not matter: ``log`` takes the ``w >= 0`` hemisphere.
    ``weights`` ``(T,)`` (default all 1) weight the frames: weight 0 leaves a frame out, so that
    clips padded to one length share one program.
    """
    w = jnp.ones(rotations.shape[:1], rotations.dtype) if weights is None else weights
    total = jnp.sum(w)
    aligned = jnp.where(jnp.sum(rotations * rotations[:1], -1, keepdims=True) < 0, -rotations, rotations)
    mu0 = quat.normalize(jnp.sum(w[:, None, None] * aligned, axis=0))

    def step(state):
        mu, _, i = state
        delta = jnp.sum(w[:, None, None] * quat.rminus(rotations, mu), axis=0) / total
        return quat.rplus(mu, delta), jnp.max(jnp.abs(delta)), i + 1

    def keep_going(state):
        _, size, i = state
        return (size > tolerance) & (i < max_iterations)

    mu, _, _ = jax.lax.while_loop(keep_going, step, (mu0, jnp.asarray(jnp.inf, rotations.dtype), 0))
    return mu


def tangent_vectors(mean: jax.Array, rotations: jax.Array) -> jax.Array:
    """``log(mu_i^-1 q_i)`` per joint: ``(n, 4), (..., n, 4) -> (..., n, 3)``."""
    return quat.rminus(rotations, mean)


@jax.jit
def fit_pga(rotations: jax.Array, weights: jax.Array | None = None):
    """Mean ``(n, 4)``, eigenvectors ``(3n, n, 3)`` (descending) and eigenvalues ``(3n,)`` of PGA
    of ``(T, n, 4)`` rotations (``weights`` ``(T,)``: see :func:`intrinsic_mean`)."""
    w = jnp.ones(rotations.shape[:1], rotations.dtype) if weights is None else weights
    mean = intrinsic_mean(rotations, weights=w)
    u = tangent_vectors(mean, rotations).reshape(rotations.shape[0], -1)
    # Second moment about zero, not the covariance: the mean is already the origin of the tangent space.
    moment = (u * w[:, None]).T @ u / jnp.sum(w)
    values, vectors = jnp.linalg.eigh(moment)
    values, vectors = values[::-1], vectors[:, ::-1]
    return mean, vectors.T.reshape(-1, rotations.shape[1], 3), jnp.maximum(values, 0.0)


def fit_pga_padded(rotations) -> tuple:
    """:func:`fit_pga` of ``(T, n, 4)`` NumPy rotations padded to a power of two of frames (at
    least 64; past 2^14 frames a multiple of 4096; the padding weighs 0), so that clips of every
    length share a few programs: compiled
    per length, the fit took 0.47 s for each clip of a folder of short clips (2-core CPU)."""
    rotations = np.asarray(rotations, np.float32)
    frames = rotations.shape[0]
    # powers of two up to 2^14 frames, then multiples of 4096 (at most a quarter more memory)
    bucket = length_bucket(frames, 64) if frames <= 2**14 else -(-frames // 4096) * 4096
    padded = np.concatenate([rotations, np.repeat(rotations[-1:], bucket - frames, axis=0)])
    weights = (np.arange(bucket) < frames).astype(np.float32)
    # stored, so that a new process loads the traced fit (tracing it took 0.85 s of a short clip's
    # first compress); called on NumPy arrays, which the exported signature takes as they are
    fit = executable("pga.fit_pga", fit_pga, (padded, weights))
    return tuple(fit(padded, weights))


#: Frames per call in :func:`tangent_moments`: one compiled shape per joint count, whatever the
#: clip's length (a shape per length would compile once per clip of a library).
MOMENT_CHUNK = 512


@jax.jit
def _chunk_moments(mean: jax.Array, rotations: jax.Array, weights: jax.Array):
    u = tangent_vectors(mean, rotations).reshape(rotations.shape[0], -1)
    weighted = u * weights[:, None]
    return jnp.sum(weighted, axis=0), weighted.T @ u


def tangent_moments(mean, rotations) -> tuple[np.ndarray, np.ndarray, int]:
    """The sufficient statistics of PGA about ``mean``: ``(sum_t u_t (3n,), sum_t u_t u_t^T
    (3n, 3n), T)`` in float64, ``u_t = log(mean^-1 q_t)`` flattened, for ``(n, 4)`` mean and
    ``(T, n, 4)`` rotations.

    Statistics of several clips add up, so a model of many clips is fitted without holding them
    in one place (:meth:`PoseModel.from_moments`; the Karcher step is ``mean <- mean
    exp(sum / T)``). Computed in float32 over :data:`MOMENT_CHUNK` frames at a time and summed
    in float64.
    """
    rotations = np.asarray(rotations, np.float32)
    frames, n = rotations.shape[:2]
    mean = jnp.asarray(mean, jnp.float32)
    total, moment = np.zeros(3 * n), np.zeros((3 * n, 3 * n))
    for start in range(0, frames, MOMENT_CHUNK):
        chunk = rotations[start:start + MOMENT_CHUNK]
        used = chunk.shape[0]
        padded = np.concatenate([chunk, np.broadcast_to(np.float32([1, 0, 0, 0]), (MOMENT_CHUNK - used, n, 4))])
        weights = (np.arange(MOMENT_CHUNK) < used).astype(np.float32)
        s, m = _chunk_moments(mean, jnp.asarray(padded), jnp.asarray(weights))
        total += np.asarray(s, np.float64)
        moment += np.asarray(m, np.float64)
    return total, moment, frames


class PoseModel(eqx.Module):
    """PGA pose model of a skeleton's inner joints.

    Attributes:
        mean: ``(n, 4)`` intrinsic mean rotation of each inner joint.
        geodesics: ``(k, n, 3)`` principal geodesic directions, orthonormal as ``(k, 3n)``.
        variances: ``(k,)`` second moment of the data along each geodesic (rad^2).
        total_variance: sum of all ``3n`` eigenvalues (for explained variance).
        joints: skeleton indices of the ``n`` inner joints (static).
        form: ``"product"`` or ``"sum"`` (static), the map from coordinates to poses.
    """

    mean: jax.Array
    geodesics: jax.Array
    variances: jax.Array
    total_variance: jax.Array
    joints: tuple[int, ...] = eqx.field(static=True)
    form: str = eqx.field(static=True, default="sum")

    @classmethod
    def fit(
        cls,
        motion: Motion | jax.Array,
        k: int | None = None,
        variance: float | None = None,
        form: Form = "sum",
        joints: tuple[int, ...] | None = None,
    ) -> "PoseModel":
        """Fit the model to a clip.

        Args:
            motion: a :class:`Motion` (the root is left out) or ``(T, n, 4)`` inner-joint rotations.
            joints: with a Motion, the joints to model (default: all but the root).
            k: number of geodesics. Clamped to ``3n``; geodesics past the data's rank have zero variance.
            variance: alternatively, the smallest ``k`` whose explained-variance fraction reaches this.
            form: ``"sum"`` or ``"product"``, see the module docstring.

        With neither ``k`` nor ``variance``, all ``3n`` geodesics are kept (lossless up to float error).
        """
        if form not in ("product", "sum"):
            raise ValueError(f"form must be 'product' or 'sum', got {form!r}")
        if isinstance(motion, Motion):
            joints = tuple(range(1, motion.skeleton.num_joints)) if joints is None else tuple(joints)
            rotations = motion.rotations[:, list(joints)]
        else:
            rotations = np.asarray(motion)
            joints = tuple(range(1, rotations.shape[1] + 1))
        if rotations.ndim != 3 or rotations.shape[-1] != 4 or rotations.shape[0] == 0 or rotations.shape[1] == 0:
            raise InvalidMotionError(f"expected (T >= 1, n >= 1, 4) rotations, got {rotations.shape}")
        if not np.all(np.isfinite(rotations)):
            raise InvalidMotionError("rotations contain NaN or infinite values; clean the clip before fitting")
        # sliced and summed in NumPy: run eagerly in JAX, each operation compiled in every new process
        mean, vectors, values = (np.asarray(x) for x in fit_pga_padded(quat.normalize(rotations)))
        full = values.shape[0]
        if variance is not None:
            if not 0.0 < variance <= 1.0:
                raise ValueError(f"variance must be in (0, 1], got {variance}")
            fraction = np.asarray(_explained(values))
            k = int(np.searchsorted(fraction, variance - 1e-7) + 1)
        k = full if k is None else max(1, min(int(k), full))
        return cls(*jax.device_put([mean, vectors[:k], values[:k], values.sum(dtype=np.float32)]), joints, form)

    @classmethod
    def from_moments(cls, mean, moment, count: int, k: int, joints: tuple[int, ...], form: Form = "sum") -> "PoseModel":
        """The model of pooled data from its statistics at its mean (see :func:`tangent_moments`):
        ``(n, 4)`` mean, ``(3n, 3n)`` summed second moment over ``count`` frames; ``k`` leading
        geodesics, each signed so that its largest entry is positive (a sign the eigensolver
        leaves free, fixed so that the model does not depend on it)."""
        if form not in ("product", "sum"):
            raise ValueError(f"form must be 'product' or 'sum', got {form!r}")
        n = len(joints)
        values, vectors = np.linalg.eigh(np.asarray(moment, np.float64) / count)
        values, vectors = np.maximum(values[::-1], 0.0), vectors[:, ::-1].T
        vectors = vectors * np.where(vectors[np.arange(len(vectors)), np.abs(vectors).argmax(axis=1)] < 0, -1.0, 1.0)[:, None]
        k = max(1, min(int(k), 3 * n))
        return cls(jnp.asarray(np.asarray(mean), jnp.float32), jnp.asarray(vectors[:k].reshape(k, n, 3), jnp.float32),
                   jnp.asarray(values[:k], jnp.float32), jnp.asarray(values.sum(), jnp.float32), tuple(joints), form)

    @property
    def k(self) -> int:
        return self.geodesics.shape[0]

    @property
    def num_joints(self) -> int:
        return self.mean.shape[0]

    def explained_variance(self) -> jax.Array:
        """``(k,)`` cumulative fraction of the total variance kept by the first 1..k geodesics."""
        return _explained(self.variances, self.total_variance)

    def tangent(self, rotations: jax.Array) -> jax.Array:
        """``(..., n, 4)`` inner-joint rotations to flattened tangent vectors ``(..., 3n)``."""
        u = tangent_vectors(self.mean, rotations)
        return u.reshape(*u.shape[:-2], -1)

    @eqx.filter_jit  # one program a shape: run eagerly, dozens of small ones compiled in every process
    def encode(self, rotations: jax.Array, refine_steps: int = 0) -> jax.Array:
        """Geodesic coordinates ``(..., k)`` of ``(..., n, 4)`` poses by tangent projection.

        Exact (to float precision) for the ``"sum"`` form when the pose lies on the model's span.
        For the ``"product"`` form the projection is the first-order inverse, off by ``O(|t|^2)``;
        ``refine_steps`` fixed-point steps ``t <- t + V (u(q) - u(p(t)))`` (``u`` the tangent at the
        mean, ``V`` the geodesics) bring ``p(t)`` to the tangent projection of ``q``.
        """
        basis = self.geodesics.reshape(self.k, -1)
        target = self.tangent(rotations)
        t = target @ basis.T

        def refine(t, _):
            return t + (target - self.tangent(self.decode(t))) @ basis.T, None

        if refine_steps:
            t, _ = jax.lax.scan(refine, t, None, length=refine_steps)
        return t

    @eqx.filter_jit  # one program a shape: run eagerly, dozens of small ones compiled in every process
    def decode(self, t: jax.Array) -> jax.Array:
        """Poses ``(..., n, 4)`` from coordinates ``(..., k)`` in the model's form."""
        return jnp.vectorize(self._decode_one, signature="(k)->(n,q)")(t)

    def _decode_one(self, t: jax.Array) -> jax.Array:
        if self.form == "sum":
            return quat.multiply(self.mean, quat.exp(jnp.tensordot(t, self.geodesics, axes=1)))

        # A scan, not a Python loop: unrolled products of k exponentials blow up XLA (DESIGN.md §5).
        def apply(q, step):
            return quat.multiply(q, quat.exp(step)), None

        q, _ = jax.lax.scan(apply, self.mean, t[:, None, None] * self.geodesics)
        return q

    @eqx.filter_jit  # one program a shape: run eagerly, dozens of small ones compiled in every process
    def full_rotations(self, t: jax.Array, fixed_rotations: jax.Array, fixed_joints: tuple[int, ...] = (0,)) -> jax.Array:
        """``(..., J, 4)`` rotations of every joint: ``fixed_rotations (..., F, 4)`` of the
        ``fixed_joints`` (by default the root alone, ``(..., 4)`` accepted) and the decoded rest."""
        if fixed_rotations.ndim == t.ndim:
            fixed_rotations = fixed_rotations[..., None, :]
        parts = jnp.concatenate([fixed_rotations, self.decode(t)], axis=-2)
        order = np.argsort(np.asarray(tuple(fixed_joints) + tuple(self.joints)))
        return parts[..., order, :]

    def padded(self, k: int) -> "PoseModel":
        """The model with zero geodesics appended up to ``k`` (same poses; shares compiled solves)."""
        extra = k - self.k
        if extra <= 0:
            return self
        # NumPy for concrete arrays: an eager JAX concatenate would compile in every new process
        xp = jnp if isinstance(self.geodesics, jax.core.Tracer) else np
        geodesics, variances = xp.asarray(self.geodesics), xp.asarray(self.variances)
        zeros = xp.zeros((extra,) + geodesics.shape[1:], geodesics.dtype)
        place = jnp.asarray if xp is jnp else jax.device_put  # jnp.asarray of NumPy compiles a program a shape
        return PoseModel(self.mean, place(xp.concatenate([geodesics, zeros])),
                         place(xp.concatenate([variances, xp.zeros(extra, variances.dtype)])),
                         self.total_variance, self.joints, self.form)

    def project(self, rotations: jax.Array, refine_steps: int = 0) -> jax.Array:
        """``decode(encode(rotations, refine_steps))``: the model's pose nearest in the tangent space."""
        return self.decode(self.encode(rotations, refine_steps))

    def truncate(self, k: int) -> "PoseModel":
        """The same model with only its first ``k`` geodesics."""
        k = max(1, min(int(k), self.k))
        return PoseModel(self.mean, self.geodesics[:k], self.variances[:k], self.total_variance, self.joints, self.form)

    def with_form(self, form: Form) -> "PoseModel":
        return PoseModel(self.mean, self.geodesics, self.variances, self.total_variance, self.joints, form)


def _explained(values, total=None):
    total = jnp.sum(values) if total is None else total
    cumulative = jnp.cumsum(values)
    # Below ~1e-10 rad^2 the "variance" is float noise about the mean: nothing moves, all is explained.
    moving = total > 1e-10
    return jnp.where(moving, cumulative / jnp.where(moving, total, 1.0), 1.0)
