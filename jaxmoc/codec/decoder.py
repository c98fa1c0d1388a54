"""The decoder: ``.jmoc`` bytes -> stored trajectories (:func:`read`) -> IK -> Motion
(:func:`reconstruct`). :func:`read` validates every length against the header and the caps in
:data:`~jaxmoc.codec.header.LIMITS` before allocating."""

from __future__ import annotations

import dataclasses
import math
import os
import time
import typing

import numpy as np

from .. import quaternions as quat
from ..bitstream import container_version, decode_varints
from ..errors import JaxmocError, JmocFormatError
from ..ik.options import IKOptions, IKResult
from ..io.asfamc import project_to_dofs
from ..io.bvh import project_to_channels
from ..kinematics import Kinematics
from ..pga import PoseModel
from ..pyramid import from_codes, synthesize
from ..skeleton import Motion, Skeleton
from .bounded import check_frames, motion_of, read_bounded
from .header import MAX_COORDINATE, MODEL_SECTION, check_active, read_model_section, read_sections, read_skeleton, require
from .layout import Layout
from .model import ModelCodes, dequantize_model

__all__ = ["Stored", "Decoded", "read", "reconstruct", "reconstruct_many", "read_pga_sections", "decode", "decompress", "describe", "describe_file", "validate",
           "geodesic_bucket"]


@dataclasses.dataclass
class Stored:
    """What a ``.jmoc`` file stores, decoded up to (not including) the IK: the editable form.

    Attributes:
        skeleton, model: the skeleton and the dequantized pose model.
        root_positions: ``(T, 3)``; chain_rotations: ``(T, F, 4)`` rotations of ``chain`` joints.
        targets: ``(T, E, 3)`` end-joint global trajectories of ``end_points``.
        translations: ``(T, J, 3)`` local translations when the source animates inner offsets.
    """

    skeleton: Skeleton
    model: PoseModel
    frame_time: float
    root_positions: np.ndarray
    chain: tuple[int, ...]
    chain_rotations: np.ndarray
    end_points: tuple[int, ...]
    targets: np.ndarray
    translations: np.ndarray | None
    meta: dict
    edited: np.ndarray | None = None  # (T, E) bool: targets an edit changed (see jaxmoc.editing)
    original_targets: np.ndarray | None = None  # the targets as read, kept by the first edit

    def window(self, start: int, stop: int) -> "Stored":
        """Frames ``start .. stop-1`` of the stored trajectories (unedited)."""
        cut = slice(start, stop)
        return dataclasses.replace(
            self, root_positions=self.root_positions[cut], chain_rotations=self.chain_rotations[cut],
            targets=self.targets[cut], translations=None if self.translations is None else self.translations[cut],
            edited=None if self.edited is None else self.edited[cut],
            original_targets=None if self.original_targets is None else self.original_targets[cut])

    def fk_translations(self) -> np.ndarray | None:
        """``(T, J, 3)`` local translations for FK (the root's entry is its position), or None."""
        if self.translations is None:
            return None
        translations = np.array(self.translations)
        translations[:, 0] = self.root_positions
        return translations


@dataclasses.dataclass
class Decoded:
    """A decoded file: the motion, and how the decode went."""

    motion: Motion
    ik: IKResult | None  # None for an error-bounded file (no IK)
    end_points: tuple[int, ...]
    targets: np.ndarray | None  # (T, E, 3) decoded end-joint trajectories (None: error-bounded file)
    decode_s: float
    meta: dict


def read(data: bytes, path=None, *, synthesize_tracks: bool = True) -> Stored | None:
    """Parse and validate PGA/IK ``.jmoc`` bytes and rebuild every stored trajectory (no IK yet).

    ``synthesize_tracks`` false: validate every section and code as a decode would, then stop
    before the pyramids are synthesized (returns None): what :func:`describe` does."""
    return read_pga_sections(*read_sections(data, path), path, synthesize_tracks)


def read_pga_sections(sections: dict, meta: dict, path, synthesize_tracks: bool = True) -> Stored | None:
    """:func:`read` of sections already unpacked (:func:`~jaxmoc.codec.header.read_sections`)."""
    meta_offset = sections[b"META"][1]
    if meta["representation"] != "pga":
        raise JmocFormatError(path, meta_offset, "this file is error-bounded: it stores every joint's "
                              "rotation, not end-joint trajectories to solve; decode it with decompress, edit it with "
                              "jaxmoc.editing.edit_bounded (jaxmoc edit)")
    try:
        return _read_pga(sections, meta, path, synthesize_tracks)
    except JmocFormatError:
        raise
    except (KeyError, TypeError, ValueError, IndexError, AttributeError, OverflowError) as e:  # a forged header
        raise JmocFormatError(path, meta_offset, f"header is malformed ({e.__class__.__name__}: {e})") from None


def _read_pga(sections: dict, meta: dict, path, synthesize_tracks: bool = True) -> Stored | None:
    meta_offset = sections[b"META"][1]
    skeleton = read_skeleton(sections, meta, path)
    frames = int(meta["frames"])
    mm, tr = meta["model"], meta["tracks"]
    chain, joints = tuple(int(c) for c in tr["chain"]), tuple(int(j) for j in mm["joints"])
    animated, end_points = tuple(int(a) for a in tr["animated"]), tuple(int(e) for e in tr["end_points"])
    steps = {kind: float(tr["steps"][kind]) for kind in ("position", "root", "rotation")}
    require(all(math.isfinite(x) and x > 0 for x in steps.values())
            and all(math.isfinite(float(mm[k])) and float(mm[k]) > 0 for k in ("model_step", "mean_step_deg")),
            path, meta_offset, "bad quantization steps")
    IKOptions(**meta["ik"]).solver()  # the decoder's solve must be one this version knows
    j_count = skeleton.num_joints
    require(sorted(chain + joints) == list(range(j_count)), path, meta_offset,
            "model and chain joints do not cover the skeleton")
    require(all(0 <= e < skeleton.num_points for e in end_points), path, meta_offset, "end point out of range")
    require(all(0 < a < j_count for a in animated), path, meta_offset, "animated joint out of range")
    active = np.asarray(mm["active"], np.int64)
    n = len(joints)
    check_active(active, n, path, meta_offset)

    shared = bool(mm.get("shared"))
    k = int(mm["k"])
    # a shared model's codes are in its own section: the code section holds the tracks alone
    layout = Layout.of(frames, int(tr["levels"]), int(tr["drop"]), n, k, active.size, len(chain), len(animated),
                       len(end_points), model_in_code=not shared)
    expected = layout.count()
    code_raw, code_offset = sections[b"CODE"]
    require(expected <= len(code_raw), path, code_offset,
            f"code section holds fewer than the {expected} integers the header implies")
    mean_codes, geo_codes, track_codes = layout.unflatten(decode_varints(code_raw, expected, path, code_offset))
    if shared:
        _, codes = read_model_section(*sections[MODEL_SECTION], path)
        mean_codes, geo_codes = codes.mean, codes.geodesics[:k]
    for group, (coarse, details) in zip(layout.track_groups(), track_codes):
        # a forged step can make any number: no coefficient of motion capture is this large
        largest = max([np.abs(np.asarray(coarse, np.float64)).max(initial=0)]  # float64: abs(-2**63) is -2**63
                      + [np.abs(np.asarray(d, np.float64)).max(initial=0) for d in details if d is not None])
        require(float(largest) * steps[group.step] <= MAX_COORDINATE, path, meta_offset,
                "quantization steps make coefficients out of range")
    if not synthesize_tracks:
        return None
    model = dequantize_model(ModelCodes(mean_codes, active, geo_codes, np.asarray(mm["variances"], np.float32)),
                             joints, mm["form"], mm["model_step"], mm["mean_step_deg"])

    tracks = iter(track_codes)
    decoded = {}
    for group in layout.groups:
        out = []
        for _ in range(group.count):
            coarse, details = next(tracks)
            step = steps[group.step]
            # NumPy codes: the pyramid is evaluated in NumPy at float64, so no per-length compile on the CLI path
            out.append(synthesize(from_codes(np.asarray(coarse), tuple(None if d is None else np.asarray(d)
                                                                        for d in details), frames, group.space, step, step)))
        decoded[group.name] = np.stack(out, axis=1)  # (T, count, D)

    translations = None
    if tr["translations"]:
        translations = np.broadcast_to(skeleton.offsets, (frames, j_count, 3)).copy()
        if animated:
            translations[:, list(animated)] = decoded["translations"]
    return Stored(skeleton, model, meta["frame_time"], decoded["root"][:, 0], chain, decoded["chain"], end_points,
                  decoded["ends"], translations, meta)


def geodesic_bucket(k: int) -> int:
    """Solve with k padded to a multiple of 4 (8 past 16), so nearby k share one executable."""
    return k if k <= 4 else (4 * math.ceil(k / 4) if k <= 16 else 8 * math.ceil(k / 8))


def reconstruct(stored: Stored, ik_options: IKOptions | None = None, t0=None) -> tuple[Motion, IKResult]:
    """IK from stored (or edited) trajectories to a :class:`Motion` in the source's layout.

    ``t0`` (``(T, k')``, ``k' <= k``) starts every frame there instead of coarse to fine.
    """
    skeleton = stored.skeleton
    k = stored.model.k
    options = IKOptions(**stored.meta["ik"]) if ik_options is None else ik_options
    translations = stored.fk_translations()
    kin = Kinematics.from_skeleton(skeleton)
    bucket = geodesic_bucket(k)
    if t0 is not None:
        t0 = np.pad(np.asarray(t0, np.float32), ((0, 0), (0, bucket - t0.shape[1])))
    from ..ik.solve import solve_ik  # here: decoding error-bounded files never imports the solver

    result = solve_ik(stored.model.padded(bucket), kin, stored.end_points, stored.root_positions,
                      stored.chain_rotations, stored.targets, height=skeleton.height(), fixed_joints=stored.chain,
                      options=options, t0=t0,
                      translations=translations)
    return _solved_motion(stored, result, translations)


def _solved_motion(stored: Stored, result: IKResult, translations) -> tuple[Motion, IKResult]:
    """The decoded :class:`Motion` of a solved clip, and its IK result with the clip's own ``k``."""
    skeleton = stored.skeleton
    rotations = quat.make_continuous(quat.normalize(np.asarray(result.rotations, np.float64)), axis=0)
    motion = Motion(skeleton, stored.frame_time, stored.root_positions, rotations, translations)
    # what the source format can hold is what the decoder returns (and what metrics measure)
    motion = project_to_dofs(motion) if skeleton.source_format == "asf" else project_to_channels(motion)
    k = stored.model.k
    return motion, IKResult(result.t[:, :k], result.rotations, result.status, result.residual, result.steps)


class _SolvedTogether(typing.NamedTuple):
    """What clips must share for :func:`reconstruct_many` to solve them together."""

    parents: tuple
    end_site_parents: tuple
    end_points: tuple
    chain: tuple
    model_joints: tuple
    form: str
    k_bucket: int
    options: IKOptions
    translations: bool


def reconstruct_many(clips: list[Stored], ik_options: IKOptions | None = None) -> list[tuple[Motion, IKResult]]:
    """:func:`reconstruct` of many clips: those of one skeleton tree, root chain, end points,
    pose-model joints and form, ``k`` bucket and IK options are solved together
    (:func:`jaxmoc.ik.solve_ik_clips`: their key frames in one solve, their frames in shared
    chunks), the others (and clips of 2 frames or fewer) alone. Each clip's decode agrees with
    its :func:`reconstruct` to the solve's float64 rounding."""
    out: list = [None] * len(clips)
    groups: dict = {}
    for i, stored in enumerate(clips):
        options = IKOptions(**stored.meta["ik"]) if ik_options is None else ik_options
        if len(stored.root_positions) <= 2:
            out[i] = reconstruct(stored, options)
            continue
        skeleton = stored.skeleton
        key = _SolvedTogether(tuple(skeleton.parents.tolist()), tuple(skeleton.end_site_parents.tolist()),
                              stored.end_points, stored.chain, stored.model.joints, stored.model.form,
                              geodesic_bucket(stored.model.k), options, stored.translations is not None)
        groups.setdefault(key, []).append(i)
    for key, members in groups.items():
        if len(members) == 1:
            out[members[0]] = reconstruct(clips[members[0]], key.options)
            continue
        from ..ik.solve import solve_ik_clips

        group = [clips[m] for m in members]
        translations = [c.fk_translations() for c in group]
        results = solve_ik_clips([c.model.padded(key.k_bucket) for c in group],
                                 [Kinematics.from_skeleton(c.skeleton) for c in group], key.end_points,
                                 [c.root_positions for c in group], [c.chain_rotations for c in group],
                                 [c.targets for c in group], heights=[c.skeleton.height() for c in group],
                                 fixed_joints=key.chain, options=key.options,
                                 translations=translations if key.translations else None)
        for m, stored, result, moved in zip(members, group, results, translations):
            out[m] = _solved_motion(stored, result, moved)
    return out


def jmoc_bytes(data, path=None) -> tuple[bytes, object]:
    """``(bytes, path)`` of what a decoder was given: ``.jmoc`` bytes, or a path to read them from."""
    if isinstance(data, (str, os.PathLike)):
        from ..io import read_input_bytes

        return read_input_bytes(data), path if path is not None else data
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise JaxmocError(f"expected the bytes of a .jmoc file (or its path), got {type(data).__name__}")
    return bytes(data), path


def decode(data: bytes, path=None, ik_options: IKOptions | None = None, frames: tuple[int, int] | None = None) -> Decoded:
    """Decode ``.jmoc`` bytes (or the file at a path) to a :class:`Decoded` (motion, IK status,
    decoded trajectories; for an error-bounded file, the motion alone: ``ik`` and ``targets`` are None).

    ``frames`` ``(a, b)`` decodes frames ``a .. b-1`` only: an error-bounded file synthesizes only
    the pyramid samples they need; a PGA/IK file rebuilds its trajectories and solves the IK on
    those frames alone (coarse to fine from ``a``, so a frame can differ from the whole clip's
    decode by the IK's tolerance).
    """
    start = time.perf_counter()
    data, path = jmoc_bytes(data, path)
    sections, meta = read_sections(data, path)
    if frames is not None:
        frames = check_frames(frames, int(meta["frames"]))
    if meta["representation"] == "bounded":
        motion = motion_of(read_bounded(sections, meta, path), frames)
        return Decoded(motion, None, (), None, time.perf_counter() - start, meta)
    stored = read_pga_sections(sections, meta, path)
    if frames is not None:
        stored = stored.window(*frames)
    motion, result = reconstruct(stored, ik_options)
    return Decoded(motion, result, stored.end_points, stored.targets, time.perf_counter() - start, stored.meta)


def decompress(data: bytes, path=None, frames: tuple[int, int] | None = None) -> Motion:
    """``.jmoc`` bytes, or a ``.jmoc`` file's path, to a :class:`Motion` (or frames ``a .. b-1`` of
    it, see :func:`decode`)."""
    return decode(data, path, frames=frames).motion


def validate(data: bytes, path=None) -> tuple[dict, dict]:
    """``(sections, meta)`` of ``.jmoc`` bytes after every check a decode makes (container,
    header, skeleton, every code), without the synthesis or the IK: a file that passes decodes."""
    sections, meta = read_sections(data, path)
    if meta["representation"] == "bounded":
        read_bounded(sections, meta, path)
    else:
        read_pga_sections(sections, meta, path, synthesize_tracks=False)
    return sections, meta


def describe(data: bytes, path=None) -> str:
    """A summary of a ``.jmoc`` file from its header (validated as a decoder would; no IK, no synthesis)."""
    sections, meta = validate(data, path)
    version = container_version(data)
    lines = [f"{path or '<bytes>'}: jaxmoc file, format version {version}, {len(data)} bytes",
             f"  frames      {meta['frames']} at {1 / meta['frame_time']:.3f} fps"]
    tr = meta["tracks"]
    if meta["representation"] == "bounded":
        joints = read_skeleton(sections, meta, path).num_joints
        lines += [
            f"  coding      error-bounded: every joint and End Site within {meta['bound_cm']:.4g} cm "
            f"(measured at encoding: {meta['encoder_max_error_cm']:.4g} cm)",
            f"  skeleton    {meta['format']}, {joints} joints, unit {meta['cm_per_unit']:.4g} cm",
            f"  tracks      every joint's rotation, the root position"
            + (f", {len(tr['animated'])} animated translations" if tr["animated"] else "")
            + ("; stored raw, as float32 values (fewer bytes than coded)" if "values" in tr
               else f"; {tr['levels']} pyramid levels"),
        ]
    else:
        mm = meta["model"]
        lines += [
            "  coding      PGA pose model and end-joint trajectories, decoded by IK",
            f"  skeleton    {meta['format']}, {len(mm['joints']) + len(tr['chain'])} joints, unit {meta['cm_per_unit']:.4g} cm",
            f"  pose model  k = {mm['k']} ({mm['form']} form), {len(mm['active'])} of {len(mm['joints'])} joints move"
            + (f" in the shared model (its section holds {mm['stored_k']} geodesics)" if mm.get("shared") else ""),
            f"  tracks      {len(tr['end_points'])} end joints, root chain of {len(tr['chain'])}, "
            f"{tr['levels']} pyramid levels, {tr['drop']} dropped",
        ]
    lines.append("  sections    " + ", ".join(f"{t.decode()} {len(p)} B raw" for t, (p, _) in sections.items()))
    return "\n".join(lines)


def describe_file(path) -> str:
    from ..io import read_input_bytes

    return describe(read_input_bytes(path), path)
