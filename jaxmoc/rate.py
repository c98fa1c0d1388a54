"""Rate control: the smallest file whose *decoded* motion meets a distortion (or error) target.

Two searches, one per representation: :func:`choose_settings` for PGA/IK files (below) and
:func:`choose_bound` for error-bounded files; :func:`jaxmoc.api.encode_motion` runs those that
can meet the targets and keeps the smaller file.

PGA/IK:

Search, measured on real decodes (DESIGN.md §4 distortion, end-joint max error in cm):

1. candidate ``k`` from the PGA projection alone (no IK): the smallest ``k`` whose projected poses
   reach 1.3 times the distortion target (IK from stored end joints does better than projection);
   then, for each end-joint preset (``"merged"``; ``"leaves"`` too where hands carry fingers), the
   smallest of those ``k`` whose decode with fine trajectory steps meets 85 % of the target (a
   preset whose misses do not shrink with ``k`` gives way to a larger end-joint set at once);
2. for that ``k`` and the next one, and a few dropped-level counts, a search on one scale of all
   trajectory steps (centimetres and degrees together) for the coarsest that still meets the
   target (:class:`ScaleSearch`: a model of the error against the steps, fitted to the trials,
   picks each next scale; a bisection where it cannot). A trial whose file is no smaller than
   the best so far is not decoded: it cannot win, and the search moves to coarser steps. A ``k``
   whose smallest file (the corner of its search space) is no smaller than a file already in
   hand (``bytes_to_beat``: the error-bounded one, under ``auto``) is neither probed nor searched,
   nor any larger ``k`` of its end-joint set (nor, then, a larger end-joint set in its place): what
   is left out could not have beaten that file;
3. the smallest encoding found wins; it is always one whose real decode met the targets.

Fields named in ``fixed`` keep the base settings' values. Each trial is one encode and, mostly,
one decode (together about 0.2 s for a thousand frames after compile; ``k`` is padded to buckets of 4, so the solve
compiles once per bucket, and every step budget shares that executable).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np

from . import cache, metrics
from .codec import BoundedEncoded, BoundedSettings, CodecSettings, Encoded, decode, encode, encode_bounded
from .codec.encoder import check_pose_to_model
from .errors import JaxmocError
from .kinematics import reference_positions
from .pga import PoseModel
from .skeleton import Motion

__all__ = ["RateResult", "choose_settings", "smallest_pga_bytes", "BoundedResult", "choose_bound", "OnTrial",
           "PLANNED_TRIALS"]

#: ``on_trial(trial, planned)``: after each trial of a search, the trial's record (``index`` from
#: 1, ``representation``, ``bytes``, ``decoded``, ``distortion``, ``ok``, ...; a PGA/IK trial
#: whose file could not win is not decoded, and its measures are None) and the number of trials
#: the search now expects in all (an estimate that the search revises; for progress bars).
OnTrial = Callable[[dict, int], None]
#: Trials a search is expected to take before it has started (PGA/IK: k probes and bisections;
#: error-bounded: the distortion search's encodes).
PLANNED_TRIALS = {"pga": 10, "bounded": 5}

K_CANDIDATES = (4, 6, 8, 10, 12, 14, 16, 20, 24, 28, 32, 40, 48)
DROP_CANDIDATES = (1, 3)
FINE = dict(position_step_cm=0.2, root_step_cm=0.2, rotation_step_deg=0.2)
#: The settings the step-scale search scales together.
STEP_FIELDS = tuple(FINE)
#: The fine steps as a scale of the default ones (the scale searches' first passing point).
FINE_SCALE = FINE["position_step_cm"] / CodecSettings().position_step_cm
#: A k probe that still misses the target and is not 2 % better than the k before it ends the
#: probes of its end-joint set (when a larger set remains to try).
FLAT = 0.98


@dataclasses.dataclass
class RateResult:
    encoded: Encoded
    distortion: float
    end_joint_max_error_cm: float
    trials: list[dict]


def choose_settings(motion: Motion, target_distortion: float | None, max_end_joint_error_cm: float | None = None,
                    base: CodecSettings = CodecSettings(), fixed: set[str] = frozenset(), bisection_steps: int = 4,
                    *, max_error_cm: float | None = None, on_trial: OnTrial | None = None,
                    shared_model: PoseModel | None = None, bytes_to_beat: int | None = None) -> RateResult:
    """Search PGA/IK settings for the smallest file meeting the targets on this clip (see module doc).

    Targets: the distortion, the largest end-joint error, and the largest error over every joint
    and End Site (``max_error_cm``), each measured on the real decode. ``on_trial(trial, planned)``
    is called after each trial (see :data:`OnTrial`). With ``shared_model`` (a library's, see
    :func:`jaxmoc.codec.encode`), every trial uses it, ``k`` up to its own, and files are compared
    by their bytes less the shared model's. ``bytes_to_beat``: the size of a file already in hand
    (the other representation's): a ``k`` whose smallest file (the corner of its search space,
    encoded without a decode) is no smaller is neither probed nor searched, nor any larger ``k``
    of its end-joint set. What is left out could not have beaten that file; every trial made is
    decoded as without it (a later end-joint set's search starts without the slope that a search
    left out would have fitted, so it can take another path).
    """
    if target_distortion is None and max_end_joint_error_cm is None and max_error_cm is None:
        raise ValueError("give target_distortion, max_end_joint_error_cm and/or max_error_cm")
    check_pose_to_model(motion)
    positions = reference_positions(motion)
    trials: list[dict] = []
    fits: dict = {}
    cm = motion.skeleton.cm_per_unit

    def encoded(settings: CodecSettings) -> Encoded:
        """``settings`` encoded with the clip's full pose model, fitted once per form."""
        enc = encode(motion, settings, positions=positions, full_model=fits.get(("model", settings.form)),
                     shared_model=shared_model)
        if shared_model is None and ("model", settings.form) not in fits:
            split_joints = enc.model.joints
            fits[("model", settings.form)] = PoseModel.fit(motion, k=None, form=settings.form, joints=split_joints)
        return enc

    def trial(settings: CodecSettings, skip_if_not_smaller: bool = False) -> dict:
        """Encode, and decode unless ``skip_if_not_smaller`` and the file is no smaller than the
        best so far (it cannot win, whatever its decode). The record's ``margin`` is the largest
        of measured / target over the targets (<= 1 meets them), None when not decoded."""
        enc = encoded(settings)
        size = len(enc.data) - enc.shared_bytes  # what the file costs where its model is shared
        record = {"index": len(trials) + 1, "representation": "pga", "settings": settings, "bytes": size,
                  "decoded": False, "distortion": None, "end_max_cm": None, "max_cm": None, "margin": None, "ok": None}
        nonlocal best
        if not (skip_if_not_smaller and best is not None and size >= best[0]):
            dec = decode(enc.data)
            b = reference_positions(dec.motion)
            d = metrics.distortion(positions, b)
            errors = np.linalg.norm(positions - b, axis=-1)  # per point and frame, once
            end_max = float(errors[:, list(dec.end_points)].max() * cm)
            all_max = float(errors.max() * cm)
            m = margin(d, end_max, all_max)
            record.update(decoded=True, distortion=d, end_max_cm=end_max, max_cm=all_max, margin=m, ok=m <= 1)
            if record["ok"] and (best is None or size < best[0]):
                best = (size, enc, d, end_max)
        trials.append(record)
        return record

    def report(record: dict, still_planned: int) -> None:
        if on_trial is not None:
            on_trial(record, len(trials) + still_planned)

    best: tuple | None = None  # (bytes, encoded, distortion, end max cm) of the smallest file that met the targets

    corners: dict = {}

    def cannot_beat(k: int, preset: str) -> bool:
        """Whether the smallest file the search could write with ``k`` geodesics and the ``preset``
        end joints (see :func:`smallest_pga_bytes`; encoded once, without a decode) is no smaller
        than ``bytes_to_beat`` (False without it, or where that corner cannot be encoded)."""
        if bytes_to_beat is None:
            return False
        if (k, preset) not in corners:
            try:
                enc = encoded(_corner(base, fixed, k, preset))
                corners[k, preset] = len(enc.data) - enc.shared_bytes
            except JaxmocError:  # e.g. a ratio no reader accepts: finer trials may still encode
                corners[k, preset] = 0
        return corners[k, preset] >= bytes_to_beat

    def margin(d, end_max, all_max) -> float:
        """The largest of measured / target over the targets given: the targets are met at <= 1."""
        return max(value / target for value, target in ((d, target_distortion), (end_max, max_end_joint_error_cm),
                                                         (all_max, max_error_cm)) if target is not None)

    slope = None  # the last search's fitted growth of margin^2 with scale^2 (a first guess for the next)
    skel = motion.skeleton
    n_leaves = len(skel.leaves())
    presets = [base.end_joints] if "end_joints" in fixed else (
        ["merged", "leaves"] if n_leaves >= 2 * len(skel.default_end_points()) else ["merged"])
    fallback = [] if "end_joints" in fixed else [p for p in ("leaves", "dense") if p not in presets]
    n_dof = 3 * (motion.skeleton.num_joints - 1)
    if shared_model is not None:
        n_dof = min(n_dof, shared_model.k)
    k_list = [base.geodesics] if "geodesics" in fixed else _k_candidates(motion, positions, n_dof, target_distortion,
                                                                          shared_model)
    while presets:
        preset = presets.pop(0)
        # k beyond the number of end-joint coordinates leaves the IK underdetermined: no gain
        constraints = 3 * len(skel.end_points(preset)) + 3
        preset_ks = [k for k in k_list if k <= constraints] or k_list[:1]
        feasible_k, fine, previous = [], None, None  # margins of the last two k probes, at fine steps
        cut = False  # whether a k's corner could not beat the file in hand
        for i, k in enumerate(preset_ks):
            if cannot_beat(k, preset):
                cut = True  # no file of this k, or of a larger one, of these end joints can beat the one in hand
                break
            settings = dataclasses.replace(base, geodesics=k, end_joints=preset,
                                           **{f: v for f, v in FINE.items() if f not in fixed})
            record = trial(settings)
            report(record, max(PLANNED_TRIALS["pga"] - len(trials), 0))
            previous, fine = fine, record["margin"]
            if fine <= 0.85 or (i == len(preset_ks) - 1 and fine <= 1):
                feasible_k = preset_ks[i:i + 2]  # this k and the next one
                break
            if fallback and previous is not None and fine > 1 and fine > FLAT * previous:
                break  # more geodesics did not help: the end joints are what is missing, try more of them
        if not feasible_k and fallback and not cut:
            presets.append(fallback.pop(0))  # too few end joints for this target: add more
        feasible_k = [k for k in feasible_k if not cannot_beat(k, preset)]
        drops = [base.drop_levels] if "drop_levels" in fixed else DROP_CANDIDATES
        combos = [(k, drop) for k in feasible_k for drop in drops]
        for n, (k, drop) in enumerate(combos):
            # the next k, not probed, is at least as good at fine steps as the one probed
            search = ScaleSearch(FINE_SCALE, fine, slope)
            scale = search.next() if bisection_steps > 0 else None
            while scale is not None:
                steps = {f: getattr(CodecSettings(), f) * scale for f in FINE if f not in fixed}
                record = trial(dataclasses.replace(base, geodesics=k, end_joints=preset, drop_levels=drop, **steps),
                               skip_if_not_smaller=True)
                search.record(scale, record["margin"])
                scale = search.next() if search.tried < bisection_steps else None
                more = 0 if scale is None else bisection_steps - search.tried
                report(record, more + (len(combos) - n - 1) * bisection_steps)
            slope = search.slope
    if best is None:
        if not any(t["decoded"] for t in trials):
            raise JaxmocError(f"no PGA/IK file could be smaller than the {bytes_to_beat} bytes in hand")
        if any(c >= bytes_to_beat for c in corners.values()):
            raise JaxmocError(f"no PGA/IK settings tried reach the targets in fewer than the {bytes_to_beat} bytes in hand "
                              f"(best distortion seen {min(t['distortion'] for t in trials if t['decoded']):.2f})")
        raise JaxmocError(
            f"no PGA/IK settings tried reach distortion {target_distortion} / end-joint error {max_end_joint_error_cm} cm"
            f" / error {max_error_cm} cm on this clip "
            f"(best distortion seen {min(t['distortion'] for t in trials if t['decoded']):.2f}); "
            "loosen the target or raise --geodesics")
    return RateResult(best[1], best[2], best[3], trials)


def smallest_pga_bytes(motion: Motion, base: CodecSettings = CodecSettings(), fixed: set[str] = frozenset()) -> int | None:
    """The bytes of the smallest file :func:`choose_settings` could write for ``motion``: the
    corner of its search space (the fewest geodesics and end joints it tries, the most dropped
    levels, steps at the scale search's coarsest; the fields in ``fixed`` as ``base`` has them),
    encoded without a decode. Every trial of the search has at least its geodesics and end
    joints, at most its dropped levels and steps, and is measured no smaller (tested); None where
    the clip has no pose to model or cannot take these settings."""
    from .codec.layout import split_motion

    joints = split_motion(motion).model_joints
    if not joints:
        return None
    try:
        return len(encode(motion, _corner(base, fixed, min(K_CANDIDATES[0], 3 * len(joints)), "merged")).data)
    except JaxmocError:
        return None


def _corner(base: CodecSettings, fixed: set[str], geodesics: int, end_joints: str) -> CodecSettings:
    """``base`` at the corner of the search space for ``geodesics`` and ``end_joints``: the most
    dropped levels (the search's, or the k probes' ``base.drop_levels`` where more), steps at the
    scale search's coarsest (the fields in ``fixed`` as ``base`` has them)."""
    corner = {"geodesics": geodesics, "drop_levels": max(*DROP_CANDIDATES, base.drop_levels), "end_joints": end_joints,
              **{f: getattr(CodecSettings(), f) * ScaleSearch.HIGH for f in STEP_FIELDS}}
    return dataclasses.replace(base, **{f: v for f, v in corner.items() if f not in fixed})


class ScaleSearch:
    """The coarsest step scale that still meets the targets, in few trials.

    Steps are ``scale`` times the default steps, ``1 <= scale <= 40``. The search keeps a bracket:
    the coarsest scale known to pass (at first the fine steps, which did) and the finest known to
    fail (at first 40, assumed). Errors of quantization add to the pose model's roughly in
    quadrature, so it models the target margin (measured / target) as ``m^2 = a + c s^2``, fitted
    by least squares to its decodes (the fine one included; or through one with the previous
    search's ``c``), and tries the scale where the model reaches 0.98, kept inside the bracket; with no model
    (or a model that does not rise) it halves the bracket in log scale, as a bisection would. A
    trial that was not decoded (its file could not beat the best one) counts as passing, since
    only coarser steps could win, unless the model puts the target below its scale: then no
    coarser file would pass either, and the search ends (on a borrowed slope, after one
    bisection step coarser). See :meth:`next` for when it stops.
    """

    LOW, HIGH, AIM, TIGHT = 1.0, 40.0, 0.98, 1.03
    AGREE = 0.9  # a passing decode's margin at least this, for the model to stop on it

    def __init__(self, fine_scale: float, fine_margin: float, slope: float | None = None):
        self.passing = fine_scale  # the coarsest scale known, or assumed, to pass
        self.failing = self.HIGH  # the finest scale known, or assumed, to fail
        self.passed = [(fine_scale, fine_margin)]  # decoded passing trials (scale, margin), finest first
        self.failed: tuple[float, float] | None = None  # the finest decoded failing trial
        self.slope = slope
        self.tried = 0
        self.undecoded = 0  # trials whose files could not win, not decoded

    def _model(self) -> tuple[tuple[float, float], bool] | None:
        """``((a, c), own)`` of ``margin^2 = a + c scale^2``: a least-squares fit to this search's
        decodes (``own``), or through its coarsest passing decode with the previous search's
        ``c``; None when there is no rising model."""
        points = self.passed + ([self.failed] if self.failed is not None else [])
        if len(points) > 1:
            x = np.array([s * s for s, _ in points])
            y = np.array([m * m for _, m in points])
            c = float(np.polyfit(x, y, 1)[0]) if np.ptp(x) > 0 else 0.0
            if c > 0:
                return (float(np.mean(y) - c * np.mean(x)), c), True
        if self.slope is not None:
            s1, m1 = self.passed[-1]
            return (m1 * m1 - self.slope * s1 * s1, self.slope), False
        return None

    def next(self) -> float | None:
        """The scale to try next, or None when the search is done: the bracket is within 3 %; the
        coarsest passing decode is within 2.5 % of the target, or this search's model puts the
        target at it and the decode agrees (its margin at least :attr:`AGREE`); or a file not
        decoded was already where that model puts the target (coarser ones would fail)."""
        low, high = max(self.passing, self.LOW), self.failing
        fit = self._model()
        assumed = self.passing > self.passed[-1][0]
        if high / low <= self.TIGHT or (not assumed and self.passed[-1][1] >= self.AIM - 0.005):
            return None
        middle = math.sqrt(low * high)  # a bisection step, in log scale
        if fit is None or fit[0][0] >= self.AIM**2:
            return middle
        (a, c), own = fit
        guess = math.sqrt((self.AIM**2 - a) / c)
        if guess <= low * self.TIGHT**0.5:  # the model puts the target where the search is
            if not assumed and self.passed[-1][1] < self.AGREE:
                return middle  # the decode there passed with room: the model is wrong here, bisect
            # a borrowed slope is not enough to stop on at once: one bisection step coarser first
            return None if own or self.undecoded >= 2 else middle
        return guess if guess <= high / self.TIGHT**0.5 else middle

    def record(self, scale: float, margin: float | None) -> None:
        """The outcome of a trial at ``scale``: its margin, or None if it was not decoded."""
        self.tried += 1
        self.undecoded += margin is None
        if margin is None or margin <= 1:
            self.passing = scale
            if margin is not None:
                self.passed.append((scale, margin))
        else:
            self.failing, self.failed = scale, (scale, margin)
        fit = self._model()
        if margin is not None and fit is not None and fit[1]:
            self.slope = fit[0][1]


def _k_candidates(motion: Motion, positions: np.ndarray, n_dof: int, target: float | None,
                  model: PoseModel | None = None) -> list[int]:
    """``K_CANDIDATES`` from the first whose PGA projection (true root, no IK) of the clip's own
    model (or ``model``) is within 1.3 x target."""
    ks = [k for k in K_CANDIDATES if k <= n_dof] or [n_dof]
    if target is None:
        return ks
    full = PoseModel.fit(motion) if model is None else model
    for i, k in enumerate(ks):
        if metrics.distortion(positions, projected_positions(motion, full.truncate(k))) <= 1.3 * target:
            return ks[i:]
    return ks[-1:]


#: Frames a call of the projection program takes (the last call padded); models are padded with
#: zero geodesics (the same poses) to the largest ``k`` candidate: one program a skeleton.
PROJECTION_CHUNK = 256


def projected_positions(motion: Motion, model: PoseModel) -> np.ndarray:
    """``(T, M, 3)`` float64 global positions of ``motion`` with the rotations of ``model``'s joints
    replaced by their projection on it (the true root and trajectories, no IK): what the pose model
    alone keeps of the clip."""
    import jax.numpy as jnp

    model = model.padded(max(K_CANDIDATES))
    joints = list(model.joints)
    poses = np.asarray(motion.rotations[:, joints], np.float32)
    (kept,) = cache.in_chunks(lambda part: (model.project(jnp.asarray(part)),), [poses], PROJECTION_CHUNK)
    projected = np.array(motion.rotations, np.float64)
    projected[:, joints] = kept
    return reference_positions(motion.replace(rotations=projected))


@dataclasses.dataclass
class BoundedResult:
    """An error-bounded file meeting the targets, and the trials that found it."""

    encoded: BoundedEncoded
    distortion: float
    trials: list[dict]


def choose_bound(motion: Motion, target_distortion: float | None = None, max_error_cm: float | None = None,
                 max_end_joint_error_cm: float | None = None, base: BoundedSettings | None = None,
                 search_steps: int = 5, on_trial: OnTrial | None = None) -> BoundedResult:
    """The smallest error-bounded file that meets the targets, searched over its bound ``E``.

    Every point within ``max_error_cm`` holds by construction; an end-joint bound is a bound on
    some points, so the tighter of the two is used. A distortion target is met by searching ``E``
    (the distortion of these files grows about linearly with ``E``, and their size falls with
    it), in at most ``search_steps`` encodes: from a first guess, each trial rescales ``E`` by
    ``0.97 · target / d`` until one passes and one fails; then each next ``E`` lies between the
    loosest pass and the tightest failure, on the line through them at :data:`BOUND_AIM` of the
    target (a tighter ``E`` than a pass would only make a larger file, a looser one than a
    failure would fail). The search stops when the two bounds are within :data:`BOUND_BRACKET`
    of each other or their files within :data:`BOUND_GAIN` of the pass's bytes, where no trial
    between them could save more. The smallest passing file wins.
    """
    if target_distortion is None and max_error_cm is None and max_end_joint_error_cm is None:
        raise ValueError("give target_distortion, max_error_cm and/or max_end_joint_error_cm")
    reference = reference_positions(motion)
    bounds = [b for b in (max_error_cm, max_end_joint_error_cm) if b is not None]
    base = base or BoundedSettings(min(bounds) if bounds else 1.0)
    bound = min(bounds) if bounds else None
    trials: list[dict] = []
    best = None  # (encoded, d) of the smallest passing file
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
        if target_distortion is None or not 0 < d < math.inf:
            break  # done, or a motionless clip (d undefined or infinite whatever the bound)
        e = _next_bound(trials, target_distortion, bound)
        if e is None:
            break
    if best is None:
        raise JaxmocError(f"no error bound tried reaches distortion {target_distortion} on this clip")
    return BoundedResult(best[0], best[1], trials)


#: The distortion search's aim between a passing and a failing bound (a fraction of the target),
#: and when it stops: a bracket narrower than this ratio of bounds, or whose files differ by less
#: than this fraction of bytes.
BOUND_AIM, BOUND_BRACKET, BOUND_GAIN = 0.99, 1.02, 0.01


def _next_bound(trials: list[dict], target: float, bound: float | None) -> float | None:
    """The next bound to try after ``trials`` (see :func:`choose_bound`), or None to stop: with no
    failure yet, looser than the loosest pass (by at least :data:`BOUND_BRACKET`, within ``bound``
    where one is given); with no pass yet, tighter than the tightest failure; else between them."""
    measured = [t for t in trials if 0 < t["distortion"] < math.inf]  # choose_bound stops at any other
    low = max((t for t in measured if t["ok"]), key=lambda t: t["max_error_cm"], default=None)  # the loosest pass
    high = min((t for t in measured if not t["ok"]), key=lambda t: t["max_error_cm"], default=None)  # tightest failure
    if low is None:
        return None if high is None else high["max_error_cm"] * 0.97 * target / high["distortion"]
    e_low, d_low = low["max_error_cm"], low["distortion"]
    if high is None:
        if bound is not None and e_low * BOUND_BRACKET >= bound:
            return None  # the error bound given (nearly) passes: nothing looser is allowed
        return e_low * max(0.97 * target / d_low, BOUND_BRACKET)
    e_high, d_high = high["max_error_cm"], high["distortion"]  # d_low <= target < d_high
    if e_high <= e_low * BOUND_BRACKET or low["bytes"] - high["bytes"] <= BOUND_GAIN * low["bytes"]:
        return None  # a looser pass could not save more (or d fell as E grew: nothing to split)
    guess = e_low + (BOUND_AIM * target - d_low) * (e_high - e_low) / (d_high - d_low)
    margin = 0.1 * (e_high - e_low)  # never on either end: each trial must narrow the bracket
    return min(max(guess, e_low + margin), e_high - margin)
