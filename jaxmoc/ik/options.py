"""The IK's settings and results, apart from the solve (:mod:`jaxmoc.ik.solve`): what a file's
header names and a decoder checks, importable without the solver's libraries (optimistix and
lineax, 0.3-0.8 s to import), so that reading and decoding error-bounded files never loads them."""

from __future__ import annotations

import dataclasses
import enum
import math

import equinox as eqx
import jax
import numpy as np

from .start import CoarseToFine, ColdStart, GivenStart, StartStrategy

__all__ = ["IKOptions", "IKResult", "IKSolver", "Status", "CONVERGED", "MAX_STEPS", "NONFINITE", "INVALID_TARGET",
           "STEP_CAP", "POLISH_CAP", "CHUNK_CAP", "STRIDE_CAP", "JACOBIANS", "LINEAR_SOLVERS"]


class Status(enum.IntEnum):
    """Per-frame outcome of a solve (the values stored in :attr:`IKResult.status`)."""

    CONVERGED = 0
    MAX_STEPS = 1  # the step budget ran out first
    NONFINITE = 2  # the solve produced NaN or inf; the frame keeps its start
    INVALID_TARGET = 3  # a NaN target or root frame: solved against itself, reported, never spread

    def describe(self) -> str:
        return self.name.lower().replace("_", " ")


CONVERGED, MAX_STEPS, NONFINITE, INVALID_TARGET = Status

#: The most LM steps one solve can take: the loop's static bound. Budgets are arrays below it.
STEP_CAP = 1000
#: The most polish rounds, frames per compiled solve and key-frame spacing options may name.
POLISH_CAP, CHUNK_CAP, STRIDE_CAP = 100, 4096, 1 << 24
#: The Jacobian modes and linear solvers the solve knows.
JACOBIANS, LINEAR_SOLVERS = ("dense", "fwd", "bwd"), ("cholesky", "qr")


@dataclasses.dataclass(frozen=True)
class IKOptions:
    """Settings of the IK solve (hashable: they select the compiled executable).

    Attributes:
        rtol, atol: Levenberg-Marquardt tolerances (on ``t`` and on residuals in skeleton heights).
        max_steps: step budget of a cold solve (from ``t = 0``) or of a solve from a given ``t0``.
        prior: ``lambda``, weight of the pull toward the mean pose (0: none).
        stride: coarse-to-fine key-frame spacing; 1 solves every frame from ``t = 0``.
        refine_steps: step budget of the refinement of all frames after interpolation (every
            budget is an argument of one executable, :class:`StepBudget`).
        chunk: frames per compiled solve (the last chunk is padded).
        jac: ``"dense"`` (the default for new files: the Jacobian built by forward mode, then used as
            a matrix; see :func:`dense_jacobian`), or optimistix's own ``"fwd"`` (the linearized
            function, what files before it store) or ``"bwd"`` (reverse mode).
        linear_solver: ``"cholesky"`` (normal equations, k x k) or ``"qr"`` (optimistix's default).
        key_steps: step budget of the key-frame solve in coarse-to-fine mode; a key frame still
            unconverged then goes on converging in the refinement. 10 for new files (files before
            store 15): measured faster and no worse, the decoded d 4.01 against 4.23 on the walk,
            3.89 against 4.14 on 05_20 and 6.04 against 6.08 on 94_01 (k = 12, same files).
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
    jac: str = "dense"
    linear_solver: str = "cholesky"
    key_steps: int = 10
    polish_rounds: int = 0

    def __post_init__(self):
        # a file's header sets these: each is checked here, so a forged one is an error, not a hang
        for name, low, high in (("max_steps", 0, STEP_CAP), ("key_steps", 0, STEP_CAP), ("refine_steps", 0, STEP_CAP),
                                ("stride", 0, STRIDE_CAP), ("chunk", 1, CHUNK_CAP), ("polish_rounds", 0, POLISH_CAP)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not low <= value <= high:
                raise ValueError(f"IKOptions.{name} must be an integer from {low} to {high}, got {value!r}")
        for name, positive in (("rtol", True), ("atol", True), ("prior", False)):
            value = getattr(self, name)
            if (isinstance(value, bool) or not isinstance(value, (int, float, np.number)) or not math.isfinite(value)
                    or not (value > 0 if positive else value >= 0)):
                raise ValueError(f"IKOptions.{name} must be a finite number {'above' if positive else 'from'} 0, "
                                 f"got {value!r}")
        self.solver()  # the Jacobian mode and linear solver: checked where they are used

    def solver(self) -> "IKSolver":
        """The solver these options describe (what selects the compiled solve)."""
        return IKSolver(self.rtol, self.atol, self.linear_solver, self.jac)

    def start(self, t0=None) -> StartStrategy:
        """The start strategy: ``t0`` when given, else coarse to fine (``stride > 1``) or cold."""
        if t0 is not None:
            return GivenStart(t0, self.max_steps)
        if self.stride <= 1:
            return ColdStart(self.max_steps)
        return CoarseToFine(self.stride, self.key_steps, self.refine_steps)


class IKSolver(eqx.Module):
    """Levenberg-Marquardt as the IK uses it: tolerances, the linear solve, the Jacobian's mode.

    Attributes:
        rtol, atol: optimistix tolerances (on ``t`` and on residuals in skeleton heights).
        linear_solver: ``"cholesky"`` (normal equations, ``k x k``) or ``"qr"``.
        jac: ``"dense"``, ``"fwd"`` or ``"bwd"`` (see :class:`IKOptions`).
    """

    rtol: float = eqx.field(static=True, default=1e-4)
    atol: float = eqx.field(static=True, default=1e-5)
    linear_solver: str = eqx.field(static=True, default="cholesky")
    jac: str = eqx.field(static=True, default="dense")

    def __check_init__(self):
        for name, known in (("jac", JACOBIANS), ("linear_solver", LINEAR_SOLVERS)):
            if getattr(self, name) not in known:
                raise ValueError(f"{name} must be one of {', '.join(map(repr, known))}, got {getattr(self, name)!r}")

    def optimistix(self):
        """The ``optimistix.LevenbergMarquardt`` these settings describe."""
        import lineax as lx  # here: a decoder of error-bounded files never imports the solver's libraries
        import optimistix as optx

        linear = lx.Normal(lx.Cholesky()) if self.linear_solver == "cholesky" else lx.QR()
        return optx.LevenbergMarquardt(rtol=self.rtol, atol=self.atol, linear_solver=linear)


class IKResult(eqx.Module):
    """Per-frame output of :func:`solve_ik`.

    Attributes:
        t: ``(T, k)`` geodesic coordinates.
        rotations: ``(T, J, 4)`` local rotations of every joint (root from the given trajectory).
        status: ``(T,)`` int :class:`Status` values: 0 converged, 1 max steps reached, 2 non-finite,
            3 invalid target.
        residual: ``(T,)`` RMS end-joint distance to the targets, file units.
        steps: ``(T,)`` LM steps taken (cold solve for key frames plus refinement).
    """

    t: jax.Array
    rotations: jax.Array
    status: jax.Array
    residual: jax.Array
    steps: jax.Array
