"""Inverse kinematics in geodesic coordinates (DESIGN.md §3): :mod:`jaxmoc.ik.solve` (residual,
solver, batched and whole-clip solves) and :mod:`jaxmoc.ik.start` (start strategies)."""

from .solve import (CONVERGED, INVALID_TARGET, MAX_STEPS, NONFINITE, ClipResiduals, EndPointResidual, IKOptions,
                    IKResult, IKSolver, Status, end_point_residual, solve_frames, solve_ik, solve_ik_clips)
from .start import CoarseToFine, ColdStart, GivenStart, StartStrategy, interpolate_keys

__all__ = ["CONVERGED", "INVALID_TARGET", "MAX_STEPS", "NONFINITE", "ClipResiduals", "EndPointResidual", "IKOptions",
           "IKResult", "IKSolver", "Status", "end_point_residual", "solve_frames", "solve_ik", "solve_ik_clips",
           "CoarseToFine", "ColdStart",
           "GivenStart", "StartStrategy", "interpolate_keys"]
