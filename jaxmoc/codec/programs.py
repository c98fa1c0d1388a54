"""Error-bounded decoding programs that do not depend on the clip (DESIGN.md §5b).

A :class:`TrackStore` holds the dequantized pyramid coefficients of one or many error-bounded
clips of one *structure* (the same joints, parents, End Sites, channel layout, animated joints and
rotation space; pyramid levels cut to at most :data:`PROGRAM_LEVELS`, the coarser ones synthesized
once on the host), end to end per level, each clip's frames starting on a multiple of ``2^L``.
Rows are gathered on the host, so a program's shapes depend on the structure, the window length
and the call size alone. :func:`decode_windows` is the pure JAX decode of windows ``[start, start
+ T)`` of any of its clips: the clip, its length and the start are data, so one traced program
serves every clip, length and window of a window length ``T`` and call size (:func:`program`, kept
by :func:`jaxmoc.cache.executable` in memory and on disk).

Per window it returns the local rotations reduced to the channels (or ASF dofs) the source holds
(the decoder's output, and what the encoder's closed loop bounded), the root position, animated
translations and, on request, the global positions of every joint and End Site by FK in the same
program.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .. import cache
from .. import quaternions as quat
from ..kinematics import Kinematics
from ..pyramid import ROTATION_SPACES, Pyramid, level_sizes, span_rows, synthesize, synthesize_rows
from ..skeleton import Skeleton

__all__ = ["MIN_BUCKET", "length_bucket", "Structure", "TrackStore", "decode_windows", "decode_rows",
           "gather_rows", "program", "run", "frame_range", "whole_clip", "tiled", "call_batch", "TILE", "WINDOW_BATCH", "SMALL_BATCH", "PROGRAM_LEVELS"]

#: The fewest frames a program is built for: shorter clips and windows share it.
MIN_BUCKET = 16


def length_bucket(frames: int, smallest: int = MIN_BUCKET) -> int:
    """The power of two (at least ``smallest``) a clip of ``frames`` or a window is padded to."""
    return cache.length_bucket(frames, smallest)


def _projection(skeleton: Skeleton):
    """``(patterns, conjugators)``: the joints whose rotation the source holds in fewer than three
    angles, grouped by ``(Euler order for the decomposition, kept axes in composition order,
    joints)``, and per such joint the fixed frame ``C`` (ASF ``axis``; identity for BVH) the
    angles are taken in: the projection :func:`jaxmoc.io.bvh.project_joint` and
    :func:`jaxmoc.io.asfamc.project_bone` compute, per frame."""
    from ..io.bvh import ROTATION_CHANNELS

    asf = skeleton.asf if skeleton.source_format == "asf" else None
    groups, frames = {}, []
    for j in range(skeleton.num_joints):
        if asf is not None:
            listed = "".join(x[1] for x in asf["dofs"][j] if x[0] == "r").upper()[::-1]  # Acclaim: first applied first
            frame = np.asarray(asf["axis_quaternions"][j], np.float64)
        else:
            listed = "".join(c[0] for c in skeleton.channels[j] if c in ROTATION_CHANNELS).upper()
            frame = np.array([1.0, 0.0, 0.0, 0.0])
        if len(listed) == 3:
            continue
        missing = "".join(a for a in "XYZ" if a not in listed)
        full = listed[:1] + missing[:1] + listed[1:] + missing[1:] if listed else "XYZ"
        kept = tuple(full.index(a) for a in listed)
        groups.setdefault((full, listed, kept), []).append(j)
        frames.append((j, frame))
    patterns = tuple((full, listed, kept, tuple(joints)) for (full, listed, kept), joints in groups.items())
    order = [j for *_, joints in patterns for j in joints]
    by_joint = dict(frames)
    conjugators = np.stack([by_joint[j] for j in order]) if order else np.zeros((0, 4))
    return patterns, conjugators


@dataclasses.dataclass(frozen=True)
class Structure:
    """What a decoding program is built for (static): the skeleton's tree and channel structure,
    the animated joints and the pyramid levels. Clips of one structure share programs whatever
    their bone lengths, ASF axes or lengths."""

    levels: int
    joints: int
    animated: tuple[int, ...]
    has_translations: bool
    parents: tuple[int, ...]
    end_site_parents: tuple[int, ...]
    patterns: tuple  # see _projection
    rotation_space: str = "quaternion"

    @classmethod
    def of(cls, skeleton: Skeleton, levels: int, animated, has_translations: bool,
           rotation_space: str = "quaternion") -> "Structure":
        return cls(int(levels), skeleton.num_joints, tuple(int(a) for a in animated), bool(has_translations),
                   tuple(int(p) for p in skeleton.parents), tuple(int(p) for p in skeleton.end_site_parents),
                   _projection(skeleton)[0], rotation_space)

    @property
    def spaces(self) -> tuple[str, ...]:
        return ("euclidean", self.rotation_space) + (("euclidean",) if self.animated else ())

    def kinematics(self, offsets, end_sites) -> Kinematics:
        """FK of this structure with one clip's ``offsets`` ``(J, 3)`` and ``end_sites`` ``(S, 3)``."""
        return Kinematics.from_tree(self.parents, self.end_site_parents, offsets, end_sites)


@dataclasses.dataclass
class TrackStore:
    """The coefficients of clips of one :class:`Structure`, end to end (NumPy, float32).

    Attributes:
        structure: what every clip shares.
        capacity: frames the store holds (a power of two), the clips' each rounded up to ``2^L``.
        arrays: ``{"coarse": per group (capacity / 2^L, B_g, 3), "details": per group, per level
            coarsest first (capacity / 2^(l+1), B_g, 3), "offsets" (C, J, 3), "end_sites" (C, S, 3),
            "frames" (C, P, 4)}``: coarse samples (rotation vectors for rotation tracks), details,
            and each clip's rest offsets, End Sites and ASF axis frames of its projected joints.
        rows: ``(C, L + 1)`` int32, where each clip starts in the coarse and each detail array.
        lengths: ``(C,)`` int32 frames of each clip.
    """

    structure: Structure
    capacity: int
    arrays: dict
    rows: np.ndarray
    lengths: np.ndarray

    @classmethod
    def of(cls, clips, capacity: int | None = None) -> "TrackStore":
        """A store of :class:`~jaxmoc.codec.bounded.BoundedStored` clips of one structure, with
        room for ``capacity`` frames (default: the power of two that holds them)."""
        clips = list(clips)
        structures = {_structure(c) for c in clips}
        if len(structures) != 1:
            raise ValueError("a TrackStore holds clips of one structure (skeleton, animated joints, levels); "
                             "group them with TrackStore.group first")
        structure = structures.pop()
        levels = structure.levels
        unit = 2**levels
        slots = [-(-c.layout.frames // unit) * unit for c in clips]
        needed = max(sum(slots), 1)
        capacity = length_bucket(needed, max(MIN_BUCKET, unit)) if capacity is None else int(capacity)
        if capacity < needed or capacity % unit:
            raise ValueError(f"capacity {capacity} does not hold {needed} frames in multiples of {unit}")
        starts = np.concatenate([[0], np.cumsum(slots)[:-1]]).astype(np.int64)
        rows = np.stack([starts // unit] + [starts // 2 ** (levels - i) for i in range(levels)], axis=1) \
            if clips else np.zeros((0, levels + 1), np.int64)
        reduced = [_reduced(clip, levels) for clip in clips]
        coarse, details = [], []
        for g in range(len(structure.spaces)):
            tracks = clips[0].coarse[g].shape[0]
            # samples first, tracks second: a window's gather reads whole rows of every track
            c = np.zeros((capacity // unit, tracks, 3), np.float32)
            d = [np.zeros((capacity // 2 ** (levels - i), tracks, 3), np.float32) for i in range(levels)]
            for (clip_coarse, clip_details), row in zip(reduced, rows):
                values = np.swapaxes(clip_coarse[g], 0, 1)
                c[row[0] : row[0] + len(values)] = values
                for i in range(levels):
                    values = np.swapaxes(np.asarray(clip_details[g][i], np.float32), 0, 1)
                    d[i][row[1 + i] : row[1 + i] + len(values)] = values
            coarse.append(c)
            details.append(tuple(d))
        frames = np.stack([_projection(c.skeleton)[1] for c in clips]).astype(np.float32)
        arrays = {"coarse": tuple(coarse), "details": tuple(details),
                  "offsets": np.stack([np.asarray(c.skeleton.offsets, np.float32) for c in clips]),
                  "end_sites": np.stack([np.asarray(c.skeleton.end_sites, np.float32).reshape(-1, 3) for c in clips]),
                  "frames": frames}
        return cls(structure, capacity, arrays, rows.astype(np.int32),
                   np.asarray([c.layout.frames for c in clips], np.int32))

    @staticmethod
    def group(clips) -> dict:
        """``{structure: [indices into clips]}``: which clips can share a store."""
        out = {}
        for i, c in enumerate(clips):
            out.setdefault(_structure(c), []).append(i)
        return out

    def decode(self, clips, starts, window: int, positions: bool = False) -> dict:
        """Windows ``[starts[i], starts[i] + window)`` of clips ``clips[i]`` (indices into the
        store), in calls of the store's programs (:func:`run`): NumPy arrays (see
        :func:`decode_windows`)."""
        return run(self, clips, starts, window, positions)


#: The most pyramid levels a decoding program synthesizes. A clip with more has its coarser levels
#: synthesized once, on the host in float64, when its store is made: its store then holds the
#: samples of this level as its coarsest (rotation vectors for rotations), so that clips of every
#: length above 64 frames share one program and a window computes no level it cannot see.
PROGRAM_LEVELS = 4


def _structure(clip) -> Structure:
    return Structure.of(clip.skeleton, min(clip.layout.levels, PROGRAM_LEVELS), clip.animated, clip.has_translations,
                        clip.layout.groups[1].space)


def _reduced(clip, levels: int) -> tuple[list, tuple]:
    """``(coarse, details)`` of a clip with its pyramid cut to ``levels``: per group, the coarsest
    samples ``(B, n, 3)`` float32 of level ``levels`` (synthesized in float64 from the stored
    coarser levels where the clip has more) and its finest ``levels`` detail levels."""
    drop = clip.layout.levels - levels
    if drop <= 0:
        return [np.asarray(c, np.float32) for c in clip.coarse], clip.details
    count = level_sizes(clip.layout.frames, clip.layout.levels)[levels]
    coarse = []
    for c, d, group in zip(clip.coarse, clip.details, clip.layout.groups):
        rotations = group.space in ROTATION_SPACES
        samples = np.swapaxes(np.asarray(c, np.float64), 0, 1)  # (n_L, B, 3)
        top = Pyramid(quat.exp(samples) if rotations else samples,
                      tuple(np.swapaxes(np.asarray(x, np.float64), 0, 1) for x in d[:drop]), count, group.space)
        values = synthesize(top, finest=levels)
        coarse.append(np.swapaxes(np.asarray(quat.log(values) if rotations else values, np.float32), 0, 1))
    return coarse, tuple(d[drop:] for d in clip.details)


def _project(structure: Structure, rotations, frames):
    """Rotations ``(..., J, 4)`` with each joint of ``structure.patterns`` reduced to the angles its
    source holds (Euler angles in its frame ``frames`` ``(..., P, 4)``, the listed ones kept), then
    signed like the unreduced rotation, so that a track stays continuous frame by frame."""
    at = 0
    for full, listed, kept, joints in structure.patterns:
        joints_ = np.asarray(joints)
        c = frames[..., at : at + len(joints), :]
        at += len(joints)
        q = rotations[..., joints_, :]
        m = quat.multiply(quat.multiply(quat.conjugate(c), q), c)
        angles = quat.to_euler(m, full)
        out = jnp.broadcast_to(jnp.asarray([1.0, 0.0, 0.0, 0.0], q.dtype), q.shape)
        for axis, index in zip(listed, kept):
            out = quat.multiply(out, quat.axis_rotation("XYZ".index(axis), angles[..., index]))
        out = quat.multiply(quat.multiply(c, out), quat.conjugate(c))
        out = jnp.where(jnp.sum(out * q, axis=-1, keepdims=True) < 0, -out, out)
        rotations = rotations.at[..., joints_, :].set(out)
    return rotations


def decode_rows(gathered: dict, lengths, starts, *, structure: Structure, window: int,
                positions: bool = False) -> dict:
    """Windows decoded from their gathered coefficient rows (:func:`gather_rows`): the program
    the decoders compile, whose shapes depend on the structure, ``window`` and the batch alone.

    ``gathered``: ``{"coarse": per group (B, W_L, tracks, 3), "details": per group, per level
    coarsest first (B, W_l / 2, tracks, 3), "frames" (B, P, 4), "offsets" (B, J, 3), "end_sites"
    (B, S, 3)}``; ``lengths``, ``starts`` ``(B,)`` int32. Returns what :func:`decode_windows` does.
    """
    spaces = structure.spaces

    def one(c, d, frames, offsets, end_sites, length, start):
        tracks = [synthesize_rows(quat.exp(x) if space in ROTATION_SPACES else x, tuple(y), length, start, window, space)
                  for x, y, space in zip(c, d, spaces)]  # (T, tracks, D)
        root = tracks[0][:, 0]
        rotations = _project(structure, tracks[1], frames)
        moved = tracks[2] if structure.animated else jnp.zeros((window, 0, 3), root.dtype)
        out = {"rotations": rotations, "root": root, "translations": moved}
        if positions:
            local = None
            if structure.has_translations:
                local = jnp.broadcast_to(offsets, (window,) + offsets.shape)
                if structure.animated:
                    local = local.at[:, np.asarray(structure.animated)].set(moved)
            out["positions"] = structure.kinematics(offsets, end_sites).positions(root, rotations, local)
        return out

    g = {k: jax.tree.map(jnp.asarray, v) for k, v in gathered.items()}
    return jax.vmap(one)(tuple(g["coarse"]), tuple(tuple(d) for d in g["details"]), g["frames"], g["offsets"],
                         g["end_sites"], jnp.asarray(lengths, jnp.int32), jnp.asarray(starts, jnp.int32))


def gather_rows(arrays: dict, rows, lengths, clips, starts, window: int, levels: int, xp=np) -> dict:
    """The coefficient rows windows ``[starts[i], starts[i] + window)`` of clips ``clips[i]``
    read from a store's ``arrays`` (``xp``: NumPy on the host, or ``jax.numpy`` in a program),
    and each clip's skeleton arrays: :func:`decode_rows`' ``gathered``."""
    clips = xp.asarray(clips, xp.int32)
    coarse_rows, detail_rows = span_rows(lengths[clips], starts, window, levels, rows[clips], xp)
    take = (lambda a, r: a[r]) if xp is np else (lambda a, r: jnp.take(a, r, axis=0))
    return {"coarse": tuple(take(c, coarse_rows) for c in arrays["coarse"]),
            "details": tuple(tuple(take(d, r) for d, r in zip(group, detail_rows)) for group in arrays["details"]),
            "frames": take(arrays["frames"], clips), "offsets": take(arrays["offsets"], clips),
            "end_sites": take(arrays["end_sites"], clips)}


def decode_windows(arrays: dict, rows, lengths, clips, starts, *, structure: Structure, window: int,
                   positions: bool = False) -> dict:
    """The pure JAX decode of windows of a :class:`TrackStore`'s clips: jit-, vmap- and
    grad-able in the coefficients.

    Args:
        arrays: the store's ``arrays`` (JAX or NumPy).
        rows: ``(C, L + 1)`` int32 and lengths ``(C,)`` int32: the store's.
        clips: ``(B,)`` int32 store indices; starts: ``(B,)`` int32 first frames.
        structure, window, positions: static: the store's structure, frames per window, whether
            to add global positions.

    Returns:
        ``{"rotations": (B, T, J, 4) unit quaternions (the source's channels), "root": (B, T, 3),
        "translations": (B, T, A, 3) (``A`` animated joints, maybe 0), "positions": (B, T, M, 3)
        with ``positions``}``, file units. Frames past a clip's end are padding (meaningless).
    """
    rows, lengths = jnp.asarray(rows, jnp.int32), jnp.asarray(lengths, jnp.int32)
    arrays = jax.tree.map(jnp.asarray, arrays)
    gathered = gather_rows(arrays, rows, lengths, clips, starts, window, structure.levels, jnp)
    return decode_rows(gathered, lengths[jnp.asarray(clips, jnp.int32)], starts, structure=structure, window=window,
                       positions=positions)


#: Frames per tile when a whole clip, a frame range or a long window is decoded: tiles are windows
#: of this length, so they share the window program. XLA's CPU code spreads a batch over the cores
#: and vectorizes it: 64-frame tiles, many a call, ran at 1.0-1.4 µs/frame where one long span ran
#: at 6.6 (2-core CPU, 2026-12-24).
TILE = 64


def program(structure: Structure, signature, window: int, positions: bool = False):
    """The compiled :func:`decode_rows` for ``signature`` (the gathered rows' shapes: the batch,
    ``window`` and the structure's), from memory, the executable store, or traced now (see
    :mod:`jaxmoc.cache`)."""
    from ..cache import executable

    def fn(gathered, lengths, starts):
        return decode_rows(gathered, lengths, starts, structure=structure, window=window, positions=positions)

    return executable("bounded-windows", fn, signature, static=(structure, window, positions))


#: Windows per call of a window program: a batch of any size, split among the stores of its clips'
#: structures, takes at most three programs per structure and window length (one window alone, up
#: to :data:`SMALL_BATCH`, and this many a call).
WINDOW_BATCH = 64
SMALL_BATCH = 16


def call_batch(count: int, reduced: bool = False) -> int:
    """Windows per call for ``count`` windows still to decode: 1, :data:`SMALL_BATCH` or
    :data:`WINDOW_BATCH`, for the least time measured (2-core CPU, 64-frame windows): a call of
    one window took 1.1-1.5 ms, of 16 1.9-2.5 ms, of 64 4.6-5.5 ms; where joints are
    ``reduced`` to fewer than three angles (ASF skeletons: Euler angles, trigonometry) 1.5, 7.3
    and 14 ms. So up to twice :data:`SMALL_BATCH` windows go in calls of 16 (the 20 tiles of a
    1247-frame clip: 2 calls, 3.7 ms, not one of 64, 5.0), and with reduced joints up to 3 go one
    a call (the 3 tiles of a 141-frame ASF clip: 4.4 ms, not 7.3)."""
    if count == 1 or (reduced and count <= 3):
        return 1
    return SMALL_BATCH if count <= 2 * SMALL_BATCH else WINDOW_BATCH


def run(store: TrackStore, clips, starts, window: int, positions: bool = False, batch: int | None = None) -> dict:
    """Windows ``[starts[i], starts[i] + window)`` of ``clips[i]``: rows gathered on the host,
    decoded by :func:`program` ``batch`` windows a call (default: :func:`call_batch` of what is
    left): NumPy arrays."""
    clips = np.asarray(clips, np.int32).reshape(-1)
    starts = np.asarray(starts, np.int32).reshape(-1)
    count = len(clips)
    if not count or len(starts) != count:
        raise ValueError(f"give one start per window, at least one (got {count} clips, {len(starts)} starts)")
    out: dict = {}
    at = 0
    while at < count:
        size = call_batch(count - at, bool(store.structure.patterns)) if batch is None else batch
        c, s = clips[at : at + size], starts[at : at + size]
        c, s = np.pad(c, (0, size - len(c))), np.pad(s, (0, size - len(s)))
        gathered = gather_rows(store.arrays, store.rows, store.lengths, c, s, window, store.structure.levels)
        lengths = store.lengths[c]
        signature = jax.tree.map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype), (gathered, lengths, s))
        part = program(store.structure, signature, window, positions)(gathered, lengths, s)
        if count <= size:  # one call: one copy (writable NumPy arrays, as a user expects)
            return {name: np.asarray(value)[:count].copy() for name, value in part.items()}
        for name, value in part.items():
            value = np.asarray(value)[: count - at]
            if name not in out:
                out[name] = np.empty((count,) + value.shape[1:], value.dtype)
            out[name][at : at + len(value)] = value
        at += size
    return out



def frame_range(stored, start: int, stop: int) -> dict:
    """Frames ``[start, stop)`` of one :class:`~jaxmoc.codec.bounded.BoundedStored` clip, in tiles
    of :data:`TILE` frames through the window program of its structure (:func:`tiled`):
    ``{"rotations" (n, J, 4), "root" (n, 3), "translations" (n, A, 3)}``."""
    return {name: value[0] for name, value in tiled(TrackStore.of([stored]), [0], [start], stop - start).items()}


def tiled(store: TrackStore, clips, starts, length: int, positions: bool = False, frames=None) -> dict:
    """Frames ``[starts[i], starts[i] + length)`` of ``clips[i]`` decoded as :data:`TILE`-frame
    windows (all of every clip in the calls of one program): NumPy arrays ``(B, length, ...)``.
    Only the first ``frames[i]`` (default ``length``) of row ``i`` are decoded; the rest, and
    frames past a clip's end, are padding."""
    clips = np.asarray(clips, np.int32).reshape(-1)
    wanted = np.full(len(clips), length) if frames is None else np.minimum(np.asarray(frames).reshape(-1), length)
    tiles = -(-wanted // TILE)  # per row
    rows = np.repeat(np.arange(len(clips)), tiles)
    index = np.arange(len(rows)) - np.repeat(np.cumsum(tiles) - tiles, tiles)  # tile k of its row
    firsts = np.asarray(starts, np.int64).reshape(-1)[rows] + TILE * index
    decoded = run(store, clips[rows], firsts.astype(np.int32), TILE, positions)
    span = -(-int(length) // TILE) * TILE
    out = {}
    for name, value in decoded.items():
        whole = np.zeros((len(clips), span // TILE, TILE) + value.shape[2:], value.dtype)
        whole[rows, index] = value
        out[name] = whole.reshape((len(clips), span) + value.shape[2:])[:, :length]
    return out


def whole_clip(stored) -> dict:
    """Every frame of one clip (see :func:`frame_range`)."""
    return frame_range(stored, 0, stored.layout.frames)
