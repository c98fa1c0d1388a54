"""The ``META`` and ``SKEL`` sections: the header's JSON (validated before anything is allocated)
and the skeleton as text."""

from __future__ import annotations

import math

from ..errors import JmocFormatError
from ..io.asfamc import format_asf, parse_asf
from ..io.bvh import format_hierarchy, parse_hierarchy
from ..pyramid import max_levels
from ..skeleton import Skeleton

__all__ = ["LIMITS", "SECTIONS", "REPRESENTATIONS", "require", "read_meta", "skeleton_text", "parse_skeleton_text"]

#: Caps a reader checks before allocating anything.
LIMITS = {"frames": 10_000_000, "joints": 2_000, "end_points": 500, "geodesics": 6_000, "levels": 30}
#: The sections of every file.
SECTIONS = (b"META", b"SKEL", b"CODE")
#: What a version-2 header may name as its representation.
REPRESENTATIONS = ("pga", "bounded")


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
    except (ValueError, KeyError, TypeError, UnicodeDecodeError, AttributeError) as e:
        raise JmocFormatError(path, offset, f"header is malformed ({e.__class__.__name__}: {e})") from None
    if version < 2 and "representation" in meta:
        raise JmocFormatError(path, offset, "a version-1 header names a representation")
    meta["representation"] = representation
    require(representation in REPRESENTATIONS, path, offset, f"unknown representation {representation!r}")
    require(1 <= frames <= LIMITS["frames"], path, offset, f"absurd frame count {frames}")
    require(math.isfinite(ft) and ft > 0 and math.isfinite(cm) and cm > 0, path, offset, "bad frame time or unit")
    require(meta.get("format") in ("bvh", "asf"), path, offset, "unknown skeleton format")
    if representation == "pga":
        _check_pga_meta(meta, path, offset)
    return meta


def _check_pga_meta(meta: dict, path, offset: int) -> None:
    try:
        model = meta["model"]
        tracks = meta["tracks"]
        k = int(model["k"])
        levels, drop = int(tracks["levels"]), int(tracks["drop"])
        frames = int(meta["frames"])
    except (ValueError, KeyError, TypeError) as e:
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
