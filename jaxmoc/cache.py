"""JAX's persistent compilation cache for jaxmoc's executables."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["enable_compilation_cache", "cache_dir"]


def cache_dir() -> str:
    """``$JAXMOC_CACHE`` if set, else ``~/.cache/jaxmoc/xla``."""
    return os.environ.get("JAXMOC_CACHE") or str(Path.home() / ".cache" / "jaxmoc" / "xla")


def enable_compilation_cache(path: str | os.PathLike | None = None) -> str:
    """Turn on JAX's persistent compilation cache at ``path`` (default :func:`cache_dir`).

    The IK solve takes seconds to compile; cached, later runs only trace it. Returns the folder.
    """
    import jax

    path = os.fspath(path) if path is not None else cache_dir()
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return path
