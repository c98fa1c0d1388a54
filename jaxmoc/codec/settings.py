"""What the encoder chooses: :class:`CodecSettings`, and the settings a file was written with."""

from __future__ import annotations

import dataclasses
import math

from ..errors import InvalidSettingsError
from ..ik.options import IKOptions

__all__ = ["CodecSettings", "settings_of"]


#: The most pyramid levels whose details may be dropped: each doubles the span one stored sample
#: stands for (8: every 256 frames); rate control tries 1 and 3.
MAX_DROP_LEVELS = 8


@dataclasses.dataclass(frozen=True)
class CodecSettings:
    """Everything the encoder chooses.

    Attributes:
        geodesics: ``k``, principal geodesics of the pose model.
        end_joints: ``"merged"`` (leaves, fingers and eyes merged: DESIGN.md §3), ``"leaves"``
            (every leaf), ``"dense"`` (leaves plus the middle joint of each limb: knees, elbows;
            for low distortion targets), or a tuple of point names (joints, or ``"<joint>_end"``);
            see :meth:`jaxmoc.skeleton.Skeleton.end_points`.
        levels: pyramid levels (default: as many as leave at least 4 coarsest samples).
        drop_levels: finest pyramid levels whose details are dropped (the paper's method).
        position_step_cm: quantization step of end-joint positions.
        root_step_cm: quantization step of root (and other animated) positions.
        rotation_step_deg: quantization step of root rotations (rotation-vector components).
        model_step: quantization step of geodesic components (they are unit vectors' entries).
        mean_step_deg: quantization step of the mean pose (rotation-vector components).
        form: ``"sum"`` or ``"product"`` map from coordinates to poses.
        ik: decoder IK settings (stored in the file, so every decoder solves the same way).
    """

    geodesics: int = 12
    end_joints: str | tuple[str, ...] = "merged"
    levels: int | None = None
    drop_levels: int = 0
    position_step_cm: float = 0.5
    root_step_cm: float = 0.5
    rotation_step_deg: float = 0.5
    model_step: float = 1.0 / 256.0
    mean_step_deg: float = 0.05
    form: str = "sum"
    ik: IKOptions = IKOptions()

    def __post_init__(self):
        def positive(name):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise InvalidSettingsError(f"{name} must be a positive number, got {value!r}")

        for name in ("position_step_cm", "root_step_cm", "rotation_step_deg", "model_step", "mean_step_deg"):
            positive(name)
        if not (isinstance(self.geodesics, int) and self.geodesics >= 1):
            raise InvalidSettingsError(f"geodesics must be a whole number >= 1, got {self.geodesics!r}",
                                       cli=f"--geodesics must be a whole number >= 1, got {self.geodesics!r}")
        if self.levels is not None and not (isinstance(self.levels, int) and self.levels >= 0):
            raise InvalidSettingsError(f"levels must be a whole number >= 0, got {self.levels!r}",
                                       cli=f"--levels must be a whole number >= 0, got {self.levels!r}")
        if not (isinstance(self.drop_levels, int) and 0 <= self.drop_levels <= MAX_DROP_LEVELS):
            raise InvalidSettingsError(f"drop_levels must be a whole number from 0 to {MAX_DROP_LEVELS}, got {self.drop_levels!r}",
                                       cli=f"--drop-levels must be a whole number from 0 to {MAX_DROP_LEVELS}, "
                                           f"got {self.drop_levels!r}")
        if self.form not in ("sum", "product"):
            raise InvalidSettingsError(f"form must be 'sum' or 'product', got {self.form!r}")

    def track_steps(self, cm_per_unit: float) -> dict:
        """Quantization step per track kind, as stored: ``position``/``root`` in file units, ``rotation`` in radians."""
        return {"position": self.position_step_cm / cm_per_unit, "root": self.root_step_cm / cm_per_unit,
                "rotation": math.radians(self.rotation_step_deg)}


def settings_of(meta: dict) -> CodecSettings:
    """The :class:`CodecSettings` a file was written with (from its header)."""
    steps, cm = meta["tracks"]["steps"], meta["cm_per_unit"]
    return CodecSettings(
        geodesics=meta["model"]["k"], levels=meta["tracks"]["levels"], drop_levels=meta["tracks"]["drop"],
        position_step_cm=steps["position"] * cm, root_step_cm=steps["root"] * cm,
        rotation_step_deg=math.degrees(steps["rotation"]), model_step=meta["model"]["model_step"],
        mean_step_deg=meta["model"]["mean_step_deg"], form=meta["model"]["form"], ik=IKOptions(**meta["ik"]))

