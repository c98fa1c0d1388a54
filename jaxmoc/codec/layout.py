"""The file's layout in one place: which joints are tracks, which tracks there are, and where
every integer of the ``CODE`` section comes from.

The encoder writes from :class:`Layout` and the reader reads from it, so a new track kind is one
more :class:`TrackGroup` in :meth:`Layout.of` (plus the code that produces and consumes its samples).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..pyramid import level_sizes, max_levels
from ..skeleton import Motion, Skeleton

__all__ = ["Split", "split_motion", "TrackGroup", "Layout", "default_levels"]


@dataclasses.dataclass(frozen=True)
class Split:
    """Which joints the pose model covers and which are coded as tracks.

    Attributes:
        chain: the *root chain* (the root, or a placeholder root down to the joint carrying the
            body's position), whose rotations are tracks.
        model_joints: every other joint, in skeleton order: the pose model's joints.
        animated: inner joints whose translations are animated (tracks).
        skeleton: the skeleton with constant channel translations folded into its offsets.
    """

    chain: tuple[int, ...]
    model_joints: tuple[int, ...]
    animated: tuple[int, ...]
    skeleton: Skeleton


def split_motion(motion: Motion) -> Split:
    """The :class:`Split` of a motion (DESIGN.md §1, encode step 1)."""
    s = motion.skeleton
    h = s.height()
    anim = None
    offsets = s.offsets.copy()
    if motion.joint_translations is not None:
        tr = motion.joint_translations
        anim = np.ptp(tr, axis=0).max(axis=-1) > 1e-6 * h
        anim[0] = False
        constant = s.has_position_channels() & ~anim
        constant[0] = False
        offsets[constant] = tr[0, constant]
    chain = s.root_chain(anim)
    animated = tuple(int(j) for j in np.nonzero(anim)[0]) if anim is not None else ()
    model_joints = tuple(j for j in range(s.num_joints) if j not in chain)
    return Split(chain, model_joints, animated, s.replace(offsets=offsets))


def default_levels(frames: int) -> int:
    """Pyramid levels when the settings name none: all but the last two."""
    return max(0, max_levels(frames) - 2)


@dataclasses.dataclass(frozen=True)
class TrackGroup:
    """Tracks of one kind, coded alike.

    Attributes:
        name: ``"root"`` (root position), ``"chain"`` (root-chain rotations), ``"translations"``
            (animated inner translations), ``"ends"`` (end-point global positions) or
            ``"rotations"`` (every joint's rotation, error-bounded files).
        space: ``"euclidean"`` (samples in R^3), or a rotation space (see :mod:`jaxmoc.pyramid`):
            ``"quaternion"`` (details as rotation vectors) or ``"chordal"`` (as Gibbs vectors).
        step: the key of its quantization step in the header's ``steps`` (one number for the
            group, or a list with one per track).
        count: tracks in the group.
    """

    name: str
    space: str
    step: str
    count: int

    #: coded components per sample (positions, or rotation vectors for quaternion tracks)
    dim = 3


@dataclasses.dataclass(frozen=True)
class Layout:
    """The order and shape of every integer in the ``CODE`` section.

    In order: the mean pose as rotation vectors ``(n, 3)``; the geodesics ``(k, active, 3)``; per
    track (groups in order), its coarsest samples component-major ``(3, n_L)``; then per kept detail
    level (coarsest first), per track, the details component-major ``(3, n_odd)``.
    """

    frames: int
    levels: int
    drop: int
    model_joints: int
    geodesics: int
    active: int
    groups: tuple[TrackGroup, ...]

    @classmethod
    def of(cls, frames: int, levels: int, drop: int, model_joints: int, geodesics: int, active: int,
           chain: int, animated: int, end_points: int, model_in_code: bool = True) -> "Layout":
        """The layout of a file; the track groups and their order are defined here and nowhere else.
        Without ``model_in_code`` (a shared model, in a section of its own) the code section holds
        the tracks alone."""
        if not model_in_code:
            model_joints = geodesics = active = 0
        groups = [TrackGroup("root", "euclidean", "root", 1), TrackGroup("chain", "quaternion", "rotation", chain)]
        if animated:
            groups.append(TrackGroup("translations", "euclidean", "root", animated))
        groups.append(TrackGroup("ends", "euclidean", "position", end_points))
        return cls(frames, levels, drop, model_joints, geodesics, active, tuple(groups))

    @classmethod
    def bounded(cls, frames: int, levels: int, joints: int, animated: int,
                rotation_space: str = "quaternion") -> "Layout":
        """The layout of an error-bounded file (no pose model): the root position, every joint's
        rotation (in ``rotation_space``: ``"chordal"`` from format version 4), animated
        translations; no level dropped."""
        groups = [TrackGroup("root", "euclidean", "root", 1), TrackGroup("rotations", rotation_space, "rotations", joints)]
        if animated:
            groups.append(TrackGroup("translations", "euclidean", "root", animated))
        return cls(frames, levels, 0, 0, 0, 0, tuple(groups))

    @property
    def num_tracks(self) -> int:
        return sum(g.count for g in self.groups)

    def track_groups(self) -> list[TrackGroup]:
        """The group of each track, in code order."""
        return [g for g in self.groups for _ in range(g.count)]

    def coarse_size(self) -> int:
        return level_sizes(self.frames, self.levels)[-1]

    def detail_sizes(self) -> list[int]:
        """Odd samples per detail level, coarsest first (all ``levels``, dropped ones included)."""
        sizes = level_sizes(self.frames, self.levels)
        return [sizes[self.levels - 1 - i] - sizes[self.levels - i] for i in range(self.levels)]

    def count(self) -> int:
        """Integers in the ``CODE`` section."""
        samples = self.coarse_size() + sum(self.detail_sizes()[: self.levels - self.drop])
        components = sum(g.count * g.dim for g in self.groups)
        return self.model_joints * 3 + self.geodesics * self.active * 3 + components * samples

    def flatten(self, mean_codes, geodesic_codes, track_codes, dtype=np.int64) -> np.ndarray:
        """One ``dtype`` stream from the model codes and per-track ``(coarse (n_L, 3), details)``,
        details coarsest first (at least the kept levels); a raw store's values are floats."""
        streams = [np.asarray(mean_codes).reshape(-1), np.asarray(geodesic_codes).reshape(-1)]
        streams += [np.asarray(coarse).T.reshape(-1) for coarse, _ in track_codes]
        for level in range(self.levels - self.drop):
            streams += [np.asarray(details[level]).T.reshape(-1) for _, details in track_codes]
        return np.concatenate([np.asarray(x, dtype) for x in streams])

    def unflatten(self, codes: np.ndarray):
        """The inverse of :meth:`flatten`: ``(mean (n, 3), geodesics (k, active, 3), tracks)``, each
        track ``(coarse (n_L, 3), details)`` with ``None`` for the dropped (finest) levels."""
        mean, geodesics, blocks = self._read(codes)
        dropped = (None,) * self.drop
        tracks = [(coarse[i], tuple(d[i] for d in details) + dropped)
                  for (coarse, details), g in zip(blocks, self.groups) for i in range(g.count)]
        return mean, geodesics, tracks

    def group_blocks(self, codes: np.ndarray) -> list[tuple[np.ndarray, tuple]]:
        """The tracks of :meth:`unflatten` stacked per group, for a layout with no model and no
        dropped level (an error-bounded file): per group, ``(coarse (count, n_L, 3), details)``,
        details coarsest first ``(count, n_odd, 3)``, views of ``codes``."""
        if self.model_joints or self.geodesics or self.drop:
            raise ValueError("group_blocks reads a layout without a pose model or dropped levels")
        return self._read(codes)[2]

    def _read(self, codes: np.ndarray):
        """The code stream in :meth:`flatten`'s order: ``(mean, geodesics, per group (coarse,
        kept details))``. A group's tracks are consecutive in every level's run, so each level of
        a group is one reshape (a view of ``codes``)."""
        pos = 0

        def take(count: int, shape: tuple) -> np.ndarray:
            nonlocal pos
            out = codes[pos : pos + count].reshape(shape)
            pos += count
            return out

        n, k, active = self.model_joints, self.geodesics, self.active
        mean = take(n * 3, (n, 3))
        geodesics = take(k * active * 3, (k, active, 3))

        def block(samples: int, g: TrackGroup) -> np.ndarray:  # (count, samples, dim)
            return take(g.count * g.dim * samples, (g.count, g.dim, samples)).transpose(0, 2, 1)

        coarse = [block(self.coarse_size(), g) for g in self.groups]
        details = [[] for _ in self.groups]
        for odd in self.detail_sizes()[: self.levels - self.drop]:
            for i, g in enumerate(self.groups):
                details[i].append(block(odd, g))
        return mean, geodesics, [(c, tuple(d)) for c, d in zip(coarse, details)]
