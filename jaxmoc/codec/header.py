"""The ``META``, ``SKEL`` and ``MODL`` sections: the header's JSON (validated before anything is
allocated), the skeleton as text, and a pose model in a section of its own.

``MODL`` (format version 3): a JSON header (``k``, the geodesics stored, and
:func:`~jaxmoc.codec.model.model_fields`), a NUL byte, then the mean's and the geodesics' codes as
varints. The section is the same bytes in every file using the model, so a library stores it once
(:mod:`jaxmoc.library`); a file using it says ``{"k", "form", "shared": true}`` in its header and
uses the section's first ``k`` geodesics.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from ..errors import JmocFormatError
from ..io.asfamc import format_asf, parse_asf
from ..metrics import raw_bytes
from ..io.bvh import format_hierarchy, parse_hierarchy
from ..pyramid import max_levels
from ..skeleton import Skeleton, frame_time_problem

__all__ = ["LIMITS", "MAX_COORDINATE", "check_limits", "SECTIONS", "REPRESENTATIONS", "require", "read_meta", "skeleton_text",
           "parse_skeleton_text", "read_skeleton", "read_sections", "MODEL_SECTION", "model_section", "read_model_section",
           "truncated_model_section", "check_active", "MAX_RATIO", "check_packed_ratio"]

#: Caps a reader checks before allocating anything.
LIMITS = {"frames": 10_000_000, "joints": 2_000, "end_points": 500, "geodesics": 6_000, "levels": 30, "depth": 64}
#: Units a file may name, cm per file unit: a micrometre to 100 m.
CM_PER_UNIT_RANGE = (1e-4, 1e4)
#: The sections of every file.
SECTIONS = (b"META", b"SKEL", b"CODE")
#: ``tracks.values`` of a raw store (format version 5, :mod:`jaxmoc.codec.bounded`): the tracks'
#: samples as float32, no codes.
RAW_VALUES = "float32"
#: What a version-2 header may name as its representation.
REPRESENTATIONS = ("pga", "bounded")
#: The tag of a pose model kept in a section of its own (format version 3).
MODEL_SECTION = b"MODL"
#: All a header says of a shared model: the rest is the section's.
SHARED_MODEL_KEYS = {"k", "form", "shared"}
#: What a malformed JSON text may raise while it is read.
_JSON_ERRORS = (ValueError, KeyError, TypeError, UnicodeDecodeError, AttributeError, OverflowError, RecursionError)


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
    if (why := depth_problem(s)) is not None:
        raise InvalidMotionError(why)
    low, high = CM_PER_UNIT_RANGE
    if not low <= s.cm_per_unit <= high:
        raise InvalidMotionError(f"a unit of {s.cm_per_unit:g} cm per file unit is not one a .jmoc file holds "
                                 f"({low:g} to {high:g})")
    for what, values in (("root position", motion.root_positions), ("offset", s.offsets), ("End Site", s.end_sites),
                         ("translation", motion.joint_translations)):
        if values is not None and np.size(values) and np.abs(values).max() > MAX_COORDINATE:
            raise InvalidMotionError(f"a {what} of {np.abs(values).max():.3g} file units is out of range "
                                     f"(more than {MAX_COORDINATE:.0e}): not motion capture")


def depth_problem(skeleton: Skeleton) -> str | None:
    """Why ``skeleton`` is too deep to code, or None. Forward kinematics runs one step a level of
    the tree, so its compile grows with the depth (a 300-deep chain: 53 s); a human is 10 to 15
    levels deep, a rig with a tail or hair chains a few dozen."""
    depths = skeleton.depths()
    if depths.max(initial=0) < LIMITS["depth"]:
        return None
    deepest = int(np.argmax(depths))
    return (f"the skeleton is {int(depths[deepest]) + 1} joints deep (down to {skeleton.names[deepest]!r}): "
            f"jaxmoc codes trees up to {LIMITS['depth']} deep")


def require(condition, path, offset, message):
    """Raise :class:`JmocFormatError` at ``offset`` unless ``condition``."""
    if not condition:
        raise JmocFormatError(path, offset, message)


def read_meta(sections: dict, path, version: int = 1, file_bytes: int | None = None) -> dict:
    """The validated ``META`` JSON of unpacked sections (see :func:`jaxmoc.bitstream.unpack`).

    Version 1 files are PGA/IK files; a version-2 header names its ``representation``
    (``"pga"`` or ``"bounded"``, see :mod:`jaxmoc.codec.bounded`), which the returned dict always holds.
    """
    import json

    for tag in SECTIONS:
        require(tag in sections, path, None, f"section {tag.decode()} is missing")
    raw, offset = sections[b"META"]
    try:
        meta = json.loads(raw.decode(), object_pairs_hook=_unique_keys)
        frames, ft, cm = meta["frames"], meta["frame_time"], meta["cm_per_unit"]
        representation = meta.setdefault("representation", "pga") if version >= 2 else "pga"
    except _JSON_ERRORS as e:
        raise JmocFormatError(path, offset, f"header is malformed ({e.__class__.__name__}: {e})") from None
    if version < 2 and "representation" in meta:
        raise JmocFormatError(path, offset, "a version-1 header names a representation")
    meta["representation"] = representation
    require(representation in REPRESENTATIONS, path, offset, f"unknown representation {representation!r}")
    # numbers as the encoder writes them: an integer count, floats (a string or a fraction is forged)
    require(type(frames) is int and 1 <= frames <= LIMITS["frames"], path, offset, f"absurd frame count {frames!r}")
    require((why := frame_time_problem(ft)) is None, path, offset, f"bad frame time: {why}")
    low, high = CM_PER_UNIT_RANGE
    require(type(cm) in (int, float) and low <= cm <= high, path, offset,
            f"bad unit: {cm!r} cm per file unit is not within {low:g} to {high:g}")
    require(meta.get("format") in ("bvh", "asf"), path, offset, "unknown skeleton format")
    meta["frame_time"], meta["cm_per_unit"] = float(ft), float(cm)
    if representation == "bounded" and isinstance(tracks := meta.get("tracks"), dict):
        if "rotation_space" in tracks:
            require(version >= 4, path, offset, f"a version-{version} header names a rotation space")
        if "values" in tracks:  # a raw store (jaxmoc.codec.bounded)
            require(version >= 5, path, offset, f"a version-{version} header stores float32 values")
            require(tracks["values"] == RAW_VALUES, path, offset, f"unknown track values {tracks['values']!r}")
            # its CODE section holds every value as it is: 12 bytes a frame for the root alone
            require(12 * frames <= len(sections[b"CODE"][0]), path, offset,
                    f"{frames} frames of float32 values cannot fit in {len(sections[b'CODE'][0])} bytes")
    if representation == "pga":
        if isinstance(model := meta.get("model"), dict) and model.get("shared"):
            _merge_model_section(meta, sections, path, offset, version)
        _check_pga_meta(meta, path, offset)
    if file_bytes is not None:
        _check_ratio(meta, file_bytes, path, offset)
    return meta


#: The highest compression ratio (DESIGN.md §4: float32 channels to file bytes) a header may
#: claim. The best real files reach about 1:600 (and a clip that stands still a few thousand);
#: beyond this a tiny file would make a decoder synthesize millions of frames: a forged header.
MAX_RATIO = 20_000


def _claimed_raw_bytes(frames: int, joints: int) -> int:
    """Raw bytes a header of ``frames`` and ``joints`` claims: 3 channels a joint and 3 for the root
    (a lower bound of the source's channels)."""
    return raw_bytes(frames, 3 * joints + 3)


def _check_ratio(meta: dict, file_bytes: int, path, offset: int) -> None:
    """Refuse a header whose frames and joints are more than :data:`MAX_RATIO` times the file can hold."""
    try:
        tracks = meta["tracks"]
        if meta["representation"] == "pga":
            joints = len(meta["model"]["joints"]) + len(tracks["chain"])
        elif "values" in tracks:  # a raw store: its values, checked against its CODE section (read_meta)
            return
        else:
            joints = len(tracks["steps"]["rotations"])
    except (KeyError, TypeError) as e:
        raise JmocFormatError(path, offset, f"header is malformed ({e.__class__.__name__}: {e})") from None
    raw = _claimed_raw_bytes(meta["frames"], joints)
    require(raw <= MAX_RATIO * file_bytes, path, offset,
            f"{meta['frames']} frames of {joints} joints from {file_bytes} bytes would be a ratio of "
            f"1:{raw / file_bytes:,.0f}, more than the 1:{MAX_RATIO:,} any motion compresses to: a forged header")


def check_packed_ratio(data: bytes, frames: int, joints: int) -> bytes:
    """``data``, an encoder's file of ``frames`` and ``joints``, unless a reader would refuse its ratio."""
    from ..errors import InvalidMotionError

    raw = _claimed_raw_bytes(frames, joints)
    if raw > MAX_RATIO * len(data):
        raise InvalidMotionError(f"this clip hardly moves: {frames} frames compress to {len(data)} bytes, "
                                 f"1:{raw / len(data):,.0f}, beyond the 1:{MAX_RATIO:,} a reader accepts (its guard "
                                 "against forged files); compress it in shorter pieces")
    return data


def _unique_keys(pairs):
    """A JSON object whose keys are distinct: a key given twice (which one wins?) is an error."""
    out = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"key {key!r} appears twice")
        out[key] = value
    return out


def _merge_model_section(meta: dict, sections: dict, path, offset: int, version: int) -> None:
    """Complete the header of a file whose pose model sits in its ``MODL`` section: the section's
    joints, steps and first ``k`` variances join ``meta["model"]`` (``stored_k``: the section's ``k``)."""
    model = meta["model"]
    require(version >= 3, path, offset, f"a version-{version} header names a shared pose model")
    require(set(model) <= SHARED_MODEL_KEYS, path, offset,
            f"a shared model's header holds {sorted(set(model) - SHARED_MODEL_KEYS)}: only the model section may")
    require(MODEL_SECTION in sections, path, None, "section MODL is missing")
    head, _ = read_model_section(*sections[MODEL_SECTION], path, codes=False)  # the decoder reads the codes
    try:
        k = int(model["k"])
    except (ValueError, KeyError, TypeError, OverflowError) as e:
        raise JmocFormatError(path, offset, f"header is malformed ({e.__class__.__name__}: {e})") from None
    require(1 <= k <= head["k"], path, offset, f"the header's k = {k} is not within the model section's {head['k']}")
    meta["model"] = {**head, "form": model.get("form"), "shared": True, "k": k, "stored_k": head["k"],
                     "variances": head["variances"][:k]}


def check_active(active: np.ndarray, n: int, path, offset: int) -> None:
    """Refuse ``active`` model positions that are not distinct, increasing indices among ``n`` joints."""
    require(active.ndim == 1 and active.size <= n and (active.size == 0 or (active.min() >= 0 and active.max() < n)),
            path, offset, "active joints out of range")
    require(np.all(np.diff(active) > 0), path, offset, "active joints repeated or out of order")


def model_section(codes, joints: tuple[int, ...], model_step: float, mean_step_deg: float) -> bytes:
    """The ``MODL`` payload of a quantized model (:class:`~jaxmoc.codec.model.ModelCodes`) of ``joints``."""
    import json

    from ..bitstream import encode_varints
    from .model import model_fields

    head = {"k": len(codes.variances), **model_fields(codes, joints, model_step, mean_step_deg)}
    return (json.dumps(head, separators=(",", ":")).encode() + b"\0"
            + encode_varints(np.concatenate([codes.mean.reshape(-1), codes.geodesics.reshape(-1)])))


def read_model_section(payload: bytes, offset: int, path, codes: bool = True):
    """``(header, codes)`` of a ``MODL`` payload found at byte ``offset``, validated: the header's
    counts within the caps before the codes are read, every code present (``codes`` false: the
    header alone, codes None)."""
    import json

    from ..bitstream import decode_varints
    from .model import ModelCodes

    split = payload.find(b"\0")
    require(split >= 0, path, offset, "the model section has no header")
    try:
        head = json.loads(payload[:split].decode())
        k, joints, active = int(head["k"]), [int(j) for j in head["joints"]], np.asarray(head["active"], np.int64)
        steps = float(head["model_step"]), float(head["mean_step_deg"])
        variances = np.asarray(head["variances"], np.float32)
    except _JSON_ERRORS as e:
        raise JmocFormatError(path, offset, f"the model section's header is malformed ({e.__class__.__name__}: {e})") from None
    n = len(joints)
    require(1 <= k <= LIMITS["geodesics"] and 1 <= n <= LIMITS["joints"], path, offset, "absurd model size")
    require(variances.shape == (k,), path, offset, "variance count does not match k")
    require(np.all(np.isfinite(variances)) and np.all(variances >= 0), path, offset, "variances must be finite and >= 0")
    require(all(math.isfinite(x) and x > 0 for x in steps), path, offset, "bad model quantization steps")
    check_active(active, n, path, offset)
    head.update(k=k, joints=joints, model_step=steps[0], mean_step_deg=steps[1])
    if not codes:
        return head, None
    values = decode_varints(payload[split + 1:], n * 3 + k * active.size * 3, path, offset + split + 1)
    return head, ModelCodes(values[:n * 3].reshape(n, 3), active, values[n * 3:].reshape(k, active.size, 3), variances)


def truncated_model_section(payload: bytes, k: int) -> bytes:
    """The ``MODL`` payload of the model's first ``k`` geodesics: what :func:`model_section`
    makes of the model truncated before quantization (a joint is active where a kept code is not
    zero), so that a file using ``k`` or fewer decodes exactly as before."""
    from .model import ModelCodes

    head, codes = read_model_section(payload, 0, None)
    geodesics = np.zeros((head["k"], len(head["joints"]), 3), np.int64)
    geodesics[:, codes.active] = codes.geodesics
    geodesics = geodesics[:k]
    active = np.nonzero(np.abs(geodesics).max(axis=(0, 2)) > 0)[0]
    return model_section(ModelCodes(codes.mean, active, geodesics[:, active], codes.variances[:k]), head["joints"],
                         head["model_step"], head["mean_step_deg"])


def read_sections(data: bytes, path=None) -> tuple[dict, dict]:
    """``(sections, meta)`` of validated ``.jmoc`` bytes of any version (``meta["representation"]`` set)."""
    from ..bitstream import container_version, unpack

    sections = unpack(data, path)
    return sections, read_meta(sections, path, container_version(data), len(data))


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
    require(all(type(v) in (int, float) and math.isfinite(v) and v >= 0 for v in model["variances"]), path, offset,
            "variances must be finite and >= 0")


def skeleton_text(skeleton: Skeleton) -> str:
    """The ``SKEL`` text: an ASF file without limits, or a BVH ``HIERARCHY`` block."""
    if skeleton.source_format == "asf":
        text = format_asf(skeleton)
        # limits are not needed to decode or to write AMC; leave them out of the file
        return "\n".join(l for l in text.splitlines() if not l.strip().startswith(("limits", "("))) + "\n"
    return format_hierarchy(skeleton)


def parse_skeleton_text(text: str, source_format: str, cm_per_unit: float, path, offset: int) -> Skeleton:
    """The inverse of :func:`skeleton_text`; errors name the ``SKEL`` section's offset.

    The files of a library share a few skeletons: each text with a unit in centimetres is parsed
    once a process (an ASF skeleton took 8 ms, longer than decoding its 141 frames) and every call
    gets a copy of its own (:meth:`Skeleton.copy`), so that changing one decode's skeleton changes
    no other."""
    # a number: no unit to guess, so no warning a cached parse would not repeat
    number = isinstance(cm_per_unit, (int, float)) and not isinstance(cm_per_unit, bool)
    try:
        if not number:
            return _parse_skeleton(text, source_format, cm_per_unit)
        return _parsed_skeleton(text, source_format, float(cm_per_unit)).copy()
    except Exception as e:  # any reader error is a corrupt section here, reported at its offset
        raise JmocFormatError(path, offset, f"skeleton section is invalid: {e}") from None


def _parse_skeleton(text: str, source_format: str, cm_per_unit) -> Skeleton:
    if source_format == "asf":
        return parse_asf(text, None, cm_per_unit)
    return parse_hierarchy(text, None, cm_per_unit)


@functools.lru_cache(maxsize=64)
def _parsed_skeleton(text: str, source_format: str, cm_per_unit: float) -> Skeleton:
    """The skeleton of a ``SKEL`` text with its unit given (kept: copy it before handing it on)."""
    return _parse_skeleton(text, source_format, cm_per_unit)


def read_skeleton(sections: dict, meta: dict, path) -> Skeleton:
    """The skeleton of the ``SKEL`` section, within :data:`LIMITS`; errors name its offset."""
    raw, offset = sections[b"SKEL"]
    try:
        text = raw.decode()
    except UnicodeDecodeError:
        raise JmocFormatError(path, offset, "skeleton section is not text") from None
    skeleton = parse_skeleton_text(text, meta["format"], meta["cm_per_unit"], path, offset)
    require(skeleton.num_joints <= LIMITS["joints"], path, offset, "absurd joint count")
    require((why := depth_problem(skeleton)) is None, path, offset, str(why))
    return skeleton
