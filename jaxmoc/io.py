"""Load and save motions by file suffix; writes are atomic and refuse to overwrite unless told."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from .asfamc import DEFAULT_AMC_FRAME_TIME, format_amc, format_asf, read_amc, read_asf
from .bvh import _as_bvh_layout, format_bvh, read_bvh
from .errors import JaxmocError, MotionFormatError
from .skeleton import Motion, Skeleton

__all__ = ["load", "save", "atomic_write", "sample_path", "SAMPLES"]

_DATA = Path(__file__).parent / "data"
#: The clips bundled with the package (see ``jaxmoc/data/ATTRIBUTION.md``).
SAMPLES = {"walk": _DATA / "131_02_walk.bvh", "run": (_DATA / "09_06_run.amc", _DATA / "09.asf")}


def sample_path(name: str = "walk") -> Path:
    """Path of a bundled sample clip: ``"walk"`` (CMU 131_02, BVH) or ``"run"`` (CMU 09_06, AMC)."""
    entry = SAMPLES[name]
    return entry[0] if isinstance(entry, tuple) else entry


def load(
    path: str | os.PathLike,
    skeleton: str | os.PathLike | Skeleton | None = None,
    *,
    cm_per_unit: float | None = None,
    frame_time: float | None = None,
) -> Motion:
    """Read a motion file: ``.bvh``, or ``.amc`` with its ASF (``skeleton="07.asf"``).

    Args:
        path: the motion file.
        skeleton: for AMC, the ASF file (or a :class:`Skeleton` read from it). If omitted, an ASF
            beside the AMC whose name is a prefix of it (``07.asf`` for ``07_05.amc``) is used.
        cm_per_unit: centimetres per file unit, overriding the unit detected from the height.
        frame_time: seconds per frame for AMC (which stores none; default 1/120 s).
    """
    path = Path(path)
    if not path.exists():
        raise JaxmocError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        return read_bvh(path, cm_per_unit)
    if suffix == ".amc":
        if skeleton is None:
            skeleton = _find_asf(path)
        if not isinstance(skeleton, Skeleton):
            skeleton = read_asf(skeleton, cm_per_unit)
        return read_amc(path, skeleton, frame_time or DEFAULT_AMC_FRAME_TIME)
    if suffix == ".asf":
        raise JaxmocError(f"{path}: an ASF file holds a skeleton only; load the AMC with skeleton={str(path)!r}")
    raise JaxmocError(f"{path}: unknown motion format {suffix!r}; expected .bvh or .amc (with its .asf)")


def _find_asf(amc: Path) -> Path:
    candidates = sorted(amc.parent.glob("*.asf"), key=lambda p: -len(p.stem))
    for c in candidates:
        if amc.stem.startswith(c.stem) or amc.stem.split("_")[0] == c.stem.split("_")[0]:
            return c
    raise MotionFormatError(amc, None, "an AMC file needs its ASF skeleton: pass skeleton='SUBJECT.asf'")


def atomic_write(path: str | os.PathLike, data: bytes | str, force: bool = False) -> None:
    """Write a whole file or nothing: to a temporary file beside it, then rename.

    Refuses to replace an existing file unless ``force``.
    """
    path = Path(path)
    if path.exists() and not force:
        raise JaxmocError(f"{path}: file exists; pass force=True (CLI: --force) to overwrite it")
    if isinstance(data, str):
        data = data.encode("utf-8")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent or ".")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save(motion: Motion, path: str | os.PathLike, *, force: bool = False) -> list[Path]:
    """Write a motion; the suffix picks the format. Returns the files written.

    ``.bvh`` writes the skeleton's own BVH layout (an ASF/AMC motion gets root XYZ positions and ZYX
    rotations). ``.amc`` needs a motion on an ASF skeleton and writes the ``.asf`` beside it too.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        m = motion if motion.skeleton.source_format == "bvh" else _as_bvh_layout(motion)
        atomic_write(path, format_bvh(m), force)
        return [path]
    if suffix == ".amc":
        if motion.skeleton.asf is None:
            raise JaxmocError(f"{path}: AMC needs a motion on an ASF skeleton; save as .bvh instead")
        asf_path = path.with_suffix(".asf")
        amc_text = format_amc(motion)
        atomic_write(asf_path, format_asf(motion.skeleton), force)
        atomic_write(path, amc_text, force)
        return [asf_path, path]
    raise JaxmocError(f"{path}: unknown output format {suffix!r}; expected .bvh or .amc")
