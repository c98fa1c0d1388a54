"""Packing a library: every clip compressed (in this process, or on a Dask cluster), the finished
ones kept beside the library so that an interrupted pack resumes, then one ``.jmlib`` written.

A clip is a :class:`PackJob` (a source file and what to compress it to), done by
:func:`compress_job` wherever it runs. Finished clips are written as parts in ``LIB.jmlib.parts/``
(``NAME.jmoc`` and/or ``NAME.shared.jmoc``, then ``NAME.key`` with its key and the parts'
SHA-256, atomically); a part is reused when its key matches and its bytes are the ones vouched
for. The key: the job, the SHA-256 of the source and skeleton files, the digest of jaxmoc's own
code, the JAX and NumPy versions, and the shared model it was encoded with. The library is built
from the parts in the jobs' order, so its bytes do not depend on how many workers made them or in
what order they finished. Pack owns its parts folder only if it made it: the folder holds a
marker file (:data:`PARTS_MARKER`) written first; a path of that name that is not such a folder
(a folder it did not make, a file, a symlink) is refused before any work, and only the parts and
the marker are removed once the library is written.

**Shared pose models** (``pose_model``): the clips of one skeleton hierarchy (a *family*: same
format, joint names and parents, same model joints) can share one PGA model, fitted on all their
frames by map-reduce (:func:`fit_shared_models`): each clip's rotations stay on the worker that
loaded them, and every round the workers return the PGA statistics of their clips about the
current mean (:func:`jaxmoc.pga.tangent_moments`), which add up, for a Karcher step; the last
round's second moment gives the geodesics. With ``"auto"`` and a target, every clip of a family is
encoded both ways, each at the targets, and keeps the smaller of its own file and its file less
the shared model; the family's model is kept, cut to the most geodesics a clip uses, only where
the bytes it saves exceed its own. ``"shared"`` uses the family model for every clip of a family,
``"clip"`` never.

Dask (``pip install 'jaxmoc[library]'``, ``dask.distributed``) runs the jobs on a local cluster
of worker processes or on an existing one (``scheduler``); workers turn on the compilation cache
at the folder given, so that on a shared file system each solve compiles once for all.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import time
import uuid
from pathlib import Path
from typing import Callable

import numpy as np

from .codec import CodecSettings
from .errors import JaxmocError
from .io import atomic_write

__all__ = ["PackJob", "compress_job", "pack", "parts_folder", "fit_shared_models", "ClipPoses", "DASK_EXTRA",
           "POSE_MODELS", "SHARED_GEODESICS"]

DASK_EXTRA = "pip install 'jaxmoc[library]'"
#: Where a pack's PGA clips get their pose models: ``auto`` (with a target, the smaller in the
#: library of their own and their family's; without one, their own), ``clip``, ``shared``.
POSE_MODELS = ("auto", "clip", "shared")
#: Geodesics a shared model is fitted with: rate control may use up to this many (the library
#: keeps as many as its clips use).
SHARED_GEODESICS = 32
#: A shared model's fit stops when no Karcher step exceeds this (radians), or after ``FIT_ROUNDS``.
FIT_TOLERANCE, FIT_ROUNDS = 1e-5, 12


@dataclasses.dataclass(frozen=True)
class PackJob:
    """One clip to compress: ``source`` (a BVH or AMC path), its ASF ``skeleton`` (None: found as
    :func:`jaxmoc.load` finds it), the settings, the fields of them kept fixed by rate control,
    the representation to search, the targets (``target_distortion``, ``max_error_cm``,
    ``max_end_joint_error_cm``; None where not set), and how the clip is read (``cm_per_unit``,
    None to guess it; ``strict``)."""

    name: str
    source: str
    skeleton: str | None = None
    settings: CodecSettings = CodecSettings()
    fixed: frozenset = frozenset()
    representation: str = "auto"
    targets: tuple = (None, None, None)
    cm_per_unit: float | None = None
    strict: bool = False

    def load(self):
        """The job's clip, read as the job says (:func:`jaxmoc.load`)."""
        from .io import load

        return load(self.source, self.skeleton, cm_per_unit=self.cm_per_unit, strict=self.strict)

    def key(self) -> str:
        """What the part of this job depends on, as text: a different key means redo it."""
        import jax
        import numpy

        from .cache import source_digest

        files = [hashlib.sha256(Path(p).read_bytes()).hexdigest() for p in (self.source, self.skeleton) if p]
        # every field spelled out in a fixed order (a set's repr follows the process's hash seed)
        return json.dumps({"name": self.name, "settings": repr(self.settings), "fixed": sorted(self.fixed),
                           "representation": self.representation, "targets": list(self.targets),
                           "cm_per_unit": self.cm_per_unit, "strict": self.strict,
                           "files": files, "code": source_digest(), "jax": jax.__version__,
                           "numpy": numpy.__version__})


def compress_job(job: PackJob, cache: str | None = None, shared_model=None, own: bool = True,
                 shared_representation: str | None = None) -> tuple:
    """``(own, shared)``: the ``.jmoc`` bytes of one job with its own pose model (None unless
    ``own``) and with ``shared_model`` (None without one), run in this process or on a worker.

    The shared-model file is searched in ``shared_representation`` (default the job's): a pack
    that also makes the clip's own file asks for ``"pga"`` alone, the other representations being
    searched for the first. Where no file with the shared model meets the targets, it is None,
    and the clip's own file is made even if ``own`` is false."""
    from .api import encode_motion

    if cache is not None:
        from .cache import enable_compilation_cache

        enable_compilation_cache(cache)
    motion = job.load()
    target_distortion, max_error_cm, max_end_joint_error_cm = job.targets

    def encoded(model, representation):
        return encode_motion(motion, job.settings, fixed=job.fixed, representation=representation,
                             target_distortion=target_distortion, max_error_cm=max_error_cm,
                             max_end_joint_error_cm=max_end_joint_error_cm, shared_model=model).data

    first = encoded(None, job.representation) if own else None
    if shared_model is None:
        return first, None
    try:
        return first, encoded(shared_model, shared_representation or job.representation)
    except JaxmocError:  # the family's model cannot meet the targets on this clip: its own file stands
        return (first if own else encoded(None, job.representation)), None


@dataclasses.dataclass(frozen=True)
class ClipPoses:
    """What the model fit keeps of a clip, where it was loaded: its family (the hierarchy as
    text), its model joints and their rotations ``(T, n, 4)`` float32."""

    family: str
    joints: tuple[int, ...]
    rotations: np.ndarray


def clip_poses(job: PackJob) -> ClipPoses:
    """Load a job's clip for the model fit (run where its statistics will be computed)."""
    from .codec.layout import split_motion

    motion = job.load()
    split, s = split_motion(motion), motion.skeleton
    family = json.dumps([s.source_format, list(s.names), s.parents.tolist(), list(split.model_joints)])
    return ClipPoses(family, split.model_joints, np.asarray(motion.rotations[:, list(split.model_joints)], np.float32))


def _family_start(poses: ClipPoses) -> tuple[str, tuple[int, ...], np.ndarray]:
    """The clip's family, model joints and first pose (a family's first clip's starts its mean:
    a pose of the data, where a chordal average can cancel out near half turns)."""
    return poses.family, poses.joints, poses.rotations[0].astype(np.float64)


def _moments(poses: ClipPoses, mean: np.ndarray) -> tuple:
    from .pga import tangent_moments

    return tangent_moments(mean, poses.rotations)


def fit_shared_models(run: "_Runner", jobs: list[PackJob], geodesics: int = SHARED_GEODESICS, form: str = "sum",
                      on_round: Callable[[int], None] | None = None) -> dict:
    """``{clip name: PoseModel}``: one model per family of two clips or more, fitted on all their
    frames by map-reduce (see the module doc); a clip of a family of one is left out. Statistics
    are reduced in the jobs' order, so the models do not depend on which worker computed what
    (as long as the workers run the same build on the same kind of CPU)."""
    from . import quaternions as quat
    from .pga import PoseModel

    poses = run.keep(clip_poses, jobs)
    starts = run.map(_family_start, jobs, poses)
    families: dict[str, list[int]] = {}
    for i, (family, _, _) in enumerate(starts):
        families.setdefault(family, []).append(i)
    families = {f: members for f, members in families.items() if len(members) >= 2}
    means = {f: starts[members[0]][2] for f, members in families.items()}
    fitted: dict[str, tuple] = {}
    for round_ in range(FIT_ROUNDS):
        pending = [f for f in families if f not in fitted]
        if not pending:
            break
        if on_round is not None:
            on_round(round_ + 1)
        members = [i for f in pending for i in families[f]]
        stats = dict(zip(members, run.map(_moments, [jobs[i] for i in members], [poses[i] for i in members],
                                          [means[starts[i][0]] for i in members])))
        for f in pending:
            total = sum(stats[i][0] for i in families[f])
            moment = sum(stats[i][1] for i in families[f])
            frames = sum(stats[i][2] for i in families[f])
            step = (total / frames).reshape(-1, 3)
            if np.abs(step).max() <= FIT_TOLERANCE or round_ == FIT_ROUNDS - 1:
                fitted[f] = (means[f], moment, frames)
            else:
                means[f] = np.asarray(quat.rplus(means[f], step), np.float64)
    models = {f: PoseModel.from_moments(mean, moment, frames, geodesics, starts[families[f][0]][1], form)
              for f, (mean, moment, frames) in fitted.items()}
    return {jobs[i].name: models[f] for f, members in families.items() for i in members}


class _Runner:
    """Runs tasks in this process or on a Dask client, one interface for both: ``keep`` makes
    results that stay where they were made (on a worker: futures), ``map`` returns results in
    order, ``completed`` yields ``(index, result)`` as each finishes. Every task is one job's,
    and its failure is one line naming the job's file (see :func:`_result`)."""

    def __init__(self, workers: int = 0, scheduler: str | None = None):
        self._where = (workers, scheduler) if workers or scheduler is not None else None
        self._client = self._cluster = None
        self._run = uuid.uuid4().hex  # task keys of their own: another pack on the same scheduler never shares them
        self._count = 0

    @property
    def client(self):
        """The Dask client (None: this process), connected on first use: a pack with nothing to
        do starts no cluster."""
        if self._where is not None and self._client is None:
            self._client, self._cluster = _cluster(*self._where)
        return self._client

    def close(self) -> None:
        try:
            if self._client is not None:
                self._client.close()
        finally:
            if self._cluster is not None:
                self._cluster.close()

    def _submit(self, fn, jobs: list[PackJob], *iterables, forward: bool = True) -> list:
        """Dask futures of ``fn`` on each job's arguments; with ``forward``, of ``(result, warnings)``
        (:func:`_forwarding_warnings`), which :func:`_result` takes apart."""
        first, self._count = self._count, self._count + len(jobs)
        keys = [f"jaxmoc-{fn.__name__.strip('_')}-{self._run}-{i}" for i in range(first, first + len(jobs))]
        task = functools.partial(_forwarding_warnings, fn) if forward else fn
        return [self.client.submit(task, *args, pure=False, key=key) for *args, key in zip(*iterables, keys)]

    def keep(self, fn, jobs: list[PackJob]) -> list:
        """``fn(job)`` for every job, left where it ran (a worker's failure surfaces in the next
        :meth:`map` over these; its warnings stay there: the clips are read again, and warn, where
        they are compressed)."""
        if self._where is None:
            return self.map(fn, jobs, jobs)
        return self._submit(fn, jobs, jobs, forward=False)

    def map(self, fn, jobs: list[PackJob], *iterables) -> list:
        """``[fn(*args) ...]`` for the argument lists ``iterables``, one call per job, in order."""
        if self._where is None:
            out = []
            for job, args in zip(jobs, zip(*iterables)):
                try:
                    out.append(fn(*args))
                except JaxmocError as e:
                    raise _named(e, job) from None
            return out
        return [_result(future, job) for future, job in zip(self._submit(fn, jobs, *iterables), jobs)]

    def completed(self, fn, jobs: list[PackJob], calls: list[tuple]):
        """``fn(*call)`` for every job's call; yields ``(index, result)`` as each finishes."""
        if not calls:
            return
        if self._where is None:
            for i, call in enumerate(calls):
                try:
                    result = fn(*call)
                except JaxmocError as e:
                    raise _named(e, jobs[i]) from None
                yield i, result
            return
        from distributed import as_completed

        futures = dict(zip(self._submit(fn, jobs, *zip(*calls)), range(len(calls))))
        for future in as_completed(futures):
            i = futures[future]
            yield i, _result(future, jobs[i])


def parts_folder(library) -> Path:
    """Where the finished clips of a pack into ``library`` wait: ``LIB.jmlib.parts`` beside it."""
    library = Path(library)
    return library.with_name(library.name + ".parts")


#: The file that marks a parts folder as made by :func:`pack` (and so its to remove).
PARTS_MARKER = ".jaxmoc-pack-parts"


def check_parts_folder(library) -> Path:
    """The parts folder of a pack into ``library``, refused (one line, before any work) unless it
    is absent or a real folder that an earlier pack made: never followed through a symlink, never
    a folder or file of the user's."""
    folder = parts_folder(library)
    if folder.is_symlink():
        raise JaxmocError(f"{folder}: is a symbolic link; pack keeps its parts in a folder of its own there "
                          f"and does not write through links: remove it or choose another output")
    if not folder.exists():
        return folder
    marker = folder / PARTS_MARKER
    if not folder.is_dir() or marker.is_symlink() or not marker.is_file():
        raise JaxmocError(f"{folder}: exists and was not made by jaxmoc pack (it keeps its parts there and removes "
                          f"them after); move it away or choose another output")
    return folder


def _make_parts_folder(folder: Path) -> None:
    """Make ``folder`` with its marker, unless this pack (or an earlier one) made it already."""
    try:
        folder.mkdir()
    except FileExistsError:
        check_parts_folder(folder.with_name(folder.name[: -len(".parts")]))  # appeared since the check?
        return
    except OSError as e:
        raise JaxmocError(f"{folder}: cannot make the pack's parts folder: {e.strerror or e}") from None
    (folder / PARTS_MARKER).write_text("made by jaxmoc pack: removed when the library is written\n")


def _remove_parts_folder(folder: Path) -> None:
    """Remove what :func:`pack` wrote in its own parts folder, then the folder if empty: anything
    else put there stays."""
    if folder.is_symlink() or not (folder / PARTS_MARKER).is_file():
        return
    for path in folder.iterdir():
        if path.name != PARTS_MARKER and path.suffix in (".jmoc", ".key") and path.is_file() and not path.is_symlink():
            path.unlink()
    (folder / PARTS_MARKER).unlink()
    try:
        folder.rmdir()
    except OSError:
        pass  # something of the user's is inside: it stays, with the folder


def _finished(folder: Path, stem: str, key: str) -> tuple[bool, bytes | None]:
    """``(found, bytes)``: the part ``stem`` if there, its key is ``key`` and its bytes are the
    ones the key file vouches for (a part half-replaced by a crash is not). A part may be found
    empty (None): a shared-model search that met no target."""
    try:
        saved = json.loads((folder / f"{stem}.key").read_text())
        if saved["key"] != key:
            return False, None
        if saved["sha256"] is None:
            return True, None
        data = (folder / f"{stem}.jmoc").read_bytes()
    except (OSError, ValueError, TypeError, KeyError):
        return False, None
    return (True, data) if saved["sha256"] == hashlib.sha256(data).hexdigest() else (False, None)


def _save_part(folder: Path, stem: str, key: str, data: bytes | None) -> None:
    _make_parts_folder(folder)
    (folder / f"{stem}.key").unlink(missing_ok=True)  # no old key over the new bytes, whatever stops us
    if data is not None:
        atomic_write(folder / f"{stem}.jmoc", data, force=True)
    digest = None if data is None else hashlib.sha256(data).hexdigest()
    atomic_write(folder / f"{stem}.key", json.dumps({"key": key, "sha256": digest}), force=True)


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
    # Dask's own logs stay quiet: a failed task reaches the user once, as jaxmoc's one line
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.CRITICAL)
    try:
        return Client(cluster), cluster
    except BaseException:
        cluster.close()
        raise


def _forwarding_warnings(fn, *args) -> tuple:
    """``(fn(*args), warnings)``, ``warnings`` the :class:`~jaxmoc.errors.MotionFormatWarning` s
    it raised, as ``(path, line, reason)`` (filed through :data:`jaxmoc.errors.FORMAT_WARNINGS`,
    this task's own): run on a Dask worker, whose warnings would otherwise stay in its own log, so
    that :func:`_result` raises them again where the pack was asked for."""
    from .errors import FORMAT_WARNINGS

    said: list = []
    token = FORMAT_WARNINGS.set(said)
    try:
        return fn(*args), said
    finally:
        FORMAT_WARNINGS.reset(token)


def _result(future, job: PackJob):
    """A worker's result (a :func:`_forwarding_warnings` task's, its warnings raised here); its
    failure as one line naming the clip's file (see :func:`_named`)."""
    import warnings

    from .errors import MotionFormatWarning

    try:
        result, said = future.result()
    except Exception as e:
        raise _named(e, job) from None
    for path, line, reason in said:
        warnings.warn(MotionFormatWarning(path, line, reason), stacklevel=2)
    return result


def _named(error: Exception, job: PackJob) -> JaxmocError:
    """A task's failure as one line that names the clip's file: a jaxmoc error that names it
    already is itself; another has the file put first (its command-line wording too)."""
    if isinstance(error, JaxmocError):
        if job.source in str(error):
            return error
        cli = error.cli_message
        return JaxmocError(f"{job.source}: {error}", cli=None if cli is None else f"{job.source}: {cli}")
    return JaxmocError(f"{job.source}: {type(error).__name__}: {error}")


def _model_digest(model) -> str | None:
    """What a part's key says of the shared model it was encoded with."""
    if model is None:
        return None
    h = hashlib.sha256(json.dumps([list(model.joints), model.form]).encode())
    for array in (model.mean, model.geodesics, model.variances):
        h.update(np.ascontiguousarray(np.asarray(array, np.float32)).tobytes())
    return h.hexdigest()


def _in_library(data: bytes) -> int:
    """A clip file's bytes less its shared model section: what it costs in a library."""
    from .bitstream import section_size
    from .codec.header import MODEL_SECTION

    return len(data) - section_size(data, MODEL_SECTION)


#: A shared model's cost in a library beyond its section: the blob's container (magic, version,
#: count and CRC), its index entry, and the two fields it adds to each user's (before zlib).
_MODEL_BLOB_OVERHEAD, _MODEL_USER_OVERHEAD = 12 + 40, 24


def choose_models(jobs: list[PackJob], parts: dict, pose_model: str) -> tuple[list[bytes], dict]:
    """Each clip's file for the library, and what sharing saved. ``parts[name]`` is the clip's
    ``(own, shared)`` bytes (None where not made). Per shared model section (one per family and
    settings), the clips whose shared-model file costs less in the library than their own (all
    of them, for ``"shared"``) use it, cut to the most geodesics they use; for ``"auto"`` the
    model is kept only where it saves more bytes than it adds."""
    from .bitstream import replace_section, section_size
    from .codec import read_sections
    from .codec.header import MODEL_SECTION, truncated_model_section

    chosen = {job.name: parts[job.name][0] if parts[job.name][0] is not None else parts[job.name][1] for job in jobs}
    groups: dict[bytes, list[str]] = {}  # by the model section itself: a family's model at one setting of steps
    used_k, clip_cost = {}, {}  # of each shared-model file: its k, and its bytes less the model section
    for job in jobs:
        own, shared = parts[job.name]
        if shared is None:
            continue
        sections, meta = read_sections(shared)
        if MODEL_SECTION not in sections:  # a shared-model search that ended in another representation
            if own is None or len(shared) < len(own):
                chosen[job.name] = shared
            continue
        used_k[job.name], clip_cost[job.name] = meta["model"]["k"], _in_library(shared)
        if own is None or clip_cost[job.name] < len(own):  # an own file has no shared section
            groups.setdefault(sections[MODEL_SECTION][0], []).append(job.name)
    report = {"models": 0, "clips": 0, "saved": 0}
    for payload, users in groups.items():
        cut = truncated_model_section(payload, max(used_k[n] for n in users))
        files = {n: replace_section(parts[n][1], MODEL_SECTION, cut) for n in users}  # their clip bytes unchanged
        cost = section_size(files[users[0]], MODEL_SECTION) + _MODEL_BLOB_OVERHEAD + _MODEL_USER_OVERHEAD * len(users)
        known = all(parts[n][0] is not None for n in users)
        saved = sum(len(parts[n][0]) - clip_cost[n] for n in users) - cost if known else None
        if pose_model == "auto" and saved is not None and saved <= 0:
            continue
        chosen.update(files)
        report["models"] += 1
        report["clips"] += len(users)
        report["saved"] = None if saved is None or report["saved"] is None else report["saved"] + saved
    return [chosen[job.name] for job in jobs], report


def pack(jobs: list[PackJob], library, *, workers: int = 0, scheduler: str | None = None, cache: str | None = None,
         force: bool = False, inputs=(), on_clip: Callable[[PackJob, bool], None] | None = None,
         pose_model: str = "auto", on_fit: Callable[[int], None] | None = None) -> dict:
    """Compress every job and write the library; returns ``{"bytes", "clips", "resumed",
    "single_bytes", "models", "model_clips", "model_saved", "own_bytes", "fit_s"}``
    (``single_bytes``: the clips' files with their own models, ``own_bytes`` each one's size by
    clip name; ``models``: shared models kept, used by ``model_clips`` clips, saving
    ``model_saved`` bytes net; the byte counts are None where the clips' own files were not made,
    with ``pose_model="shared"``; ``fit_s``: the model fit's seconds).

    ``workers`` 0 compresses in this process; more, on a local Dask cluster of that many worker
    processes; ``scheduler`` (``tcp://HOST:PORT``), on that cluster (paths must be valid where its
    workers run: the jobs carry absolute ones). Finished clips are kept in :func:`parts_folder`
    until the library is written, so a pack that stops resumes without redoing them.
    ``pose_model`` is one of :data:`POSE_MODELS` (see the module doc). ``on_clip(job, resumed)``
    is called as each clip is done, ``on_fit(round)`` as each round of the model fit starts.
    """
    from .library import write_library

    if pose_model not in POSE_MODELS:
        raise JaxmocError(f"pose_model must be one of {', '.join(POSE_MODELS)}, got {pose_model!r}")
    folder = check_parts_folder(library)
    job_keys = {job.name: job.key() for job in jobs}  # the sources read once, before any work
    fit = [job for job in jobs if job.representation != "bounded" and
           (pose_model == "shared" or (pose_model == "auto" and any(t is not None for t in job.targets)))]
    run = _Runner(workers, scheduler)
    try:
        started = time.perf_counter()
        models = {}
        if fit:  # enough geodesics for every k a job may be held to
            geodesics = max([SHARED_GEODESICS] + [job.settings.geodesics for job in fit if "geodesics" in job.fixed])
            models = fit_shared_models(run, fit, geodesics, fit[0].settings.form, on_round=on_fit)
        fit_s = time.perf_counter() - started
        wanted, keys = {}, {}  # per clip, per variant (own, shared): whether it is made, and its part's key
        shared_representation = {}  # per clip: what its shared-model file is searched in (in its key and its call)
        for job in jobs:
            model = models.get(job.name)
            shared_representation[job.name] = job.representation if pose_model == "shared" else "pga"
            wanted[job.name] = (model is None or pose_model != "shared", model is not None)
            keys[job.name] = (json.dumps({"job": job_keys[job.name], "variant": "own"}),
                              json.dumps({"job": job_keys[job.name], "variant": "shared", "model": _model_digest(model),
                                          "representation": shared_representation[job.name]}))
        done: dict[str, list] = {}
        missing: dict[str, list[bool]] = {}
        for job in jobs:
            done[job.name], missing[job.name] = [], []
            for want, suffix, key in zip(wanted[job.name], _PART_SUFFIXES, keys[job.name]):
                # read back even where not wanted: an own file made where the shared model failed
                ok, data = _finished(folder, job.name + suffix, key)
                done[job.name].append(data)
                missing[job.name].append(want and not ok)
        todo = [job for job in jobs if any(missing[job.name])]
        resumed = len(jobs) - len(todo)
        if on_clip is not None:
            for job in jobs:
                if job not in todo:
                    on_clip(job, True)
        calls = [(job, cache, models.get(job.name) if missing[job.name][1] else None, missing[job.name][0],
                  shared_representation[job.name]) for job in todo]
        for i, part in run.completed(compress_job, todo, calls):
            job = todo[i]
            for v, (make, suffix, key) in enumerate(zip(missing[job.name], _PART_SUFFIXES, keys[job.name])):
                if make or part[v] is not None:  # an own file made where the shared model failed is kept too
                    _save_part(folder, job.name + suffix, key, part[v])
                    done[job.name][v] = part[v]
            if on_clip is not None:
                on_clip(job, False)
    finally:
        run.close()
    files, report = choose_models(jobs, done, pose_model)
    clips = [(job.name, Path(job.source).name, data) for job, data in zip(jobs, files)]
    size = write_library(library, clips, force, inputs=inputs)
    _remove_parts_folder(folder)
    own_bytes = {job.name: None if done[job.name][0] is None else len(done[job.name][0]) for job in jobs}
    single = None if None in own_bytes.values() else sum(own_bytes.values())
    return {"bytes": size, "clips": len(clips), "resumed": resumed, "single_bytes": single,
            "models": report["models"], "model_clips": report["clips"], "model_saved": report["saved"],
            "own_bytes": own_bytes, "fit_s": fit_s}


#: The parts of a clip: its own file, its shared-model file.
_PART_SUFFIXES = ("", ".shared")
