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
import functools

import jax.numpy as jnp
import numpy as np

from .codec import Stored, encode, read, reconstruct, settings_of
from .pga import PoseModel
from .errors import InvalidMotionError, JaxmocError
from .io import read_input_bytes
from .metrics import contact_frames, contact_runs, foot_slide, lowest_points
from .skeleton import Motion

__all__ = ["load", "blend_weights", "move_end_joint", "offset_root", "pin_feet", "feet", "apply", "to_jmoc",
           "MotionEdit", "chain_of", "edit_targets", "edit_motion", "edit_bounded"]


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


# -- error-bounded files: the decoded motion, edited by IK on the edited joints' chains ----------

#: Joints above an edited point that its IK turns (a foot's toe, ankle, knee and hip).
CHAIN_JOINTS = 4
#: Weight of each turn (radians) against the end-point error (skeleton heights) in that IK: it
#: picks, among the poses that reach the target, the one nearest the decoded pose.
TURN_WEIGHT = 1e-3


@dataclasses.dataclass(frozen=True)
class MotionEdit:
    """An edit of a decoded motion (what :func:`edit_motion` does to an error-bounded file).

    Attributes:
        moves: ``((point name, (dx, dy, dz)), ...)``: offsets of points' paths, file units.
        root_offset: ``(dx, dy, dz)`` of the whole body, file units, or None.
        frames: ``(start, stop)`` the moves and the root offset apply to (None: every frame).
        blend: frames to ease in and out of ``frames``.
        pin_feet: hold each foot still while it is on the ground (contacts as :func:`pin_feet` finds them).
        up_axis: the vertical axis (1: y up).
    """

    moves: tuple = ()
    root_offset: tuple | None = None
    frames: tuple[int, int] | None = None
    blend: int = 0
    pin_feet: bool = False
    up_axis: int = 1


def chain_of(skeleton, point: int, joints: int = CHAIN_JOINTS) -> tuple[int, ...]:
    """The ``joints`` joints above point ``point`` (nearest first), the root left out: what an
    edit of that point turns. Every point not below the last of them stays where it was."""
    parents = skeleton.point_parents
    chain, j = [], int(parents[point])
    while j > 0 and len(chain) < joints:
        chain.append(j)
        j = int(parents[j])
    return tuple(chain)


def _point_index(skeleton, name: str) -> int:
    names = skeleton.point_names
    if name not in names:
        ends = ", ".join(names[e] for e in skeleton.default_end_points())
        raise InvalidMotionError(f"{name!r} is not a joint or End Site of this skeleton; its end joints are: {ends}")
    return names.index(name)


def _feet(skeleton, positions: np.ndarray, up_axis: int) -> list[int]:
    ends = list(skeleton.default_end_points())
    return [ends[i] for i in lowest_points(positions[:, ends], 2, up_axis)]


def edit_targets(motion: Motion, edit: MotionEdit, positions: np.ndarray):
    """``(points, targets (T, P, 3), weights (T, P), root_positions (T, 3))``: where the edit sends
    each edited point (file units) and how much of each frame is edited (0: not at all)."""
    s, n = motion.skeleton, motion.num_frames
    w_range = blend_weights(n, edit.frames or (0, n), edit.blend)
    root = np.array(motion.root_positions, np.float64)
    shift = np.zeros((n, 3))
    if edit.root_offset is not None:  # the whole body, rigidly: no IK
        shift = w_range[:, None] * np.asarray(edit.root_offset, np.float64)
        root = root + shift
    moved = positions + shift[:, None]
    points, targets, weights = [], [], []
    for name, offset in edit.moves:
        p = _point_index(s, name)
        if not chain_of(s, p):
            raise InvalidMotionError(f"{name!r} has no joint above it but the root: move the body with the root offset")
        points.append(p)
        targets.append(moved[:, p] + w_range[:, None] * np.asarray(offset, np.float64))
        weights.append(w_range)
    if edit.pin_feet:
        h = s.height()
        for p in _feet(s, moved, edit.up_axis):
            if not chain_of(s, p):  # a foot hanging from the root (a prop): nothing to turn
                continue
            # contacts on the decoded foot; the pins on its path (moved, where a move sends it)
            path = targets[points.index(p)] if p in points else moved[:, p]
            contact = contact_frames(moved[:, p : p + 1], edit.up_axis, h, motion.frame_time)[:, 0]
            pinned, w_pin = path.copy(), np.zeros(n)
            for start, stop in contact_runs(contact):
                if stop - start < 2:
                    continue
                w = blend_weights(n, (start, stop), 4)
                hold = path[start:stop].mean(axis=0)
                hold[edit.up_axis] = path[start:stop, edit.up_axis].min()
                pinned[w > 0] = hold
                w_pin = np.maximum(w_pin, w)
            track = (1 - w_pin[:, None]) * path + w_pin[:, None] * pinned
            if p in points:
                i = points.index(p)
                targets[i], weights[i] = track, np.maximum(weights[i], w_pin)
            else:
                points.append(p), targets.append(track), weights.append(w_pin)
    if not points:
        return (), np.zeros((n, 0, 3)), np.zeros((n, 0)), root
    return tuple(points), np.stack(targets, axis=1), np.stack(weights, axis=1), root


def _chain_solve(kinematics, root, rotations, targets, translations, chain, points, point_weights, scale):
    """Per frame, turns ``(C, 3)`` (rotation vectors) of the ``chain`` joints ``(C,)`` that put
    ``points`` ``(P,)`` on ``targets`` ``(P, 3)``: Levenberg-Marquardt, vmapped over the frames.
    The indices, ``point_weights`` ``(P,)`` (0 for a padding slot) and ``scale`` (the skeleton
    height) are data, so one program serves every edit of a skeleton with as many (padded) chain
    joints and points (see :func:`_padded`)."""
    import jax
    import optimistix as optx

    from . import quaternions as quat

    def residual(turns, frame):
        root_p, local, target, tr = frame
        # a padded chain names its last joint again: every copy takes the first copy's turn (so the
        # scatter writes one value), and the other copies' variables are unused
        first = jnp.argmax(chain[:, None] == chain[None, :], axis=1)
        used = turns[first]
        turned = local.at[chain].set(quat.multiply(local[chain], quat.exp(used)))
        reached = kinematics.positions(root_p, turned, tr)[points]
        own = (first == jnp.arange(chain.shape[0]))[:, None]
        return jnp.concatenate([(point_weights[:, None] * (reached - target) / scale).reshape(-1),
                                TURN_WEIGHT * jnp.where(own, turns, 0.0).reshape(-1)])

    solver = optx.LevenbergMarquardt(rtol=1e-8, atol=1e-8)

    def one(root_p, local, target, tr):
        start = jnp.zeros((chain.shape[0], 3), root_p.dtype)
        return optx.least_squares(residual, solver, start, args=(root_p, local, target, tr), max_steps=64,
                                  throw=False).value

    tr_axis = None if translations is None else 0
    return jax.vmap(one, in_axes=(0, 0, 0, tr_axis))(root, rotations, targets, translations)


@functools.cache
def _chain_program():
    """:func:`_chain_solve` jitted, once per process."""
    import jax

    return jax.jit(_chain_solve)


def _padded(values, multiple: int) -> np.ndarray:
    """``values`` (not empty) repeated at the end to a multiple of ``multiple`` (at least one)."""
    values = np.asarray(values, np.int64)
    assert len(values), "nothing to pad"
    size = max(multiple, -(-len(values) // multiple) * multiple)
    return np.concatenate([values, np.repeat(values[-1:], size - len(values))])


def edit_motion(motion: Motion, edit: MotionEdit, positions: np.ndarray | None = None) -> Motion:
    """The motion with ``edit`` applied: the root offset rigidly, moved and pinned points by IK on
    the joints of their chains (:func:`chain_of`), on the frames the edit touches. Every other
    joint keeps its rotation, so every point outside the chains' subtrees moves only with the root
    offset; bone lengths never change. The IK solves in float64 (as the decoder's). ``positions``
    (``motion``'s float64 global positions, ``(T, M, 3)``) may be passed to save computing them."""
    import jax

    from .kinematics import Kinematics, reference_positions

    positions = reference_positions(motion) if positions is None else positions
    points, targets, weights, root = edit_targets(motion, edit, positions)
    rotations = np.array(motion.rotations, np.float64)
    frames = np.nonzero(weights.max(axis=1) > 0)[0] if len(points) else np.zeros(0, np.int64)
    if len(frames):
        chains = [chain_of(motion.skeleton, p) for p in points]
        chain = tuple(dict.fromkeys(j for c in chains for j in c))  # a joint in two chains is turned once
        translations = motion.joint_translations
        # frames to a power of two from 256, chain joints to a multiple of 8 (two legs), points of 2,
        # each padded by repeating its last: one program per skeleton for most edits
        padded = _padded(frames, 1 << max(8, (len(frames) - 1).bit_length()))
        chain_padded, point_slots = _padded(chain, 2 * CHAIN_JOINTS), _padded(np.arange(len(points)), 2)
        with jax.enable_x64(True):
            kin = Kinematics.from_skeleton(motion.skeleton, jnp.float64)
            turns = np.asarray(_chain_program()(
                kin, jnp.asarray(root[padded]), jnp.asarray(rotations[padded]),
                jnp.asarray(targets[padded][:, point_slots]),
                None if translations is None else jnp.asarray(translations[padded], jnp.float64),
                jnp.asarray(chain_padded), jnp.asarray(np.asarray(points)[point_slots]),
                jnp.asarray((np.arange(len(point_slots)) < len(points)).astype(np.float64)),
                jnp.asarray(float(motion.skeleton.height()))))[: len(frames), : len(chain)]
        from . import quaternions as quat

        turned = quat.multiply(rotations[frames][:, list(chain)], quat.exp(turns))
        rotations[np.ix_(frames, list(chain))] = turned
    return dataclasses.replace(motion, root_positions=root, rotations=rotations)


def edit_bounded(data: bytes, edit: MotionEdit, max_error_cm: float | None = None, path=None):
    """Edit an error-bounded ``.jmoc``: decode, :func:`edit_motion`, and encode again at the file's
    own bound (or ``max_error_cm``). Returns ``(bytes, report)``; ``report`` holds the bytes before
    and after, the bound, the error the encoder measured against the edited motion, and the feet's
    slide over their contacts before and after (``foot_slide_cm_per_s_before``, ``..._after``:
    :func:`jaxmoc.metrics.foot_slide` of the two lowest end joints, contacts found on the decoded
    input). The re-encoded file keeps every point within the bound of the edited motion, so every
    point outside the edited chains stays within it of the input's decode; a bound of ``E`` cm
    lets a pinned foot jitter by up to ``E`` from frame to frame, which its slide averages out."""
    from .codec import BoundedSettings, decode, encode_bounded
    from .kinematics import reference_positions

    decoded = decode(data, path)
    if decoded.meta.get("representation") != "bounded":
        raise JaxmocError("edit_bounded edits error-bounded files; edit a PGA/IK file through its trajectories "
                          "(editing.load, then apply or to_jmoc)")
    before = decoded.motion
    bound = float(decoded.meta["bound_cm"]) if max_error_cm is None else float(max_error_cm)
    positions = reference_positions(before)
    edited = edit_motion(before, edit, positions)
    encoded = encode_bounded(edited, BoundedSettings(bound))
    s, cm = before.skeleton, before.skeleton.cm_per_unit
    feet = _feet(s, positions, edit.up_axis)
    contact = contact_frames(positions[:, feet], edit.up_axis, s.height(), before.frame_time)
    after = reference_positions(decode(encoded.data).motion)
    report = {"bytes_before": len(data), "bytes_after": len(encoded.data), "bound_cm": bound,
              "measured_max_error_cm": encoded.measured_max_error_cm,
              "foot_slide_cm_per_s_before": foot_slide(positions[:, feet], contact, before.frame_time, edit.up_axis) * cm,
              "foot_slide_cm_per_s_after": foot_slide(after[:, feet], contact, before.frame_time, edit.up_axis) * cm}
    return encoded.data, report
