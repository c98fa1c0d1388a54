"""Inverse kinematics in geodesic coordinates: the decoder's last stage (DESIGN.md §3).

Per frame, find the PGA coordinates ``t`` whose pose puts the end joints on their targets:

    minimise  sum_e |FK(root_t, p(t))_e - target_e|^2 / h^2  +  lambda^2 |t / sigma|^2

with ``h`` the skeleton height (so tolerances are relative to body size), ``sigma`` the PGA
standard deviations and ``lambda`` an optional pull toward the mean pose. The parts:

* :class:`EndPointResidual`: the residual of one frame (an ``equinox.Module``);
* :class:`IKSolver`: which ``optimistix`` Levenberg-Marquardt (tolerances, linear solve, Jacobian mode);
* :class:`StepBudget`: a least-squares solver that also stops after a step budget given as an
  array, so that every budget (key frames, refinement, polish) shares one executable;
* :func:`solve_frames`: the solver vmapped over a batch of frames (one executable per batch shape);
* :mod:`jaxmoc.ik.start`: where each frame starts (cold, given, coarse to fine);
* :func:`solve_ik`: a whole clip through fixed-size chunks (so one executable serves every
  length), a start strategy, and polish rounds for frames not yet converged. Outside a trace
  its chunks run one compiled executable from :func:`jaxmoc.cache.executable`, which a new
  process loads from the store beside the compilation cache instead of tracing it again.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jax.custom_derivatives import SymbolicZero

from ..cache import in_chunks, length_bucket, module_executable
from ..kinematics import Kinematics
from ..pga import PoseModel
from .options import CONVERGED, INVALID_TARGET, MAX_STEPS, NONFINITE, STEP_CAP, IKOptions, IKResult, IKSolver, Status
from .start import ColdStart

__all__ = ["IKOptions", "IKResult", "IKSolver", "StepBudget", "dense_jacobian", "EndPointResidual", "ClipResiduals", "Status",
           "solve_frames", "solve_ik", "solve_ik_clips",
           "end_point_residual", "CONVERGED", "MAX_STEPS", "NONFINITE", "INVALID_TARGET"]


class StepBudget(optx.AbstractLeastSquaresSolver):
    """``solver``, stopped after ``budget`` steps (a traced integer, not a static ``max_steps``).

    optimistix takes ``max_steps`` as a Python int, so each budget would be a program of its own,
    traced (seconds) and compiled apart. Here the budget is data: the loop's static bound is
    :data:`STEP_CAP`, and a solve that spends its budget unconverged ends with
    ``RESULTS.nonlinear_max_steps_reached``, taking exactly the steps ``max_steps=budget`` would.

    Attributes:
        solver: the least-squares solver that takes the steps.
        budget: ``()`` int, the most steps to take.
    """

    solver: optx.AbstractLeastSquaresSolver
    budget: jax.Array
    rtol: float = eqx.field(static=True)
    atol: float = eqx.field(static=True)
    norm: object = eqx.field(static=True)

    def __init__(self, solver, budget):
        self.solver, self.budget = solver, jnp.asarray(budget, jnp.int32)
        self.rtol, self.atol, self.norm = solver.rtol, solver.atol, solver.norm

    def init(self, fn, y, args, options, f_struct, aux_struct, tags):
        return self.solver.init(fn, y, args, options, f_struct, aux_struct, tags), jnp.array(0, jnp.int32)

    def step(self, fn, y, args, options, state, tags):
        inner, spent = state
        y, inner, aux = self.solver.step(fn, y, args, options, inner, tags)
        return y, (inner, spent + 1), aux

    def terminate(self, fn, y, args, options, state, tags):
        inner, spent = state
        done, result = self.solver.terminate(fn, y, args, options, inner, tags)
        out_of_steps = (spent >= self.budget) & jnp.invert(done) & (result == optx.RESULTS.successful)
        result = optx.RESULTS.where(out_of_steps, optx.RESULTS.nonlinear_max_steps_reached, result)
        return done | out_of_steps, result

    def postprocess(self, fn, y, aux, args, options, state, tags, result):
        return self.solver.postprocess(fn, y, aux, args, options, state[0], tags, result)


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


class EndPointResidual(eqx.Module):
    """The IK residual as a function ``(t, frame) -> (3E,)`` for optimistix (see
    :func:`end_point_residual`); ``frame`` is ``(root_p, root_q, target, translations)``."""

    model: PoseModel
    kinematics: Kinematics
    end_points: tuple[int, ...] = eqx.field(static=True)
    fixed_joints: tuple[int, ...] = eqx.field(static=True)
    scale: float = eqx.field(static=True)
    prior: float = eqx.field(static=True, default=0.0)

    def __call__(self, t, frame):
        root_p, root_q, target, translations = frame
        return end_point_residual(t, self.model, self.kinematics, self.end_points, self.fixed_joints, self.scale,
                                  self.prior, root_p, root_q, target, translations)

    def pose(self, t, root_p, root_q, translations=None) -> tuple[jax.Array, jax.Array]:
        """Local rotations ``(..., J, 4)`` and every point's position ``(..., M, 3)`` of the poses
        ``t`` (one frame, or frames along leading axes)."""
        rotations = self.model.full_rotations(t, root_q, self.fixed_joints)
        return rotations, self.kinematics.positions(root_p, rotations, translations)

    def end_positions(self, t, root_p, root_q, translations=None) -> jax.Array:
        """``(E, 3)`` end-point positions of the pose ``t`` on one frame."""
        return self.pose(t, root_p, root_q, translations)[1][np.asarray(self.end_points)]


class ClipResiduals(eqx.Module):
    """The IK residuals of ``G`` clips solved together, for frames that name their clip:
    ``(t, (root_p, root_q, target, translations, clip)) -> (3E,)``, each frame
    :func:`end_point_residual` with its clip's pose model, bone lengths and height.

    Attributes:
        model: a :class:`~jaxmoc.pga.PoseModel` whose arrays have a leading ``(G,)`` axis (the
            clips' models, padded to one ``k``); kinematics: the same of a
            :class:`~jaxmoc.kinematics.Kinematics` (one tree, each clip's offsets).
        scales: ``(G,)`` each clip's skeleton height, file units.
        end_points, fixed_joints, prior: what every clip shares (see :class:`EndPointResidual`).
    """

    model: PoseModel
    kinematics: Kinematics
    scales: jax.Array
    end_points: tuple[int, ...] = eqx.field(static=True)
    fixed_joints: tuple[int, ...] = eqx.field(static=True)
    prior: float = eqx.field(static=True, default=0.0)

    def clip(self, g):
        """``(model, kinematics, scale)`` of clip ``g`` (a traced index)."""
        def pick(a):
            return a[g]

        return jax.tree.map(pick, self.model), jax.tree.map(pick, self.kinematics), self.scales[g]

    def __call__(self, t, frame):
        root_p, root_q, target, translations, g = frame
        model, kinematics, scale = self.clip(g)
        return end_point_residual(t, model, kinematics, self.end_points, self.fixed_joints, scale, self.prior, root_p,
                                  root_q, target, translations)

    def pose(self, t, root_p, root_q, translations, g) -> tuple[jax.Array, jax.Array]:
        """Local rotations ``(J, 4)`` and every point's position ``(M, 3)`` of the pose ``t`` on one
        frame of clip ``g``."""
        model, kinematics, _ = self.clip(g)
        rotations = model.full_rotations(t, root_q, self.fixed_joints)
        return rotations, kinematics.positions(root_p, rotations, translations)

    def end_positions(self, t, root_p, root_q, translations, g) -> jax.Array:
        """``(E, 3)`` end-point positions of the pose ``t`` on one frame of clip ``g``."""
        return self.pose(t, root_p, root_q, translations, g)[1][np.asarray(self.end_points)]


def dense_jacobian(residual):
    """``residual`` (an equinox Module ``(t, args) -> r``, ``t`` of shape ``(k,)``) whose JVP in ``t``
    is a dense Jacobian.

    optimistix's forward mode hands lineax the *linearized* residual; the normal equations then
    evaluate it and its transpose once per coordinate, every step. Here the JVP builds the ``(R, k)``
    Jacobian once (``jax.jacfwd``, ``k`` forward passes batched) and applies it as a matrix, so
    lineax's products and transposes are matrix products: measured 1.6 times faster per LM step at
    k = 12 on a 31-joint skeleton, and 2.7 times faster to compile. The values are the same up to
    float32 rounding (an unconverged LM iterate can move by more). Tangents of the other arguments
    (``args``, or the residual's own arrays), when there are any, are added by ordinary forward mode.
    """
    return _DenseJacobian(residual)


class _DenseJacobian(eqx.Module):
    residual: object

    def __call__(self, t, args):
        return _dense_call(self.residual, t, args)


@jax.custom_jvp
def _dense_call(residual, t, args):
    return residual(t, args)


@functools.partial(_dense_call.defjvp, symbolic_zeros=True)
def _dense_call_jvp(primals, tangents):
    residual, t, args = primals
    d_residual, dt, d_args = tangents
    value = residual(t, args)
    out = jnp.zeros_like(value)
    if not isinstance(dt, SymbolicZero):
        out = out + jax.jacfwd(lambda u: residual(u, args))(t) @ dt
    others = [(x, dx) for x, dx in ((residual, d_residual), (args, d_args))]
    if any(not isinstance(leaf, SymbolicZero) for _, dx in others
           for leaf in jax.tree.leaves(dx, is_leaf=lambda z: isinstance(z, SymbolicZero))):
        def of_others(r, a):
            return r(t, a)

        primal_others = (residual, args)
        tangent_others = jax.tree.map(lambda z: None if isinstance(z, SymbolicZero) else z, (d_residual, d_args),
                                      is_leaf=lambda z: isinstance(z, SymbolicZero))
        out = out + eqx.filter_jvp(of_others, primal_others, tangent_others)[1]
    return value, out


@eqx.filter_jit
def solve_frames(residual: EndPointResidual, solver: IKSolver, max_steps, t0, root_p, root_q, targets,
                 translations=None, clips=None):
    """LM vmapped over a batch of frames: ``(C, k)`` starts -> ``(t (C, k), status (C,), steps (C,))``.

    Shapes: ``root_p (C, 3)``, ``root_q (C, F, 4)``, ``targets (C, E, 3)``, ``translations
    (C, J, 3)`` or None; ``max_steps`` the step budget (at most :data:`STEP_CAP`), an int or a ``()`` or ``(C,)`` int array
    (data, see :class:`StepBudget`: one executable per shape and solver, whatever the budget).
    ``status`` holds :class:`Status` values. A frame with a non-finite target or root is solved
    against its own start pose (zero residual), so no NaN spreads, and reported ``INVALID_TARGET``.
    With a :class:`ClipResiduals`, ``clips`` ``(C,)`` int names each frame's clip.
    """
    lm = solver.optimistix()
    budgets = jnp.broadcast_to(jnp.asarray(max_steps, jnp.int32), t0.shape[:1])
    valid = (jnp.all(jnp.isfinite(targets), axis=(-1, -2)) & jnp.all(jnp.isfinite(root_p), -1)
             & jnp.all(jnp.isfinite(root_q), axis=(-1, -2)))

    def one(t_start, p, q, target, tr, ok, budget, *clip):
        safe_p = jnp.where(ok, p, 0.0)
        safe_q = jnp.where(ok, q, jnp.array([1.0, 0.0, 0.0, 0.0], q.dtype))
        safe_target = jnp.where(ok, target, residual.end_positions(t_start, safe_p, safe_q, tr, *clip))
        fn, jac = (dense_jacobian(residual), "fwd") if solver.jac == "dense" else (residual, solver.jac)
        sol = optx.least_squares(fn, StepBudget(lm, budget), t_start, args=(safe_p, safe_q, safe_target, tr, *clip),
                                 max_steps=STEP_CAP, throw=False, options={"jac": jac})
        value = sol.value
        finite = jnp.all(jnp.isfinite(value))
        status = jnp.where(sol.result == optx.RESULTS.successful, CONVERGED,
                           jnp.where(sol.result == optx.RESULTS.nonlinear_max_steps_reached, MAX_STEPS, NONFINITE))
        status = jnp.where(finite, status, NONFINITE)
        status = jnp.where(ok, status, INVALID_TARGET)
        value = jnp.where(finite & ok, value, t_start)
        return value, status, sol.stats["num_steps"]

    tr_axis = None if translations is None else 0
    clip = () if clips is None else (clips,)
    return jax.vmap(one, in_axes=(0, 0, 0, 0, tr_axis, 0, 0) + (0,) * len(clip))(
        t0, root_p, root_q, targets, translations, valid, budgets, *clip)


def _finish(residual: EndPointResidual, t, root_p, root_q, targets, translations, clips=None):
    """Local rotations ``(C, J, 4)`` of the solved poses and their RMS end-point distance ``(C,)``
    (``clips``: each frame's clip, with a :class:`ClipResiduals`)."""
    if clips is not None:
        rotations, positions = jax.vmap(residual.pose, in_axes=(0, 0, 0, None if translations is None else 0, 0))(
            t, root_p, root_q, translations, clips)
    else:
        rotations, positions = residual.pose(t, root_p, root_q, translations)
    positions = positions[..., np.asarray(residual.end_points), :]
    return rotations, jnp.sqrt(jnp.mean(jnp.sum((positions - targets) ** 2, -1), -1))


def _compiled(name: str, body, residual: EndPointResidual, args: tuple, static=()):
    """``body(residual, *args)`` as one stored executable for these arguments' shapes (see
    :func:`jaxmoc.cache.module_executable`; ``static``: the solver). Returns a function of
    ``args`` giving NumPy arrays."""
    return module_executable(name, body, residual, args, static)


def _is_traced(tree) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(tree))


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
    """Solve IK for every frame of a clip (the decoder's driver: NumPy between compiled chunks).

    Every chunk of every stage runs one executable (:func:`solve_frames` with the budget as data),
    loaded from the executable store when a process has built it before. Arrays must be concrete:
    under ``jit`` or ``grad``, call :func:`solve_frames` (or use :mod:`jaxmoc.research`).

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

    Returns an :class:`IKResult` of NumPy arrays.
    """
    if _is_traced((model, kinematics, root_positions, root_rotations, targets, t0, translations)):
        raise TypeError("solve_ik runs compiled executables on concrete arrays; under jit or grad call "
                        "jaxmoc.ik.solve_frames (or use jaxmoc.research)")
    with jax.enable_x64(True):  # the solve in float64: see SOLVE_DTYPE
        result = _solve_ik(_in_solve_dtype(model), _in_solve_dtype(kinematics), end_points, root_positions,
                           root_rotations, targets, height, fixed_joints, options, t0, translations)
    return _handed_on(result)


def _handed_on(result: IKResult, frames=slice(None)) -> IKResult:
    """``result`` (or its ``frames``) as the solve hands it on: in float32, what the rest of the
    decoder computes in (a value's float32 rounding is the same on every machine), arrays of its own."""
    return IKResult(result.t[frames].astype(np.float32), result.rotations[frames].astype(np.float32),
                    result.status[frames].copy(), result.residual[frames].astype(np.float32),
                    result.steps[frames].copy())


#: What the decoder's IK solves in. The IK has a null space (5 end points, k coordinates): in
#: float32, the rounding of another CPU's code (SSE4.2 against AVX2, say) sends Levenberg-Marquardt
#: to other poses with the same end points, up to 3 cm apart on the walk; in float64 decodes agree
#: within 1e-4 cm across XLA's CPU code paths (measured 3.4e-5 cm on the version-1 fixture), at no
#: measurable cost in decode time on the CPU (0.12 against 0.15 ms/frame for the walk, k = 12).
SOLVE_DTYPE = np.float64


def _in_solve_dtype(tree):
    """``tree`` (a PoseModel, a Kinematics; concrete) with its float32 arrays in :data:`SOLVE_DTYPE`,
    converted in NumPy and placed with ``device_put`` (the same values; an eager JAX conversion, or
    ``jnp.asarray`` of a NumPy array, compiles a program a shape in every new process)."""
    return jax.tree.map(lambda a: jax.device_put(np.asarray(a, SOLVE_DTYPE)) if eqx.is_array(a) and a.dtype == jnp.float32
                        else a, tree)


def _solve_ik(model, kinematics, end_points, root_positions, root_rotations, targets, height, fixed_joints, options,
              t0, translations) -> IKResult:
    """:func:`solve_ik` in :data:`SOLVE_DTYPE` (called with 64-bit types enabled)."""
    residual = EndPointResidual(model, kinematics, tuple(int(e) for e in end_points),
                                tuple(int(j) for j in fixed_joints), float(height), options.prior)
    return _drive(residual, options, model.k, *_frames_in_solve_dtype(root_positions, root_rotations, targets,
                                                                       translations), t0)


def _frames_in_solve_dtype(root_positions, root_rotations, targets, translations) -> tuple:
    """The per-frame arrays as the solve takes them: NumPy in :data:`SOLVE_DTYPE`, root rotations
    ``(T, F, 4)``."""
    F = SOLVE_DTYPE
    root_rotations = np.asarray(root_rotations, F)
    if root_rotations.ndim == 2:
        root_rotations = root_rotations[:, None, :]
    return (np.asarray(root_positions, F), root_rotations, np.asarray(targets, F),
            None if translations is None else np.asarray(translations, F))


def _drive(residual, options: IKOptions, k: int, root_positions, root_rotations, targets, translations, t0=None,
           segments=None) -> IKResult:
    """The solve of every frame (see :func:`solve_ik`): ``residual`` an :class:`EndPointResidual`,
    or a :class:`ClipResiduals` with ``segments``, each clip's ``(start, stop)`` frames in order
    (checked by :func:`solve_ik_clips`, every clip of more than 2 frames)."""
    F = SOLVE_DTYPE
    n = targets.shape[0]
    clips = None if segments is None else np.repeat(np.arange(len(segments), dtype=np.int32),
                                                    [b - a for a, b in segments])
    solver = options.solver()
    # One executable per chunk size serves every stage (the step budget is an argument): tracing an
    # optimistix solve costs seconds, and the persistent compilation cache cannot skip it.
    chunk = min(options.chunk, length_bucket(n, 64))  # powers of two: a short clip does not compile a 512-frame solve
    compiled = {}
    suffix = "" if clips is None else ".clips"
    extra = [] if clips is None else [clips]  # int32 (see _drive)

    def run(name, body, static, *arrays):
        if name not in compiled:
            compiled[name] = _compiled(name + suffix, body, residual, arrays, static)
        return compiled[name](*arrays)

    def solve_chunk(r, *arrays):
        return solve_frames(r, solver, *arrays)

    def solve(max_steps, start, frames=None):
        """The chunked solve of every frame, or of the frames ``frames`` indexes: NumPy ``(t, status, steps)``."""
        pick = (lambda a: a) if frames is None else (lambda a: None if a is None else a[frames])
        budget = np.full((chunk,), max_steps, np.int32)
        return in_chunks(lambda *a: run("ik.solve_frames", solve_chunk, (solver,), budget, *a),
                        [np.asarray(start, F), pick(root_positions), pick(root_rotations), pick(targets),
                         pick(translations)] + [pick(a) for a in extra], chunk)

    strategy = options.start(t0) if n > 2 or t0 is not None else ColdStart(options.max_steps)
    start, max_steps, extra_steps = strategy(solve, n, k, segments)
    t, status, steps = solve(max_steps, start)
    steps = steps + extra_steps
    for _ in range(options.polish_rounds if options.refine_steps else 0):  # no steps: no round can change a frame
        again = np.nonzero(status == MAX_STEPS)[0]
        if not len(again):
            break
        t[again], status[again], n_again = solve(options.refine_steps, t[again], again)
        steps[again] += n_again
    rotations, rms = in_chunks(lambda *a: run("ik.finish", _finish, (), *a),  # the solver plays no part
                              [t, root_positions, root_rotations, targets, translations] + extra, chunk)
    return IKResult(t, rotations, status, rms, steps)


def solve_ik_clips(models, kinematics, end_points: tuple[int, ...], root_positions, root_rotations, targets, *,
                   heights, fixed_joints: tuple[int, ...] = (0,), options: IKOptions = IKOptions(),
                   translations=None) -> list[IKResult]:
    """:func:`solve_ik` of several clips of one skeleton structure in the same compiled solves:
    every clip's key frames in one solve, then every frame of every clip in chunks of
    ``options.chunk``, each frame with its own clip's pose model, bone lengths and height.

    Args:
        models: per clip a :class:`~jaxmoc.pga.PoseModel`, one ``k``, joint set and form;
        kinematics: per clip a :class:`~jaxmoc.kinematics.Kinematics` of one tree.
        root_positions, root_rotations, targets, translations (or None): per clip, as
            :func:`solve_ik` takes them; every clip has more than 2 frames.
        heights: per clip, the skeleton height in file units.

    Returns one :class:`IKResult` per clip (NumPy). A frame's solve is the one :func:`solve_ik` of
    its clip alone would run (the same start, the same steps), in another program: the poses agree
    to the solve's float64 rounding (tested within 1e-4 cm).
    """
    count = len(models)
    lengths = [int(np.shape(t)[0]) for t in targets]
    if not count or not (len(kinematics) == len(root_positions) == len(root_rotations) == len(heights) == count
                         == len(lengths)) or (translations is not None and len(translations) != count):
        raise ValueError("give one model, kinematics, root trajectory, target set and height per clip")
    if translations is not None and any(t is None for t in translations):
        raise ValueError("give translations for every clip or for none")
    for i, n in enumerate(lengths):
        if (np.shape(root_positions[i])[0] != n or np.shape(root_rotations[i])[0] != n
                or (translations is not None and np.shape(translations[i])[0] != n)):
            raise ValueError(f"clip {i}: its root positions, root rotations, targets and translations differ in length")
    if min(lengths) <= 2:
        raise ValueError("every clip solved with others needs more than 2 frames (solve shorter ones with solve_ik)")
    if len({(m.k, m.joints, m.form) for m in models}) != 1:
        raise ValueError("the clips' pose models differ in k, joints or form: pad them to one k (PoseModel.padded)")
    if len({(kin.level_joints, kin.level_parents, kin.end_site_parents) for kin in kinematics}) != 1:
        raise ValueError("the clips' skeletons differ in structure: solve each structure's clips apart")
    if _is_traced((models, kinematics, root_positions, root_rotations, targets, translations)):
        raise TypeError("solve_ik_clips runs compiled executables on concrete arrays")
    # the clip axis padded to a power of two (the last clip repeated): a few programs serve every count
    padded = length_bucket(count, 2)
    order = list(range(count)) + [count - 1] * (padded - count)

    def stacked(modules):
        return jax.tree.map(lambda *leaves: np.stack([np.asarray(leaves[i], SOLVE_DTYPE) for i in order]), *modules)

    with jax.enable_x64(True):
        residual = ClipResiduals(stacked(models), stacked(kinematics),
                                 jnp.asarray(np.asarray(heights, SOLVE_DTYPE)[order]),
                                 tuple(int(e) for e in end_points), tuple(int(j) for j in fixed_joints), options.prior)
        frames = [_frames_in_solve_dtype(p, q, t, None if translations is None else translations[i])
                  for i, (p, q, t) in enumerate(zip(root_positions, root_rotations, targets))]
        joined = [None if parts[0] is None else np.concatenate(parts) for parts in zip(*frames)]
        bounds = np.concatenate([[0], np.cumsum(lengths)])
        result = _drive(residual, options, models[0].k, *joined,
                        segments=list(zip(bounds[:-1].tolist(), bounds[1:].tolist())))
    return [_handed_on(result, slice(a, b)) for a, b in zip(bounds[:-1], bounds[1:])]
