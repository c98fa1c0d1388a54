"""A training sampler: seeded random windows over a motion library, decoded in batches.

:class:`WindowSampler` draws ``batch_size`` windows of ``length`` frames per batch, each inside
one clip, clips weighted by how many windows they hold (or by given weights), and decodes them in
one call (:mod:`jaxmoc.batch`) while the next batches are decoded in a background thread. Batch
``i`` depends on the seed and ``i`` alone, so the same batches come back in any order, in any
process: ``sampler[i]`` serves as a map-style dataset (a PyTorch ``DataLoader`` with
``batch_size=None``, a ``grain`` data source), and iterating yields batches ``0 .. len - 1``
(``set_epoch`` moves to other ones). jaxmoc imports neither.
"""

from __future__ import annotations

import queue
import threading
from pathlib import Path

import numpy as np

from .errors import JaxmocError

__all__ = ["WindowSampler"]


class WindowSampler:
    """Random windows of a library's clips, in batches.

    Args:
        library: a :class:`jaxmoc.Library` or the path of a ``.jmlib``.
        length: frames per window.
        batch_size: windows per batch.
        seed: what the batches follow.
        clips: the clip names to draw from (default: every clip of at least ``length`` frames);
            they must share one skeleton.
        weights: per drawn clip (in ``clips`` order), how often it is drawn relative to the
            others; default its number of windows, ``frames - length + 1`` (every window alike).
        positions: add global positions ``(B, T, M, 3)`` (FK in the decode program).
        prefetch: batches decoded ahead in a background thread while iterating (0: none).
        as_jax: batches of ``jax.Array`` instead of NumPy arrays.
        batches: batches per epoch (``len``); default about one window per ``length`` frames of
            the drawn clips.

    Each batch: ``{"rotations" (B, T, J, 4), "root" (B, T, 3), "translations" (B, T, A, 3),
    "positions" (with ``positions``), "clip" (B,) indices into :attr:`names`, "start" (B,),
    "frames" (B,)}`` (see :mod:`jaxmoc.batch`).
    """

    def __init__(self, library, length: int, batch_size: int, seed: int = 0, *, clips=None, weights=None,
                 positions: bool = False, prefetch: int = 2, as_jax: bool = False, batches: int | None = None):
        from .library import Library

        if isinstance(library, (str, Path)):
            library = Library(library)
        if not isinstance(library, Library):
            raise JaxmocError(f"a WindowSampler reads a jaxmoc.Library or a .jmlib path, got {type(library).__name__}")
        for name, value in (("length", length), ("batch_size", batch_size)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise JaxmocError(f"{name} must be a whole number of at least 1, got {value!r}")
        if isinstance(prefetch, bool) or not isinstance(prefetch, (int, np.integer)) or prefetch < 0:
            raise JaxmocError(f"prefetch must be a whole number of batches, 0 or more, got {prefetch!r}")
        self.library, self.length, self.batch_size, self.seed = library, int(length), int(batch_size), int(seed)
        self.positions, self.prefetch, self.as_jax = bool(positions), int(prefetch), bool(as_jax)
        all_names = library.names
        frames = {n: library.info(n).frames for n in all_names}
        if clips is None:
            self.names = [n for n in all_names if frames[n] >= self.length]
            if not self.names:
                raise JaxmocError(f"{library._label}: no clip holds a window of {self.length} frames "
                                  f"(the longest has {max(frames.values())})")
        else:
            self.names = [str(n) for n in clips]
            for n in self.names:
                library.info(n)  # an unknown name: one line saying which
                if frames[n] < self.length:
                    raise JaxmocError(f"{library._label}: clip {n!r} has {frames[n]} frames, fewer than a window's "
                                      f"{self.length}")
        self.frames = np.asarray([frames[n] for n in self.names], np.int64)
        windows = self.frames - self.length + 1
        if weights is None:
            weights = windows.astype(np.float64)
        else:
            weights = np.asarray(weights, np.float64).reshape(-1)
            if weights.shape != windows.shape or not np.all(np.isfinite(weights)) or np.any(weights < 0) \
                    or not weights.sum() > 0:
                raise JaxmocError(f"weights must be {len(windows)} finite numbers >= 0, one per clip, not all 0")
        self.probabilities = weights / weights.sum()
        self._index = [all_names.index(n) for n in self.names]
        self.batches = int(batches) if batches is not None else max(1, int(self.frames.sum()) //
                                                                     (self.length * self.batch_size))
        self.epoch = 0
        hierarchies = {library.clip_set().hierarchy[i] for i in self._index}  # read and dequantize now
        if len(hierarchies) != 1:
            raise JaxmocError(f"{library._label}: the clips have {len(hierarchies)} different skeletons; a batch "
                              "holds one skeleton's clips: pass clips=[...] of one skeleton")

    def __len__(self) -> int:
        return self.batches

    def set_epoch(self, epoch: int) -> None:
        """Iterate batches ``epoch * len .. (epoch + 1) * len - 1`` from now on."""
        self.epoch = int(epoch)

    def draw(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """``(clips, starts)`` of batch ``i``: indices into :attr:`names`, first frames."""
        rng = np.random.default_rng([self.seed, int(i)])
        clips = rng.choice(len(self.names), size=self.batch_size, p=self.probabilities)
        starts = rng.integers(0, self.frames[clips] - self.length + 1)
        return clips, starts

    def __getitem__(self, i: int) -> dict:
        """Batch ``i`` (any whole number: the same batch every time)."""
        clips, starts = self.draw(i)
        batch = self.library.clip_set().windows(np.asarray(self._index)[clips], starts, self.length, self.positions)
        batch["clip"] = clips
        if self.as_jax:
            import jax.numpy as jnp

            batch = {k: jnp.asarray(v) for k, v in batch.items()}
        return batch

    def __iter__(self):
        first = self.epoch * self.batches
        indices = range(first, first + self.batches)
        if not self.prefetch:
            for i in indices:
                yield self[i]
            return
        ready: queue.Queue = queue.Queue(maxsize=self.prefetch)
        stop = threading.Event()

        def produce():
            try:
                for i in indices:
                    if stop.is_set():
                        return
                    ready.put((True, self[i]))
            except BaseException as e:  # the consumer re-raises it
                ready.put((False, e))
                return
            ready.put((True, None))

        worker = threading.Thread(target=produce, name="jaxmoc-window-sampler", daemon=True)
        worker.start()
        try:
            while True:
                ok, item = ready.get()
                if not ok:
                    raise item
                if item is None:
                    return
                yield item
        finally:
            stop.set()
            while worker.is_alive():  # let a producer blocked on a full queue finish
                try:
                    ready.get_nowait()
                except queue.Empty:
                    worker.join(0.05)
