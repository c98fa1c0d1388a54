"""Inverse kinematics in geodesic coordinates (DESIGN.md §3): :mod:`jaxmoc.ik.solve` (residual,
solver, batched and whole-clip solves), :mod:`jaxmoc.ik.options` (its settings and results) and
:mod:`jaxmoc.ik.start` (start strategies).

The solve's names are imported on first use (PEP 562): the settings, results and strategies need
no optimistix, so a process that only reads or decodes error-bounded files never imports it.
"""

import importlib

from .options import CONVERGED, INVALID_TARGET, MAX_STEPS, NONFINITE, IKOptions, IKResult, IKSolver, Status
from .start import CoarseToFine, ColdStart, GivenStart, StartStrategy, interpolate_keys

#: The names that live in :mod:`jaxmoc.ik.solve` (which imports optimistix).
_SOLVE = frozenset({"ClipResiduals", "EndPointResidual", "end_point_residual", "solve_frames", "solve_ik",
                    "solve_ik_clips"})


def __getattr__(name: str):
    if name in _SOLVE or name == "solve":
        module = importlib.import_module(".solve", __name__)
        value = module if name == "solve" else getattr(module, name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | _SOLVE)


__all__ = ["CONVERGED", "INVALID_TARGET", "MAX_STEPS", "NONFINITE", "ClipResiduals", "EndPointResidual", "IKOptions",
           "IKResult", "IKSolver", "Status", "end_point_residual", "solve_frames", "solve_ik", "solve_ik_clips",
           "CoarseToFine", "ColdStart", "GivenStart", "StartStrategy", "interpolate_keys"]
