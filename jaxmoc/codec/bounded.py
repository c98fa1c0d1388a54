"""Error-bounded coding (DESIGN.md §3): every point within ``E`` cm in every frame.

Every joint's local rotation track goes through the quaternion pyramid, the root position and any
animated translations through the R^3 pyramid, each quantized closed-loop with a step of its own:

* **budget**: a share of ``E`` (``position_share``) for the position tracks, the rest for rotations;
* **steps**: a rotation error ``θ_j`` at joint ``j`` moves a point ``p`` below it by at most
  ``θ_j · path(j, p)`` (a chord is shorter than its arc, and ``path`` — the bone lengths from ``j``
  down to ``p`` — is never shorter than their distance in any pose), and these add up along the
  chain. Giving each joint on the worst chain below it an equal share, ``θ_j = E_rot / (n_j L_j)``
  with ``L_j`` the longest path below ``j`` and ``n_j`` the most rotating joints above any point
  below it, bounds every point: the *analytic* steps. A quantized rotation-vector component is off
  by at most half a step, so a step ``s`` bounds the angle by ``√3 s / 2`` (the exponential map
  never lengthens a tangent error);
* **closed loop**: the analytic bound adds worst cases that do not happen together, so the encoder
  scales all steps up by the largest factor whose *decoded* motion still keeps every point and
  frame within ``E`` (a bisection on real decodes, float64 FK against the source), then loosens
  each track's step while the bound holds;
* **rounding toward zero**: each frame's decoded pose depends only on that frame's own codes, and
  most frames sit well inside the bound, so level by level (coarse to fine) each code is moved one
  step nearer zero wherever every point of its frame stays within ``E``
  (:class:`~jaxmoc.codec.budget.FrameErrors` tracks the points as single tracks change). A rounded
  coarse sample moves the predictions of the finer levels, so a frame there may start over the
  bound: its codes first take their other rounding where that lowers the frame's error. Rounding
  the coarser levels can cost more bits below than it saves, so the encoder tries a few depths and
  keeps the smallest file;
* **the promise is checked on the file** the decoder itself (float32) reads back; where float32
  moved a point past the bound, rotation tracks whose decode strays from the closed loop's by more
  than float32 rounding (steps of a radian or more, near a half turn) take finer steps; otherwise
  the rounding aims lower by twice what float32 added (up to three times), then all steps shrink
  by 3 % until it holds.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time

import numpy as np

from .. import quaternions as quat
from ..bitstream import decode_varints, encode_varints, pack
from ..errors import InvalidMotionError, InvalidSettingsError, JmocFormatError
from ..kinematics import Kinematics, reference_positions
from ..pyramid import (ROTATION_SPACES, level_space, analyze, exp_at, interleave, level_sizes, log_at, max_levels, odd_frames, predict, prepare,
                       quantize, quantize_coarsest, synthesize)
from ..skeleton import Motion, Skeleton
from .budget import FrameErrors
from .header import (LIMITS, MAX_COORDINATE, RAW_VALUES, check_limits, check_packed_ratio, parse_skeleton_text,
                     read_sections, read_skeleton, require, skeleton_text)
from .layout import Layout, default_levels, split_motion

__all__ = ["BoundedSettings", "BoundedEncoded", "lever_arms", "analytic_steps", "encode_bounded", "read_bounded",
           "decode_bounded", "max_error_cm", "REPRESENTATION"]

#: The header's ``representation`` of these files (format version 4, or 2 before the chordal space;
#: 5 for a raw store).
REPRESENTATION = "bounded"
#: How far another machine's float32 decode may move a point (cm): the encoder keeps every point
#: this much inside the bound, so the promise holds for a decode on another device or chunking.
DECODE_TOLERANCE_CM = 1e-4
#: Closed-loop rounds that may tighten every step before the encoder gives up.
MAX_TIGHTENING = 30
RAW_VALUE_BYTES = 4
#: A raw store has no pyramid level, so no prediction: it is decoded as a chordal file of no level
#: (by the window programs the coded files of its skeleton use, not a second set).
RAW_SPACE = "chordal"
#: A raw store is built where its values take at most this many times the coded file's bytes:
#: compressed, the raw stores of benchmarks/raw_store.py kept 15-100 % of their values' bytes
#: (joints at rest compress best), and beyond this it could not win (building it compresses and
#: decodes every value, 0.1 s or more for a long clip).
RAW_TRY_FACTOR = 8
#: Passes, per level, that re-round codes at frames a coarser level's rounding put over the bound.
MAX_REPAIRS = 3


@dataclasses.dataclass(frozen=True)
class BoundedSettings:
    """What the error-bounded encoder chooses.

    Attributes:
        max_error_cm: ``E``, the bound on every joint and End Site in every frame.
        position_share: the part of ``E`` spent on the root position and animated translations.
        levels: pyramid levels (default: as many as leave at least 4 coarsest samples).
        search_steps: bisection steps on the scale of all steps above the analytic ones.
        max_scale: the largest scale tried (the analytic bound sums worst cases).
        track_factors: then, per track, each factor its step is loosened by while the bound holds
            (one pass a factor; ``()`` skips it).
        rounding_passes: then, per level, passes that round codes one step toward zero where every
            point of the frame stays within this fraction of the bound (``()``: plain rounding).
        rounding_depths: how many of the finest levels are rounded so; the encoder searches them
            (from the middle one, while the file shrinks) and keeps the smallest file (a coarser
            level's rounding moves the predictions of every finer one, which can cost more than it
            saves: rounding every level never won on our clips).
        rotation_space: how rotation tracks are predicted and their details coded (see
            :mod:`jaxmoc.pyramid`): ``"chordal"`` (format version 4; the decoder needs no
            trigonometry) or ``"quaternion"`` (the tangent-space predictor of format version 2).
        raw_store: write a raw store (format version 5: the tracks' float32 values) where it is
            smaller than the coded file, as for clips of a frame or two.
    """

    max_error_cm: float
    position_share: float = 0.1
    levels: int | None = None
    search_steps: int = 7
    max_scale: float = 32.0
    track_factors: tuple[float, ...] = (2.0, 1.41, 1.19)
    rounding_passes: tuple[float, ...] = (0.8, 0.9, 1.0, 1.0)
    rounding_depths: tuple[int, ...] = (2, 3, 4)
    rotation_space: str = "chordal"
    raw_store: bool = True

    def __post_init__(self):
        if not (isinstance(self.max_error_cm, (int, float)) and math.isfinite(self.max_error_cm)
                and self.max_error_cm > DECODE_TOLERANCE_CM):
            raise InvalidSettingsError(f"the error bound must be a positive number of cm above {DECODE_TOLERANCE_CM:g}, "
                                       f"got {self.max_error_cm!r}")
        if not 0 < self.position_share < 1:
            raise InvalidSettingsError(f"position_share must be in (0, 1), got {self.position_share!r}")
        if self.levels is not None and not (isinstance(self.levels, int) and self.levels >= 0):
            raise InvalidSettingsError(f"levels must be a whole number >= 0, got {self.levels!r}")
        if not (isinstance(self.search_steps, int) and self.search_steps >= 0):
            raise InvalidSettingsError(f"search_steps must be a whole number >= 0, got {self.search_steps!r}")
        if not (math.isfinite(self.max_scale) and self.max_scale >= 1):
            raise InvalidSettingsError(f"max_scale must be at least 1, got {self.max_scale!r}")
        if not all(math.isfinite(f) and f > 1 for f in self.track_factors):
            raise InvalidSettingsError(f"track_factors must be numbers above 1, got {self.track_factors!r}")
        if not all(math.isfinite(f) and 0 < f <= 1 for f in self.rounding_passes):
            raise InvalidSettingsError(f"rounding_passes must be fractions in (0, 1], got {self.rounding_passes!r}")
        if not (self.rounding_depths and all(isinstance(d, int) and not isinstance(d, bool) and d >= 0
                                             for d in self.rounding_depths)):
            raise InvalidSettingsError(f"rounding_depths must be whole numbers >= 0, at least one, got "
                                       f"{self.rounding_depths!r}")
        if self.rotation_space not in ROTATION_SPACES:
            raise InvalidSettingsError(f"rotation_space must be one of {', '.join(ROTATION_SPACES)}, got "
                                       f"{self.rotation_space!r}")


def lever_arms(skeleton: Skeleton, translations: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(L, n)``, each ``(J,)``: per joint, the longest bone path from it to a point below it
    (file units), and the most rotating joints above any point below it (0 where nothing is below).

    With ``translations`` ``(T, J, 3)`` (files animating inner offsets), a bone is as long as its
    longest frame.
    """
    parents = np.asarray(skeleton.point_parents)
    bones = np.linalg.norm(np.asarray(skeleton.point_offsets, np.float64), axis=-1)
    if translations is not None:
        bones[: skeleton.num_joints] = np.linalg.norm(translations, axis=-1).max(axis=0)
    bones[0] = 0.0
    m, j = len(parents), skeleton.num_joints
    depth = np.zeros(m, np.int64)  # joints above the point: all of them rotate it
    order = _top_down(parents)
    for p in order[1:]:
        depth[p] = depth[parents[p]] + 1
    longest = np.zeros(m)  # longest path from the point down to a point below it
    most = np.zeros(m, np.int64)  # the largest depth of a point below it
    for p in order[::-1]:
        a = parents[p]
        if a >= 0:
            longest[a] = max(longest[a], bones[p] + longest[p])
            most[a] = max(most[a], depth[p], most[p])
    return longest[:j], most[:j]


def _top_down(parents: np.ndarray) -> np.ndarray:
    """Point indices, every parent before its children (breadth first from the root)."""
    children = [[] for _ in parents]
    for p, a in enumerate(parents):
        if a >= 0:
            children[a].append(p)
    order, frontier = [], [int(np.flatnonzero(parents < 0)[0])]
    while frontier:
        order += frontier
        frontier = [c for p in frontier for c in children[p]]
    return np.asarray(order)


def analytic_steps(skeleton: Skeleton, max_error_units: float, position_share: float, animated: tuple[int, ...],
                   translations: np.ndarray | None = None) -> tuple[float, np.ndarray]:
    """``(position step, rotation steps (J,))`` that bound every point by ``max_error_units`` (see the
    module doc): file units and radians of a rotation-vector component."""
    arms, counts = lever_arms(skeleton, translations)
    # position tracks: the root, and any animated translations above a point, share their part
    chains = 1 + _most_animated_above(skeleton, animated)
    position_error = position_share * max_error_units / chains
    rotation_error = (1.0 - position_share) * max_error_units
    moved = arms > 0
    theta = np.where(moved, rotation_error / np.maximum(counts * arms, 1e-300), 0.0)
    if (~moved).any():
        # a rotation that moves nothing (a leaf joint without End Site) keeps the precision of a short bone
        short = 0.05 * max(skeleton.height(), float(arms.max()), 1e-9)
        theta[~moved] = rotation_error / (short * max(int(counts.max()), 1))
    return 2.0 * position_error / math.sqrt(3.0), 2.0 * theta / math.sqrt(3.0)


def _most_animated_above(skeleton: Skeleton, animated: tuple[int, ...]) -> int:
    if not animated:
        return 0
    parents = np.asarray(skeleton.point_parents)
    flag = np.zeros(len(parents), bool)
    flag[list(animated)] = True
    count = np.zeros(len(parents), np.int64)
    for p in _top_down(parents):
        count[p] = flag[p] + (count[parents[p]] if parents[p] >= 0 else 0)
    return int(count.max())


def stored_steps(steps) -> np.ndarray:
    """Steps as the file stores them, 3 significant digits (the encoder codes with these, so the
    closed loop measures what the decoder will use; full-precision floats in the header cost about
    350 bytes a file, a seventh of a file at 10 cm)."""
    return np.asarray([float(f"{x:.3g}") for x in np.atleast_1d(np.asarray(steps, np.float64))])


@dataclasses.dataclass
class _Coding:
    """One closed-loop coding of every track group, level by level: ``current`` the decoded samples
    so far, per group; the codes of the coarsest level and of each level done; and, while a level
    is coded, its predictions and codes."""

    current: list
    detail_codes: list
    coarse_codes: list
    preds: list = dataclasses.field(default_factory=list)
    codes: list = dataclasses.field(default_factory=list)

    def copy(self) -> "_Coding":
        return _Coding(list(self.current), [list(d) for d in self.detail_codes], self.coarse_codes)


class _Tracks:
    """Every track of a motion in file order (the root position, each joint's rotation, animated
    translations), coded one at a time so that one track's step can change without the others."""

    def __init__(self, motion: Motion, skeleton: Skeleton, animated: tuple[int, ...], levels: int,
                 rotation_space: str):
        self.samples = [(np.asarray(motion.root_positions, np.float64), "euclidean")]
        self.samples += [(np.asarray(motion.rotations[:, j], np.float64), rotation_space)
                         for j in range(motion.skeleton.num_joints)]
        self.samples += [(np.asarray(motion.joint_translations[:, a], np.float64), "euclidean") for a in animated]
        self.joints, self.animated, self.levels = motion.skeleton.num_joints, animated, levels
        self.rotation_space = rotation_space
        self.project = _joint_projection(skeleton)
        self.three_angles = _three_angles(skeleton)

    def _reconstruction(self, i: int, samples: np.ndarray, blocks=None) -> np.ndarray:
        """A decoded track as the decoder returns it: a rotation reduced to its joint's channels.

        ``blocks`` (row counts) splits the rows into runs of frames of different codings,
        reduced apart: a reduction to fewer than three angles unwraps them along the rows it is
        given (:func:`jaxmoc.quaternions.euler_track`), so one coding's frames must not follow
        another's."""
        if not 1 <= i <= self.joints:
            return samples
        if blocks is None or len(blocks) == 1 or self.three_angles[i - 1]:
            return self.project(i - 1, samples)
        parts = np.split(samples, np.cumsum(blocks)[:-1])
        return np.concatenate([self.project(i - 1, part) for part in parts if len(part)])

    def raw_values(self) -> list:
        """Every track's samples as a raw store keeps them, ``(N, 3)`` each: positions as they
        are, rotations as rotation vectors ``log q`` (what the coarsest level quantizes)."""
        return [quat.log(prepare(x, space)) if space in ROTATION_SPACES else x for x, space in self.samples]

    def code(self, i: int, step: float):
        """``(codes, reconstruction)`` of track ``i`` at ``step``, a stored step (closed loop, float64)."""
        step = float(step)
        samples, space = self.samples[i]
        pyramid, codes = analyze(samples, self.levels, space, coarse_step=step, detail_step=step)
        return codes, self._reconstruction(i, np.asarray(synthesize(pyramid)))

    def code_all(self, steps: np.ndarray):
        """``[(codes, reconstruction)]`` of every track at ``steps`` (one per track), the rotations
        and the translations each analysed as one batch."""
        steps = stored_steps(steps)
        coded = [self.code(0, steps[0])]
        for first, count, space in self._groups()[1:]:
            samples = np.stack([self.samples[i][0] for i in range(first, first + count)], axis=1)  # (N, B, D)
            step = np.asarray(steps[first : first + count], np.float64)[:, None]
            pyramid, (coarse, details) = analyze(samples, self.levels, space, coarse_step=step, detail_step=step)
            recon = np.asarray(synthesize(pyramid))
            coded += [((coarse[:, b], tuple(d[:, b] for d in details)), self._reconstruction(first + b, recon[:, b]))
                      for b in range(count)]
        return coded

    def code_within(self, steps: np.ndarray, passes: tuple[float, ...], depths: tuple[int, ...], bound: float,
                    reference: np.ndarray, skeleton: Skeleton, offsets: np.ndarray | None) -> dict:
        """``{depth: coded}`` for each of ``depths``: :meth:`code_all`, then at the finest ``depth``
        levels (coarse to fine, closed loop) codes rounded toward zero at the frames where every
        point stays within ``bound`` (file units) of ``reference`` ``(T, M, 3)``: fewer bits for
        the same promise (see :meth:`_round_toward_zero`). ``offsets`` ``(J, 3)`` are the rest
        offsets when the file animates translations, else ``None``.

        The depths are coded together: each frame's rounding depends on that frame alone, so one
        level's frames of every depth that rounds it are rounded as one stack of frames (the same
        decisions, a third of the calls for three depths: the calls, not the frames, cost here)."""
        steps = stored_steps(steps)
        n, levels = len(self.samples[0][0]), self.levels
        sizes = level_sizes(n, levels)
        groups = self._groups()
        values, pristine = [], _Coding([], [[] for _ in groups], [])
        for first, count, space in groups:
            stacked = np.stack([self.samples[i][0] for i in range(first, first + count)], axis=1)  # (N, B, D)
            x = prepare(stacked, space)
            step = np.asarray(steps[first : first + count], np.float64)[:, None]
            codes, coarse = quantize_coarsest(x[:: 2**levels], space, step)
            values.append(x)
            pristine.current.append(coarse)
            pristine.coarse_codes.append(codes)
        started: dict[int, _Coding] = {}  # the depths whose rounding has begun, each its own coding
        for level in range(levels - 1, -1, -1):
            frames = odd_frames(n, level)
            here = [(first, count, level_space(space, level)) for first, count, space in groups]  # this level's spaces
            started.update((d, pristine.copy()) for d in depths if d == level + 1)
            codings = [pristine, *started.values()]
            for coding in codings:
                coding.preds = [predict(space, c, len(frames)) for c, (_, _, space) in zip(coding.current, here)]
                coding.codes = [quantize(log_at(space, p, x[frames]), np.asarray(steps[f : f + c])[:, None])[0]
                                for p, x, (f, c, space) in zip(coding.preds, values, here)]
            if started:
                rounding = list(started.values())
                stack = lambda parts: [np.concatenate(group) for group in zip(*parts)]  # frames of every coding
                codes = stack([c.codes for c in rounding])
                self._round_toward_zero(np.tile(reference[frames], (len(rounding), 1, 1)), here,
                                        stack([c.preds for c in rounding]), codes, steps,
                                        [np.tile(x[frames], (len(rounding), 1, 1)) for x in values], passes, bound,
                                        skeleton, offsets, len(frames))
                for i, coding in enumerate(rounding):
                    coding.codes = [c[i * len(frames) : (i + 1) * len(frames)] for c in codes]
            for coding in codings:
                for g, (first, count, space) in enumerate(here):
                    step = np.asarray(steps[first : first + count], np.float64)[:, None]
                    coding.current[g] = interleave(coding.current[g], exp_at(space, coding.preds[g], coding.codes[g] * step),
                                                   sizes[level])
                    coding.detail_codes[g].append(coding.codes[g])
        return {d: self._coded(groups, started.get(d, pristine)) for d in depths}

    def _coded(self, groups, coding: "_Coding") -> list:
        """``[(codes, reconstruction)]`` per track of a finished coding."""
        coded = []
        for g, (first, count, _) in enumerate(groups):
            coded += [((coding.coarse_codes[g][:, b], tuple(d[:, b] for d in coding.detail_codes[g])),
                       self._reconstruction(first + b, coding.current[g][:, b])) for b in range(count)]
        return coded

    def _groups(self) -> list[tuple[int, int, str]]:
        """``(first track, tracks, space)`` of the root, rotation and translation groups present."""
        j, a = self.joints, len(self.animated)
        return [g for g in ((0, 1, "euclidean"), (1, j, self.rotation_space), (1 + j, a, "euclidean")) if g[1]]

    def _round_toward_zero(self, reference, groups, preds, codes, steps, values, passes, bound, skeleton, offsets,
                           block: int):
        """Change ``codes`` (per group ``(n, B, 3)``, in place) of ``n`` frames whose points should be
        at ``reference`` ``(n, M, 3)``, in runs of ``block`` frames of one coding each: first, at
        frames over ``bound`` (a coarser level's rounding moved the predictions), each code to its
        other neighbour where that lowers the frame's error; then, pass after pass, each code one
        step toward zero where every point of the frame stays within ``bound`` times the pass's
        fraction (leaf tracks first, so that the slack goes to the many small tracks)."""
        def decoded(g, b, candidate, rows=slice(None)):
            first, _, space = groups[g]
            return exp_at(space, preds[g][rows, b], candidate * steps[first + b])

        codings = len(reference) // block

        def blocks(rows):
            """Rows per coding of the (sorted) stacked frames ``rows``."""
            return np.bincount(np.asarray(rows) // block, minlength=codings)

        every = [block] * codings
        errors = self.tracker([decoded(g, b, codes[g][:, b]) for g, (_, count, _) in enumerate(groups)
                                    for b in range(count)], reference, skeleton, offsets, project=True, blocks=every)

        def change(g, b, k, rows, candidate, allowed):
            """At frames ``rows``, take ``candidate``'s (a row a frame) component ``k`` where
            ``allowed(frame error with it)`` holds."""
            track = groups[g][0] + b
            proposal = self.propose(errors, track, self._reconstruction(track, decoded(g, b, candidate, rows), blocks(rows)),
                                    rows)
            take = allowed(proposal.frame_error)
            errors.accept(proposal, take)
            codes[g][rows[take], b, k] = candidate[take, k]

        order = [(g, b) for g, (_, count, _) in enumerate(groups) for b in range(count)][::-1]
        for _ in range(MAX_REPAIRS):
            over = np.flatnonzero(errors.frame_errors() > bound)
            if not over.size:
                break
            for g, b in order:
                exact = log_at(groups[g][2], preds[g][over, b], values[g][over, b]) / steps[groups[g][0] + b]
                for k in range(3):
                    other = codes[g][over, b].copy()
                    other[:, k] += np.where(exact[:, k] > other[:, k], 1, -1)
                    now = errors.frame_errors(over)
                    change(g, b, k, over, other, lambda e: (now > bound) & (e < now))
        for fraction in passes:
            for g, b in order:
                for k in range(3):
                    rows = np.flatnonzero(codes[g][:, b, k])
                    if rows.size:
                        nearer = codes[g][rows, b].copy()
                        nearer[:, k] -= np.sign(nearer[:, k])
                        change(g, b, k, rows, nearer, lambda e: e <= bound * fraction)

    def tracker(self, samples, reference: np.ndarray, skeleton: Skeleton, offsets: np.ndarray | None,
                     project: bool = False, blocks=None) -> FrameErrors:
        """A :class:`FrameErrors` of decoded tracks (one ``(n, D)`` array per track, in track order;
        ``project``: rotations not yet reduced to the file's channels, in runs of ``blocks`` frames:
        see :meth:`_reconstruction`) against ``reference``."""
        if project:
            samples = [self._reconstruction(i, x, blocks) for i, x in enumerate(samples)]
        root, rotations, moved = self.split(samples)
        translations = None if offsets is None else local_translations(offsets, len(root), self.animated, moved)
        return FrameErrors(skeleton, reference, root, rotations, translations)

    def propose(self, errors: FrameErrors, track: int, reconstruction: np.ndarray, rows=None):
        """``errors``' proposal for track ``track`` decoded as ``reconstruction`` (reduced to the
        file's channels) at frames ``rows`` (default: all)."""
        if track == 0:
            return errors.propose_root(reconstruction, rows)
        if track <= self.joints:
            return errors.propose_rotation(track - 1, reconstruction, rows)
        return errors.propose_translation(self.animated[track - 1 - self.joints], reconstruction, rows)

    def split(self, reconstructions):
        """``(root (T, 3), rotations (T, J, 4), translations (T, A, 3) or None)``."""
        j = self.joints
        translations = np.stack(reconstructions[1 + j :], axis=1) if self.animated else None
        return reconstructions[0], np.stack(reconstructions[1 : 1 + j], axis=1), translations


def _joint_projection(skeleton: Skeleton):
    """``project(j, q)``: joint ``j``'s rotation track reduced to what the source format holds."""
    from ..io.asfamc import project_bone
    from ..io.bvh import project_joint

    if skeleton.source_format == "asf" and skeleton.asf is not None:
        return lambda j, q: project_bone(skeleton, j, q)
    return lambda j, q: project_joint(skeleton, j, q)


def _three_angles(skeleton: Skeleton) -> list[bool]:
    """Per joint, whether :func:`_joint_projection` leaves its rotation as it is."""
    from ..io.asfamc import keeps_bone_rotation
    from ..io.bvh import keeps_rotation

    keeps = keeps_bone_rotation if skeleton.source_format == "asf" and skeleton.asf is not None else keeps_rotation
    return [keeps(skeleton, j) for j in range(skeleton.num_joints)]


def check_frames(frames, length: int) -> tuple[int, int]:
    """``(a, b)`` as ints inside ``0 <= a < b <= length``, or a one-line error saying what is."""
    try:
        a, b = (int(f) for f in frames)
    except (TypeError, ValueError):
        raise InvalidMotionError(f"frames must be two whole numbers (start, stop), got {frames!r}") from None
    if not 0 <= a < b <= length:
        raise InvalidMotionError(f"frames [{a}, {b}) are not inside the clip's 0..{length}",
                                 cli=f"--frames {a} {b}: not inside the clip's 0..{length}")
    return a, b


def local_translations(offsets: np.ndarray, frames: int, animated, moved) -> np.ndarray:
    """``(frames, J, 3)`` local translations: the rest ``offsets`` ``(J, 3)``, with the decoded
    tracks ``moved`` ``(frames, A, 3)`` of the ``animated`` joints in their place."""
    full = np.broadcast_to(offsets, (frames,) + np.shape(offsets)).copy()
    if animated:
        full[:, list(animated)] = moved
    return full


def _decoded_motion(skeleton: Skeleton, frame_time: float, has_translations: bool, animated, root, rotations,
                    translations) -> Motion:
    """A Motion from decoded tracks, reduced to the channels (or dofs) the source format holds."""
    from ..io.asfamc import project_to_dofs
    from ..io.bvh import project_to_channels

    full = local_translations(skeleton.offsets, len(root), animated, translations) if has_translations else None
    decoded = Motion(skeleton, frame_time, root, quat.make_continuous(quat.normalize(rotations), axis=0), full)
    return project_to_dofs(decoded) if skeleton.source_format == "asf" else project_to_channels(decoded)


def max_error_cm(reference: np.ndarray, motion: Motion) -> float:
    """The largest distance, cm, between ``reference`` ``(T, M, 3)`` float64 positions and the
    motion's (float64 FK), over every point and frame."""
    positions = reference_positions(motion)
    return float(np.sqrt(np.max(np.sum((positions - reference) ** 2, axis=-1)))) * motion.skeleton.cm_per_unit


@dataclasses.dataclass
class BoundedEncoded:
    """The result of :func:`encode_bounded`: the bytes and what the closed loop measured.

    Attributes:
        data: the ``.jmoc`` bytes (format version 4, or 2 for the ``"quaternion"`` rotation space,
            or 5 for a raw store; representation ``"bounded"``).
        settings: the settings used.
        measured_max_error_cm: the decoder's largest error over every point and frame (float64 FK).
        scale: the root position's final step over its analytic step (the global factor, before
            the per-track rounds).
        trials: ``(step / analytic step, max error cm)`` of every closed-loop trial (of the root
            position's step in the global rounds, of the track's step in the per-track rounds).
        encode_s: seconds.
        raw: whether ``data`` is a raw store (format version 5: the tracks as float32 values, for
            clips so short that their codes and steps take more bytes).
    """

    data: bytes
    settings: BoundedSettings
    measured_max_error_cm: float
    scale: float
    trials: list
    encode_s: float
    raw: bool = False
    #: bytes a library shares with other clips: none (see :attr:`jaxmoc.codec.Encoded.shared_bytes`)
    shared_bytes = 0

    @property
    def representation(self) -> str:
        return REPRESENTATION

    def summary(self) -> str:
        """One line: what the encoder chose."""
        return (f"error-bounded, every point within {self.settings.max_error_cm:.4g} cm "
                f"(measured {self.measured_max_error_cm:.4g} cm)" + (", stored raw (float32 values: fewer bytes "
                                                                      "than coded)" if self.raw else ""))


def encode_bounded(motion: Motion, settings: BoundedSettings, *, reference=None) -> BoundedEncoded:
    """Compress ``motion`` so that its decode keeps every joint and End Site within
    ``settings.max_error_cm`` in every frame (measured, not estimated: see the module doc).

    ``reference`` (``(T, M, 3)`` float64 global positions of ``motion``) may be passed to save
    recomputing it.
    """
    start = time.perf_counter()
    check_limits(motion)
    s = motion.skeleton
    split = split_motion(motion)
    skeleton = split.skeleton
    frames = motion.num_frames
    levels = min(default_levels(frames) if settings.levels is None else settings.levels, max_levels(frames))
    norms = np.linalg.norm(motion.rotations, axis=-1)
    if np.abs(norms - 1).max() > 1e-6:
        worst = norms.flat[np.abs(norms - 1).argmax()]
        raise InvalidMotionError(f"rotations must be unit quaternions (a norm is {worst:.6g})")
    reference = reference_positions(motion) if reference is None else np.asarray(reference, np.float64)
    bound = settings.max_error_cm - DECODE_TOLERANCE_CM  # what the encoder aims at: the promise less a margin
    # the loop measures on the skeleton as the decoder will read it back (text rounds the offsets)
    skeleton = parse_skeleton_text(skeleton_text(skeleton), skeleton.source_format, skeleton.cm_per_unit, None, 0)
    translations = motion.joint_translations
    position_step, rotation_steps = analytic_steps(skeleton, bound / s.cm_per_unit, settings.position_share,
                                                   split.animated, translations)
    analytic = np.concatenate([[position_step], rotation_steps, [position_step] * len(split.animated)])
    tracks = _Tracks(motion, skeleton, split.animated, levels, settings.rotation_space)
    kinematics = Kinematics.from_skeleton(skeleton, np.float64)
    trials = []

    def error_of(reconstructions):
        """The largest error over every point and frame, cm (float64 FK of the decoded tracks)."""
        root, rotations, moved = tracks.split(reconstructions)
        full = None if translations is None else local_translations(skeleton.offsets, frames, split.animated, moved)
        positions = kinematics.positions(root, rotations, full)
        return float(np.sqrt(np.max(np.sum((positions - reference) ** 2, axis=-1)))) * s.cm_per_unit

    def trial(steps):
        coded = tracks.code_all(steps)
        error = error_of([r for _, r in coded])
        trials.append((float(steps[0] / analytic[0]), error))
        return coded, error

    # 1. one scale on the analytic steps: the largest that keeps the bound (a bisection on decodes)
    scale = 1.0
    coded, error = trial(analytic)
    for _ in range(MAX_TIGHTENING):  # float error past the analytic bound: tighten until it holds
        if error <= bound:
            break
        scale *= 0.5 * bound / error
        previous = error
        try:
            coded, error = trial(analytic * scale)
        except InvalidMotionError:  # steps so fine that the codes overflow: the error does not come from them
            far = float(np.abs(reference).max()) * s.cm_per_unit
            if far * 2.0**-24 > 0.1 * settings.max_error_cm:  # float32 cannot hold the bound this far out
                raise _precision_error(settings, reference, s.cm_per_unit) from None
            raise _floor_error(settings, previous) from None
    else:
        raise _precision_error(settings, reference, s.cm_per_unit)
    low, high = math.log(scale), math.log(scale * settings.max_scale)
    for _ in range(settings.search_steps):
        mid = 0.5 * (low + high)
        candidate, e = trial(analytic * math.exp(mid))
        if e <= bound:
            low, scale, coded, error = mid, math.exp(mid), candidate, e
        else:
            high = mid
    steps = analytic * scale
    # 2. per track: loosen each step by a factor while the bound still holds (coarse factors first)
    offsets = None if translations is None else np.asarray(skeleton.offsets, np.float64)
    errors = tracks.tracker([r for _, r in coded], reference, skeleton, offsets)
    every = np.ones(frames, bool)
    for factor in settings.track_factors:
        # every track's pyramid is its own, so all candidates of a round come from one batched
        # analysis; taking them is sequential (each taken one spends some of the bound)
        candidates = tracks.code_all(steps * factor)
        for i, candidate in enumerate(candidates):
            proposal = tracks.propose(errors, i, candidate[1])
            e = float(proposal.frame_error.max()) * s.cm_per_unit
            trials.append((float(steps[i] * factor / analytic[i]), e))
            if e <= bound:
                errors.accept(proposal, every)
                steps[i] *= factor
                coded[i] = candidate
    # 3. codes rounded toward zero wherever a frame has room under the bound (closed loop, per
    # frame), at each depth tried, aiming a little inside the bound for float32's sake
    def rounded(depths, steps, target):
        return tracks.code_within(steps, settings.rounding_passes, depths, target / s.cm_per_unit, reference, skeleton,
                                  offsets)

    def pack(steps, codes, error):
        return _pack(motion, skeleton, split.animated, levels, steps, codes, settings.max_error_cm, error,
                     settings.rotation_space)

    target = max(bound - 2.0 * DECODE_TOLERANCE_CM, 0.5 * bound)
    depths = sorted({min(d, levels) for d in settings.rounding_depths} if settings.rounding_passes else {0})
    tried, coded_at = {}, {}

    def size(i):
        """Bytes of the file rounded at ``depths[i]`` (infinite where its repair left a frame over)."""
        if not coded_at:
            coded_at.update(rounded(tuple(depths), steps, target))  # every depth at once (see code_within)
        if i not in tried:
            coded = coded_at[depths[i]]
            over = error_of([r for _, r in coded]) > bound
            tried[i] = (math.inf if over else len(pack(steps, [c for c, _ in coded], 0.0)), coded)
        return tried[i][0]

    # the size is about unimodal in the depth: from the middle one, step while the file shrinks
    best = len(depths) // 2
    size(best)
    for direction in (1, -1):
        while 0 <= best + direction < len(depths) and size(best + direction) < size(best):
            best += direction
    depth, coded = depths[best], tried[best][1]
    # 4. the smallest, checked with the decoder itself (float32): the promise is on its output
    checked = _checked_file(lambda steps, target: rounded((depth,), steps, target)[depth], steps.copy(), target, coded, error_of,
                            bound, reference, pack)
    if checked is None:
        raise _precision_error(settings, reference, s.cm_per_unit)
    data, steps, measured = checked
    # 5. a clip so short that its float32 values take fewer bytes than its codes is stored raw
    # (checked like any file), tried where the values' bytes could compress below the coded file's
    raw = False
    if settings.raw_store and RAW_VALUE_BYTES * 3 * len(tracks.samples) * frames <= RAW_TRY_FACTOR * len(data):
        values = tracks.raw_values()
        raw_error = max_error_cm(reference, decode_bounded(_pack_raw(motion, skeleton, split.animated, values,
                                                                     settings.max_error_cm, 0.0)))
        if raw_error <= bound:
            stored = _pack_raw(motion, skeleton, split.animated, values, settings.max_error_cm, raw_error)
            if len(stored) < len(data):
                data, measured, raw = stored, raw_error, True
    return BoundedEncoded(data, settings, measured, float(steps[0] / analytic[0]), trials, time.perf_counter() - start,
                          raw)


def _checked_file(code, steps, target: float, coded, error_of, bound: float, reference, pack):
    """``(bytes, steps, measured cm)`` of the file of ``coded`` (``code(steps, target)``'s
    ``[(codes, reconstruction)]`` per track), checked with the decoder itself (float32): where it
    moves a point past ``bound``, the rotation tracks whose decode strays from the closed loop's
    (:func:`_stray_tracks`) take finer steps; otherwise the rounding aims lower by twice what
    float32 added (up to three times), then (or where the float64 reconstruction is over) all
    steps tighten; ``None`` if nothing holds.

    ``error_of`` gives the float64 error (cm) of reconstructions, ``pack(steps, codes, error cm)``
    the file."""
    aims = 0
    for _ in range(MAX_TIGHTENING):
        codes, reconstructions = [c for c, _ in coded], [r for _, r in coded]
        error = error_of(reconstructions)
        if error > bound:  # re-rounding after a moved prediction failed somewhere
            steps = steps * 0.97
        else:
            decoded = decode_bounded(pack(steps, codes, error))
            measured = max_error_cm(reference, decoded)
            if measured <= bound:
                # the header reports what the decoder measured (it does not change the decode)
                return pack(steps, codes, measured), steps, measured
            stray = [i for i in _stray_tracks(decoded, reconstructions) if steps[i] > STRAY_STEP * 2.0**-STRAY_HALVINGS]
            if stray:
                steps = steps.copy()
                steps[stray] = np.where(steps[stray] > STRAY_STEP, STRAY_STEP, 0.5 * steps[stray])
            elif measured - error >= 0.5 * bound:
                return None  # float32 alone moves points by half the bound: no step can fix that
            elif aims < 3:
                aims += 1
                target = max(min(target, error) - 2.0 * max(measured - error, DECODE_TOLERANCE_CM), 0.5 * bound)
            else:
                steps = steps * 0.97
        try:
            coded = code(steps, target)
        except InvalidMotionError:  # steps so fine that the codes overflow
            return None
    return None


#: A rotation track whose decode strays this far (radians, at some frame) from the closed loop's
#: float64 reconstruction is not float32 rounding (about 1e-6) but a coding that amplifies it: steps
#: of a radian or more (a joint whose subtree is short against the bound) put rotation vectors
#: and details near a half turn, where the prediction flips between nearly opposite neighbours.
STRAY_ANGLE = 1e-3
#: The step such a track takes first (radians); one already finer halves, at most this many times.
STRAY_STEP, STRAY_HALVINGS = 0.25, 6


def _stray_tracks(decoded: Motion, reconstructions: list) -> list[int]:
    """The rotation tracks (indices into the track list: joint ``j`` is track ``j + 1``) whose
    decoded rotations are more than :data:`STRAY_ANGLE` from ``reconstructions``' at some frame."""
    joints = decoded.skeleton.num_joints
    ours = np.stack(reconstructions[1 : 1 + joints], axis=1)
    angle = quat.geodesic_distance(ours, np.asarray(decoded.rotations, np.float64))
    return [j + 1 for j in np.flatnonzero(angle.max(axis=0) > STRAY_ANGLE)]


def _floor_error(settings: BoundedSettings, error_cm: float) -> InvalidMotionError:
    """The motion keeps an error that no step removes: its decode cannot reproduce it at all."""
    return InvalidMotionError(
        f"the decoded motion stays {error_cm:.3g} cm from the original however fine the steps (an error of "
        f"{settings.max_error_cm:g} cm was asked): something in the file is not represented; please report it "
        "with the file")


def _precision_error(settings: BoundedSettings, reference: np.ndarray, cm_per_unit: float) -> InvalidMotionError:
    far = float(np.abs(reference).max()) * cm_per_unit
    return InvalidMotionError(
        f"an error bound of {settings.max_error_cm:g} cm is finer than float32 decoding holds for a motion "
        f"{far:.3g} cm from the origin; loosen the bound or move the motion nearer the origin")


def _meta(motion: Motion, skeleton: Skeleton, animated, bound_cm: float, measured_cm: float, tracks: dict) -> dict:
    """The header of an error-bounded file; ``tracks`` its coding's own entries (levels first)."""
    return {
        "representation": REPRESENTATION,
        "frames": motion.num_frames,
        "frame_time": motion.frame_time,
        "cm_per_unit": skeleton.cm_per_unit,
        "format": skeleton.source_format,
        "bound_cm": bound_cm,
        "encoder_max_error_cm": float(f"{measured_cm:.6g}"),
        "tracks": {**tracks, "animated": list(animated), "translations": motion.joint_translations is not None},
    }


def _file(meta: dict, skeleton: Skeleton, code: bytes, version: int, frames: int) -> bytes:
    sections = [(b"META", json.dumps(meta, separators=(",", ":")).encode()),
                (b"SKEL", skeleton_text(skeleton).encode()), (b"CODE", code)]
    return check_packed_ratio(pack(sections, version=version), frames, skeleton.num_joints)


def _pack(motion: Motion, skeleton: Skeleton, animated, levels: int, steps: np.ndarray, codes, bound_cm: float,
          measured_cm: float, rotation_space: str) -> bytes:
    """The file: per-track steps (root, each joint's rotation, each animated translation) in the
    header; format version 4 where the rotations are chordal, else 2 (as written before it)."""
    j = skeleton.num_joints
    stored = stored_steps(steps)
    layout = Layout.bounded(motion.num_frames, levels, skeleton.num_joints, len(animated), rotation_space)
    flat = layout.flatten(np.zeros(0, np.int64), np.zeros(0, np.int64), codes)
    steps_of = {"root": float(stored[0]), "rotations": [float(x) for x in stored[1 : 1 + j]],
                "translations": [float(x) for x in stored[1 + j :]]}
    meta = _meta(motion, skeleton, animated, bound_cm, measured_cm, {"levels": levels, "steps": steps_of})
    if rotation_space != "quaternion":
        meta["tracks"]["rotation_space"] = rotation_space
    return _file(meta, skeleton, encode_varints(flat), 2 if rotation_space == "quaternion" else 4, motion.num_frames)


def _pack_raw(motion: Motion, skeleton: Skeleton, animated, values: list, bound_cm: float, measured_cm: float) -> bytes:
    """A raw store (format version 5): every track's ``values`` (:meth:`_Tracks.raw_values`) as
    little-endian float32 in the file's track order, no pyramid and no steps."""
    layout = Layout.bounded(motion.num_frames, 0, skeleton.num_joints, len(animated), RAW_SPACE)
    flat = layout.flatten(np.zeros(0), np.zeros(0), [(v, ()) for v in values], dtype=np.float64)
    meta = _meta(motion, skeleton, animated, bound_cm, measured_cm, {"levels": 0, "values": RAW_VALUES})
    return _file(meta, skeleton, flat.astype("<f4").tobytes(), 5, motion.num_frames)


@dataclasses.dataclass
class BoundedStored:
    """What an error-bounded file stores, as dequantized pyramid coefficients per track group.

    Attributes:
        skeleton: the skeleton; frame_time: seconds; meta: the header.
        layout: the file's :class:`~jaxmoc.codec.layout.Layout`.
        coarse, details: per group, ``(B, n_L, 3)`` float32 and per level ``(B, n_odd, 3)`` float32.
        animated: joints with translation tracks; has_translations: whether the source animated offsets.
    """

    skeleton: Skeleton
    frame_time: float
    meta: dict
    layout: Layout
    coarse: tuple
    details: tuple
    animated: tuple[int, ...]
    has_translations: bool


def read_bounded(sections: dict, meta: dict, path=None) -> BoundedStored:
    """Validate an error-bounded file's header and dequantize its codes (no synthesis yet)."""
    meta_offset = sections[b"META"][1]
    try:
        frames, tracks = int(meta["frames"]), meta["tracks"]
        levels, animated = tracks["levels"], tuple(tracks["animated"])
        raw = "values" in tracks  # a raw store's float32 values (absent: codes)
        if not raw:
            root_step = float(tracks["steps"]["root"])
            rotation_steps = np.asarray(tracks["steps"]["rotations"], np.float64)
            translation_steps = np.asarray(tracks["steps"]["translations"], np.float64)
        with_translations = tracks["translations"]
        rotation_space = tracks.get("rotation_space", "quaternion")
        frame_time = float(meta["frame_time"])
        bound, measured = meta["bound_cm"], meta["encoder_max_error_cm"]
    except (ValueError, KeyError, TypeError, OverflowError, AttributeError) as e:
        raise JmocFormatError(path, meta_offset, f"header is malformed ({e.__class__.__name__}: {e})") from None
    require(1 <= frames <= LIMITS["frames"], path, meta_offset, f"absurd frame count {frames}")
    require(type(levels) is int and 0 <= levels <= min(LIMITS["levels"], max_levels(frames)), path, meta_offset,
            "bad pyramid levels")
    require(type(with_translations) is bool, path, meta_offset, "bad 'translations' flag")
    require(rotation_space in ROTATION_SPACES, path, meta_offset, f"unknown rotation space {rotation_space!r}")
    require(all(type(x) in (int, float) and math.isfinite(x) for x in (bound, measured)) and bound > 0
            and 0 <= measured <= bound * (1 + 1e-5), path, meta_offset,  # measured is written to 6 digits
            f"bad error bound {bound!r} (measured {measured!r})")
    skeleton = read_skeleton(sections, meta, path)
    j = skeleton.num_joints
    require(all(type(a) is int and 0 < a < j for a in animated) and list(animated) == sorted(set(animated))
            and (with_translations or not animated), path, meta_offset,
            "animated joints out of range, repeated or out of order (joint 0, the root, is never among them)")
    if raw:
        require(levels == 0 and "steps" not in tracks and "rotation_space" not in tracks, path, meta_offset,
                "a raw store has pyramid levels, steps or a rotation space")
        return _read_raw(sections, meta, frames, skeleton, frame_time, animated, with_translations, path)
    every = np.concatenate([[root_step], rotation_steps.reshape(-1), translation_steps.reshape(-1)])
    require(rotation_steps.shape == (j,) and translation_steps.shape == (len(animated),), path, meta_offset,
            f"step counts ({rotation_steps.size} rotations, {translation_steps.size} translations) do not match "
            f"the {j} joints and {len(animated)} animated ones")
    require(np.all(np.isfinite(every)) and np.all(every > 0), path, meta_offset, "bad quantization steps")
    layout = Layout.bounded(frames, levels, j, len(animated), rotation_space)
    code_raw, code_offset = sections[b"CODE"]
    expected = layout.count()
    require(expected <= len(code_raw), path, code_offset,
            f"code section holds fewer than the {expected} integers the header implies")
    blocks = layout.group_blocks(decode_varints(code_raw, expected, path, code_offset))
    steps = {"root": [root_step], "rotations": rotation_steps, "translations": translation_steps}
    coarse, details = [], []
    for group, (group_coarse, group_details) in zip(layout.groups, blocks):
        step = np.asarray(steps[group.name], np.float64)[:, None, None]
        values = [group_coarse * step] + [d * step for d in group_details]
        # a forged step can make any number: no coefficient of motion capture is this large
        require(all(np.all(np.isfinite(v)) and (not v.size or np.abs(v).max() <= MAX_COORDINATE) for v in values),
                path, meta_offset, "quantization steps make coefficients out of range")
        coarse.append(np.asarray(values[0], np.float32))
        details.append(tuple(np.asarray(v, np.float32) for v in values[1:]))
    return BoundedStored(skeleton, frame_time, meta, layout, tuple(coarse), tuple(details), animated,
                         with_translations)


def _read_raw(sections: dict, meta: dict, frames: int, skeleton: Skeleton, frame_time: float, animated,
              with_translations: bool, path) -> BoundedStored:
    """:func:`read_bounded` of a raw store (its ``values`` checked by
    :func:`~jaxmoc.codec.header.read_meta`): its float32 values are the coarsest (only) level."""
    layout = Layout.bounded(frames, 0, skeleton.num_joints, len(animated), RAW_SPACE)
    code_raw, code_offset = sections[b"CODE"]
    expected = layout.count()
    require(len(code_raw) == RAW_VALUE_BYTES * expected, path, code_offset,
            f"code section holds {len(code_raw)} bytes, not the {RAW_VALUE_BYTES * expected} of the "
            f"{expected} float32 values the header implies")
    values = np.frombuffer(code_raw, "<f4").astype(np.float32)
    # a forged value can be anything: no coordinate or rotation vector of motion capture is this large
    require(np.all(np.isfinite(values)) and (not values.size or np.abs(values).max() <= MAX_COORDINATE), path,
            code_offset, "a stored value is not finite or out of range")
    coarse = tuple(block for block, _ in layout.group_blocks(values))
    return BoundedStored(skeleton, frame_time, meta, layout, coarse, tuple(() for _ in coarse), animated,
                         with_translations)


def decode_bounded(data: bytes, path=None, frames: tuple[int, int] | None = None) -> Motion:
    """Error-bounded ``.jmoc`` bytes to a :class:`Motion` (pure-JAX synthesis, no IK); ``frames``
    ``(a, b)`` decodes only frames ``a .. b-1``."""
    sections, meta = read_sections(data, path)
    return motion_of(read_bounded(sections, meta, path), frames)


def motion_of(stored: BoundedStored, frames: tuple[int, int] | None = None) -> Motion:
    """Synthesize the tracks (or frames ``[a, b)`` of them) by the program of the clip's length
    bucket (and the window's: :mod:`jaxmoc.codec.programs`) and assemble the motion in the
    source's channel layout."""
    from .programs import frame_range

    decoded = frame_range(stored, *(check_frames(frames, stored.layout.frames) if frames is not None
                                    else (0, stored.layout.frames)))
    root = np.asarray(decoded["root"], np.float64)
    rotations = quat.make_continuous(quat.normalize(np.asarray(decoded["rotations"], np.float64)), axis=0)
    full = None
    if stored.has_translations:
        full = local_translations(stored.skeleton.offsets, len(root), stored.animated,
                                  np.asarray(decoded["translations"], np.float64) if stored.animated else None)
    return Motion(stored.skeleton, stored.frame_time, root, rotations, full)
