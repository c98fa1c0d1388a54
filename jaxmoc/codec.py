"""The codec: Motion -> ``.jmoc`` bytes -> Motion, as a pipeline of named stages.

Encode (DESIGN.md §1):

1. **split**: the *root chain* (the root, or a placeholder root down to the joint carrying the
   body's position) keeps its rotations as tracks; every other joint goes to the pose model;
   animated translations of inner joints (rare) become tracks, constant ones become offsets.
2. **model**: PGA with ``k`` geodesics of the model joints; mean and geodesics quantized.
3. **tracks**: root position, root-chain rotations, end-joint global positions (and animated
   translations) through multiscale pyramids: ``drop_levels`` finest levels dropped, the rest
   quantized with one step per track kind (closed loop, so errors do not add up across levels).
4. **entropy**: the integer codes as zigzag varints, and the skeleton as text, each section
   compressed losslessly (see :mod:`jaxmoc.bitstream`).

Decode: codes -> pyramids -> tracks -> IK in PGA coordinates (:mod:`jaxmoc.ik`) -> Motion.

Steps are given in centimetres and degrees and stored in file units and radians.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from . import quaternions as quat
from .asfamc import format_asf, parse_asf, project_to_dofs
from .bitstream import decode_varints, encode_varints, pack, unpack
from .bvh import format_bvh, parse_bvh, project_to_channels
from .errors import InvalidMotionError, JmocFormatError
from .ik import IKOptions, IKResult, solve_ik
from .kinematics import Kinematics
from .pga import PoseModel
from .pyramid import analyze, from_codes, level_sizes, max_levels, synthesize
from .skeleton import Motion, Skeleton

__all__ = ["CodecSettings", "Encoded", "Stored", "encode", "compress", "decompress", "decode", "read", "reconstruct",
           "describe", "describe_file", "end_points_for", "settings_of"]

_LIMITS = {"frames": 10_000_000, "joints": 2_000, "end_points": 500, "geodesics": 6_000, "levels": 30}


@dataclasses.dataclass(frozen=True)
class CodecSettings:
    """Everything the encoder chooses.

    Attributes:
        geodesics: ``k``, principal geodesics of the pose model.
        end_joints: ``"merged"`` (leaves, fingers and eyes merged: DESIGN.md §3), ``"leaves"``
            (every leaf), ``"dense"`` (leaves plus the middle joint of each limb: knees, elbows;
            for low distortion targets), or a tuple of point names (joints, or ``"<joint>_end"``).
        levels: pyramid levels (default: as many as leave at least 4 coarsest samples).
        drop_levels: finest pyramid levels whose details are dropped (the paper's method).
        position_step_cm: quantization step of end-joint positions.
        root_step_cm: quantization step of root (and other animated) positions.
        rotation_step_deg: quantization step of root rotations (rotation-vector components).
        model_step: quantization step of geodesic components (they are unit vectors' entries).
        mean_step_deg: quantization step of the mean pose (rotation-vector components).
        form: ``"sum"`` or ``"product"`` map from coordinates to poses.
        ik: decoder IK settings (stored in the file, so every decoder solves the same way).
    """

    geodesics: int = 12
    end_joints: str | tuple[str, ...] = "merged"
    levels: int | None = None
    drop_levels: int = 0
    position_step_cm: float = 0.5
    root_step_cm: float = 0.5
    rotation_step_deg: float = 0.5
    model_step: float = 1.0 / 256.0
    mean_step_deg: float = 0.05
    form: str = "sum"
    ik: IKOptions = IKOptions()


def end_points_for(skeleton: Skeleton, end_joints) -> tuple[int, ...]:
    """Point indices for a :attr:`CodecSettings.end_joints` value."""
    if end_joints == "merged":
        return skeleton.default_end_points()
    if end_joints in ("leaves", "dense"):
        kids = skeleton.children()
        leaves = [i for i in range(skeleton.num_points) if not kids[i]]
        if end_joints == "leaves":
            return tuple(leaves)
        # dense: the leaves and, on each limb, the joint halfway from the root (knees, elbows)
        parents = skeleton.point_parents
        extra = set()
        for leaf in leaves:
            chain = [leaf]
            while parents[chain[-1]] >= 0:
                chain.append(int(parents[chain[-1]]))
            extra.add(chain[len(chain) // 2])
        return tuple(sorted(set(leaves) | extra - {0}))
    if isinstance(end_joints, str):
        end_joints = tuple(n.strip() for n in end_joints.split(","))
    names = skeleton.point_names
    missing = [n for n in end_joints if n not in names]
    if missing:
        raise InvalidMotionError(f"no joint or End Site named {missing[0]!r}; points are: {', '.join(names)}")
    return tuple(sorted(names.index(n) for n in end_joints))


# ------------------------------------------------------------------------------------- encode


@dataclasses.dataclass
class _Split:
    chain: tuple[int, ...]
    model_joints: tuple[int, ...]
    animated: tuple[int, ...]  # inner joints with animated translations (tracks)
    skeleton: Skeleton  # offsets replaced by constant channel translations


def _split(motion: Motion) -> _Split:
    s = motion.skeleton
    h = s.height()
    anim = None
    offsets = s.offsets.copy()
    if motion.joint_translations is not None:
        tr = motion.joint_translations
        anim = np.ptp(tr, axis=0).max(axis=-1) > 1e-6 * h
        anim[0] = False
        has_pos = s.has_position_channels()
        constant = has_pos & ~anim
        constant[0] = False
        offsets[constant] = tr[0, constant]
    chain = s.root_chain(anim)
    animated = tuple(int(j) for j in np.nonzero(anim)[0]) if anim is not None else ()
    model_joints = tuple(j for j in range(s.num_joints) if j not in chain)
    return _Split(chain, model_joints, animated, s.replace(offsets=offsets))


def _skeleton_text(skeleton: Skeleton) -> str:
    if skeleton.source_format == "asf":
        text = format_asf(skeleton)
        # limits are not needed to decode or to write AMC; leave them out of the file
        return "\n".join(l for l in text.splitlines() if not l.strip().startswith(("limits", "("))) + "\n"
    stub = Motion(skeleton, 1.0, skeleton.offsets[:1], np.tile([1.0, 0, 0, 0], (1, skeleton.num_joints, 1)))
    text = format_bvh(stub)
    return text[: text.index("MOTION")]


def _parse_bvh_hierarchy(text: str, cm_per_unit: float, path) -> Skeleton:
    channels = sum(int(l.split()[1]) for l in text.splitlines() if l.strip().startswith("CHANNELS"))
    try:
        m = parse_bvh(text + "MOTION\nFrames: 1\nFrame Time: 1\n" + " ".join(["0"] * channels) + "\n", None, cm_per_unit)
    except Exception as e:
        raise JmocFormatError(path, None, f"skeleton section is invalid: {e}") from None
    return m.skeleton


def _quantize_model(model: PoseModel, settings: CodecSettings):
    """Integer codes of the model and the dequantized model the decoder will see."""
    mean_step = math.radians(settings.mean_step_deg)
    mean_codes = np.round(np.asarray(quat.log(np.asarray(model.mean, np.float64))) / mean_step).astype(np.int64)
    geo = np.asarray(model.geodesics, np.float64)
    active = np.nonzero(np.abs(geo).max(axis=(0, 2)) > settings.model_step / 2)[0] if geo.size else np.zeros(0, int)
    geo_codes = np.round(geo[:, active] / settings.model_step).astype(np.int64)
    variances = np.asarray(model.variances, np.float32)
    return mean_codes, active, geo_codes, variances


def _model_from_codes(mean_codes, active, geo_codes, variances, n, k, joints, form, settings) -> PoseModel:
    mean = quat.exp(mean_codes.astype(np.float64) * math.radians(settings["mean_step_deg"]))
    geo = np.zeros((k, n, 3))
    geo[:, active] = geo_codes.astype(np.float64) * settings["model_step"]
    return PoseModel(jnp.asarray(mean, jnp.float32), jnp.asarray(geo, jnp.float32), jnp.asarray(variances, jnp.float32),
                     jnp.asarray(np.sum(variances), jnp.float32), tuple(joints), form)


def _default_levels(frames: int) -> int:
    return max(0, max_levels(frames) - 2)


def _track_groups(motion: Motion, split: _Split, end_points, positions) -> list[dict]:
    """The tracks to code: name, space, step kind and ``(tracks, T, D)`` samples."""
    groups = [{"name": "root", "space": "euclidean", "step": "root", "data": motion.root_positions[None]}]
    groups.append({"name": "chain", "space": "quaternion", "step": "rotation",
                   "data": np.swapaxes(motion.rotations[:, list(split.chain)], 0, 1)})
    if split.animated:
        groups.append({"name": "translations", "space": "euclidean", "step": "root",
                       "data": np.swapaxes(motion.joint_translations[:, list(split.animated)], 0, 1)})
    groups.append({"name": "ends", "space": "euclidean", "step": "position",
                   "data": np.swapaxes(positions[:, list(end_points)], 0, 1)})
    return groups


def _steps(settings: CodecSettings, cm_per_unit: float) -> dict:
    return {"position": settings.position_step_cm / cm_per_unit, "root": settings.root_step_cm / cm_per_unit,
            "rotation": math.radians(settings.rotation_step_deg)}


@dataclasses.dataclass
class Encoded:
    """The result of :func:`encode`: the bytes, and what the encoder knows about them."""

    data: bytes
    settings: CodecSettings
    model: PoseModel
    end_points: tuple[int, ...]
    encode_s: float
    section_bytes: dict


def encode(motion: Motion, settings: CodecSettings = CodecSettings(), *, positions=None, full_model=None) -> Encoded:
    """Compress a motion with explicit settings (see :func:`compress` for the usual entry point).

    ``positions`` (global positions ``(T, M, 3)``) and ``full_model`` (a PGA fit with at least
    ``k`` geodesics and the same joints) may be passed to save recomputing them across calls.
    """
    start = time.perf_counter()
    s = motion.skeleton
    t_frames = motion.num_frames
    split = _split(motion)
    end_points = end_points_for(s, settings.end_joints)
    if positions is None:
        from .kinematics import motion_global_positions

        positions = np.asarray(motion_global_positions(motion), np.float64)
    if full_model is None or full_model.k < settings.geodesics:
        full_model = PoseModel.fit(motion, k=settings.geodesics, form=settings.form, joints=split.model_joints)
    model = full_model.truncate(settings.geodesics).with_form(settings.form)
    mean_codes, active, geo_codes, variances = _quantize_model(model, settings)

    levels = _default_levels(t_frames) if settings.levels is None else settings.levels
    levels = min(levels, max_levels(t_frames))
    drop = min(settings.drop_levels, levels)
    steps = _steps(settings, s.cm_per_unit)
    groups = _track_groups(motion, split, end_points, positions)
    track_codes = []
    for g in groups:
        step = steps[g["step"]]
        for track in g["data"]:
            _, (coarse, details) = analyze(np.asarray(track, np.float64), levels, g["space"], drop=drop,
                                            coarse_step=step, detail_step=step)
            track_codes.append((coarse, details))

    # Code order: model, then per level (coarsest samples first) every track, component-major.
    streams = [mean_codes.reshape(-1), geo_codes.reshape(-1)]
    streams += [c.T.reshape(-1) for c, _ in track_codes]
    for level in range(levels - drop):
        streams += [d[level].T.reshape(-1) for _, d in track_codes]
    codes = encode_varints(np.concatenate([np.asarray(x, np.int64).reshape(-1) for x in streams]))

    meta = {
        "frames": t_frames,
        "frame_time": motion.frame_time,
        "cm_per_unit": s.cm_per_unit,
        "format": s.source_format,
        "model": {"k": model.k, "form": settings.form, "joints": list(split.model_joints), "active": active.tolist(),
                  "model_step": settings.model_step, "mean_step_deg": settings.mean_step_deg,
                  "variances": np.asarray(variances, np.float32).tolist()},
        "tracks": {"levels": levels, "drop": drop, "steps": steps, "chain": list(split.chain),
                   "animated": list(split.animated), "end_points": list(end_points),
                   "translations": motion.joint_translations is not None},
        "ik": dataclasses.asdict(settings.ik),
    }
    skeleton_text = _skeleton_text(split.skeleton)
    sections = [(b"META", json.dumps(meta, separators=(",", ":")).encode()), (b"SKEL", skeleton_text.encode()),
                (b"CODE", codes)]
    data = pack(sections)
    sizes = {"total": len(data)}
    return Encoded(data, settings, model, end_points, time.perf_counter() - start, sizes)


# ------------------------------------------------------------------------------------- decode


@dataclasses.dataclass
class Decoded:
    """A decoded file: the motion, and how the decode went."""

    motion: Motion
    ik: IKResult
    end_points: tuple[int, ...]
    targets: np.ndarray  # (T, E, 3) decoded end-joint trajectories
    decode_s: float
    meta: dict


def _require(cond, path, offset, message):
    if not cond:
        raise JmocFormatError(path, offset, message)


def _read_meta(sections, path) -> dict:
    for tag in (b"META", b"SKEL", b"CODE"):
        _require(tag in sections, path, None, f"section {tag.decode()} is missing")
    raw, offset = sections[b"META"]
    try:
        meta = json.loads(raw.decode())
        frames = int(meta["frames"])
        ft = float(meta["frame_time"])
        cm = float(meta["cm_per_unit"])
        model = meta["model"]
        tracks = meta["tracks"]
        k = int(model["k"])
        levels, drop = int(tracks["levels"]), int(tracks["drop"])
    except (ValueError, KeyError, TypeError, UnicodeDecodeError) as e:
        raise JmocFormatError(path, offset, f"header is malformed ({e.__class__.__name__}: {e})") from None
    _require(1 <= frames <= _LIMITS["frames"], path, offset, f"absurd frame count {frames}")
    _require(math.isfinite(ft) and ft > 0 and math.isfinite(cm) and cm > 0, path, offset, "bad frame time or unit")
    _require(1 <= k <= _LIMITS["geodesics"], path, offset, f"absurd geodesic count {k}")
    _require(0 <= drop <= levels <= min(_LIMITS["levels"], max_levels(frames)), path, offset, "bad pyramid levels")
    _require(len(tracks["end_points"]) <= _LIMITS["end_points"], path, offset, "too many end points")
    _require(meta.get("format") in ("bvh", "asf"), path, offset, "unknown skeleton format")
    _require(model.get("form") in ("sum", "product"), path, offset, "unknown pose-model form")
    _require(len(model["variances"]) == k, path, offset, "variance count does not match k")
    return meta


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

    def fk_translations(self) -> np.ndarray | None:
        """``(T, J, 3)`` local translations for FK (the root's entry is its position), or None."""
        if self.translations is None:
            return None
        translations = np.array(self.translations)
        translations[:, 0] = self.root_positions
        return translations


def read(data: bytes, path=None) -> Stored:
    """Parse and validate ``.jmoc`` bytes and rebuild every stored trajectory (no IK yet)."""
    sections = unpack(data, path)
    meta = _read_meta(sections, path)
    skel_raw, skel_offset = sections[b"SKEL"]
    try:
        skel_text = skel_raw.decode()
    except UnicodeDecodeError:
        raise JmocFormatError(path, skel_offset, "skeleton section is not text") from None
    fmt = meta["format"]
    if fmt == "asf":
        try:
            skeleton = parse_asf(skel_text, None, meta["cm_per_unit"])
        except Exception as e:
            raise JmocFormatError(path, skel_offset, f"skeleton section is invalid: {e}") from None
    else:
        skeleton = _parse_bvh_hierarchy(skel_text, meta["cm_per_unit"], path)
    _require(skeleton.num_joints <= _LIMITS["joints"], path, skel_offset, "absurd joint count")
    frames = int(meta["frames"])
    mm, tr = meta["model"], meta["tracks"]
    k = int(mm["k"])
    chain, joints, animated = tuple(tr["chain"]), tuple(mm["joints"]), tuple(tr["animated"])
    end_points = tuple(tr["end_points"])
    j_count = skeleton.num_joints
    meta_offset = sections[b"META"][1]
    _require(sorted(chain + joints) == list(range(j_count)), path, meta_offset, "model and chain joints do not cover the skeleton")
    _require(all(0 <= e < skeleton.num_points for e in end_points), path, meta_offset, "end point out of range")
    _require(all(0 < a < j_count for a in animated), path, meta_offset, "animated joint out of range")
    active = np.asarray(mm["active"], np.int64)
    n = len(joints)
    _require(active.size <= n and (active.size == 0 or (active.min() >= 0 and active.max() < n)), path, meta_offset,
             "active joints out of range")

    levels, drop = int(tr["levels"]), int(tr["drop"])
    sizes = level_sizes(frames, levels)
    group_specs = [("root", "euclidean", "root", 1, 3), ("chain", "quaternion", "rotation", len(chain), 3)]
    if animated:
        group_specs.append(("translations", "euclidean", "root", len(animated), 3))
    group_specs.append(("ends", "euclidean", "position", len(end_points), 3))
    tracks_total = sum(g[3] for g in group_specs)
    coarse_count = sizes[-1] * 3 * tracks_total
    detail_counts = [(sizes[levels - 1 - i] - sizes[levels - i]) for i in range(levels)]
    expected = n * 3 + k * active.size * 3 + coarse_count + sum(detail_counts[: levels - drop]) * 3 * tracks_total
    code_raw, code_offset = sections[b"CODE"]
    _require(expected <= len(code_raw), path, code_offset, f"code section holds fewer than the {expected} integers the header implies")
    codes = decode_varints(code_raw, expected, path, code_offset)

    pos = 0

    def take(count, shape):
        nonlocal pos
        out = codes[pos : pos + count].reshape(shape)
        pos += count
        return out

    mean_codes = take(n * 3, (n, 3))
    geo_codes = take(k * active.size * 3, (k, active.size, 3))
    track_coarse = []
    for _, _, _, count, dim in group_specs:
        for _ in range(count):
            track_coarse.append(take(sizes[-1] * dim, (dim, sizes[-1])).T)
    track_details = [[] for _ in track_coarse]
    for level in range(levels - drop):
        odd = detail_counts[level]
        for i in range(len(track_coarse)):
            track_details[i].append(take(odd * 3, (3, odd)).T)
    for i in range(len(track_coarse)):
        track_details[i] += [None] * drop

    model = _model_from_codes(mean_codes, active, geo_codes, np.asarray(mm["variances"], np.float32), n, k, joints,
                              mm["form"], mm)
    steps = tr["steps"]
    decoded_groups = {}
    i = 0
    for name, space, step_kind, count, _ in group_specs:
        out = []
        for _ in range(count):
            pyr = from_codes(track_coarse[i], tuple(track_details[i]), frames, space, steps[step_kind], steps[step_kind])
            # NumPy evaluation of the same pyramid code: no per-length compile on the CLI path.
            pyr = type(pyr)(np.asarray(pyr.coarse, np.float64), tuple(np.asarray(d, np.float64) for d in pyr.details),
                            pyr.length, pyr.space)
            out.append(synthesize(pyr))
            i += 1
        decoded_groups[name] = np.stack(out, axis=1)  # (T, count, D)

    root_positions = decoded_groups["root"][:, 0]
    chain_rotations = decoded_groups["chain"]
    targets = decoded_groups["ends"]
    translations = None
    if tr["translations"]:
        translations = np.broadcast_to(skeleton.offsets, (frames, j_count, 3)).copy()
        if animated:
            translations[:, list(animated)] = decoded_groups["translations"]
    return Stored(skeleton, model, meta["frame_time"], root_positions, chain, chain_rotations, end_points, targets,
                  translations, meta)


def reconstruct(stored: Stored, ik_options: IKOptions | None = None, t0=None) -> tuple[Motion, IKResult]:
    """IK from stored (or edited) trajectories to a :class:`Motion` in the source's layout.

    ``t0`` (``(T, k')``, ``k' <= k``) starts every frame there instead of coarse to fine.
    """
    skeleton = stored.skeleton
    k = stored.model.k
    options = IKOptions(**stored.meta["ik"]) if ik_options is None else ik_options
    translations = stored.fk_translations()
    kin = Kinematics.from_skeleton(skeleton)
    bucket = _geodesic_bucket(k)
    if t0 is not None:
        t0 = jnp.pad(jnp.asarray(t0, jnp.float32), ((0, 0), (0, bucket - t0.shape[1])))
    result = solve_ik(stored.model.padded(bucket), kin, stored.end_points, stored.root_positions,
                      stored.chain_rotations, stored.targets, height=skeleton.height(), fixed_joints=stored.chain,
                      options=options, t0=t0,
                      translations=None if translations is None else jnp.asarray(translations, jnp.float32))
    rotations = quat.make_continuous(quat.normalize(np.asarray(result.rotations, np.float64)), axis=0)
    motion = Motion(skeleton, stored.frame_time, stored.root_positions, rotations, translations)
    # what the source format can hold is what the decoder returns (and what metrics measure)
    motion = project_to_dofs(motion) if skeleton.source_format == "asf" else project_to_channels(motion)
    return motion, IKResult(result.t[:, :k], result.rotations, result.status, result.residual, result.steps)


def decode(data: bytes, path=None, ik_options: IKOptions | None = None) -> Decoded:
    """Decode ``.jmoc`` bytes to a :class:`Decoded` (motion, IK status, decoded trajectories)."""
    start = time.perf_counter()
    stored = read(data, path)
    motion, result = reconstruct(stored, ik_options)
    return Decoded(motion, result, stored.end_points, stored.targets, time.perf_counter() - start, stored.meta)


def _geodesic_bucket(k: int) -> int:
    """Solve with k padded to a multiple of 4 (8 past 16), so nearby k share one executable."""
    return k if k <= 4 else (4 * math.ceil(k / 4) if k <= 16 else 8 * math.ceil(k / 8))


def decompress(data: bytes, path=None) -> Motion:
    """``.jmoc`` bytes to a :class:`Motion`."""
    return decode(data, path).motion


def compress(motion: Motion, settings: CodecSettings | None = None, *, target_distortion: float | None = None,
             max_error_cm: float | None = None, **overrides) -> bytes:
    """Compress a motion to ``.jmoc`` bytes.

    With ``target_distortion`` (and/or ``max_error_cm`` on end joints), rate control picks the
    smallest file meeting it on this clip, measured on the actual decode (:mod:`jaxmoc.rate`);
    explicit ``overrides`` (``CodecSettings`` fields) are kept fixed. Otherwise the settings (default
    :class:`CodecSettings`, with ``overrides`` applied) are used as they are.
    """
    base = settings or CodecSettings()
    if overrides:
        base = dataclasses.replace(base, **overrides)
    if target_distortion is None and max_error_cm is None:
        return encode(motion, base).data
    from .rate import choose_settings

    return choose_settings(motion, target_distortion, max_error_cm, base, fixed=set(overrides)).encoded.data


def settings_of(meta: dict) -> CodecSettings:
    """The :class:`CodecSettings` a file was written with (from its header)."""
    steps, cm = meta["tracks"]["steps"], meta["cm_per_unit"]
    return CodecSettings(
        geodesics=meta["model"]["k"], levels=meta["tracks"]["levels"], drop_levels=meta["tracks"]["drop"],
        position_step_cm=steps["position"] * cm, root_step_cm=steps["root"] * cm,
        rotation_step_deg=math.degrees(steps["rotation"]), model_step=meta["model"]["model_step"],
        mean_step_deg=meta["model"]["mean_step_deg"], form=meta["model"]["form"], ik=IKOptions(**meta["ik"]))


def describe(data: bytes, path=None) -> str:
    """A summary of a ``.jmoc`` file from its header (no decode)."""
    sections = unpack(data, path)
    meta = _read_meta(sections, path)
    mm, tr = meta["model"], meta["tracks"]
    lines = [
        f"{path or '<bytes>'}: jaxmoc file, format version 1, {len(data)} bytes",
        f"  frames      {meta['frames']} at {1 / meta['frame_time']:.3f} fps",
        f"  skeleton    {meta['format']}, {len(mm['joints']) + len(tr['chain'])} joints, unit {meta['cm_per_unit']:.4g} cm",
        f"  pose model  k = {mm['k']} ({mm['form']} form), {len(mm['active'])} of {len(mm['joints'])} joints move",
        f"  tracks      {len(tr['end_points'])} end joints, root chain of {len(tr['chain'])}, "
        f"{tr['levels']} pyramid levels, {tr['drop']} dropped",
        "  sections    " + ", ".join(f"{t.decode()} {len(p)} B raw" for t, (p, _) in sections.items()),
    ]
    return "\n".join(lines)


def describe_file(path) -> str:
    return describe(Path(path).read_bytes(), path)
