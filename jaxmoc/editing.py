"""Editing compressed motion through its stored trajectories (the paper's §6 suggestion).

A ``.jmoc`` file stores the end-joint and root trajectories; an edit changes those and the IK,
with the pose model, fills in the rest of the body, so bone lengths hold. A pose model fitted to
one clip couples the limbs (a walk's arms swing with its legs), so on the frames an edit touches
the IK also gets free rotations of the three joints above each edited end joint: the hand goes
where it is sent, the rest of the body stays in the model's span, and frames the edit does not
touch decode exactly as before. Every edit is a pure function ``Stored -> Stored``;
:func:`apply` decodes.

    stored = editing.load("walk.jmoc")
    stored = editing.move_end_joint(stored, "lhand", offset=[0, 2, 0], frames=(100, 200), blend=20)
    stored = editing.pin_feet(stored)
    motion = editing.apply(stored)             # a Motion; save it as BVH, or re-encode it:
    data = editing.to_jmoc(stored)
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from .codec import Stored, encode, read, reconstruct, settings_of
from .pga import PoseModel
from .errors import JaxmocError
from .io import read_input_bytes
from .metrics import contact_frames, contact_runs, lowest_points
from .skeleton import Motion

__all__ = ["load", "blend_weights", "move_end_joint", "offset_root", "pin_feet", "feet", "apply", "to_jmoc"]


def load(path) -> Stored:
    """Read a ``.jmoc`` file into its editable, stored form."""
    return read(read_input_bytes(path), path)


def blend_weights(num_frames: int, frames: tuple[int, int], blend: int) -> np.ndarray:
    """``(T,)`` weights: 1 on ``frames = (start, stop)``, 0 outside, cosine ramps of ``blend`` frames."""
    start, stop = frames
    if not 0 <= start < stop <= num_frames:
        raise JaxmocError(f"frame range {frames} is not inside 0..{num_frames}")
    t = np.arange(num_frames, dtype=np.float64)
    w = ((t >= start) & (t < stop)).astype(np.float64)
    if blend > 0:
        rise = (t >= start - blend) & (t < start)
        w[rise] = 0.5 - 0.5 * np.cos(np.pi * (t[rise] - (start - blend)) / blend)
        fall = (t >= stop) & (t < stop + blend)
        w[fall] = 0.5 + 0.5 * np.cos(np.pi * (t[fall] - (stop - 1)) / blend)
    return w


def _mark(stored: Stored, column, weights) -> dict:
    """The ``edited`` mask with ``column`` set where ``weights > 0``, and the targets as read."""
    edited = np.zeros(stored.targets.shape[:2], bool) if stored.edited is None else np.array(stored.edited)
    edited[weights > 0, column] = True
    original = stored.targets if stored.original_targets is None else stored.original_targets
    return {"edited": edited, "original_targets": original}


def _end_index(stored: Stored, name: str) -> int:
    names = [stored.skeleton.point_names[e] for e in stored.end_points]
    if name not in names:
        raise JaxmocError(f"{name!r} is not a stored end joint; the file stores: {', '.join(names)}")
    return names.index(name)


def move_end_joint(stored: Stored, name: str, offset, frames: tuple[int, int] | None = None, blend: int = 0) -> Stored:
    """Translate one end joint's path by ``offset`` (file units) over ``frames``, blended in and out."""
    n = stored.targets.shape[0]
    w = blend_weights(n, frames or (0, n), blend)
    targets = np.array(stored.targets)
    column = _end_index(stored, name)
    targets[:, column] += w[:, None] * np.asarray(offset, np.float64)
    return dataclasses.replace(stored, targets=targets, **_mark(stored, column, w))


def offset_root(stored: Stored, offset, frames: tuple[int, int] | None = None, blend: int = 0) -> Stored:
    """Move the root and every end-joint path with it by ``offset`` over ``frames`` (the whole body)."""
    n = stored.targets.shape[0]
    weights = blend_weights(n, frames or (0, n), blend)
    w = weights[:, None] * np.asarray(offset, np.float64)
    # The whole body moves rigidly: the pose model needs no freed joints, so nothing is marked.
    original = None if stored.original_targets is None else stored.original_targets + w[:, None]
    return dataclasses.replace(stored, root_positions=stored.root_positions + w, targets=stored.targets + w[:, None],
                               original_targets=original)


def feet(stored: Stored, up_axis: int = 1) -> list[int]:
    """Positions among the end joints of the two lowest on average: the feet."""
    return lowest_points(stored.targets, 2, up_axis)


def pin_feet(stored: Stored, up_axis: int = 1, blend: int = 4) -> Stored:
    """Hold each foot still while it is on the ground.

    Contact is detected on the stored foot path (low and slow, see :func:`metrics.contact_frames`);
    over each contact run the foot's target is fixed at its mean horizontal position and lowest
    height, and ``blend`` frames on either side ease into and out of it.
    """
    targets = np.array(stored.targets)
    n = targets.shape[0]
    h = stored.skeleton.height()
    for e in feet(stored, up_axis):
        contact = contact_frames(targets[:, e : e + 1], up_axis, h, stored.frame_time)[:, 0]
        for start, stop in contact_runs(contact):
            if stop - start < 2:
                continue
            pinned = targets[start:stop, e].mean(axis=0)
            pinned[up_axis] = targets[start:stop, e, up_axis].min()
            w = blend_weights(n, (int(start), int(stop)), blend)
            targets[:, e] = (1 - w[:, None]) * targets[:, e] + w[:, None] * pinned
            stored = dataclasses.replace(stored, **_mark(stored, e, w))
    return dataclasses.replace(stored, targets=targets)


def _with_free_limbs(stored: Stored, columns) -> PoseModel:
    """The pose model plus unit geodesics for the 3 joints above each edited end joint."""
    model = stored.model
    parents = stored.skeleton.point_parents
    extra = []
    for c in columns:
        j = int(parents[stored.end_points[c]]) if stored.end_points[c] >= stored.skeleton.num_joints else stored.end_points[c]
        for _ in range(3):
            if j in model.joints:
                for axis in range(3):
                    v = np.zeros((model.num_joints, 3), np.float32)
                    v[model.joints.index(j), axis] = 1.0
                    extra.append(v)
            j = int(parents[j])
            if j < 0:
                break
    if not extra:
        return model
    geodesics = jnp.concatenate([model.geodesics, jnp.asarray(np.stack(extra))])
    variances = jnp.concatenate([model.variances, jnp.full(len(extra), jnp.max(model.variances))])
    return PoseModel(model.mean, geodesics, variances, model.total_variance, model.joints, model.form)


def apply(stored: Stored) -> Motion:
    """Decode the (edited) trajectories to a Motion by IK (see the module docstring)."""
    if stored.edited is None or not stored.edited.any():
        return reconstruct(stored)[0]
    # Frames the edit left alone decode from the targets as read, so they come out exactly as before
    # (an edited key frame would otherwise change the interpolated start of its neighbours).
    motion, plain = reconstruct(dataclasses.replace(stored, targets=stored.original_targets, edited=None,
                                                    original_targets=None))
    frames = np.nonzero(stored.edited.any(axis=1))[0]
    columns = np.nonzero(stored.edited.any(axis=0))[0]
    sub = dataclasses.replace(
        stored, model=_with_free_limbs(stored, columns), root_positions=stored.root_positions[frames],
        chain_rotations=stored.chain_rotations[frames], targets=stored.targets[frames],
        translations=None if stored.translations is None else stored.translations[frames], edited=None,
        original_targets=None)
    # Edited frames start from their unedited solution (the freed joints at 0): edited frames need
    # not be contiguous, so a coarse-to-fine start across them would interpolate over gaps.
    options = settings_of(stored.meta).ik
    options = dataclasses.replace(options, max_steps=options.key_steps)
    local, _ = reconstruct(sub, options, t0=plain.t[frames])
    rotations = np.array(motion.rotations)
    rotations[frames] = local.rotations
    return motion.replace(rotations=rotations)


def to_jmoc(stored: Stored) -> bytes:
    """Encode the edited motion again with the settings the file was written with."""
    motion = apply(stored)
    settings = settings_of(stored.meta)
    names = tuple(stored.skeleton.point_names[e] for e in stored.end_points)
    return encode(motion, dataclasses.replace(settings, end_joints=names)).data
