"""Gradient-based research on the pose model: differentiate the decoded distortion through the IK.

The decoder solves, per frame, ``t* = argmin_t |r(t; model)|^2`` (:func:`jaxmoc.ik.end_point_residual`)
and plays ``FK(p(t*))``. How well a pose model serves the codec is therefore the distortion of that
decode, not how much variance it explains. This module makes that number a differentiable function of
the :class:`~jaxmoc.pga.PoseModel`:

    d(model) = 100 ||A - FK(p_model(t*(model)))|| / ||A - E(A)||        (DESIGN.md §4)

with ``dt*/dmodel`` from the implicit function theorem at the solution (an implicit adjoint: one
``k x k`` linear solve per frame, no backpropagation through the LM iterations). The
implicit gradient is exact only at a converged solve, so the solves here run to tight tolerances from
a warm start (the previous solution), unlike the decoder's step-capped coarse-to-fine schedule.

Parameters of the gradient: ``geodesics`` ``(k, n, 3)`` and a tangent offset ``(n, 3)`` of the mean
(``mean <- mean . exp(offset)``), so a step stays on SO(3)^n. ``k``, the joints and the form are fixed.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import quaternions as quat
from .codec import Stored
from .ik import CONVERGED, EndPointResidual, IKOptions, end_point_residual, solve_frames
from .kinematics import Kinematics
from .metrics import distortion_array
from .pga import PoseModel

__all__ = ["DecodeProblem", "ModelParameters", "CONVERGED_SOLVE", "parameters_of", "with_parameters",
           "distortion_and_gradient", "start_coordinates", "training_problem", "moved", "norm", "TrainingLog",
           "train"]


class DecodeProblem(eqx.Module):
    """What the decoder sees of a clip (stored trajectories) and what it should reproduce.

    Attributes:
        kinematics: the skeleton's FK structure.
        root_positions: ``(T, 3)`` decoded root trajectory, file units.
        fixed_rotations: ``(T, F, 4)`` decoded rotations of the joints the model leaves out.
        targets: ``(T, E, 3)`` decoded end-point trajectories, file units.
        reference: ``(T, M, 3)`` the original global positions of every point (``A``).
        translations: ``(T, J, 3)`` local joint translations, or None.
        end_points, fixed_joints: indices (static).
        scale: the skeleton height, file units (residual scale, static).
    """

    kinematics: Kinematics
    root_positions: jax.Array
    fixed_rotations: jax.Array
    targets: jax.Array
    reference: jax.Array
    translations: jax.Array | None
    end_points: tuple[int, ...] = eqx.field(static=True)
    fixed_joints: tuple[int, ...] = eqx.field(static=True)
    scale: float = eqx.field(static=True)

    @classmethod
    def from_stored(cls, stored: Stored, reference, frames=None) -> "DecodeProblem":
        """The problem of decoding ``stored`` (see :func:`jaxmoc.codec.read`) towards ``reference``.

        Args:
            stored: a read ``.jmoc`` (its trajectories are what the decoder fits).
            reference: ``(T, M, 3)`` original global positions of the clip (file units).
            frames: optional frame indices to keep (a training subset; one compiled solve per count).
        """
        frames = np.arange(stored.root_positions.shape[0]) if frames is None else np.asarray(frames)
        translations = stored.fk_translations()
        if translations is not None:
            translations = jnp.asarray(translations[frames], jnp.float32)
        reference = np.asarray(reference)
        if reference.shape[0] != stored.root_positions.shape[0]:
            raise ValueError(f"reference has {reference.shape[0]} frames, the stored clip {stored.root_positions.shape[0]}")
        return cls(Kinematics.from_skeleton(stored.skeleton), jnp.asarray(stored.root_positions[frames], jnp.float32),
                   jnp.asarray(stored.chain_rotations[frames], jnp.float32),
                   jnp.asarray(stored.targets[frames], jnp.float32), jnp.asarray(reference[frames], jnp.float32),
                   translations, tuple(stored.end_points), tuple(stored.chain), float(stored.skeleton.height()))

    @property
    def num_frames(self) -> int:
        return self.targets.shape[0]


class ModelParameters(eqx.Module):
    """The differentiable part of a pose model: ``mean_offset (n, 3)`` rad, ``geodesics (k, n, 3)``."""

    mean_offset: jax.Array
    geodesics: jax.Array


def parameters_of(model: PoseModel) -> ModelParameters:
    """Parameters at ``model`` (zero mean offset)."""
    return ModelParameters(jnp.zeros(model.mean.shape[:-1] + (3,), model.mean.dtype), model.geodesics)


def with_parameters(model: PoseModel, params: ModelParameters) -> PoseModel:
    """``model`` with its mean moved by ``exp(mean_offset)`` and its geodesics replaced."""
    mean = quat.rplus(model.mean, params.mean_offset)
    return PoseModel(mean, params.geodesics, model.variances, model.total_variance, model.joints, model.form)


#: The converged solve the implicit gradient needs: tight tolerances (float32: near its floor),
#: 60 steps from the warm start, and ``prior`` (``lambda`` of :func:`jaxmoc.ik.end_point_residual`),
#: a pull toward the mean pose. With 5 end points (15 residuals) and 12 coordinates some frames
#: are nearly singular and their solution jumps with the model: without a prior, finite
#: differences of ``d`` on the bundled walk were noise. With ``0.02`` (measured on 128 frames of
#: that walk, k = 12) 127 frames converge, finite differences match the gradient within a few
#: percent, and the converged decode's ``d`` is 4.52 (5.25 without the prior).
CONVERGED_SOLVE = IKOptions(rtol=1e-6, atol=1e-7, max_steps=60, prior=0.02)


def _frame_objective(t, model: PoseModel, kin: Kinematics, p, q, target, tr, problem: DecodeProblem, prior: float):
    """``|r|^2 / 2`` of one frame: what the IK minimises over ``t``."""
    r = end_point_residual(t, model, kin, problem.end_points, problem.fixed_joints, problem.scale, prior, p, q, target,
                           tr)
    return 0.5 * jnp.vdot(r, r)


def _frame_arrays(problem: DecodeProblem):
    return problem.root_positions, problem.fixed_rotations, problem.targets, problem.translations


def _solve(model: PoseModel, problem: DecodeProblem, t0, options: IKOptions):
    """The forward solve, the decoder's vmapped LM (no derivative: see :func:`_implicit`)."""
    residual = EndPointResidual(model, problem.kinematics, problem.end_points, problem.fixed_joints, problem.scale,
                                options.prior)
    t, status, _ = solve_frames(residual, options.solver(), options.max_steps, t0, problem.root_positions,
                                problem.fixed_rotations, problem.targets, problem.translations)
    return t, status == CONVERGED


@jax.custom_vjp
def _implicit(t_star, model, problem, prior):
    """``t_star`` as a function of the model and the problem, differentiated implicitly.

    At a minimum, ``g(t*, theta) = d/dt |r|^2/2 = 0`` per frame, so ``dt*/dtheta = -H^-1 dg/dtheta``
    with ``H = dg/dt`` (the full ``k x k`` Hessian, second-order terms included). The backward pass
    is one batched ``k x k`` solve and one vector-Jacobian product of ``g``. Written here rather
    than with ``optimistix.ImplicitAdjoint``, whose linear solve raises errors through a host
    callback, and executables with host callbacks never enter JAX's persistent cache.
    """
    return t_star


def _implicit_fwd(t_star, model, problem, prior):
    return t_star, (t_star, model, problem, prior)


def _implicit_bwd(saved, cotangent):
    t_star, model, problem, prior = saved
    tr_axis = None if problem.translations is None else 0
    axes = (0, None, None, 0, 0, 0, tr_axis, None, None)
    hessian = jax.vmap(jax.hessian(_frame_objective), in_axes=axes)(
        t_star, model, problem.kinematics, *_frame_arrays(problem), problem, prior)
    u = jnp.linalg.solve(hessian, cotangent[..., None])[..., 0]

    def stationarity(model, problem):
        return jax.vmap(jax.grad(_frame_objective), in_axes=axes)(
            t_star, model, problem.kinematics, *_frame_arrays(problem), problem, prior)

    _, pullback = jax.vjp(stationarity, model, problem)
    d_model, d_problem = pullback(-u)
    return jnp.zeros_like(t_star), d_model, d_problem, 0.0


_implicit.defvjp(_implicit_fwd, _implicit_bwd)


def _frame_solution(model: PoseModel, problem: DecodeProblem, t0, options: IKOptions):
    t_star, converged = _solve(jax.lax.stop_gradient(model), jax.lax.stop_gradient(problem),
                               jax.lax.stop_gradient(t0), options)
    return _implicit(jax.lax.stop_gradient(t_star), model, problem, options.prior), converged


def _distortion(model: PoseModel, problem: DecodeProblem, t):
    rotations = model.full_rotations(t, problem.fixed_rotations, problem.fixed_joints)
    decoded = problem.kinematics.positions(problem.root_positions, rotations, problem.translations)
    return distortion_array(problem.reference, decoded)


def _loss(inputs, model: PoseModel, t0, options: IKOptions):
    params, problem = inputs
    m = with_parameters(model, params)
    t, converged = _frame_solution(m, problem, t0, options)
    return _distortion(m, problem, t), (t, converged)


def distortion_and_gradient(params: ModelParameters, model: PoseModel, problem: DecodeProblem, t0,
                            options: IKOptions = CONVERGED_SOLVE):
    """The converged decode's distortion and its gradient with respect to the model and the problem.

    Args:
        params: the point of the gradient (``parameters_of(model)`` for the model itself).
        model: the base model (its variances, joints and form are kept).
        problem: the clip to decode (:class:`DecodeProblem`).
        t0: ``(T, k)`` start of the solve (no gradient flows through it): the previous solution,
            or the tangent projection of the original poses (:func:`start_coordinates`).

    Returns:
        ``((d, (t, converged)), (d_params, d_problem))``: ``d`` the distortion (percent, DESIGN.md
        §4) of ``FK(p(t*))``, ``t`` the ``(T, k)`` solution, ``converged`` a ``(T,)`` flag;
        ``d_params`` a :class:`ModelParameters` and ``d_problem`` a :class:`DecodeProblem` of
        gradients (targets, root trajectory, bone offsets, ... per unit of each).

    One executable per shape, so every evaluation (finite differences and line searches included)
    goes through this function.
    """
    # every argument positional: a call leaving out ``options`` must not trace a second executable
    return _distortion_and_gradient((params, problem), model, t0, options)


def _value_and_gradient(inputs, model, t0, options):
    return eqx.filter_value_and_grad(_loss, has_aux=True)(inputs, model, t0, options)


#: under a caller's jit, vmap or grad: traced as part of their program (an exported program has no
#: batching rule, and one loaded from the store no derivative)
_traced_value_and_gradient = eqx.filter_jit(_value_and_gradient)


def _distortion_and_gradient(inputs, model, t0, options):
    """:func:`distortion_and_gradient` as one stored executable per shape (see
    :func:`jaxmoc.cache.executable`): tracing it takes about 13 s (an optimistix solve and its
    implicit adjoint), which JAX's persistent cache does not skip, so a process that finds it in
    the executable store loads it instead."""
    from .cache import executable

    arrays, static = eqx.partition((inputs, model, t0), eqx.is_array)
    leaves, tree = jax.tree.flatten(arrays)
    if any(isinstance(x, jax.core.Tracer) for x in leaves):
        return _traced_value_and_gradient(inputs, model, t0, options)
    # the result's structure: the value and aux, and a gradient shaped like the inputs with None
    # wherever eqx.filter_value_and_grad gives none (leaves that are not floating arrays)
    gradients = jax.tree.map(lambda x: x if eqx.is_inexact_array(x) else None, inputs)
    result_tree = jax.tree.structure(((0.0, (0.0, 0.0)), gradients))

    def run(leaves):
        return jax.tree.leaves(_value_and_gradient(*eqx.combine(jax.tree.unflatten(tree, leaves), static), options))

    compiled = executable("research.distortion_and_gradient", run, (leaves,),
                          static=(str(tree), repr(jax.tree.leaves(static)), repr(options)))
    # as NumPy, every call matches the program's one signature: JAX arrays from another program's
    # output carry their own placement, and each new one compiled the program again (tens of
    # seconds with a cold cache)
    return jax.tree.unflatten(result_tree, compiled([np.asarray(x) for x in leaves]))


def start_coordinates(model: PoseModel, rotations, frames=None) -> jax.Array:
    """``(T, k)`` tangent projection of a clip's ``(T, J, 4)`` rotations: a start near the IK solution."""
    rotations = np.asarray(rotations) if frames is None else np.asarray(rotations)[np.asarray(frames)]
    return model.encode(jnp.asarray(rotations[:, list(model.joints)], jnp.float32))


def training_problem(motion, settings, frames=None, model: PoseModel | None = None):
    """Encode ``motion`` as the codec would and return ``(model, problem, t0)`` for training.

    The model is the dequantized one a decoder reads (``model``, when given, replaces the clip's
    own PGA fit, e.g. a model trained on another clip of the same skeleton), the problem's targets
    are the pyramid-decoded trajectories, and ``t0`` is :func:`start_coordinates` at ``frames``.
    """
    from .codec import encode, read
    from .kinematics import motion_global_positions

    stored = read(encode(motion, settings, full_model=model).data)
    problem = DecodeProblem.from_stored(stored, np.asarray(motion_global_positions(motion)), frames)
    return stored.model, problem, start_coordinates(stored.model, motion.rotations, frames)


@dataclasses.dataclass
class TrainingLog:
    """Per accepted step: the training distortion and the step length (parameter-space norm)."""

    distortions: list = dataclasses.field(default_factory=list)
    step_sizes: list = dataclasses.field(default_factory=list)
    rejected: int = 0


def moved(params: ModelParameters, direction: ModelParameters, length: float) -> ModelParameters:
    """``params + length * direction`` (a step in parameter space, e.g. for finite differences)."""
    return jax.tree.map(lambda p, d: p + length * d, params, direction)


def norm(x: ModelParameters) -> float:
    """The Euclidean norm of all parameters together."""
    return float(jnp.sqrt(sum(jnp.sum(u * u) for u in jax.tree.leaves(x))))


def train(model: PoseModel, problem: DecodeProblem, t0, steps: int = 10, step_size: float = 0.05,
          options: IKOptions = CONVERGED_SOLVE) -> tuple[PoseModel, jax.Array, TrainingLog]:
    """Gradient descent on the decoded distortion of ``problem``, with backtracking.

    Each step moves the parameters by ``step_size`` (parameter-space norm) against the gradient; a
    step that does not lower ``d`` is halved (up to 6 times, then training stops) and an accepted one
    grows by 1.5. Every evaluation goes through :func:`distortion_and_gradient`, so training compiles
    one executable. Returns the trained model (mean moved, geodesics changed, same ``k``), the
    last coordinates ``(T, k)`` and the log (``distortions[0]`` is the start).
    """
    log = TrainingLog()
    (d, (t, _)), (grad, _) = distortion_and_gradient(parameters_of(model), model, problem, t0, options)
    log.distortions.append(float(d))
    for _ in range(steps):
        scale = -1.0 / max(norm(grad), 1e-12)
        for _ in range(7):
            trial = with_parameters(model, moved(parameters_of(model), grad, step_size * scale))
            (d, (t_trial, _)), (grad_trial, _) = distortion_and_gradient(parameters_of(trial), trial, problem, t,
                                                                         options)
            if float(d) < log.distortions[-1]:
                break
            step_size *= 0.5
            log.rejected += 1
        else:
            break
        # re-based on the accepted model: the next gradient is taken at a zero mean offset
        model, t, grad = trial, t_trial, grad_trial
        log.distortions.append(float(d))
        log.step_sizes.append(step_size)
        step_size *= 1.5
    return model, t, log
