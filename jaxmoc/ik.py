"""Inverse kinematics in geodesic coordinates: the decoder's last stage (DESIGN.md §3).

Per frame, find the PGA coordinates ``t`` whose pose puts the end joints on their targets:

    minimise  sum_e |FK(root_t, p(t))_e - target_e|^2 / h^2  +  lambda^2 |t / sigma|^2

with ``h`` the skeleton height (so tolerances are relative to body size), ``sigma`` the PGA
standard deviations and ``lambda`` an optional pull toward the mean pose. The solve is
``optimistix.least_squares`` with Levenberg-Marquardt, Jacobians by forward-mode autodiff, vmapped
over the frames of fixed-size chunks so one compiled executable serves clips of any length.

Coarse to fine (the default): every ``stride``-th frame is solved from ``t = 0``, their
coordinates are interpolated linearly to every frame, and all frames are then refined from there
with a small step budget. A vmapped solve runs until its slowest frame is done, so a good start
for every frame saves more than it costs.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import lineax as lx
import optimistix as optx

from .kinematics import Kinematics
from .pga import PoseModel

__all__ = ["IKOptions", "IKResult", "solve_ik", "end_point_residual", "CONVERGED", "MAX_STEPS", "NONFINITE", "INVALID_TARGET", "STATUS_NAMES"]

CONVERGED, MAX_STEPS, NONFINITE, INVALID_TARGET = 0, 1, 2, 3
STATUS_NAMES = {CONVERGED: "converged", MAX_STEPS: "max steps", NONFINITE: "non-finite", INVALID_TARGET: "invalid target"}


@dataclasses.dataclass(frozen=True)
class IKOptions:
    """Settings of the IK solve (hashable: they select the compiled executable).

    Attributes:
        rtol, atol: Levenberg-Marquardt tolerances (on ``t`` and on residuals in skeleton heights).
        max_steps: step budget of a cold solve (from ``t = 0``) or of a solve from a given ``t0``.
        prior: ``lambda``, weight of the pull toward the mean pose (0: none).
        stride: coarse-to-fine key-frame spacing; 1 solves every frame from ``t = 0``.
        refine_steps: step budget of the refinement of all frames after interpolation. When it
            equals ``key_steps`` both stages share one executable (tracing an optimistix solve
            costs seconds on every new process, even with the compilation cache).
        chunk: frames per compiled solve (the last chunk is padded).
        jac: ``"fwd"`` or ``"bwd"`` autodiff for the Jacobian (forward measured faster: k < 3E).
        linear_solver: ``"cholesky"`` (normal equations, k x k) or ``"qr"`` (optimistix's default).
        key_steps: step budget of the key-frame solve in coarse-to-fine mode; a key frame still
            unconverged then goes on converging in the refinement.
        polish_rounds: after the refinement, up to this many more rounds of ``refine_steps``
            for the frames that have not converged yet (only those frames are solved again).
    """

    rtol: float = 1e-4
    atol: float = 1e-5
    max_steps: int = 100
    prior: float = 0.0
    stride: int = 8
    refine_steps: int = 3
    chunk: int = 256
    jac: str = "fwd"
    linear_solver: str = "cholesky"
    key_steps: int = 15
    polish_rounds: int = 0

    def solver_fields(self) -> tuple:
        """The fields that change the compiled solve (the rest only change how often it runs)."""
        return (self.rtol, self.atol, self.prior, self.jac, self.linear_solver)


class IKResult(eqx.Module):
    """Per-frame output of :func:`solve_ik`.

    Attributes:
        t: ``(T, k)`` geodesic coordinates.
        rotations: ``(T, J, 4)`` local rotations of every joint (root from the given trajectory).
        status: ``(T,)`` int: 0 converged, 1 max steps reached, 2 non-finite, 3 invalid target.
        residual: ``(T,)`` RMS end-joint distance to the targets, file units.
        steps: ``(T,)`` LM steps taken (cold solve for key frames plus refinement).
    """

    t: jax.Array
    rotations: jax.Array
    status: jax.Array
    residual: jax.Array
    steps: jax.Array


def end_point_residual(t, model: PoseModel, kin: Kinematics, end_points: tuple[int, ...], fixed_joints, scale: float,
                       prior: float, root_p, root_q, target, translations=None) -> jax.Array:
    """The IK residual of one frame, ``(3E,)`` (plus ``(k,)`` prior terms when ``prior > 0``).

    ``(FK(root_p, p(t))_e - target_e) / scale`` for the end points ``e``, then ``prior * t / sigma``
    (``sigma`` the PGA standard deviations). ``root_q`` is ``(F, 4)``, the rotations of ``fixed_joints``.
    """
    rotations = model.full_rotations(t, root_q, fixed_joints)
    positions = kin.positions(root_p, rotations, translations)[np.asarray(end_points)]
    r = ((positions - target) / scale).reshape(-1)
    if prior:
        sigma = jnp.sqrt(jnp.maximum(model.variances, 1e-12))
        r = jnp.concatenate([r, prior * t / sigma])
    return r


def _residual_fn(model: PoseModel, kin: Kinematics, end_points: tuple[int, ...], fixed_joints, scale, prior):
    def residual(t, args):
        root_p, root_q, target, translations = args
        return end_point_residual(t, model, kin, end_points, fixed_joints, scale, prior, root_p, root_q, target,
                                  translations)

    return residual


@eqx.filter_jit
def _solve_chunk(model, kin, end_points, fixed_joints, scale, solver_fields: tuple, max_steps, t0, root_p, root_q,
                 targets, translations):
    """vmapped LM over one chunk: ``(C, k)`` starts -> values, status, steps."""
    rtol, atol, prior, jac, linear_solver = solver_fields
    residual = _residual_fn(model, kin, end_points, fixed_joints, scale, prior)
    linear = lx.Normal(lx.Cholesky()) if linear_solver == "cholesky" else lx.QR()
    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol, linear_solver=linear)
    valid = (jnp.all(jnp.isfinite(targets), axis=(-1, -2)) & jnp.all(jnp.isfinite(root_p), -1)
             & jnp.all(jnp.isfinite(root_q), axis=(-1, -2)))

    def one(t_start, p, q, target, tr, ok):
        # An invalid frame is solved against its own start pose (zero residual) so no NaN spreads.
        safe_p = jnp.where(ok, p, 0.0)
        safe_q = jnp.where(ok, q, jnp.array([1.0, 0.0, 0.0, 0.0], q.dtype))
        own = kin.positions(safe_p, model.full_rotations(t_start, safe_q, fixed_joints), tr)[np.asarray(end_points)]
        safe_target = jnp.where(ok, target, own)
        sol = optx.least_squares(residual, solver, t_start, args=(safe_p, safe_q, safe_target, tr),
                                 max_steps=max_steps, throw=False, options={"jac": jac})
        value = sol.value
        finite = jnp.all(jnp.isfinite(value))
        status = jnp.where(sol.result == optx.RESULTS.successful, CONVERGED,
                           jnp.where(sol.result == optx.RESULTS.nonlinear_max_steps_reached, MAX_STEPS, NONFINITE))
        status = jnp.where(finite, status, NONFINITE)
        status = jnp.where(ok, status, INVALID_TARGET)
        value = jnp.where(finite & ok, value, t_start)
        return value, status, sol.stats["num_steps"]

    tr_axis = None if translations is None else 0
    return jax.vmap(one, in_axes=(0, 0, 0, 0, tr_axis, 0))(t0, root_p, root_q, targets, translations, valid)


@eqx.filter_jit
def _finish(model, kin, end_points, fixed_joints, t, root_p, root_q, targets, translations):
    rotations = model.full_rotations(t, root_q, fixed_joints)
    positions = kin.positions(root_p, rotations, translations)[..., np.asarray(end_points), :]
    rms = jnp.sqrt(jnp.mean(jnp.sum((positions - targets) ** 2, -1), -1))
    return rotations, rms


def _chunked(fn, arrays, chunk):
    """Apply ``fn`` to fixed-size chunks of the leading axis, padding the last by repetition."""
    n = arrays[0].shape[0]
    outputs = []
    for start in range(0, n, chunk):
        stop = min(start + chunk, n)
        pad = chunk - (stop - start)
        part = [None if a is None else jnp.concatenate([a[start:stop], jnp.repeat(a[stop - 1 : stop], pad, 0)])
                if pad else (None if a is None else a[start:stop]) for a in arrays]
        out = fn(*part)
        outputs.append([o[: stop - start] for o in out])
    return [jnp.concatenate(parts) for parts in zip(*outputs)]


def _interpolate(key_t: jax.Array, key_index: np.ndarray, n: int) -> jax.Array:
    """Piecewise-linear interpolation of key-frame coordinates to all ``n`` frames."""
    frames = np.arange(n)
    right = np.clip(np.searchsorted(key_index, frames, side="right"), 1, len(key_index) - 1)
    left = right - 1
    if len(key_index) == 1:
        return jnp.repeat(key_t[:1], n, axis=0)
    span = key_index[right] - key_index[left]
    w = np.clip((frames - key_index[left]) / span, 0.0, 1.0)[:, None].astype(np.float32)
    return key_t[left] * (1 - w) + key_t[right] * w


def solve_ik(
    model: PoseModel,
    kinematics: Kinematics,
    end_points: tuple[int, ...],
    root_positions: jax.Array,
    root_rotations: jax.Array,
    targets: jax.Array,
    *,
    height: float,
    fixed_joints: tuple[int, ...] = (0,),
    options: IKOptions = IKOptions(),
    t0: jax.Array | None = None,
    translations: jax.Array | None = None,
) -> IKResult:
    """Solve IK for every frame of a clip.

    Args:
        model: the pose model (``k`` geodesics over the skeleton's inner joints).
        kinematics: the skeleton's FK structure.
        end_points: indices of the end points among the ``M`` points (joints, then End Sites).
        root_positions: ``(T, 3)``; targets: ``(T, E, 3)`` file units.
        root_rotations: ``(T, 4)`` root rotations, or ``(T, F, 4)`` rotations of ``fixed_joints``
            (the joints the model leaves out, default the root alone).
        height: the skeleton height in file units (residual scale).
        options: solver settings (see :class:`IKOptions`).
        t0: optional ``(T, k)`` start; replaces the coarse-to-fine start.
        translations: optional ``(T, J, 3)`` local joint translations (files animating inner offsets).
    """
    root_positions = jnp.asarray(root_positions, jnp.float32)
    root_rotations = jnp.asarray(root_rotations, jnp.float32)
    if root_rotations.ndim == 2:
        root_rotations = root_rotations[:, None, :]
    targets = jnp.asarray(targets, jnp.float32)
    fixed_joints = tuple(int(j) for j in fixed_joints)
    n = targets.shape[0]
    k = model.k
    end_points = tuple(int(e) for e in end_points)
    scale = float(height)
    # One executable (chunk size, refine_steps) serves every stage: tracing an optimistix solve
    # costs seconds even when the persistent cache holds its compiled code.
    chunk = min(options.chunk, _bucket(n))

    def solve(max_steps, start, p, q, tgt, tr):
        return _chunked(
            lambda s, a, b, c, d: _solve_chunk(model, kinematics, end_points, fixed_joints, scale,
                                               options.solver_fields(), max_steps, s, a, b, c, d),
            [start, p, q, tgt, tr], chunk)

    if t0 is not None:
        t, status, steps = solve(options.max_steps, jnp.asarray(t0, jnp.float32), root_positions, root_rotations,
                                 targets, translations)
    elif options.stride <= 1 or n <= 2:
        t, status, steps = solve(options.max_steps, jnp.zeros((n, k), jnp.float32), root_positions, root_rotations,
                                 targets, translations)
    else:
        keys = np.unique(np.append(np.arange(0, n, options.stride), n - 1))
        key_tr = None if translations is None else translations[keys]
        key_t, _, key_steps = solve(options.key_steps, jnp.zeros((len(keys), k), jnp.float32),
                                    root_positions[keys], root_rotations[keys], targets[keys], key_tr)
        start = _interpolate(key_t, keys, n)
        t, status, steps = solve(options.refine_steps, start, root_positions, root_rotations, targets, translations)
        steps = steps.at[keys].add(key_steps)

    def polish(t, status, steps, frames):
        for _ in range(options.polish_rounds):
            again = frames[np.asarray(status)[frames] == MAX_STEPS]
            if not len(again):
                break
            tr = None if translations is None else translations[again]
            t_again, s_again, n_again = solve(options.refine_steps, t[again], root_positions[again],
                                              root_rotations[again], targets[again], tr)
            t, status, steps = t.at[again].set(t_again), status.at[again].set(s_again), steps.at[again].add(n_again)
        return t, status, steps

    t, status, steps = polish(t, status, steps, np.arange(n))
    rotations, rms = _finish(model, kinematics, end_points, fixed_joints, t, root_positions, root_rotations, targets,
                             translations)
    return IKResult(t, rotations, status, rms, steps)


def _bucket(n: int) -> int:
    """Chunk sizes come in powers of two from 64, so short clips do not compile a 512-frame solve."""
    return max(64, 1 << max(0, math.ceil(math.log2(max(n, 1)))))
