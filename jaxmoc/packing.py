"""Packing a library: every clip compressed (in this process, or on a Dask cluster), the finished
ones kept beside the library so that an interrupted pack resumes, then one ``.jmlib`` written.

A clip is a :class:`PackJob` (a source file and what to compress it to), done by
:func:`compress_job` wherever it runs. Finished clips are written as parts in ``LIB.jmlib.parts/``
(``NAME.jmoc``, then ``NAME.key`` with its key and the part's SHA-256, atomically); a part is
reused when its key matches and its bytes are the ones vouched for. The key: the job, the SHA-256
of the source and skeleton files, the digest of jaxmoc's own code and the JAX and NumPy versions. The library
is built from the parts in the jobs' order, so its bytes do not depend on how many workers made
them or in what order they finished; the parts folder is removed once it is written.

Dask (``pip install 'jaxmoc[library]'``, ``dask.distributed``) runs the jobs on a local cluster
of worker processes or on an existing one (``scheduler``); workers turn on the compilation cache
at the folder given, so that on a shared file system each solve compiles once for all.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import uuid
from pathlib import Path
from typing import Callable

from .codec import CodecSettings
from .errors import JaxmocError
from .io import atomic_write

__all__ = ["PackJob", "compress_job", "pack", "parts_folder", "DASK_EXTRA"]

DASK_EXTRA = "pip install 'jaxmoc[library]'"


@dataclasses.dataclass(frozen=True)
class PackJob:
    """One clip to compress: ``source`` (a BVH or AMC path), its ASF ``skeleton`` (None: found as
    :func:`jaxmoc.load` finds it), the settings, the fields of them kept fixed by rate control,
    the representation to search, and the targets (``target_distortion``, ``max_error_cm``,
    ``max_end_joint_error_cm``; None where not set)."""

    name: str
    source: str
    skeleton: str | None = None
    settings: CodecSettings = CodecSettings()
    fixed: frozenset = frozenset()
    representation: str = "auto"
    targets: tuple = (None, None, None)

    def key(self) -> str:
        """What the part of this job depends on, as text: a different key means redo it."""
        import jax
        import numpy

        from .cache import source_digest

        files = [hashlib.sha256(Path(p).read_bytes()).hexdigest() for p in (self.source, self.skeleton) if p]
        # every field spelled out in a fixed order (a set's repr follows the process's hash seed)
        return json.dumps({"name": self.name, "settings": repr(self.settings), "fixed": sorted(self.fixed),
                           "representation": self.representation, "targets": list(self.targets),
                           "files": files, "code": source_digest(), "jax": jax.__version__,
                           "numpy": numpy.__version__})


def compress_job(job: PackJob, cache: str | None = None) -> bytes:
    """The ``.jmoc`` bytes of one job (run in this process or on a worker)."""
    from .api import encode_motion
    from .io import load

    if cache is not None:
        from .cache import enable_compilation_cache

        enable_compilation_cache(cache)
    motion = load(job.source, job.skeleton)
    target_distortion, max_error_cm, max_end_joint_error_cm = job.targets
    return encode_motion(motion, job.settings, fixed=job.fixed, representation=job.representation,
                         target_distortion=target_distortion, max_error_cm=max_error_cm,
                         max_end_joint_error_cm=max_end_joint_error_cm).data


def parts_folder(library) -> Path:
    """Where the finished clips of a pack into ``library`` wait: ``LIB.jmlib.parts`` beside it."""
    library = Path(library)
    return library.with_name(library.name + ".parts")


def _finished(folder: Path, job: PackJob, key: str) -> bytes | None:
    """The part of ``job`` if one is there, its key is ``key`` and its bytes are the ones the key
    file vouches for (a part half-replaced by a crash is not)."""
    try:
        saved = json.loads((folder / f"{job.name}.key").read_text())
        data = (folder / f"{job.name}.jmoc").read_bytes()
    except (OSError, ValueError):
        return None
    if not isinstance(saved, dict) or saved.get("key") != key or saved.get("sha256") != hashlib.sha256(data).hexdigest():
        return None
    return data


def _save_part(folder: Path, job: PackJob, key: str, data: bytes) -> None:
    folder.mkdir(exist_ok=True)
    (folder / f"{job.name}.key").unlink(missing_ok=True)  # no old key over the new bytes, whatever stops us
    atomic_write(folder / f"{job.name}.jmoc", data, force=True)
    atomic_write(folder / f"{job.name}.key", json.dumps({"key": key, "sha256": hashlib.sha256(data).hexdigest()}), force=True)


def require_dask() -> None:
    """Refuse, saying which extra to install, where Dask is not installed."""
    import importlib.util

    if importlib.util.find_spec("distributed") is None:
        raise JaxmocError(f"packing on Dask workers needs Dask: {DASK_EXTRA} (or pack in this process: --workers 0)")


def _cluster(workers: int | None, scheduler: str | None):
    """A Dask client: on ``scheduler``, or on a new local cluster of ``workers`` processes."""
    import logging

    require_dask()
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            return Client(scheduler, timeout=10), None
        except (OSError, TimeoutError, ValueError) as e:
            raise JaxmocError(f"cannot reach the Dask scheduler at {scheduler}: {e}") from None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.ERROR)
    try:
        return Client(cluster), cluster
    except BaseException:
        cluster.close()
        raise


def _result(future, job: PackJob) -> bytes:
    """A worker's result; its failure as one line naming the clip's file (a jaxmoc error is itself)."""
    try:
        return future.result()
    except JaxmocError:
        raise
    except Exception as e:
        raise JaxmocError(f"{job.source}: {type(e).__name__}: {e}") from None


def pack(jobs: list[PackJob], library, *, workers: int = 0, scheduler: str | None = None, cache: str | None = None,
         force: bool = False, inputs=(), on_clip: Callable[[PackJob, bool], None] | None = None) -> dict:
    """Compress every job and write the library; returns ``{"bytes", "clips", "resumed", "single_bytes"}``.

    ``workers`` 0 compresses in this process; more, on a local Dask cluster of that many worker
    processes; ``scheduler`` (``tcp://HOST:PORT``), on that cluster (paths must be valid where its
    workers run: the jobs carry absolute ones). Finished clips are kept in :func:`parts_folder`
    until the library is written, so a pack that stops resumes without redoing them.
    ``on_clip(job, resumed)`` is called as each clip is done.
    """
    from .library import write_library

    folder = parts_folder(library)
    keys = {job.name: job.key() for job in jobs}  # read once, before any work: what the parts will be checked on
    done: dict[str, bytes] = {}
    for job in jobs:
        data = _finished(folder, job, keys[job.name])
        if data is not None:
            done[job.name] = data
            if on_clip is not None:
                on_clip(job, True)
    resumed = len(done)

    def finish(job: PackJob, data: bytes) -> None:
        _save_part(folder, job, keys[job.name], data)
        done[job.name] = data
        if on_clip is not None:
            on_clip(job, False)

    todo = [job for job in jobs if job.name not in done]
    if todo and workers == 0 and scheduler is None:
        for job in todo:
            finish(job, compress_job(job))
    elif todo:
        from distributed import as_completed

        client, cluster = _cluster(workers, scheduler)
        try:
            run = uuid.uuid4().hex  # task keys of their own: another pack on the same scheduler never shares them
            futures = {client.submit(compress_job, job, cache, pure=False, key=f"jaxmoc-pack-{run}-{i}"): job
                       for i, job in enumerate(todo)}
            for future in as_completed(futures):
                finish(futures[future], _result(future, futures[future]))
        finally:
            try:
                client.close()
            finally:
                if cluster is not None:
                    cluster.close()
    clips = [(job.name, Path(job.source).name, done[job.name]) for job in jobs]
    size = write_library(library, clips, force, inputs=inputs)
    shutil.rmtree(folder, ignore_errors=True)
    return {"bytes": size, "clips": len(clips), "resumed": resumed, "single_bytes": sum(len(d) for _, _, d in clips)}
