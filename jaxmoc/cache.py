"""Compiled functions that outlive the process: JAX's persistent compilation cache, and beside it
a store of traced programs, so that a new process skips tracing as well as compiling.

JAX's cache keys compiled code on the lowered program, so every new process still *traces*
before it can look anything up; for an optimistix solve that costs seconds (6 s for the IK solve
of a 31-joint skeleton on the development machine). :func:`executable` keys a function on what
selects its program instead (a name, the caller's static settings, the shapes and dtypes of its
arguments, the versions of jax, jaxlib, equinox, lineax and optimistix, the backend, and a digest
of jaxmoc's own source files), and keeps the traced program, serialized with ``jax.export``
(StableHLO, about 150 KB for the IK solve), under ``<cache>/executables``. A later process
deserializes it in milliseconds and compiles it, which the compilation cache answers.

Each stored file is ``MAGIC``, the SHA-256 of its payload, then the payload; a file whose magic,
checksum, contents or argument signature do not hold is deleted and rebuilt, never run. A stale
file cannot be found: any change of the code or the libraries changes the key.
"""

from __future__ import annotations

import collections
import functools
import hashlib
import os
import threading
from pathlib import Path
from typing import Callable

__all__ = ["enable_compilation_cache", "cache_dir", "executable", "module_executable", "executable_store", "ExecutableStats", "in_chunks", "length_bucket"]

MAGIC = b"JMXPROG1"
_DIGEST = 32
#: Functions kept compiled in memory per process (each holds XLA code memory; see DESIGN.md's traps).
MEMORY_SLOTS = 32

_store: Path | None = None
_memory: "collections.OrderedDict[str, Callable]" = collections.OrderedDict()
_lock = threading.Lock()


class ExecutableStats:
    """Where :func:`executable` found its programs in this process (for tests and benchmarks)."""

    memory = 0
    loaded = 0  # deserialized from the store
    built = 0  # traced now (then stored)
    rejected = 0  # store files refused: bad magic, checksum, contents or signature


def cache_dir() -> str:
    """``$JAXMOC_CACHE`` if set, else ``~/.cache/jaxmoc/xla``."""
    return os.environ.get("JAXMOC_CACHE") or str(Path.home() / ".cache" / "jaxmoc" / "xla")


#: Programs that compile faster than this are not kept in the persistent cache (single
#: operations run eagerly compile in 10-50 ms; reading a cached program takes about as long).
MIN_CACHED_COMPILE_S = 0.1


def enable_compilation_cache(path: str | os.PathLike | None = None) -> str:
    """Turn on JAX's persistent compilation cache at ``path`` (default :func:`cache_dir`), and the
    executable store in its ``executables`` folder.

    The IK solve takes seconds to compile; cached, later runs only trace it, and with the store
    they skip the trace too. Returns the folder.
    """
    import jax

    global _store
    path = os.fspath(path) if path is not None else cache_dir()
    jax.config.update("jax_compilation_cache_dir", path)
    # every program worth a file: with XLA's faster CPU flags (jaxmoc.COMPILE_FLAG) the pose-model
    # fit compiles in 0.4-0.55 s, and under a 0.5 s floor a new process compiled it again each time
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_CACHED_COMPILE_S)
    _store = Path(path) / "executables"
    return path


def executable_store() -> Path | None:
    """The folder executables are stored in, or None (in memory only) before :func:`enable_compilation_cache`."""
    return _store


def executable(name: str, fn: Callable, args: tuple, static=()) -> Callable:
    """``fn`` traced for ``args``' shapes and dtypes and jitted: from memory, from the store, or
    traced now (then stored).

    Args:
        name: what ``fn`` is; with ``static`` it must determine ``fn``'s program entirely (the
            source digest covers jaxmoc's code, not closures over other data).
        fn: a function of array pytrees, returning a tuple (or other built-in pytree) of arrays.
        args: ``jax.ShapeDtypeStruct`` (or arrays) in built-in containers: the signature.
        static: a ``repr``-able description of everything ``fn`` closes over.

    Returns a jitted function: call it with arguments of the same structure, shapes and dtypes.
    Its first call compiles the program (the persistent compilation cache answers that in a
    process after the first).
    """
    import jax
    from jax import export

    # the dtypes JAX will trace with (float64 is float32 unless x64 is on): what the stored program holds
    structs = jax.tree.map(lambda a: jax.ShapeDtypeStruct(a.shape, jax.dtypes.canonicalize_dtype(a.dtype)), args)
    key = _known_key(name, static, structs)
    with _lock:
        if key in _memory:
            _memory.move_to_end(key)
            ExecutableStats.memory += 1
            return _memory[key]
    program = _load(key, structs) if _store is not None else None
    if program is None:
        program = export.export(jax.jit(fn))(*structs)
        ExecutableStats.built += 1
        if _store is not None:
            _save(key, program)
    compiled = jax.jit(program.call)
    with _lock:
        _memory[key] = compiled
        while len(_memory) > MEMORY_SLOTS:
            _memory.popitem(last=False)
    return compiled


def module_executable(name: str, body: Callable, module, args: tuple, static=()) -> Callable:
    """``body(module, *args)`` as one :func:`executable`, with ``module``'s arrays (an equinox
    module's, or any pytree's) as arguments and its static fields part of the key, with ``static``
    (what else ``body`` closes over), so that a new process loads the program instead of tracing
    it. Returns a function of ``args`` (NumPy arrays: a JAX array placed otherwise than the
    exported signature compiles the program again) giving NumPy arrays."""
    import equinox as eqx
    import jax
    import numpy as np

    arrays, module_static = eqx.partition(module, eqx.is_array)
    leaves, tree = jax.tree.flatten(arrays)
    numpy_leaves = [np.asarray(x) for x in leaves]

    def run(leaves, *frame_args):
        return body(eqx.combine(jax.tree.unflatten(tree, leaves), module_static), *frame_args)

    # the treedef string holds every static field; the static part's leaves are any other non-array values
    compiled = executable(name, run, (numpy_leaves, *args),
                          static=(str(tree), repr(jax.tree.leaves(module_static)), *static))
    return lambda *frame_args: [np.asarray(x) for x in compiled(numpy_leaves, *frame_args)]


def _known_key(name: str, static, args) -> str:
    """:func:`_key`, remembered for hashable ``static`` (hashing it each call costs 0.5 ms, a
    third of a window batch's call), with what the key reads of the process each call."""
    import jax

    leaves, tree = jax.tree.flatten(args)
    try:
        quick = (name, static, tree, tuple((tuple(x.shape), str(x.dtype)) for x in leaves),
                 jax.config.jax_enable_x64, str(jax.config.jax_default_matmul_precision), jax.default_backend())
        known = _keys.get(quick)
    except TypeError:  # an unhashable static: the full key every call
        return _key(name, static, args)
    if known is None:
        known = _key(name, static, args)
        with _lock:
            if len(_keys) >= 64 * MEMORY_SLOTS:
                _keys.clear()
            _keys[quick] = known
    return known


_keys: dict = {}


def _key(name: str, static, args) -> str:
    import jax

    leaves, tree = jax.tree.flatten(args)
    # precision flags and the backend are read at every call: a process may change them
    flags = (str(jax.config.jax_enable_x64), str(jax.config.jax_default_matmul_precision), jax.default_backend())
    h = hashlib.sha256()
    for part in (name, repr(static), str(tree), *(f"{tuple(x.shape)}{x.dtype}" for x in leaves), *flags,
                 _environment()):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()


_environment_text: str | None = None


def _environment() -> str:
    """Versions, the device and a digest of jaxmoc's source: what else selects a program (read once)."""
    global _environment_text
    if _environment_text is None:
        from importlib.metadata import version

        import equinox
        import jax
        import jaxlib

        device = jax.devices()[0]
        # the solver's libraries by their installed versions: importing them (0.3-0.8 s) is left
        # to the programs that use them
        _environment_text = "|".join([
            jax.__version__, jaxlib.__version__, equinox.__version__, version("lineax"), version("optimistix"),
            device.platform, device.device_kind, source_digest()])
    return _environment_text


@functools.lru_cache(maxsize=1)
def source_digest() -> str:
    """SHA-256 of jaxmoc's own source (every ``.py`` file, with its path): what a change of code changes."""
    source = hashlib.sha256()
    for file in sorted(Path(__file__).parent.rglob("*.py")):
        source.update(file.relative_to(Path(__file__).parent).as_posix().encode())
        source.update(file.read_bytes())
    return source.hexdigest()


def _path(key: str) -> Path:
    return _store / f"{key}.jmx"


def _load(key: str, structs):
    """The stored program for ``key`` if it holds and has ``structs``' signature, else None
    (absent; or refused: then deleted, to be rebuilt)."""
    import jax
    from jax import export

    path = _path(key)
    try:
        seen = _identity(path)
        data = path.read_bytes()
    except OSError:
        return None
    payload = data[len(MAGIC) + _DIGEST:]
    if not (data.startswith(MAGIC) and hashlib.sha256(payload).digest() == data[len(MAGIC):len(MAGIC) + _DIGEST]):
        return _reject(path, seen)
    try:
        program = export.deserialize(bytearray(payload))
        leaves, tree = jax.tree.flatten((tuple(structs), {}))
        if program.in_tree != tree or tuple(program.in_avals) != tuple(jax.core.ShapedArray(s.shape, s.dtype)
                                                                        for s in leaves):
            return _reject(path, seen)
    except Exception:  # not a program this jax can read: rebuild it, never run it
        return _reject(path, seen)
    ExecutableStats.loaded += 1
    return program


def _identity(path: Path) -> tuple:
    st = path.stat()
    return st.st_ino, st.st_mtime_ns, st.st_size


def _reject(path: Path, seen: tuple):
    """Delete the refused file, unless another process has replaced it since it was read."""
    ExecutableStats.rejected += 1
    try:
        if _identity(path) == seen:
            path.unlink()
    except OSError:
        pass
    return None


def _save(key: str, program) -> None:
    """Store ``program`` atomically (a temporary file, then a rename); a store that cannot be
    written (read-only, full) only costs the next process a trace."""
    try:
        payload = bytes(program.serialize())
    except ImportError:  # jax.export serializes with flatbuffers (a dependency): without it, trace each time
        return
    from .errors import JaxmocError
    from .io import atomic_write

    try:
        _store.mkdir(parents=True, exist_ok=True)
        atomic_write(_path(key), MAGIC + hashlib.sha256(payload).digest() + payload, force=True)
    except (OSError, JaxmocError):
        pass


def in_chunks(fn: Callable, arrays, chunk: int) -> list:
    """``fn(*parts)`` on fixed-size chunks of the arrays' leading axis (NumPy; None stays None),
    the last padded by repeating its last row, so that one program serves every length; returns
    ``fn``'s outputs (a sequence of arrays), cut to the length and concatenated (NumPy)."""
    import numpy as np

    n = next(a for a in arrays if a is not None).shape[0]
    if n == 0:
        raise ValueError("in_chunks needs at least one row")
    outputs = []
    for start in range(0, n, chunk):
        stop = min(start + chunk, n)
        pad = chunk - (stop - start)
        part = [None if a is None else np.concatenate([a[start:stop], np.repeat(a[stop - 1 : stop], pad, 0)])
                if pad else (None if a is None else a[start:stop]) for a in arrays]
        out = fn(*part)
        outputs.append([np.asarray(o)[: stop - start] for o in out])
    return [np.concatenate(parts) for parts in zip(*outputs)]


def length_bucket(frames: int, smallest: int) -> int:
    """The power of two (at least ``smallest``) that ``frames`` rows are padded to, so that a few
    programs serve every length."""
    return max(smallest, 1 << max(int(frames) - 1, 0).bit_length())
