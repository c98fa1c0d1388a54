"""jaxmoc: differentiable motion-capture compression in JAX.

Pipeline (DESIGN.md §1): a PGA pose model of the inner-joint rotations, the end-joint and root
trajectories through multiscale pyramids, and decoding by batched inverse kinematics in PGA
coordinates.
"""

import importlib

__version__ = "0.1.0"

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
