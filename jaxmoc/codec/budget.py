"""Each frame's error budget, tracked point by point while single tracks change (float64, NumPy).

The error-bounded encoder rounds a quantized coefficient toward zero (one step nearer, so fewer
bits) wherever every point of that frame stays within the bound. Each frame's decoded pose
depends only on that frame's own coefficients (the pyramid is closed loop), so the decision is a
per-frame one; :class:`FrameErrors` answers it without re-running FK: changing one joint's local
rotation turns the points below it about the joint, changing the root position or a local
translation moves the points below it by one vector.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .. import quaternions as quat
from ..kinematics import Kinematics
from ..skeleton import Skeleton

__all__ = ["FrameErrors", "Proposal"]


@dataclasses.dataclass
class Proposal:
    """One track changed at some frames (``rows``) or all: what the points it moves become, before
    it is accepted.

    Attributes:
        points: ``(k,)`` indices of the points that move.
        positions: ``(n, k, 3)`` their new positions; errors: ``(n, k)`` their new errors.
        frame_error: ``(n,)`` each frame's largest point error with the change.
        joint: the joint whose local rotation or translation changes (``-1``: the root position).
        local: ``(n, 4)`` new local rotation, or ``(n, 3)`` new translation or root position.
        turn: ``(n, 4)`` the global rotation applied below the joint (rotations only).
        rows: the frames proposed, as indices into the tracker's ``n`` frames (``None``: all of
            them); every array above has one row per proposed frame.
    """

    points: np.ndarray
    positions: np.ndarray
    errors: np.ndarray
    frame_error: np.ndarray
    joint: int
    local: np.ndarray
    turn: np.ndarray | None = None
    rows: np.ndarray | None = None


class FrameErrors:
    """Every point's error at ``n`` frames of a decoded motion against its source, updated in place.

    Args:
        skeleton: the skeleton (joints then End Sites are the points, ``M`` of them).
        reference: ``(n, M, 3)`` the source's global positions at these frames, file units.
        root: ``(n, 3)`` decoded root positions; rotations: ``(n, J, 4)`` decoded local rotations as
            the decoder returns them (reduced to the file's channels).
        translations: ``(n, J, 3)`` decoded local translations, or ``None`` (the rest offsets).
    """

    def __init__(self, skeleton: Skeleton, reference: np.ndarray, root: np.ndarray, rotations: np.ndarray,
                 translations: np.ndarray | None = None):
        kinematics = Kinematics.from_skeleton(skeleton, np.float64)
        self.parents = np.asarray(skeleton.parents)
        self.rotations = np.array(rotations, np.float64)
        self.translations = None if translations is None else np.array(translations, np.float64)
        self.root = np.array(root, np.float64)
        self.globals, joints = kinematics.transforms(self.root, self.rotations, self.translations)
        self.positions = kinematics.points(self.globals, joints)
        self.reference = np.asarray(reference, np.float64)
        self.errors = np.linalg.norm(self.positions - self.reference, axis=-1)
        self._below, self._subtree = _subtrees(skeleton)
        every = np.arange(self.positions.shape[1])
        # the points each change leaves in place: a rotation moves what is below its joint, a
        # translation that and the joint itself
        self._still_rotated = [np.setdiff1d(every, b) for b in self._below]
        self._still_translated = [np.setdiff1d(every, np.append(b, a)) for a, b in enumerate(self._below)]

    def frame_errors(self, rows=None) -> np.ndarray:
        """``(n,)`` each frame's largest point error, file units (or ``(len(rows),)`` at ``rows``)."""
        return (self.errors if rows is None else self.errors[rows]).max(axis=1)

    def _propose(self, rows, points, positions, others, joint, local, turn=None) -> Proposal:
        """The proposal whose ``points`` move to ``positions`` at ``rows``; ``others`` are the points
        it leaves in place (their errors count in each frame's largest)."""
        gap = positions - self.reference[_rows_of(rows), points]
        errors = np.sqrt(np.add.reduce(gap * gap, axis=-1))  # np.linalg.norm's sum, without its checks
        frame = errors.max(axis=1) if errors.shape[1] else np.zeros(len(errors))
        if others.size:
            frame = np.maximum(frame, self.errors[_rows_of(rows), others].max(axis=1))
        return Proposal(points, positions, errors, frame, joint, local, turn, rows)

    def propose_rotation(self, joint: int, rotation: np.ndarray, rows: np.ndarray | None = None) -> Proposal:
        """Joint ``joint``'s local rotation becomes ``rotation`` ``(n, 4)`` (already reduced to the
        file's channels) at frames ``rows`` (default all; then ``rotation`` has a row for each):
        the points below it turn about it."""
        at = slice(None) if rows is None else rows
        parent = self.parents[joint]
        step = quat.multiply(rotation, quat.conjugate(self.rotations[at, joint]))
        if parent >= 0:
            frame = self.globals[at, parent]
            step = quat.multiply(quat.multiply(frame, step), quat.conjugate(frame))
        points = self._below[joint]
        pivot = self.positions[at, joint][:, None]
        moved = pivot + quat.rotate(step[:, None], self.positions[_rows_of(rows), points] - pivot)
        return self._propose(rows, points, moved, self._still_rotated[joint], joint, rotation, step)

    def propose_translation(self, joint: int, translation: np.ndarray, rows: np.ndarray | None = None) -> Proposal:
        """Joint ``joint``'s local translation (its offset from its parent) becomes ``translation``."""
        at = slice(None) if rows is None else rows
        shift = quat.rotate(self.globals[at, self.parents[joint]], translation - self.translations[at, joint])
        points = np.concatenate([[joint], self._below[joint]])
        return self._propose(rows, points, self.positions[_rows_of(rows), points] + shift[:, None],
                             self._still_translated[joint], joint, translation)

    def propose_root(self, position: np.ndarray, rows: np.ndarray | None = None) -> Proposal:
        """The root position becomes ``position`` ``(n, 3)``: every point moves with it."""
        at = slice(None) if rows is None else rows
        points = np.arange(self.positions.shape[1])
        return self._propose(rows, points, self.positions[at] + (position - self.root[at])[:, None], points[:0], -1,
                             position)

    def accept(self, proposal: Proposal, where: np.ndarray) -> None:
        """Take the change at the proposed frames where ``where`` (one flag a proposed frame) is true."""
        taken = np.flatnonzero(where)
        if not taken.size:
            return
        rows = taken if proposal.rows is None else np.asarray(proposal.rows)[taken]
        points, j, at = proposal.points, proposal.joint, rows[:, None]
        self.positions[at, points] = proposal.positions[taken]
        self.errors[at, points] = proposal.errors[taken]
        if j < 0:
            self.root[rows] = proposal.local[taken]
        elif proposal.turn is None:
            self.translations[rows, j] = proposal.local[taken]
        else:
            self.rotations[rows, j] = proposal.local[taken]
            subtree = self._subtree[j]
            self.globals[at, subtree] = quat.multiply(proposal.turn[taken, None], self.globals[at, subtree])


def _rows_of(rows):
    """An index that, with a points index, picks ``rows`` x points (``None``: every frame)."""
    return slice(None) if rows is None else np.asarray(rows)[:, None]


def _subtrees(skeleton: Skeleton):
    """Per joint: the points strictly below it, and the joints of its subtree (itself included)."""
    parents = np.asarray(skeleton.point_parents)
    m, j = len(parents), skeleton.num_joints
    below = [[] for _ in range(j)]
    for p in range(m):
        a = parents[p]
        while a >= 0:
            below[a].append(p)
            a = parents[a]
    below = [np.asarray(sorted(b), np.int64) for b in below]
    subtree = [np.asarray([a] + [p for p in below[a] if p < j], np.int64) for a in range(j)]
    return below, subtree
