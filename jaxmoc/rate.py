"""Rate control: the smallest file whose *decoded* motion meets a distortion (or error) target.

Two searches, one per representation: :func:`choose_settings` for PGA/IK files (below) and
:func:`choose_bound` for error-bounded files; :func:`jaxmoc.api.encode_motion` runs those that
can meet the targets and keeps the smaller file.

PGA/IK:

Search, measured on real decodes (DESIGN.md §4 distortion, end-joint max error in cm):

1. candidate ``k`` from the PGA projection alone (no IK): the smallest ``k`` whose projected poses
   reach 1.3 times the distortion target (IK from stored end joints does better than projection);
   then, for each end-joint preset (``"merged"``; ``"leaves"`` too where hands carry fingers), the
   smallest of those ``k`` whose decode with fine trajectory steps meets 85 % of the target;
2. for that ``k`` and the next one, and a few dropped-level counts, a bisection on one scale of all
   trajectory steps (centimetres and degrees together) for the coarsest that still meets the target;
3. the smallest encoding found wins.

Fields named in ``fixed`` keep the base settings' values. Each trial is one encode and one decode
(about 0.25 s for a thousand frames after compile; ``k`` is padded to buckets of 4, so the solve
compiles once per bucket, and every step budget shares that executable).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np

from . import metrics
from .codec import BoundedEncoded, BoundedSettings, CodecSettings, Encoded, decode, encode, encode_bounded
from .errors import JaxmocError
from .kinematics import motion_global_positions, reference_positions
from .pga import PoseModel
from .skeleton import Motion

__all__ = ["RateResult", "choose_settings", "BoundedResult", "choose_bound", "OnTrial", "PLANNED_TRIALS"]

#: ``on_trial(trial, planned)``: after each trial of a search, the trial's record (``index`` from
#: 1, ``representation``, ``bytes``, ``distortion``, ``ok``, ...) and the number of trials the
#: search now expects in all (an estimate that the search revises; for progress bars).
OnTrial = Callable[[dict, int], None]
#: Trials a search is expected to take before it has started (PGA/IK: k probes and bisections;
#: error-bounded: the distortion search's encodes).
PLANNED_TRIALS = {"pga": 17, "bounded": 5}

K_CANDIDATES = (4, 6, 8, 10, 12, 14, 16, 20, 24, 28, 32, 40, 48)
DROP_CANDIDATES = (1, 3)
FINE = dict(position_step_cm=0.2, root_step_cm=0.2, rotation_step_deg=0.2)


@dataclasses.dataclass
class RateResult:
    encoded: Encoded
    distortion: float
    end_joint_max_error_cm: float
    trials: list[dict]


def choose_settings(motion: Motion, target_distortion: float | None, max_end_joint_error_cm: float | None = None,
                    base: CodecSettings = CodecSettings(), fixed: set[str] = frozenset(), bisection_steps: int = 4,
                    *, max_error_cm: float | None = None, on_trial: OnTrial | None = None) -> RateResult:
    """Search PGA/IK settings for the smallest file meeting the targets on this clip (see module doc).

    Targets: the distortion, the largest end-joint error, and the largest error over every joint
    and End Site (``max_error_cm``), each measured on the real decode. ``on_trial(trial, planned)``
    is called after each trial (see :data:`OnTrial`).
    """
    if target_distortion is None and max_end_joint_error_cm is None and max_error_cm is None:
        raise ValueError("give target_distortion, max_end_joint_error_cm and/or max_error_cm")
    positions = np.asarray(motion_global_positions(motion), np.float64)
    trials: list[dict] = []
    fits: dict = {}
    cm = motion.skeleton.cm_per_unit

    def trial(settings: CodecSettings):
        enc = encode(motion, settings, positions=positions, full_model=fits.get(("model", settings.form)))
        if ("model", settings.form) not in fits:
            split_joints = enc.model.joints
            fits[("model", settings.form)] = PoseModel.fit(motion, k=None, form=settings.form, joints=split_joints)
        dec = decode(enc.data)
        b = np.asarray(motion_global_positions(dec.motion))
        d = metrics.distortion(positions, b)
        end_max = metrics.position_errors(positions, b, cm, list(dec.end_points))["max_cm"]
        all_max = metrics.position_errors(positions, b, cm)["max_cm"]
        ok = meets(d, end_max, all_max)
        trials.append({"index": len(trials) + 1, "representation": "pga", "settings": settings, "bytes": len(enc.data),
                       "distortion": d, "end_max_cm": end_max, "max_cm": all_max, "ok": ok})
        if on_trial is not None:
            on_trial(trials[-1], len(trials) + planned_after())
        nonlocal best
        if ok and (best is None or len(enc.data) < best[0]):
            best = (len(enc.data), enc, d, end_max)
        return enc, d, (end_max, all_max), ok

    best: tuple | None = None  # (bytes, encoded, distortion, end max cm) of the smallest file that met the targets

    def meets(d, end_max, all_max, slack=1.0):
        return ((target_distortion is None or d <= slack * target_distortion)
                and (max_end_joint_error_cm is None or end_max <= slack * max_end_joint_error_cm)
                and (max_error_cm is None or all_max <= slack * max_error_cm))

    remaining_bisections = None  # trials still planned, once the k probes are done

    def planned_after() -> int:
        if remaining_bisections is None:
            return max(PLANNED_TRIALS["pga"] - len(trials), 0)
        return remaining_bisections

    skel = motion.skeleton
    n_leaves = len(skel.leaves())
    presets = [base.end_joints] if "end_joints" in fixed else (
        ["merged", "leaves"] if n_leaves >= 2 * len(skel.default_end_points()) else ["merged"])
    fallback = [] if "end_joints" in fixed else [p for p in ("leaves", "dense") if p not in presets]
    n_dof = 3 * (motion.skeleton.num_joints - 1)
    k_list = [base.geodesics] if "geodesics" in fixed else _k_candidates(motion, positions, n_dof, target_distortion)
    while presets:
        preset = presets.pop(0)
        # k beyond the number of end-joint coordinates leaves the IK underdetermined: no gain
        constraints = 3 * len(skel.end_points(preset)) + 3
        preset_ks = [k for k in k_list if k <= constraints] or k_list[:1]
        feasible_k = []
        for k in preset_ks:
            settings = dataclasses.replace(base, geodesics=k, end_joints=preset,
                                           **{f: v for f, v in FINE.items() if f not in fixed})
            enc, d, (end_max, all_max), ok = trial(settings)
            if meets(d, end_max, all_max, 0.85) or (k == preset_ks[-1] and ok):
                feasible_k.append(k)
                nxt = preset_ks.index(k) + 1
                if nxt < len(preset_ks):
                    feasible_k.append(preset_ks[nxt])
                break
        if not feasible_k and fallback:
            presets.append(fallback.pop(0))  # too few end joints for this target: add more
        drops = [base.drop_levels] if "drop_levels" in fixed else DROP_CANDIDATES
        remaining_bisections = len(feasible_k) * len(drops) * bisection_steps
        for k in feasible_k:
            for drop in drops:
                low, high = 0.0, math.log(40.0)  # log of the step scale: 1x to 40x the base steps
                for _ in range(bisection_steps):
                    mid = 0.5 * (low + high)
                    scale = math.exp(mid)
                    steps = {f: getattr(CodecSettings(), f) * scale for f in FINE if f not in fixed}
                    settings = dataclasses.replace(base, geodesics=k, end_joints=preset, drop_levels=drop, **steps)
                    remaining_bisections -= 1
                    ok = trial(settings)[3]
                    low, high = (mid, high) if ok else (low, mid)
    if best is None:
        raise JaxmocError(
            f"no PGA/IK settings tried reach distortion {target_distortion} / end-joint error {max_end_joint_error_cm} cm"
            f" / error {max_error_cm} cm on this clip "
            f"(best distortion seen {min(t['distortion'] for t in trials):.2f}); loosen the target or raise --geodesics")
    return RateResult(best[1], best[2], best[3], trials)


def _k_candidates(motion: Motion, positions: np.ndarray, n_dof: int, target: float | None) -> list[int]:
    """``K_CANDIDATES`` from the first whose PGA projection (true root, no IK) is within 1.3 x target."""
    ks = [k for k in K_CANDIDATES if k <= n_dof] or [n_dof]
    if target is None:
        return ks
    import jax.numpy as jnp

    from .kinematics import Kinematics, global_positions

    full = PoseModel.fit(motion)
    kin = Kinematics.from_skeleton(motion.skeleton)
    rotations = jnp.asarray(motion.rotations, jnp.float32)
    for i, k in enumerate(ks):
        model = full.truncate(k)
        projected = rotations.at[:, 1:].set(model.project(rotations[:, 1:]))
        d = metrics.distortion(positions, np.asarray(global_positions(kin, jnp.asarray(motion.root_positions, jnp.float32),
                                                                    projected)))
        if d <= 1.3 * target:
            return ks[i:]
    return ks[-1:]


@dataclasses.dataclass
class BoundedResult:
    """An error-bounded file meeting the targets, and the trials that found it."""

    encoded: BoundedEncoded
    distortion: float
    trials: list[dict]


def choose_bound(motion: Motion, target_distortion: float | None = None, max_error_cm: float | None = None,
                 max_end_joint_error_cm: float | None = None, base: BoundedSettings | None = None,
                 search_steps: int = 5, on_trial: OnTrial | None = None) -> BoundedResult:
    """The error-bounded file with the loosest bound ``E`` that meets the targets.

    Every point within ``max_error_cm`` holds by construction; an end-joint bound is a bound on
    some points, so the tighter of the two is used. A distortion target is met by lowering ``E``
    (the distortion of these files grows about linearly with ``E``): from a first guess, each trial
    rescales ``E`` by ``0.97 · target / d``, and the loosest passing trial wins.
    """
    if target_distortion is None and max_error_cm is None and max_end_joint_error_cm is None:
        raise ValueError("give target_distortion, max_error_cm and/or max_end_joint_error_cm")
    reference = reference_positions(motion)
    bounds = [b for b in (max_error_cm, max_end_joint_error_cm) if b is not None]
    base = base or BoundedSettings(min(bounds) if bounds else 1.0)
    bound = min(bounds) if bounds else None
    trials: list[dict] = []
    best = None
    e = bound if bound is not None else 2.0 * target_distortion  # cm: a guess that the loop corrects
    for _ in range(search_steps if target_distortion is not None else 1):
        if bound is not None:
            e = min(e, bound)
        enc = encode_bounded(motion, dataclasses.replace(base, max_error_cm=e), reference=reference)
        d = metrics.distortion(reference, reference_positions(decode(enc.data).motion))
        ok = target_distortion is None or d <= target_distortion
        trials.append({"index": len(trials) + 1, "representation": "bounded", "max_error_cm": e,
                       "bytes": len(enc.data), "distortion": d, "ok": ok})
        if on_trial is not None:
            on_trial(trials[-1], search_steps if target_distortion is not None else 1)
        if ok and (best is None or len(enc.data) < len(best[0].data)):
            best = (enc, d)
        if target_distortion is None or (ok and bound is not None and e >= bound) or not 0 < d < math.inf:
            break  # done, or a motionless clip (d is 0 or infinite whatever the bound)
        e *= 0.97 * target_distortion / max(d, 1e-12)
    if best is None:
        raise JaxmocError(f"no error bound tried reaches distortion {target_distortion} on this clip")
    return BoundedResult(best[0], best[1], trials)
