"""jaxmoc: differentiable motion-capture compression in JAX.

Pipeline (DESIGN.md §1): a PGA pose model of the inner-joint rotations, the end-joint and root
trajectories through multiscale pyramids, and decoding by batched inverse kinematics in PGA
coordinates.
"""

from .api import compress, decompress, evaluate
from .batch import ClipSet, decode_batch
from .cache import enable_compilation_cache
from .codec import CodecSettings
from .errors import InvalidMotionError, JaxmocError, JmocFormatError, MotionFormatError
from .io import load, sample_path, save
from .kinematics import Kinematics, motion_global_positions
from .library import Library
from .sampler import WindowSampler
from .skeleton import Motion, Skeleton

__version__ = "0.1.0"


def global_positions(motion: Motion):
    """``(T, M, 3)`` NumPy array of global positions of every joint and End Site, file units."""
    import numpy as np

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
    "Skeleton",
    "global_positions",
    "load",
    "sample_path",
    "save",
    "WindowSampler",
]
