"""What the encoder chooses: :class:`CodecSettings`, and the settings a file was written with."""

from __future__ import annotations

import dataclasses
import math

from ..ik import IKOptions

__all__ = ["CodecSettings", "settings_of"]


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

