"""The pose model as integers: the mean as quantized rotation vectors, the geodesics' entries on a
uniform step, and only the joints whose geodesic entries do not all quantize to zero.

A file's model codes head its ``CODE`` section, or (format version 3) fill a ``MODL`` section of
their own (:mod:`jaxmoc.codec.header`), which the clips of one hierarchy in a library share.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from .. import quaternions as quat
from ..pga import PoseModel

__all__ = ["ModelCodes", "quantize_model", "dequantize_model", "model_fields"]


@dataclasses.dataclass
class ModelCodes:
    """Integer codes of a pose model.

    Attributes:
        mean: ``(n, 3)`` mean pose rotation vectors / ``mean_step`` (radians).
        active: ``(a,)`` positions among the model joints whose geodesic entries are stored.
        geodesics: ``(k, a, 3)`` geodesic entries / ``model_step``.
        variances: ``(k,)`` float32 PGA variances (stored as they are).
    """

    mean: np.ndarray
    active: np.ndarray
    geodesics: np.ndarray
    variances: np.ndarray


def quantize_model(model: PoseModel, model_step: float, mean_step_deg: float) -> ModelCodes:
    mean_step = math.radians(mean_step_deg)
    mean = np.round(np.asarray(quat.log(np.asarray(model.mean, np.float64))) / mean_step).astype(np.int64)
    geo = np.asarray(model.geodesics, np.float64)
    active = np.nonzero(np.abs(geo).max(axis=(0, 2)) > model_step / 2)[0] if geo.size else np.zeros(0, int)
    geodesics = np.round(geo[:, active] / model_step).astype(np.int64)
    return ModelCodes(mean, active, geodesics, np.asarray(model.variances, np.float32))


def dequantize_model(codes: ModelCodes, joints: tuple[int, ...], form: str, model_step: float,
                     mean_step_deg: float) -> PoseModel:
    """The model a decoder sees (float32), from its codes."""
    n, k = len(joints), len(codes.variances)
    mean = quat.exp(codes.mean.astype(np.float64) * math.radians(mean_step_deg))
    geo = np.zeros((k, n, 3))
    geo[:, codes.active] = codes.geodesics.astype(np.float64) * model_step
    variances = np.asarray(codes.variances, np.float32)
    # float32 in NumPy, placed with device_put (the same rounding; eager JAX conversions, and
    # jnp.asarray of NumPy arrays, compile a program a shape in every new process)
    arrays = [np.asarray(mean, np.float32), np.asarray(geo, np.float32), variances, np.sum(variances, dtype=np.float32)]
    return PoseModel(*jax.device_put(arrays), tuple(joints), form)



def model_fields(codes: ModelCodes, joints: tuple[int, ...], model_step: float, mean_step_deg: float) -> dict:
    """What a header says of a quantized model besides ``k`` and ``form``: the ``joints`` it
    covers, the ``active`` ones, the steps and the variances (in the order files hold them)."""
    return {"joints": [int(j) for j in joints], "active": codes.active.tolist(), "model_step": model_step,
            "mean_step_deg": mean_step_deg, "variances": codes.variances.tolist()}
