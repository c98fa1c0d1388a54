"""The ``META`` and ``SKEL`` sections: the header's JSON (validated before anything is allocated)
and the skeleton as text."""

from __future__ import annotations

import math

import numpy as np

from ..errors import JmocFormatError
from ..io.asfamc import format_asf, parse_asf
from ..io.bvh import format_hierarchy, parse_hierarchy
from ..pyramid import max_levels
from ..skeleton import Skeleton

__all__ = ["LIMITS", "MAX_COORDINATE", "check_limits", "SECTIONS", "REPRESENTATIONS", "require", "read_meta", "skeleton_text", "parse_skeleton_text", "read_skeleton", "read_sections"]

#: Caps a reader checks before allocating anything.
LIMITS = {"frames": 10_000_000, "joints": 2_000, "end_points": 500, "geodesics": 6_000, "levels": 30}
#: The sections of every file.
SECTIONS = (b"META", b"SKEL", b"CODE")
#: What a version-2 header may name as its representation.
REPRESENTATIONS = ("pga", "bounded")


#: Largest magnitude of a coordinate (file units) that the encoders accept: no motion capture is
#: a million units across, and anything larger would overflow the quantizer's integers.
MAX_COORDINATE = 1e6


def check_limits(motion, end_points: int = 0, geodesics: int = 0) -> None:
    """Refuse, before any work, a motion that a reader would refuse or that cannot be quantized:
    more joints, frames, end points or geodesics than :data:`LIMITS`, or coordinates beyond
    :data:`MAX_COORDINATE`."""
    from ..errors import InvalidMotionError

    s = motion.skeleton
    for what, count, cap in (("joints", s.num_joints, LIMITS["joints"]), ("frames", motion.num_frames, LIMITS["frames"]),
                             ("end points", end_points, LIMITS["end_points"]),
                             ("geodesics", geodesics, LIMITS["geodesics"])):
        if count > cap:
            raise InvalidMotionError(f"{count} {what} is more than a .jmoc file holds ({cap})")
    for what, values in (("root position", motion.root_positions), ("offset", s.offsets), ("End Site", s.end_sites),
                         ("translation", motion.joint_translations)):
        if values is not None and np.size(values) and np.abs(values).max() > MAX_COORDINATE:
            raise InvalidMotionError(f"a {what} of {np.abs(values).max():.3g} file units is out of range "
                                     f"(more than {MAX_COORDINATE:.0e}): not motion capture")


def require(condition, path, offset, message):
    """Raise :class:`JmocFormatError` at ``offset`` unless ``condition``."""
    if not condition:
        raise JmocFormatError(path, offset, message)


def read_meta(sections: dict, path, version: int = 1) -> dict:
    """The validated ``META`` JSON of unpacked sections (see :func:`jaxmoc.bitstream.unpack`).

    Version 1 files are PGA/IK files; a version-2 header names its ``representation``
    (``"pga"`` or ``"bounded"``, see :mod:`jaxmoc.codec.bounded`), which the returned dict always holds.
    """
    import json

    for tag in SECTIONS:
        require(tag in sections, path, None, f"section {tag.decode()} is missing")
    raw, offset = sections[b"META"]
    try:
        meta = json.loads(raw.decode())
        frames = int(meta["frames"])
        ft = float(meta["frame_time"])
        cm = float(meta["cm_per_unit"])
        representation = meta.setdefault("representation", "pga") if version >= 2 else "pga"
    except (ValueError, KeyError, TypeError, UnicodeDecodeError, AttributeError, OverflowError) as e:
        raise JmocFormatError(path, offset, f"header is malformed ({e.__class__.__name__}: {e})") from None
    if version < 2 and "representation" in meta:
        raise JmocFormatError(path, offset, "a version-1 header names a representation")
    meta["representation"] = representation
    require(representation in REPRESENTATIONS, path, offset, f"unknown representation {representation!r}")
    require(1 <= frames <= LIMITS["frames"], path, offset, f"absurd frame count {frames}")
    require(math.isfinite(ft) and ft > 0 and math.isfinite(cm) and cm > 0, path, offset, "bad frame time or unit")
    require(meta.get("format") in ("bvh", "asf"), path, offset, "unknown skeleton format")
    meta["frames"], meta["frame_time"], meta["cm_per_unit"] = frames, ft, cm  # checked numbers, not strings
    if representation == "pga":
        _check_pga_meta(meta, path, offset)
    return meta


def read_sections(data: bytes, path=None) -> tuple[dict, dict]:
    """``(sections, meta)`` of validated ``.jmoc`` bytes of any version (``meta["representation"]`` set)."""
    from ..bitstream import container_version, unpack

    sections = unpack(data, path)
    return sections, read_meta(sections, path, container_version(data))


def _check_pga_meta(meta: dict, path, offset: int) -> None:
    try:
        model = meta["model"]
        tracks = meta["tracks"]
        k = int(model["k"])
        levels, drop = int(tracks["levels"]), int(tracks["drop"])
        frames = int(meta["frames"])
    except (ValueError, KeyError, TypeError, OverflowError) as e:
        raise JmocFormatError(path, offset, f"header is malformed ({e.__class__.__name__}: {e})") from None
    require(1 <= k <= LIMITS["geodesics"], path, offset, f"absurd geodesic count {k}")
    require(0 <= drop <= levels <= min(LIMITS["levels"], max_levels(frames)), path, offset, "bad pyramid levels")
    require(len(tracks["end_points"]) <= LIMITS["end_points"], path, offset, "too many end points")
    require(model.get("form") in ("sum", "product"), path, offset, "unknown pose-model form")
    require(len(model["variances"]) == k, path, offset, "variance count does not match k")


def skeleton_text(skeleton: Skeleton) -> str:
    """The ``SKEL`` text: an ASF file without limits, or a BVH ``HIERARCHY`` block."""
    if skeleton.source_format == "asf":
        text = format_asf(skeleton)
        # limits are not needed to decode or to write AMC; leave them out of the file
        return "\n".join(l for l in text.splitlines() if not l.strip().startswith(("limits", "("))) + "\n"
    return format_hierarchy(skeleton)


def parse_skeleton_text(text: str, source_format: str, cm_per_unit: float, path, offset: int) -> Skeleton:
    """The inverse of :func:`skeleton_text`; errors name the ``SKEL`` section's offset."""
    try:
        if source_format == "asf":
            return parse_asf(text, None, cm_per_unit)
        return parse_hierarchy(text, None, cm_per_unit)
    except Exception as e:  # any reader error is a corrupt section here, reported at its offset
        raise JmocFormatError(path, offset, f"skeleton section is invalid: {e}") from None


def read_skeleton(sections: dict, meta: dict, path) -> Skeleton:
    """The skeleton of the ``SKEL`` section, within :data:`LIMITS`; errors name its offset."""
    raw, offset = sections[b"SKEL"]
    try:
        text = raw.decode()
    except UnicodeDecodeError:
        raise JmocFormatError(path, offset, "skeleton section is not text") from None
    skeleton = parse_skeleton_text(text, meta["format"], meta["cm_per_unit"], path, offset)
    require(skeleton.num_joints <= LIMITS["joints"], path, offset, "absurd joint count")
    return skeleton
