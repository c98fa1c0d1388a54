"""Load and save motions by file suffix; writes are atomic and refuse to overwrite unless told.

Every check that can be made before the work is made first (:func:`check_input`,
:func:`check_output`), and each failure is one :class:`~jaxmoc.errors.JaxmocError` line naming the
path.
"""

from __future__ import annotations

import errno
import math
import os
import stat
import tempfile
from pathlib import Path
from typing import Iterable

from .asfamc import DEFAULT_AMC_FRAME_TIME, format_amc, format_asf, read_amc, read_asf
from .bvh import as_bvh_layout, check_file_size, format_bvh, read_bvh
from ..errors import JaxmocError, MotionFormatError, check_interrupted
from ..skeleton import Motion, Skeleton, cm_per_unit_of

__all__ = ["load", "save", "atomic_write", "check_input", "check_output", "read_input_bytes", "sample_path", "find_asf",
           "SAMPLES"]

_DATA = Path(__file__).parent.parent / "data"
#: The clips bundled with the package (see ``jaxmoc/data/ATTRIBUTION.md``).
SAMPLES = {"walk": _DATA / "131_02_walk.bvh", "run": (_DATA / "09_06_run.amc", _DATA / "09.asf")}


def sample_path(name: str = "walk") -> Path:
    """Path of a bundled sample clip: ``"walk"`` (CMU 131_02, BVH) or ``"run"`` (CMU 09_06, AMC)."""
    entry = SAMPLES[name]
    return entry[0] if isinstance(entry, tuple) else entry


def _stat(path: Path, follow: bool = True) -> os.stat_result | None:
    """``os.stat`` of a path, None where nothing is there; other failures as a JaxmocError."""
    try:
        return os.stat(path) if follow else os.lstat(path)
    except (FileNotFoundError, NotADirectoryError):
        return None
    except ValueError:  # an embedded NUL byte
        shown = str(path).replace("\0", "\\x00")
        raise JaxmocError(f"{shown}: not a usable path (it holds a NUL byte)") from None
    except OSError as e:
        raise JaxmocError(f"{path}: cannot access: {e.strerror or e}") from None


def as_path(path, what: str = "a file") -> Path:
    """``path`` (a ``str`` or ``os.PathLike``) as a :class:`Path`; anything else is an error saying what to pass."""
    if not isinstance(path, (str, os.PathLike)) or isinstance(path, bytes):
        raise JaxmocError(f"expected the path of {what} (a str or pathlib.Path), got {type(path).__name__} {path!r:.60}")
    return Path(path)


def check_input(path: str | os.PathLike) -> Path:
    """Raise a one-line :class:`JaxmocError` unless ``path`` is an existing, readable regular file."""
    path = as_path(path)
    st = _stat(path)
    if st is None:
        raise JaxmocError(f"{path}: no such file")
    if stat.S_ISDIR(st.st_mode):
        raise JaxmocError(f"{path}: is a directory, not a file")
    if not stat.S_ISREG(st.st_mode):
        raise JaxmocError(f"{path}: is not a regular file")
    if not os.access(path, os.R_OK):
        raise JaxmocError(f"{path}: cannot read: permission denied")
    return path


def read_input_bytes(path: str | os.PathLike) -> bytes:
    """The bytes of an input file (a ``.jmoc``, a page's original), checked as :func:`check_input`
    does and refused from its size over :data:`~jaxmoc.io.bvh.MAX_FILE_BYTES` before it is read."""
    path = check_input(path)
    check_file_size(path, path.stat().st_size)
    return path.read_bytes()


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except (OSError, ValueError):
        pass
    try:
        return a.resolve() == b.resolve()
    except (OSError, RuntimeError, ValueError):
        return os.path.abspath(a) == os.path.abspath(b)


def check_output(path: str | os.PathLike, force: bool = False, inputs: Iterable[str | os.PathLike] = ()) -> Path:
    """Every check on an output path that can be made before the work; a one-line JaxmocError if one fails.

    The parent directory must exist and be a writable directory; ``path`` must not be a directory,
    nor one of ``inputs`` (the same file, or the same resolved path), nor exist unless ``force``
    (and then be a regular file). Returns ``path`` as a :class:`~pathlib.Path`.
    """
    path = Path(path)
    parent = path.parent
    pst = _stat(parent)
    if pst is None:
        raise JaxmocError(f"{path}: the output directory {parent} does not exist")
    if not stat.S_ISDIR(pst.st_mode):
        raise JaxmocError(f"{path}: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise JaxmocError(f"{path}: the output directory {parent} is not writable")
    st = _stat(path)
    if st is not None and stat.S_ISDIR(st.st_mode):
        raise JaxmocError(f"{path}: is a directory; give the name of a file to write")
    for source in inputs:
        if source is not None and not isinstance(source, Skeleton) and _same_file(path, Path(source)):
            raise JaxmocError(f"{path}: is the input file {source}; write the output to another path")
    if _stat(path, follow=False) is not None:
        if not force:
            raise JaxmocError(f"{path}: file exists; pass force=True to overwrite it",
                              cli=f"{path}: file exists; pass --force to overwrite it")
        if st is not None and not stat.S_ISREG(st.st_mode):
            raise JaxmocError(f"{path}: exists and is not a regular file; not replacing it")
    return path


def _umask() -> int:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)  # no way to read it without setting it
    os.umask(mask)
    return mask


#: link(2) failures that mean "no hard links here" (FAT, some network and FUSE file systems).
_NO_HARD_LINKS = {errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.ENOSYS, errno.EMLINK, errno.EXDEV}


def atomic_write(
    path: str | os.PathLike, data: bytes | str, force: bool = False, *, inputs: Iterable[str | os.PathLike] = ()
) -> None:
    """Write a whole file or nothing: to a temporary file beside it, then rename.

    Refuses to replace an existing file unless ``force``, and any of ``inputs`` always (see
    :func:`check_output`). A new file gets the mode ``0o666`` less the umask, a replaced one keeps
    its mode. Failures are one-line :class:`JaxmocError`\\ s naming ``path``.
    """
    path = check_output(path, force, inputs)
    if isinstance(data, str):
        data = data.encode("utf-8")
    old = _stat(path)
    mode = stat.S_IMODE(old.st_mode) if old is not None else 0o666 & ~_umask()
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name[:100]}.", suffix=".part", dir=path.parent)
    except OSError as e:
        raise JaxmocError(f"{path}: cannot write in {path.parent}: {e.strerror or e}") from None
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), mode)
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        check_interrupted()  # an interrupt some callback swallowed still leaves no file
        if force:
            os.replace(tmp, path)
        else:
            try:  # link(2) never replaces: a file that appeared since the check is kept
                os.link(tmp, path)
            except FileExistsError:
                raise JaxmocError(f"{path}: file exists; pass force=True to overwrite it",
                              cli=f"{path}: file exists; pass --force to overwrite it") from None
            except OSError as e:
                if e.errno not in _NO_HARD_LINKS:
                    raise
                os.replace(tmp, path)
    except OSError as e:
        raise JaxmocError(f"{path}: cannot write: {e.strerror or e}") from None
    finally:
        if os.path.lexists(tmp):
            os.unlink(tmp)


def _positive(value, what: str) -> None:
    try:
        ok = math.isfinite(float(value)) and float(value) > 0
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise JaxmocError(f"{what} must be a positive number, got {value!r}")


def load(
    path: str | os.PathLike,
    skeleton: str | os.PathLike | Skeleton | None = None,
    *,
    cm_per_unit: float | str | None = None,
    frame_time: float | None = None,
    strict: bool = False,
) -> Motion:
    """Read a motion file: ``.bvh``, or ``.amc`` with its ASF (``skeleton="07.asf"``).

    Args:
        path: the motion file.
        skeleton: for AMC, the ASF file (or a :class:`Skeleton` read from it). If omitted, an ASF
            beside the AMC whose name is a prefix of it (``07.asf`` for ``07_05.amc``) is used.
        cm_per_unit: centimetres per file unit (a number, or a name of
            :data:`jaxmoc.skeleton.UNITS`: ``"cm"``, ``"mm"``, ``"m"``, ``"inch"``, ``"cmu"``);
            None guesses it from the skeleton's height, with a warning where no unit fits. It is
            stored in the compressed file, and every bound in centimetres rests on it.
        frame_time: seconds per frame for AMC (which stores none; default 1/120 s).
        strict: refuse what is otherwise read with a :class:`~jaxmoc.errors.MotionFormatWarning`:
            a BVH ``Frames:`` count that disagrees with the frame lines present, lines after the
            last frame that are not frames, text that is not UTF-8.
    """
    path = check_input(path)
    try:
        cm_per_unit = cm_per_unit_of(cm_per_unit)
    except ValueError as e:
        raise JaxmocError(str(e)) from None
    if frame_time is not None:
        _positive(frame_time, "frame_time")
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        if skeleton is not None:
            raise JaxmocError(f"{path}: a BVH file holds its own skeleton; skeleton= is for AMC files",
                              cli=f"{path}: a BVH file holds its own skeleton; --skeleton is for AMC files")
        return read_bvh(path, cm_per_unit, strict)
    if suffix == ".amc":
        if skeleton is None:
            skeleton = find_asf(path)
        if not isinstance(skeleton, Skeleton):
            skeleton = read_asf(check_input(skeleton), cm_per_unit, strict)
        elif cm_per_unit is not None:
            skeleton = skeleton.replace(cm_per_unit=cm_per_unit)
        return read_amc(path, skeleton, frame_time or DEFAULT_AMC_FRAME_TIME, strict)
    if suffix == ".asf":
        raise JaxmocError(f"{path}: an ASF file holds a skeleton only; load the AMC with skeleton={str(path)!r}",
                          cli=f"{path}: an ASF file holds a skeleton only; load the AMC with --skeleton {path}")
    raise JaxmocError(f"{path}: unknown motion format {suffix!r}; expected .bvh or .amc (with its .asf)")


def find_asf(amc: Path) -> Path:
    """The ASF an AMC file uses when none is given: one beside it whose name begins the AMC's
    (``07.asf`` for ``07_05.amc``), or of the same subject number."""
    candidates = sorted((p for p in amc.parent.glob("*.asf") if p.is_file()), key=lambda p: -len(p.stem))
    for c in candidates:
        if amc.stem.startswith(c.stem) or amc.stem.split("_")[0] == c.stem.split("_")[0]:
            return c
    raise MotionFormatError(amc, None, "an AMC file needs its ASF skeleton: pass skeleton='SUBJECT.asf'",
                            cli="an AMC file needs its ASF skeleton: pass --skeleton SUBJECT.asf")


def save(
    motion: Motion, path: str | os.PathLike, *, force: bool = False, inputs: Iterable[str | os.PathLike] = ()
) -> list[Path]:
    """Write a motion; the suffix picks the format. Returns the files written.

    ``.bvh`` writes the skeleton's own BVH layout (an ASF/AMC motion gets root XYZ positions and ZYX
    rotations). ``.amc`` needs a motion on an ASF skeleton and writes the ``.asf`` beside it too.
    Every output is checked (:func:`check_output`, against ``inputs`` too) before any is written.
    """
    path = Path(path)
    inputs = tuple(inputs)
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        check_output(path, force, inputs)
        m = motion if motion.skeleton.source_format == "bvh" else as_bvh_layout(motion)
        atomic_write(path, format_bvh(m), force, inputs=inputs)
        return [path]
    if suffix == ".amc":
        if motion.skeleton.asf is None:
            raise JaxmocError(f"{path}: AMC needs a motion on an ASF skeleton; save as .bvh instead")
        asf_path = path.with_suffix(".asf")
        check_output(path, force, inputs)
        check_output(asf_path, force, inputs)
        amc_text = format_amc(motion)
        asf_text = format_asf(motion.skeleton)
        asf_existed = os.path.lexists(asf_path)
        atomic_write(asf_path, asf_text, force, inputs=inputs)
        try:
            atomic_write(path, amc_text, force, inputs=inputs)
        except BaseException:
            if not asf_existed:  # no half of a pair left behind (a replaced .asf cannot be restored)
                os.unlink(asf_path)
            raise
        return [asf_path, path]
    raise JaxmocError(f"{path}: unknown output format {suffix!r}; expected .bvh or .amc")
