"""jaxmoc: differentiable motion-capture compression in JAX.

Pipeline (DESIGN.md §1): a PGA pose model of the inner-joint rotations, the end-joint and root
trajectories through multiscale pyramids, and decoding by batched inverse kinematics in PGA
coordinates.
"""

import importlib
import os

__version__ = "0.1.0"

#: The XLA flag jaxmoc adds to ``XLA_FLAGS`` on import, where the user's flags do not name it:
#: XLA's CPU compiler with its older fusion code generators. Every program here compiles in
#: 25-50 % less time that way (the forward kinematics of 512 frames 1.7 -> 0.9 s, the IK tests
#: 145 -> 122 s, the first window batch of a library 5.4 -> 3.9 s) and runs as fast (2-core CPU,
#: jaxlib 0.10.2). XLA reads its flags once, when JAX first computes, so importing JAX earlier is
#: fine; a flag XLA does not know stops the process, so it is only added for the jaxlib series
#: it was measured on. Name the flag yourself (``=true``) to keep XLA's default.
COMPILE_FLAG = "--xla_cpu_use_fusion_emitters=false"
_COMPILE_FLAG_JAXLIB = ("0.10.",)


def _compile_faster() -> None:
    flags = os.environ.get("XLA_FLAGS", "")
    if COMPILE_FLAG.split("=")[0] in flags or _jax_started():
        return
    try:
        from importlib.metadata import version

        jaxlib = version("jaxlib")
    except Exception:  # no jaxlib installed: nothing to configure
        return
    if jaxlib.startswith(_COMPILE_FLAG_JAXLIB):
        os.environ["XLA_FLAGS"] = f"{flags} {COMPILE_FLAG}".strip()


def _jax_started() -> bool:
    """Whether JAX has started a backend, which read ``XLA_FLAGS`` then: changing them now would
    only file the programs it compiles under another cache key."""
    import sys

    if "jax" not in sys.modules:
        return False
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge._backends)
    except Exception:  # another jax layout: assume it has not
        return False


_compile_faster()

#: Where each public name lives. They are imported on first use (PEP 562), so ``import jaxmoc``
#: and the command line's start do not import JAX until something needs it: a Ctrl-C in the
#: first second reaches the CLI's own handler, and ``jaxmoc info`` starts fast.
_PUBLIC = {
    "compress": "api", "decompress": "api", "evaluate": "api",
    "ClipSet": "batch", "decode_batch": "batch",
    "enable_compilation_cache": "cache",
    "CodecSettings": "codec",
    "InvalidMotionError": "errors", "JaxmocError": "errors", "JmocFormatError": "errors", "MotionFormatError": "errors",
    "MotionFormatWarning": "errors",
    "load": "io", "sample_path": "io", "save": "io",
    "Kinematics": "kinematics", "motion_global_positions": "kinematics",
    "Library": "library",
    "WindowSampler": "sampler",
    "Motion": "skeleton", "Skeleton": "skeleton",
}


#: The subpackages and modules, each also reachable as an attribute (``jaxmoc.io`` after ``import jaxmoc``).
_SUBMODULES = frozenset({
    "api", "batch", "bitstream", "cache", "cli", "codec", "editing", "errors", "evaluation", "ik", "io", "kinematics",
    "library", "metrics", "packing", "pga", "plotting", "progress", "pyramid", "quaternions", "rate", "research",
    "sampler", "skeleton", "viewer",
})


def __getattr__(name: str):
    if name in _PUBLIC:
        value = getattr(importlib.import_module(f".{_PUBLIC[name]}", __name__), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_PUBLIC) | _SUBMODULES)


def global_positions(motion):
    """``(T, M, 3)`` NumPy array of global positions of every joint and End Site, file units."""
    import numpy as np

    from .kinematics import motion_global_positions

    return np.asarray(motion_global_positions(motion))


__all__ = [
    "ClipSet",
    "CodecSettings",
    "compress",
    "decode_batch",
    "decompress",
    "enable_compilation_cache",
    "evaluate",
    "InvalidMotionError",
    "JaxmocError",
    "JmocFormatError",
    "Kinematics",
    "Library",
    "Motion",
    "MotionFormatError",
    "MotionFormatWarning",
    "Skeleton",
    "global_positions",
    "load",
    "sample_path",
    "save",
    "WindowSampler",
]
