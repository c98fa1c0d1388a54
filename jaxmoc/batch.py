"""Batch decoding: many clips, or many windows of many clips, in one jitted call.

Error-bounded clips of one skeleton structure are decoded together by the programs of
:mod:`jaxmoc.codec.programs`: their coefficients sit end to end in a
:class:`~jaxmoc.codec.programs.TrackStore`, and one program, built per structure, window length
(16, 32 or 64 frames; longer windows and whole clips are decoded as 64-frame tiles) and call size,
decodes any windows of any of them, so a new clip length or window start compiles nothing. PGA/IK clips are decoded whole, the
IK of those a batch asks for solved together (those of one skeleton structure, pose-model joints
and ``k`` bucket share the solves: :func:`jaxmoc.codec.decoder.reconstruct_many`), and their
frames cut from that decode.

Every result is a mapping of NumPy arrays: ``"rotations"`` ``(B, T, J, 4)`` local rotations
(unit quaternions ``(w, x, y, z)``, reduced to the channels the source holds, exactly what
:func:`jaxmoc.decompress` returns up to the sign of a quaternion: each frame's sign is the same
whatever the window, and not made continuous across frames), ``"root"`` ``(B, T, 3)`` root
positions, file units, ``"positions"`` ``(B, T, M, 3)`` global positions of every joint and End
Site on request (FK in the same program), ``"frames"`` ``(B,)`` the frames of each row that belong
to its clip (a whole clip shorter than ``T`` repeats its last frame after them), ``"clip"`` and
``"start"`` ``(B,)``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .codec.bounded import read_bounded
from .codec.header import read_sections, read_skeleton
from .codec.programs import TILE, TrackStore, length_bucket, tiled
from .errors import JaxmocError

__all__ = ["decode_batch", "ClipSet"]


class ClipSet:
    """Clips ready for batch decoding: their error-bounded coefficients in one store per
    structure, their PGA/IK decodes (made on first use) beside.

    Args:
        clips: ``.jmoc`` bytes or paths.
        names: what each clip is called in errors (default: its path, or its position).
    """

    def __init__(self, clips, names=None):
        clips = list(clips)
        if not clips:
            raise JaxmocError("no clips to decode: give at least one .jmoc file or its bytes")
        self.names = [str(n) for n in names] if names is not None else [
            str(c) if isinstance(c, (str, Path)) else f"clip {i}" for i, c in enumerate(clips)]
        self._data = [_bytes(c) for c in clips]
        self._bounded, self._pga = {}, {}
        parsed = self._parsed = [read_sections(data, name) for data, name in zip(self._data, self.names)]
        bounded = [i for i, (_, meta) in enumerate(parsed) if meta["representation"] == "bounded"]
        stored = [read_bounded(*parsed[i], self.names[i]) for i in bounded]
        self.frames = np.asarray([int(meta["frames"]) for _, meta in parsed], np.int64)
        for members in TrackStore.group(stored).values():
            store = TrackStore.of([stored[m] for m in members])
            for row, m in enumerate(members):
                self._bounded[bounded[m]] = (store, row)
        #: per clip, its skeleton's hierarchy (joint names and parents): a batch holds one
        self.hierarchy = []
        for i, (sections, meta) in enumerate(parsed):
            skeleton = read_skeleton(sections, meta, self.names[i])
            self.hierarchy.append((tuple(skeleton.names), tuple(int(p) for p in skeleton.parents)))

    def __len__(self) -> int:
        return len(self._data)

    def windows(self, clips, starts, length: int, positions: bool = False) -> dict:
        """Frames ``[starts[i], starts[i] + length)`` of clips ``clips[i]`` (indices), each inside
        its clip; see the module doc for what comes back."""
        clips = np.asarray(clips, np.int64).reshape(-1)
        starts = np.asarray(starts, np.int64).reshape(-1)
        length = int(length)
        if clips.shape != starts.shape or not clips.size:
            raise JaxmocError(f"give one start per clip, at least one (got {clips.size} clips, {starts.size} starts)")
        if length < 1:
            raise JaxmocError(f"a window needs at least one frame, got length {length}")
        if clips.min() < 0 or clips.max() >= len(self):
            raise JaxmocError(f"clip indices must be in 0..{len(self) - 1}, got {int(clips.min())}..{int(clips.max())}")
        for c, s in zip(clips, starts):
            if not 0 <= s <= self.frames[c] - length:
                raise JaxmocError(f"{self.names[c]}: frames [{s}, {s + length}) are not inside the clip's "
                                  f"0..{self.frames[c]}")
        return self._decode(clips, starts, length, np.full(clips.shape, length), positions)

    def whole(self, clips=None, positions: bool = False) -> dict:
        """Every frame of clips ``clips`` (indices, default all), padded to the longest."""
        clips = np.arange(len(self)) if clips is None else np.asarray(clips, np.int64).reshape(-1)
        frames = self.frames[clips]
        return self._decode(clips, np.zeros_like(clips), int(frames.max()), frames, positions)

    def _decode(self, clips, starts, length: int, frames, positions: bool) -> dict:
        hierarchies = {self.hierarchy[int(c)] for c in clips}
        if len(hierarchies) != 1:
            raise JaxmocError(f"the clips have {len(hierarchies)} different skeletons (joint names or parents): a "
                              "batch holds clips of one skeleton (decode each skeleton's clips in a batch of their own)")
        out: dict = {}
        window = length_bucket(length)
        self._solve_pga(sorted({int(c) for c in clips if int(c) not in self._bounded}))
        by_store: dict = {}
        for b, c in enumerate(clips):
            if int(c) in self._bounded:
                store, row = self._bounded[int(c)]
                by_store.setdefault(id(store), (store, []))[1].append((b, row))
            else:
                self._put(out, [b], self._pga_window(int(c), int(starts[b]), length, positions), len(clips),
                          length)
        for store, members in by_store.values():
            rows = [b for b, _ in members]
            if length > TILE:  # long windows and whole clips: tiles, all in the calls of one program
                decoded = tiled(store, [r for _, r in members], starts[rows], length, positions, frames[rows])
            else:
                decoded = store.decode([r for _, r in members], starts[rows], window, positions)
            if len(rows) == len(clips) and decoded["root"].shape[1] == length:  # one store, every row: no copy
                out.update(decoded)
                continue
            self._put(out, rows, {k: v[:, :length] for k, v in decoded.items()}, len(clips), length)
        for b, n in enumerate(frames):  # a whole clip shorter than the batch repeats its last frame
            if n < length:
                for value in out.values():
                    value[b, n:] = value[b, n - 1]
        out["frames"] = np.asarray(frames, np.int64)
        out["clip"] = np.asarray(clips, np.int64)
        out["start"] = np.asarray(starts, np.int64)
        return out

    @staticmethod
    def _put(out: dict, rows, values: dict, count: int, length: int) -> None:
        for name, value in values.items():
            if name not in out:
                out[name] = np.zeros((count, length) + value.shape[2:], np.float32)
            out[name][rows, : value.shape[1]] = value

    def _solve_pga(self, clips) -> None:
        """Decode the PGA/IK clips ``clips`` not decoded yet, their IK solved together
        (:func:`jaxmoc.codec.decoder.reconstruct_many`), and keep each whole decode."""
        clips = [c for c in clips if c not in self._pga]
        if not clips:
            return
        from .codec.decoder import read_pga_sections, reconstruct_many
        from .kinematics import reference_positions

        stored = [read_pga_sections(*self._parsed[c], self.names[c]) for c in clips]
        for clip, (motion, _) in zip(clips, reconstruct_many(stored)):
            animated = [int(a) for a in self._parsed[clip][1]["tracks"]["animated"]]
            moved = motion.joint_translations[:, animated] if animated else np.zeros((motion.num_frames, 0, 3))
            self._pga[clip] = {"rotations": motion.rotations, "root": motion.root_positions, "translations": moved,
                               "positions": reference_positions(motion)}

    def _pga_window(self, clip: int, start: int, length: int, positions: bool) -> dict:
        """A PGA/IK clip's frames from its whole decode (IK once per clip, kept)."""
        self._solve_pga([clip])
        whole = self._pga[clip]
        stop = min(start + length, len(whole["root"]))
        names = ("rotations", "root", "translations") + (("positions",) if positions else ())
        return {k: np.asarray(whole[k][start:stop], np.float32)[None] for k in names}


def _bytes(clip) -> bytes:
    if isinstance(clip, (bytes, bytearray, memoryview)):
        return bytes(clip)
    if isinstance(clip, (str, Path)):
        from .io import read_input_bytes

        return read_input_bytes(clip)
    raise JaxmocError(f"a clip is .jmoc bytes or a path to a .jmoc file, got {type(clip).__name__}")


def decode_batch(clips, starts=None, length: int | None = None, *, positions: bool = False) -> dict:
    """Decode many ``.jmoc`` clips (bytes or paths) of one skeleton in one call per structure.

    With ``starts`` and ``length``: the windows ``[starts[i], starts[i] + length)`` of clip ``i``
    (each inside its clip). Without: every frame of every clip, ``T`` the longest. ``positions``
    adds global positions (FK in the same program). For many calls on the same clips, build a
    :class:`ClipSet` once (or use :meth:`jaxmoc.Library.windows`). See the module doc for the
    arrays returned.
    """
    clips = list(clips)
    clip_set = ClipSet(clips)
    if starts is None:
        if length is not None:
            raise JaxmocError("length goes with starts: give both for windows, neither for whole clips")
        return clip_set.whole(positions=positions)
    if length is None:
        raise JaxmocError("give length (frames per window) with starts")
    return clip_set.windows(np.arange(len(clips)), starts, length, positions)
