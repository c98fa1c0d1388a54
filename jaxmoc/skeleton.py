"""The data model: :class:`Skeleton` (the hierarchy) and :class:`Motion` (a clip on it).

Both are plain containers of NumPy arrays, read by the file formats and written by the decoder;
the JAX stages take their arrays. Conventions are DESIGN.md §2: quaternions ``(w, x, y, z)``,
distances in the file's own unit, public arrays in the file's joint order.
"""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np

from .errors import InvalidMotionError

__all__ = ["Skeleton", "Motion", "CM_PER_UNIT_CMU", "FRAME_TIME_RANGE", "frame_time_problem", "tree_depths"]

#: CMU's ASF/AMC length unit (and that of its BVH conversions): 1/0.45 inch, in centimetres.
CM_PER_UNIT_CMU = 2.54 / 0.45

POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")


@dataclasses.dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint hierarchy.

    Attributes:
        names: joint names, ``J`` of them, in file order (the root first).
        parents: ``(J,)`` int, parent index of each joint, ``-1`` for the root; parents come first.
        offsets: ``(J, 3)`` rest offset of each joint from its parent, in file units.
        channels: per joint, the channel names in file order (BVH names, e.g. ``"Zrotation"``).
        end_sites: ``(S, 3)`` End Site offsets from their parent joint (leaf markers, no channels).
        end_site_parents: ``(S,)`` int, the joint each End Site hangs from.
        cm_per_unit: centimetres per file unit (detected from the standing height or given).
        source_format: ``"bvh"`` or ``"asf"``; the ASF extras live in ``asf`` (axis, dofs, limits).
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_sites: np.ndarray
    end_site_parents: np.ndarray
    cm_per_unit: float
    source_format: str = "bvh"
    asf: dict | None = None

    def __post_init__(self):
        parents = np.asarray(self.parents, np.int64)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "offsets", np.asarray(self.offsets, np.float64).reshape(-1, 3))
        object.__setattr__(self, "end_sites", np.asarray(self.end_sites, np.float64).reshape(-1, 3))
        object.__setattr__(self, "end_site_parents", np.asarray(self.end_site_parents, np.int64).reshape(-1))
        n = len(self.names)
        if n == 0:
            raise InvalidMotionError("a skeleton needs at least one joint")
        if parents.shape != (n,) or self.offsets.shape != (n, 3) or len(self.channels) != n:
            raise InvalidMotionError("names, parents, offsets and channels must have one entry per joint")
        if parents[0] != -1 or np.any(parents[1:] < 0) or np.any(parents[1:] >= np.arange(1, n)):
            raise InvalidMotionError("parents must list the root (-1) first and every parent before its child")
        if len(self.end_site_parents) != len(self.end_sites):
            raise InvalidMotionError("end_sites and end_site_parents must have the same length")
        if np.any(self.end_site_parents < 0) or np.any(self.end_site_parents >= n):
            raise InvalidMotionError("end_site_parents must name joints of the skeleton")
        if not (np.isfinite(self.offsets).all() and np.isfinite(self.end_sites).all()):
            raise InvalidMotionError("skeleton offsets contain NaN or infinite values")
        try:
            cm = float(self.cm_per_unit)
        except (TypeError, ValueError):
            cm = float("nan")
        if not (np.isfinite(cm) and cm > 0):
            raise InvalidMotionError(f"cm_per_unit must be a positive finite number, got {self.cm_per_unit!r}")

    @property
    def num_joints(self) -> int:
        return len(self.names)

    @property
    def num_points(self) -> int:
        """Joints plus End Sites: the ``M`` points whose global positions the metrics use."""
        return len(self.names) + len(self.end_sites)

    @property
    def num_channels(self) -> int:
        """Channels of the source file (BVH CHANNELS summed; ASF: 6 root + the dofs)."""
        return sum(len(c) for c in self.channels)

    @property
    def point_names(self) -> tuple[str, ...]:
        """Names of the ``M`` points: joints, then ``"<parent>_end"`` per End Site."""
        counts: dict[int, int] = {}
        names = list(self.names)
        for p in self.end_site_parents:
            counts[p] = counts.get(p, 0) + 1
            suffix = "_end" if counts[p] == 1 else f"_end{counts[p]}"
            names.append(self.names[p] + suffix)
        return tuple(names)

    @property
    def point_parents(self) -> np.ndarray:
        """``(M,)`` parent of every point (joints, then End Sites)."""
        return np.concatenate([self.parents, self.end_site_parents])

    @property
    def point_offsets(self) -> np.ndarray:
        """``(M, 3)`` rest offsets of every point from its parent."""
        return np.concatenate([self.offsets, self.end_sites], axis=0)

    def index(self, name: str) -> int:
        """Index of a joint by name (``KeyError`` names the joints there are)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no joint {name!r}; joints are: {', '.join(self.names)}") from None

    def has_position_channels(self) -> np.ndarray:
        """``(J,)`` bool: joints whose channels include positions."""
        return np.array([any(c in POSITION_CHANNELS for c in ch) for ch in self.channels])

    def rest_positions(self) -> np.ndarray:
        """``(M, 3)`` global positions of all points with every rotation the identity."""
        offsets = self.point_offsets
        parents = self.point_parents
        pos = np.zeros_like(offsets)
        for i in range(len(offsets)):
            pos[i] = offsets[i] if parents[i] < 0 else pos[parents[i]] + offsets[i]
        return pos

    def height(self) -> float:
        """Extent of the rest pose along its longest axis, in file units (a standing height).

        The root itself is left out: some files put it on the floor, far from the body.
        """
        rest = self.rest_positions()
        if len(rest) > 1:
            rest = rest[1:]
        return float(np.max(rest.max(0) - rest.min(0)))

    def same_hierarchy(self, other: "Skeleton") -> bool:
        """Same names, parents, channel layouts and End Sites (offsets may differ)."""
        return (
            self.names == other.names
            and np.array_equal(self.parents, other.parents)
            and self.channels == other.channels
            and np.array_equal(self.end_site_parents, other.end_site_parents)
        )

    def depths(self) -> np.ndarray:
        """``(J,)`` each joint's depth in the tree: 0 at the root."""
        return tree_depths(self.parents)

    def children(self) -> list[list[int]]:
        """Child points of every point (joints then End Sites), by point index."""
        kids: list[list[int]] = [[] for _ in range(self.num_points)]
        for i, p in enumerate(self.point_parents):
            if p >= 0:
                kids[p].append(i)
        return kids

    def leaves(self) -> tuple[int, ...]:
        """Points without children (End Sites, and joints without children), by point index."""
        return tuple(i for i, kids in enumerate(self.children()) if not kids)

    def end_points(self, preset="merged") -> tuple[int, ...]:
        """Point indices of the end joints a codec stores, by preset or by name.

        ``"merged"``: :meth:`default_end_points`; ``"leaves"``: every leaf; ``"dense"``: the
        leaves and, on each limb, the joint halfway from the root (knees, elbows; for low
        distortion targets); or point names (a tuple, or one comma-separated string: joints, or
        ``"<joint>_end"`` for End Sites).
        """
        if preset == "merged":
            return self.default_end_points()
        leaves = self.leaves()
        if preset == "leaves":
            return leaves
        if preset == "dense":
            parents = self.point_parents
            middles = set()
            for leaf in leaves:
                chain = [leaf]
                while parents[chain[-1]] >= 0:
                    chain.append(int(parents[chain[-1]]))
                middles.add(chain[len(chain) // 2])
            return tuple(sorted(set(leaves) | middles - {0}))
        names = tuple(n.strip() for n in preset.split(",")) if isinstance(preset, str) else tuple(preset)
        missing = [n for n in names if n not in self.point_names]
        if missing:
            raise InvalidMotionError(f"no joint or End Site named {missing[0]!r}; points are: {', '.join(self.point_names)}")
        return tuple(sorted(self.point_names.index(n) for n in names))

    def default_end_points(self, merge_radius: float = 0.15) -> tuple[int, ...]:
        """Point indices of the end joints (DESIGN.md §3): the leaves that matter visually.

        Leaves (End Sites, and joints without children) are taken one each, except that leaves
        of one small subtree (fingers of a hand, eyes of a head: every leaf within
        ``merge_radius`` skeleton heights of the subtree's top) merge into the joint where their
        branches meet.
        """
        kids = self.children()
        rest = self.rest_positions()
        h = self.height()
        leaves_under: list[list[int]] = [[] for _ in range(self.num_points)]
        for i in range(self.num_points - 1, -1, -1):
            leaves_under[i] = [i] if not kids[i] else [l for c in kids[i] for l in leaves_under[c]]
        chosen: list[int] = []
        stack = [0]  # an explicit stack: a deep chain must not hit Python's recursion limit
        while stack:
            i = stack.pop()
            leaves = leaves_under[i]
            spread = max(np.linalg.norm(rest[l] - rest[i]) for l in leaves)
            if len(leaves) > 1 and spread <= merge_radius * h and i != 0:
                while len(kids[i]) == 1:  # down to where the branches meet
                    i = kids[i][0]
                chosen.append(i)
            elif not kids[i]:
                chosen.append(i)
            else:
                stack.extend(reversed(kids[i]))
        return tuple(sorted(chosen))

    def root_chain(self, animated_translation: np.ndarray | None = None) -> tuple[int, ...]:
        """Joints whose rotations are stored as trajectories rather than through the pose model.

        The root, and, when the root is a placeholder with a single child that carries the body's
        own position channels (as in the Bandai Namco files: a static ``joint_Root`` above an
        animated ``Hips``), the joints down to that child.
        """
        chain = [0]
        if animated_translation is None:
            return tuple(chain)
        kids = [[c for c in point_kids if c < self.num_joints] for point_kids in self.children()]
        j = 0
        path = [0]
        while len(kids[j]) == 1:
            j = kids[j][0]
            path.append(j)
            if animated_translation[j]:
                chain = list(path)
        return tuple(chain)

    def replace(self, **changes) -> "Skeleton":
        return dataclasses.replace(self, **changes)

    def copy(self) -> "Skeleton":
        """A skeleton equal to this one that shares nothing mutable with it (its arrays, the ASF
        extras), without validating it again (it was when it was made)."""
        return copy.deepcopy(self)


#: Frame times a motion may have, seconds: 100 kHz to a frame a minute (capture runs at 24 to 1000 fps).
FRAME_TIME_RANGE = (1e-5, 60.0)


def frame_time_problem(frame_time) -> str | None:
    """Why ``frame_time`` (seconds) is not a motion's, or None."""
    low, high = FRAME_TIME_RANGE
    if isinstance(frame_time, bool) or not isinstance(frame_time, (int, float, np.number)):
        return f"{frame_time!r} is not a number of seconds"
    if not (math.isfinite(frame_time) and low <= frame_time <= high):
        return f"{frame_time:g} s is not a frame time (from {low:g} s to {high:g} s: {1 / high:g} to {1 / low:g} fps)"
    return None


def tree_depths(parents) -> np.ndarray:
    """``(J,)`` depths of the tree ``parents`` (root -1, parents before children): 0 at the root."""
    depth = np.zeros(len(parents), np.int64)
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1
    return depth


#: Unit names :func:`jaxmoc.load` (``cm_per_unit="m"``) and the command line (``--unit m``) take:
#: centimetres per unit ("cmu": the CMU database's, 2.54 / 0.45 cm).
UNITS = {"cm": 1.0, "mm": 0.1, "m": 100.0, "inch": 2.54, "cmu": CM_PER_UNIT_CMU}
#: A human's standing height (1.2-2.5 m) in each unit: ``(low, high)`` file units, the unit's name.
_HUMAN_HEIGHTS = ((1.2, 2.5, "m"), (20.0, 45.0, "cmu"), (45.0, 120.0, "inch"), (120.0, 250.0, "cm"),
                  (1200.0, 2500.0, "mm"))


def unit_guess(height_units: float) -> tuple[float, str | None]:
    """``(cm per file unit, its name)`` guessed from a standing height in file units; the name is
    None where the height fits no unit for a human (DESIGN.md §2), and CMU's unit is assumed.

    A human is about 1.2-2.5 m tall: heights of 20-45 units are read as CMU's unit (5.64 cm),
    1.2-2.5 as metres, 45-120 as inches, 120-250 as centimetres, 1200-2500 as millimetres.
    """
    h = float(height_units)
    for low, high, name in _HUMAN_HEIGHTS:
        if low <= h < high:
            return UNITS[name], name
    return CM_PER_UNIT_CMU, None


def detect_cm_per_unit(height_units: float) -> float:
    """Centimetres per file unit, guessed from a standing height in file units (see
    :func:`unit_guess`); anything that fits no unit falls back to CMU's. Pass ``cm_per_unit`` to
    the readers to say otherwise."""
    return unit_guess(height_units)[0]


def unit_note(skeleton: "Skeleton", given: bool) -> str:
    """How ``skeleton``'s unit was decided, in words (``given``: stated by the user)."""
    cm, h = skeleton.cm_per_unit, skeleton.height()
    if given:
        return f"{cm:.4g} cm per file unit, as given"
    _, name = unit_guess(h)
    if name is None:
        return (f"{cm:.4g} cm per file unit, assumed: the height, {h:.4g} units, fits no unit for a human's "
                "1.2-2.5 m, so CMU's unit was taken (give --unit or --cm-per-unit)")
    return f"{cm:.4g} cm per file unit ({name}), guessed from the height, {h:.4g} units (give --unit to say otherwise)"


def cm_per_unit_of(value) -> float | None:
    """A unit as the readers take it: None (guess it), a positive number of centimetres per file
    unit, or a name in :data:`UNITS`."""
    if value is None:
        return None
    if isinstance(value, str):
        if value.lower() not in UNITS:
            raise ValueError(f"unknown unit {value!r}: give one of {', '.join(UNITS)} or centimetres per unit")
        return UNITS[value.lower()]
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)) or not (math.isfinite(value) and value > 0):
        raise ValueError(f"cm_per_unit must be a positive number of centimetres per file unit or a unit name, got {value!r}")
    return float(value)


@dataclasses.dataclass(frozen=True, eq=False)
class Motion:
    """A clip: a skeleton and its animation.

    Attributes:
        skeleton: the hierarchy.
        frame_time: seconds per frame.
        root_positions: ``(T, 3)`` root position per frame, file units.
        rotations: ``(T, J, 4)`` local joint rotations, unit quaternions ``(w, x, y, z)``.
        joint_translations: ``(T, J, 3)`` local translation of every joint per frame, only when the
            file animates positions of joints other than the root (else ``None``: the offsets hold).
    """

    skeleton: Skeleton
    frame_time: float
    root_positions: np.ndarray
    rotations: np.ndarray
    joint_translations: np.ndarray | None = None

    def __post_init__(self):
        root = np.asarray(self.root_positions, np.float64)
        rot = np.asarray(self.rotations, np.float64)
        object.__setattr__(self, "root_positions", root)
        object.__setattr__(self, "rotations", rot)
        j = self.skeleton.num_joints
        if rot.ndim != 3 or rot.shape[1:] != (j, 4):
            raise InvalidMotionError(f"rotations must be (T, {j}, 4), got {rot.shape}")
        if root.shape != (rot.shape[0], 3):
            raise InvalidMotionError(f"root_positions must be ({rot.shape[0]}, 3), got {root.shape}")
        if rot.shape[0] == 0:
            raise InvalidMotionError("a motion needs at least one frame")
        if not (np.isfinite(rot).all() and np.isfinite(root).all()):
            raise InvalidMotionError("motion contains NaN or infinite values")
        if (why := frame_time_problem(self.frame_time)) is not None:
            raise InvalidMotionError(f"frame_time: {why}")
        if self.joint_translations is not None:
            tr = np.asarray(self.joint_translations, np.float64)
            if tr.shape != (rot.shape[0], j, 3):
                raise InvalidMotionError(f"joint_translations must be ({rot.shape[0]}, {j}, 3), got {tr.shape}")
            if not np.isfinite(tr).all():
                raise InvalidMotionError("joint_translations contain NaN or infinite values")
            object.__setattr__(self, "joint_translations", tr)

    @property
    def num_frames(self) -> int:
        return self.rotations.shape[0]

    @property
    def frame_rate(self) -> float:
        return 1.0 / self.frame_time

    @property
    def duration(self) -> float:
        return self.num_frames * self.frame_time

    def local_translations(self) -> np.ndarray:
        """``(T, J, 3)`` local translation of each joint: offsets, root positions, animated positions."""
        if self.joint_translations is not None:
            tr = self.joint_translations.copy()
        else:
            tr = np.broadcast_to(self.skeleton.offsets, (self.num_frames, *self.skeleton.offsets.shape)).copy()
        tr[:, 0] = self.root_positions
        return tr

    def slice(self, start: int, stop: int | None = None) -> "Motion":
        """Frames ``start:stop`` as a new motion."""
        s = slice(start, stop)
        tr = None if self.joint_translations is None else self.joint_translations[s]
        return Motion(self.skeleton, self.frame_time, self.root_positions[s], self.rotations[s], tr)

    def replace(self, **changes) -> "Motion":
        return dataclasses.replace(self, **changes)
