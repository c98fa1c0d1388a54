"""The ``jaxmoc`` command line: a thin shell over the library.

Every error is printed as one line ``jaxmoc: error: ...`` on stderr naming the file, with exit
status 2 and no traceback. Every check of the paths (inputs readable, outputs writable, with the
right suffix, not an input, not overwritten without ``--force``) is made before any work, so that a
bad path fails at once and no output is left behind.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import sys
import threading
import time
import warnings
from pathlib import Path

from .cache import enable_compilation_cache
from .errors import (INTERRUPTED, UNSHOWN_BEYOND_C0, InvalidMotionError, JaxmocError, MotionFormatWarning, check_interrupted,
                     exit_interrupted)

__all__ = ["main"]

#: What each verb writes: the output suffixes it accepts.
_WRITES = {
    "compress": (".jmoc",),
    "decompress": (".bvh", ".amc"),
    "edit": (".jmoc", ".bvh", ".amc"),
    "eval --plot": (".png", ".svg", ".pdf"),
    "view": (".html", ".htm"),
    "pack": (".jmlib",),
}


def _input(path) -> Path:
    """An input path that exists and is a readable regular file."""
    from .io import check_input

    check_input(path)
    return Path(path)


def _exists_error(path) -> JaxmocError:
    return JaxmocError(f"{path}: file exists; pass force=True to overwrite it",
                       cli=f"{path}: file exists; pass --force to overwrite it")


def _output(path, force: bool, inputs=(), verb: str | None = None) -> Path:
    """Every check of an output path that can be made before the work.

    Its folder exists and is writable, it is not a directory, not one of ``inputs``, ends in a
    suffix that ``verb`` writes, and does not exist unless ``force``; an ``.amc`` output brings
    the ``.asf`` written beside it, checked the same way.
    """
    from .io import check_output

    path = Path(path)
    inputs = tuple(p for p in inputs if p is not None)
    check_output(path, force=True, inputs=inputs)
    if verb is not None and path.suffix.lower() not in _WRITES[verb]:
        allowed = _WRITES[verb]
        names = allowed[0] if len(allowed) == 1 else ", ".join(allowed[:-1]) + " or " + allowed[-1]
        raise JaxmocError(f"{path}: {verb} writes {names} files; the output must end in {names}")
    if os.path.lexists(path) and not force:
        raise _exists_error(path)
    if verb is not None and path.suffix.lower() == ".amc":
        _output(path.with_suffix(".asf"), force, inputs)
    return path


def _skeleton(args, inputs) -> Path | None:
    """The ``--skeleton`` ASF, checked: a readable file, given for at least one AMC among ``inputs``."""
    if not getattr(args, "skeleton", None):
        return None
    skeleton = _input(args.skeleton)
    if not any(Path(p).suffix.lower() == ".amc" for p in inputs):
        raise JaxmocError(f"--skeleton {args.skeleton}: no input is an AMC file (a BVH file holds its own skeleton)")
    return skeleton


def _reading(args) -> dict:
    """How the verb reads motion files: ``cm_per_unit`` (``--unit`` or ``--cm-per-unit``; None:
    guessed from the height) and ``strict``, as :func:`jaxmoc.load` takes them."""
    from .skeleton import UNITS

    unit = getattr(args, "unit", None)
    cm = UNITS[unit] if unit is not None else getattr(args, "cm_per_unit", None)
    if cm is not None and not (math.isfinite(cm) and cm > 0):
        raise JaxmocError(f"--cm-per-unit must be a positive number of centimetres per file unit, got {cm!r}")
    return {"cm_per_unit": cm, "strict": bool(getattr(args, "strict", False))}


def _load(path, skeleton, args):
    """The motion at ``path`` read as ``args`` say (:func:`_reading`); ``skeleton`` is the ASF of
    AMC files (a BVH file holds its own)."""
    from .io import load

    return load(path, skeleton if Path(path).suffix.lower() == ".amc" else None, **_reading(args))


def _unit_note(motion, args) -> str:
    """How the motion's unit was decided, in words."""
    from .skeleton import unit_note

    return unit_note(motion.skeleton, given=_reading(args)["cm_per_unit"] is not None)


#: The longest error line printed: a message quoting a forged file's token is cut here.
MAX_LINE = 1000
#: What a terminal would obey rather than show: controls, line separators, bidirectional overrides.
_UNSHOWN = re.compile("[\x00-\x1f" + UNSHOWN_BEYOND_C0 + "]")


def shown(text) -> str:
    """``text`` as a terminal should print it: each control or bidirectional character escaped
    (``\\x1b``, ``\\u202e``), so that text from a file cannot move the cursor, ring, or reorder the line."""
    return _UNSHOWN.sub(lambda m: f"\\x{ord(m.group()):02x}" if ord(m.group()) < 256 else f"\\u{ord(m.group()):04x}",
                        str(text))


def _one_line(message: str) -> str:
    line = shown(re.sub(r"\s*[\r\n]+\s*", " ", message).strip())
    return line if len(line) <= MAX_LINE else line[: MAX_LINE - 25] + f"... ({len(line):,} characters)"


def _os_error(e: OSError) -> str:
    """``PATH: strerror`` for an OSError (a temporary ``.NAME.xxx.part`` file is named as NAME)."""
    name = e.filename if e.filename is not None else e.filename2
    reason = e.strerror or str(e) or type(e).__name__
    if name is None:
        return reason
    name = os.fsdecode(name) if isinstance(name, (bytes, os.PathLike)) else str(name)
    part = re.fullmatch(r"\.(.+)\.[^.]+\.part", os.path.basename(name))
    if part:
        name = os.path.join(os.path.dirname(name), part.group(1))
    return f"{name}: {reason}"


def _error_line(e: BaseException, source=None) -> str:
    """The one line ``jaxmoc: error: ...`` for a failure (``source`` names the file for an
    unexpected exception, which has no path of its own)."""
    if isinstance(e, JaxmocError):
        message = e.for_cli()
    elif isinstance(e, OSError):  # disk full, permission, a file gone: still one line naming the path
        message = _os_error(e)
    else:
        message = f"{source}: {type(e).__name__}: {e}"
    return f"jaxmoc: error: {_one_line(message)}"


@contextlib.contextmanager
def _about(source):
    """Errors about a motion, which name no file (too many joints, a NaN, a clip too still for a
    distortion target), name ``source``, the file the work is on."""
    try:
        yield
    except InvalidMotionError as e:
        text = e.for_cli()
        if text.startswith(str(source)):
            raise
        raise InvalidMotionError(f"{source}: {text}") from None


def _progress_bar(args, label: str, total=None):
    """The command's progress line (stderr, on a terminal only, never with ``--quiet``)."""
    from .progress import Progress

    return Progress(label, total, enabled=False if getattr(args, "quiet", False) else None)


def _trial_note(progress, prefix: str = ""):
    """An ``on_trial`` callback for rate control that shows each trial on the progress line."""
    def on_trial(trial: dict, planned: int) -> None:
        check_interrupted()  # an interrupt that was swallowed stops the search at its next trial
        measured = f"d {trial['distortion']:.2f}" if trial.get("distortion") is not None else "not smaller: not decoded"
        text = f"{prefix}trial {trial['index']}/~{planned} ({trial['representation']}, {trial['bytes']} B, {measured})"
        if prefix:  # a multi-file bar counts files; the trials go in its note
            progress.update(progress.done, note=text)
        else:
            progress.update(trial["index"], total=planned, note=text)

    return on_trial


def _settings(args):
    """CodecSettings from the command line, and the fields the user set (rate control keeps them)."""
    from .codec import CodecSettings

    given = {}
    for field, flag in [("geodesics", "geodesics"), ("drop_levels", "drop_levels"), ("levels", "levels"),
                        ("position_step_cm", "step"), ("root_step_cm", "root_step"),
                        ("rotation_step_deg", "rotation_step"), ("end_joints", "end_joints"), ("form", "form")]:
        value = getattr(args, flag, None)
        if value is not None:
            given[field] = value
    if "position_step_cm" in given and "root_step_cm" not in given:
        given["root_step_cm"] = given["position_step_cm"]
    return CodecSettings(**given), set(given)


def _add_codec_flags(p):
    p.add_argument("--skeleton", help="ASF skeleton for AMC input")
    _add_read_flags(p)
    p.add_argument("--target-distortion", type=float, metavar="D",
                   help="rate control: smallest file with distortion d <= D (DESIGN.md metric)")
    p.add_argument("--max-error-cm", type=float, metavar="CM",
                   help="every joint and End Site within CM in every frame (error-bounded coding, or PGA/IK where it meets it)")
    p.add_argument("--max-end-joint-error-cm", type=float, metavar="CM", help="rate control: end-joint max error <= CM")
    p.add_argument("--representation", choices=("auto", "pga", "bounded"), default="auto",
                   help="with a target: search both and keep the smaller file (auto, default), or one")
    p.add_argument("--geodesics", "-k", type=int, metavar="K", help="principal geodesics of the pose model (default 12)")
    p.add_argument("--drop-levels", type=int, metavar="L", help="finest pyramid levels to drop (default 0)")
    p.add_argument("--levels", type=int, metavar="L", help="pyramid levels (default: all but the last two)")
    p.add_argument("--step", type=float, metavar="CM", help="end-joint (and root) position step in cm (default 0.5)")
    p.add_argument("--root-step", type=float, metavar="CM", help="root position step in cm")
    p.add_argument("--rotation-step", type=float, metavar="DEG", help="root rotation step in degrees (default 0.5)")
    p.add_argument("--end-joints", metavar="SET", help="'merged' (default), 'leaves', or comma-separated point names")
    p.add_argument("--form", choices=("sum", "product"), help="pose map: exp of sum (default) or the paper's product")


def _compress_motion(motion, args, on_trial=None):
    from .api import encode_motion

    settings, fixed = _settings(args)
    return encode_motion(motion, settings, fixed=fixed, representation=args.representation, on_trial=on_trial,
                         **_targets(args))


def _targets(args) -> dict:
    """The targets given, each checked (a positive finite number) before any work."""
    from .api import check_target_values

    targets = dict(target_distortion=args.target_distortion, max_error_cm=args.max_error_cm,
                   max_end_joint_error_cm=args.max_end_joint_error_cm)
    check_target_values(**targets)
    return targets


def _json_line(row: dict) -> str:
    """A row as one line of JSON: a measure that is undefined (a NaN, as the distortion of a clip
    that does not move) or infinite is null, as JSON has no NaN."""
    return json.dumps({k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in row.items()},
                      allow_nan=False)


def _jobs(args, verb: str, suffix_of) -> list[tuple[Path, Path]]:
    """``(input, output)`` pairs of a one-file (``IN OUT``) or many-file (``IN... --output-dir DIR``)
    call, every path checked before any work. ``suffix_of(input)`` is the output suffix in a folder."""
    skeleton = _skeleton(args, args.paths if args.output_dir is not None else args.paths[:1])
    if args.output_dir is None:
        if len(args.paths) != 2:
            raise JaxmocError(f"{verb} takes IN OUT, or IN... --output-dir DIR (got {len(args.paths)} paths)")
        source = _input(args.paths[0])
        return [(source, _output(args.paths[1], args.force, (source, skeleton), verb))]
    sources = [_input(p) for p in args.paths]
    folder = Path(args.output_dir)
    outputs = [folder / (source.stem + suffix_of(source)) for source in sources]
    _refuse_clashes(sources, [out.stem for out in outputs], [f"its output {out} would also be" for out in outputs])
    _check_folder(folder, outputs, args.force, (*sources, skeleton), verb)
    return list(zip(sources, outputs))


def _refuse_clashes(sources, names, clash_texts) -> None:
    from .library import name_key

    """Refuse two ``sources`` whose ``names`` are one as a case-blind disk sees them (NFC, case
    folded); ``clash_texts[i]`` words the clash for source ``i`` ("its output X would also be")."""
    seen = {}
    for source, name, text in zip(sources, names, clash_texts):
        key = name_key(os.path.normcase(name))
        if key in seen:
            raise JaxmocError(f"{source}: {text} {seen[key]}'s; give them different names")
        seen[key] = source


def _each(args, jobs, work) -> int:
    """Run ``work(source, out, progress, prefix)`` for every job. With one job an error ends the
    command; with many it is printed (one line, naming the file) and the others go on, and the
    status is 2 if any failed. Each output is written atomically, so none is ever half-written."""
    many = args.output_dir is not None
    made = _MadeFolder(args.output_dir) if many else None
    if many:
        made.make()
    progress = _progress_bar(args, args.command, len(jobs) if many else None)
    failed = 0
    for i, (source, out) in enumerate(jobs):
        if many:
            progress.update(i, note=source.name)
        try:
            with _about(source):
                line = work(source, out, progress, f"{source.name}: " if many else "")
        except Exception as e:  # with many files, one file's failure, whatever it is, spares the others
            progress.clear()
            if not many:
                raise
            failed += 1
            progress.print(_error_line(e, source), file=sys.stderr)
            continue
        except KeyboardInterrupt:
            progress.clear()
            if many and not i - failed:
                made.undo()
            raise
        progress.print(line)
    if many and failed == len(jobs):
        made.undo()  # nothing written: the folders made for it go too
    if many:
        progress.update(len(jobs), note=f"{len(jobs) - failed} written" + (f", {failed} failed" if failed else ""))
    progress.close()
    return 2 if failed else 0


def _compress(args) -> int:
    from .io import atomic_write
    from .metrics import compression_ratio

    _targets(args)  # checked before the paths' work
    jobs = _jobs(args, "compress", lambda source: ".jmoc")
    skeleton = _skeleton(args, [source for source, _ in jobs])

    def work(source, out, progress, prefix):
        motion = _load(source, skeleton, args)
        encoded = _compress_motion(motion, args, on_trial=_trial_note(progress, prefix))
        atomic_write(out, encoded.data, force=args.force, inputs=(source, skeleton))
        ratio = compression_ratio(motion.num_frames, motion.skeleton.num_channels, len(encoded.data))
        return (f"{source} -> {out}: {len(encoded.data)} bytes, ratio {ratio:.1f}:1, {encoded.summary()}; "
                f"unit {_unit_note(motion, args)}")

    return _each(args, jobs, work)


def _require_asf(meta, path, out) -> None:
    """An ``.amc`` output needs a motion on an ASF skeleton (checked from the header, before decoding)."""
    if out.suffix.lower() == ".amc" and meta["format"] != "asf":
        raise JaxmocError(f"{out}: {path} holds a BVH motion, which cannot be written as AMC; name the output OUT.bvh")


def _decompress(args) -> int:
    from .codec import decode, read_sections
    from .io import read_input_bytes, save

    contents, headers = {}, {}  # each .jmoc is read once (they are small) and its header checked before any decode

    def header(path):
        if path not in headers:
            contents[path] = read_input_bytes(path)
            headers[path] = read_sections(contents[path], path)[1]
        return headers[path]

    # in a folder, each motion is written in its source's format (AMC + ASF for ASF skeletons)
    jobs = _jobs(args, "decompress", lambda path: ".amc" if header(path)["format"] == "asf" else ".bvh")
    for path, out in jobs:
        _require_asf(header(path), path, out)
    frames = tuple(args.frames) if args.frames else None

    def work(path, out, progress, prefix):
        progress.update(progress.done, note=f"{prefix}decoding")
        decoded = decode(contents.pop(path), path, frames=frames)
        written = save(decoded.motion, out, force=args.force, inputs=(path,))
        return f"{path} -> {', '.join(map(str, written))}: {decoded.motion.num_frames} frames in {decoded.decode_s:.2f} s"

    return _each(args, jobs, work)


_TABLE = [("file", "{}"), ("frames", "{}"), ("representation", "{}"), ("geodesics", "{}"), ("ratio", "{:.1f}"), ("compressed_bytes", "{}"),
          ("distortion", "{:.2f}"), ("mean_error_cm", "{:.2f}"), ("max_error_cm", "{:.2f}"),
          ("end_joint_max_error_cm", "{:.2f}"), ("decode_ms_per_frame", "{:.3f}"), ("compile_s", "{:.1f}")]


def _print_table(rows, columns=_TABLE):
    heads = [h for h, _ in columns]
    def cell(value, fmt):  # an undefined measure (a NaN) or none at all: "-"
        return "-" if value is None or (isinstance(value, float) and not math.isfinite(value)) else shown(fmt.format(value))

    cells = [[cell(r.get(h), fmt) for h, fmt in columns] for r in rows]
    widths = [max([len(h)] + [len(c[i]) for c in cells]) for i, h in enumerate(heads)]
    print("  ".join(h.ljust(w) for h, w in zip(heads, widths)))
    for c in cells:
        print("  ".join(x.ljust(w) for x, w in zip(c, widths)))


def _eval(args) -> int:
    from .api import evaluate

    _targets(args)
    files = [_input(path) for path in args.files]
    skeleton = _skeleton(args, files)
    plot = _output(args.plot, args.force, (*files, skeleton), "eval --plot") if args.plot else None
    rows = []
    settings, fixed = _settings(args)
    progress = _progress_bar(args, "eval", len(files))
    for i, path in enumerate(files):
        progress.update(i, note=path.name)
        motion = _load(path, skeleton, args)
        overrides = {f: getattr(settings, f) for f in fixed}
        row = {"file": str(path)}
        with _about(path):
                row.update(evaluate(motion, representation=args.representation,
                                on_trial=_trial_note(progress, f"{path.name}: "), **_targets(args), **overrides))
        rows.append(row)
        if args.json:
            progress.print(_json_line(row))
    progress.update(len(files), note="done")
    progress.close()
    if not args.json:
        _print_table(rows)
    if plot is not None:
        from .plotting import rate_distortion_figure

        rate_distortion_figure(_load(files[0], skeleton, args), plot, force=args.force)
        print(f"rate-distortion picture written to {plot}")
    return 0


class _MadeFolder:
    """An output folder as a many-output verb makes it: :meth:`make` creates what is missing of
    it, :meth:`undo` removes the files given and then each folder it made that is left empty, so
    that a call that fails leaves nothing behind."""

    def __init__(self, folder: Path):
        self.folder, self.made = Path(folder), []

    def make(self) -> None:
        missing, p = [], self.folder
        while not os.path.lexists(p) and p.parent != p:
            missing.append(p)
            p = p.parent
        self.folder.mkdir(parents=True, exist_ok=True)  # checked by _check_folder: it can be made
        self.made = missing  # innermost first

    def undo(self, files=()) -> None:
        for f in files:
            with contextlib.suppress(OSError):
                os.unlink(f)
        for folder in self.made:
            try:
                folder.rmdir()  # only if empty: a file someone put there meanwhile stays
            except OSError:
                break
        self.made = []


def _check_folder(folder: Path, outputs, force: bool, inputs, verb: str | None = None) -> None:
    """Checks of an output folder before the work: a writable folder whose ``outputs`` can be
    written (see :func:`_output`), or one that can be made (it is made when the work starts)."""
    from .io import check_output

    if os.path.lexists(folder):
        if not folder.is_dir():
            raise JaxmocError(f"{folder}: not a directory (it names the folder to write into)")
        for f in outputs:
            _output(f, force, inputs, verb)
        return
    top = folder  # the outermost missing folder is created in an existing, writable one
    while not os.path.lexists(top.parent) and top.parent != top:
        top = top.parent
    check_output(top, force=False, inputs=inputs)


#: The file ``jaxmoc demo`` leaves in its output folder: a later demo may rewrite its outputs there.
DEMO_MARKER = ".jaxmoc-demo"


def _demo(args) -> int:
    from .codec import decode
    from .api import evaluate
    from .io import atomic_write, load, sample_path, save

    from .api import check_target_values

    check_target_values(target_distortion=args.target_distortion)
    folder = Path(args.output)
    source = sample_path("walk")
    jmoc = folder / "131_02_walk.jmoc"
    bvh = folder / "131_02_walk_decoded.bvh"
    marker = folder / DEMO_MARKER
    # the demo owns a folder it made (its marker inside): a second demo rewrites its own two files
    force = args.force or (marker.is_file() and not marker.is_symlink())
    _check_folder(folder, (jmoc, bvh), force, (source,))
    made = not os.path.lexists(folder)
    motion = load(source)
    print(f"sample: {source} (CMU 131_02, {motion.num_frames} frames; data from mocap.cs.cmu.edu)")
    print(f"compressing with rate control to distortion <= {args.target_distortion} ...", flush=True)
    from .rate import choose_settings

    start = time.perf_counter()
    progress = _progress_bar(args, "rate control")
    chosen = choose_settings(motion, args.target_distortion, None, on_trial=_trial_note(progress))
    progress.close()
    folder.mkdir(parents=True, exist_ok=True)
    if made:  # a folder of the user's given with --output stays theirs
        atomic_write(marker, "made by jaxmoc demo: the next demo rewrites its files here\n", inputs=(source,))
    atomic_write(jmoc, chosen.encoded.data, force=force, inputs=(source,))
    print(f"  chose k = {chosen.encoded.settings.geodesics}, {chosen.encoded.settings.end_joints} end joints, "
          f"{chosen.encoded.settings.drop_levels} dropped levels, steps {chosen.encoded.settings.position_step_cm:.2f} cm / "
          f"{chosen.encoded.settings.rotation_step_deg:.2f} deg "
          f"({len(chosen.trials)} trials, {sum(t['decoded'] for t in chosen.trials)} decoded, {time.perf_counter() - start:.1f} s)")
    decoded = decode(chosen.encoded.data, jmoc)
    save(decoded.motion, bvh, force=force, inputs=(source,))
    print(f"wrote {jmoc} ({len(chosen.encoded.data)} bytes) and {bvh}")
    s = chosen.encoded.settings
    row = {"file": source.name}
    row.update(evaluate(motion, s))
    _print_table([row])
    return 0


#: The largest offset an edit may move by, cm (a kilometre: anything more is a typing slip).
MAX_EDIT_CM = 1e5


def _edit_offset_cm(flag: str, values) -> list[float]:
    """``DX DY DZ`` of an edit flag as finite numbers of cm within :data:`MAX_EDIT_CM`."""
    out = []
    for value in values:
        try:
            number = float(value)
        except ValueError:
            raise JaxmocError(f"{flag} {' '.join(map(str, values))}: {value!r} is not a number (cm)") from None
        if not (math.isfinite(number) and abs(number) <= MAX_EDIT_CM):
            raise JaxmocError(f"{flag} {' '.join(map(str, values))}: {value} cm is out of range "
                              f"(a finite number within ±{MAX_EDIT_CM:.0f} cm)")
        out.append(number)
    return out


def _edit(args) -> int:
    from . import editing

    if not (args.pin_feet or args.move or args.offset_root):
        raise JaxmocError("no edit given: use --pin-feet, --move NAME DX DY DZ or --offset-root DX DY DZ")
    moves = [(name, _edit_offset_cm(f"--move {name}", values)) for name, *values in args.move or []]
    root_offset = _edit_offset_cm("--offset-root", args.offset_root) if args.offset_root else None
    if isinstance(args.blend, bool) or args.blend < 0:
        raise JaxmocError(f"--blend must be a whole number of frames >= 0, got {args.blend}")
    source = _input(args.input)
    out = _output(args.output, args.force, (source,), "edit")
    with _about(source):
        return _edited(args, editing, source, out, moves, root_offset)


def _edited(args, editing, source: Path, out: Path, moves, root_offset) -> int:
    from .codec import read, read_sections
    from .io import atomic_write, read_input_bytes, save

    data = read_input_bytes(source)  # read once: its header picks the path
    _, meta = read_sections(data, source)
    if meta.get("representation") == "bounded":
        return _edited_bounded(args, editing, source, out, moves, root_offset, data, meta)
    if args.max_error_cm is not None:
        raise JaxmocError(f"{source}: a PGA/IK file is edited through its trajectories and written with its own "
                          "settings; --max-error-cm is for error-bounded files")
    stored = read(data, source)
    _require_asf(stored.meta, source, out)
    cm = stored.skeleton.cm_per_unit
    frames = tuple(args.frames) if args.frames else None
    for name, offset in moves:
        stored = editing.move_end_joint(stored, name, [v / cm for v in offset], frames, args.blend)
    if root_offset is not None:
        stored = editing.offset_root(stored, [v / cm for v in root_offset], frames, args.blend)
    if args.pin_feet:
        stored = editing.pin_feet(stored)
    if out.suffix.lower() == ".jmoc":
        atomic_write(out, editing.to_jmoc(stored), force=args.force, inputs=(source,))
        written = [out]
    else:
        written = save(editing.apply(stored), out, force=args.force, inputs=(source,))
    print(f"{args.input} -> {', '.join(map(str, written))}")
    return 0


def _edited_bounded(args, editing, source: Path, out: Path, moves, root_offset, data: bytes, meta: dict) -> int:
    """``edit`` of an error-bounded file: the decoded motion edited by IK on the edited joints'
    chains, written as BVH/AMC, or encoded again at the file's bound (or ``--max-error-cm``)."""
    from .codec import decode
    from .io import atomic_write, save

    _require_asf(meta, source, out)
    cm = float(meta["cm_per_unit"])
    edit = editing.MotionEdit(moves=tuple((name, tuple(v / cm for v in offset)) for name, offset in moves),
                              root_offset=None if root_offset is None else tuple(v / cm for v in root_offset),
                              frames=tuple(args.frames) if args.frames else None, blend=args.blend,
                              pin_feet=args.pin_feet)
    if args.max_error_cm is not None:
        from .api import check_target_values

        check_target_values(max_error_cm=args.max_error_cm)
        if out.suffix.lower() != ".jmoc":
            raise JaxmocError(f"{out}: --max-error-cm is the bound of a .jmoc written again; a {out.suffix} output "
                              "is the edited motion itself")
    if out.suffix.lower() != ".jmoc":
        written = save(editing.edit_motion(decode(data, source).motion, edit), out, force=args.force, inputs=(source,))
        print(f"{args.input} -> {', '.join(map(str, written))}: error-bounded, edited by IK on the edited joints' chains")
        return 0
    edited, report = editing.edit_bounded(data, edit, args.max_error_cm, source)
    atomic_write(out, edited, force=args.force, inputs=(source,))
    print(f"{args.input} -> {out}: error-bounded, every point within {report['bound_cm']:g} cm of the edited motion "
          f"(measured {report['measured_max_error_cm']:.4g} cm); {report['bytes_before']} -> {report['bytes_after']} "
          f"bytes; feet slide on the ground {report['foot_slide_cm_per_s_before']:.2f} -> "
          f"{report['foot_slide_cm_per_s_after']:.2f} cm/s")
    return 0


def _view(args) -> int:
    from .viewer import view

    source = _input(args.input)
    compare = _input(args.compare) if args.compare else None
    skeleton = _skeleton(args, [source] + ([compare] if compare else []))
    inputs = tuple(p for p in (source, compare, skeleton) if p is not None)
    out = _output(args.output or f"{source.stem}.html", args.force, inputs, "view")
    frames = tuple(args.frames) if args.frames else None
    page = view(source, compare, skeleton=skeleton, frames=frames, title=args.title,  # validated before it is written
                error_scale_cm=args.error_scale, **_reading(args))
    page.save(out, args.force, inputs=inputs)
    which = f"frames {frames[0]}..{frames[1] - 1}" if frames else "all frames"
    against = f" against {compare}" if compare else ""
    print(f"{source}{against} -> {out}: {out.stat().st_size} bytes, {which}; open it in a browser (works offline)")
    return 0


def _motion_files(paths) -> list[Path]:
    """The motion files among ``paths``: files as given, folders searched (recursively) for
    ``.bvh`` and ``.amc`` files, in name order."""
    found = []
    for given in paths:
        path = Path(given)
        if path.is_dir():
            inside = sorted(p for p in path.rglob("*") if p.is_file() and p.suffix.lower() in (".bvh", ".amc"))
            if not inside:
                raise JaxmocError(f"{path}: no .bvh or .amc files in this folder")
            found += inside
        else:
            found.append(_input(path))
    return found


def _pack(args) -> int:
    from .cache import cache_dir
    from .io import find_asf
    from .library import check_clip_name, clip_name
    from .packing import PackJob, check_parts_folder, pack, parts_folder, require_dask

    _targets(args)  # checked before the parts folder or a cluster exists
    sources = _motion_files(args.inputs)
    skeleton = _skeleton(args, sources)
    out = _output(args.output, args.force, (*sources, skeleton), "pack")
    check_parts_folder(out)
    if args.workers is not None and args.workers < 0:
        raise JaxmocError(f"--workers must be 0 (this process) or more, got {args.workers}")
    names = [clip_name(source) for source in sources]  # the files' stems: two alike would collide in the library
    for source, name in zip(sources, names):
        if (why := check_clip_name(name)) is not None:
            raise JaxmocError(f"{source}: {why}")
    _refuse_clashes(sources, names, [f"its clip name {name!r} is also" for name in names])
    if args.workers is not None and args.scheduler:
        raise JaxmocError("give --workers (a local cluster) or --scheduler (an existing one), not both")
    settings, fixed = _settings(args)
    targets = (args.target_distortion, args.max_error_cm, args.max_end_joint_error_cm)

    def skeleton_of(source: Path) -> str | None:  # every ASF named, so that the parts' keys cover it
        if source.suffix.lower() != ".amc":
            return None
        return str((skeleton or find_asf(source)).resolve())

    reading = _reading(args)
    jobs = [PackJob(name, str(p.resolve()), skeleton_of(p), settings, frozenset(fixed), args.representation, targets,
                    **reading) for p, name in zip(sources, names)]
    import importlib.util

    workers = args.workers
    if workers is None:  # by default, a worker process per core where Dask is installed
        workers = 0 if args.scheduler or importlib.util.find_spec("distributed") is None else (os.cpu_count() or 1)
    if workers or args.scheduler:
        require_dask()
    progress = _progress_bar(args, "pack", len(jobs))

    def on_clip(job, resumed):  # one more clip done
        progress.update(note=f"{job.name}{' (resumed)' if resumed else ''}")

    def on_fit(round_):
        progress.update(progress.done, note=f"fitting shared pose models, round {round_}")

    result = pack(jobs, out, workers=workers, scheduler=args.scheduler, cache=str(Path(cache_dir()).resolve()), force=args.force,
                  inputs=(*sources, skeleton), on_clip=on_clip, pose_model=args.pose_model, on_fit=on_fit)
    progress.close()
    where = f"on {args.scheduler}" if args.scheduler else (f"{workers} workers" if workers else "in this process")
    resumed = f", {result['resumed']} resumed from {parts_folder(out)}" if result["resumed"] else ""
    models = ""
    if result["models"]:
        saved = f" ({result['model_saved']} bytes saved)" if result["model_saved"] is not None else ""
        models = (f", {result['models']} shared pose model{'s' * (result['models'] != 1)} used by "
                  f"{result['model_clips']} clips{saved}")
    single = f" (their single .jmoc files: {result['single_bytes']} bytes)" if result["single_bytes"] is not None else ""
    print(f"{out}: {result['clips']} clips, {result['bytes']} bytes{single}{models}, {where}{resumed}")
    return 0


def _ls(args) -> int:
    from .library import Library

    with Library(_input(args.library)) as lib:
        rows = []
        for name in lib.names:
            c = lib.info(name)
            rows.append({"name": c.name, "source": c.source, "format": c.format, "representation": c.representation,
                         "frames": c.frames, "frame_rate": c.frame_rate, "skeleton": c.skeleton, "model": c.model,
                         "bytes": c.length})
    if args.json:
        for row in rows:
            print(json.dumps(row))
        return 0
    for row in rows:
        row["pose model"] = "-" if row["representation"] != "pga" else ("own" if row["model"] is None else f"shared {row['model']}")
    _print_table(rows, [("name", "{}"), ("frames", "{}"), ("frame_rate", "{:.4g}"), ("representation", "{}"),
                        ("skeleton", "{}"), ("pose model", "{}"), ("bytes", "{}"), ("source", "{}")])
    return 0


def _unpack(args) -> int:
    from .io import save
    from .library import Library

    source = _input(args.library)
    with Library(source) as lib:
        names = list(dict.fromkeys(args.clip)) if args.clip else lib.names  # each clip once
        infos = [lib.info(name) for name in names]  # every name checked before any work
        if args.frames:
            from .codec.bounded import check_frames

            for c in infos:
                check_frames(args.frames, c.frames)
        folder = Path(args.output_dir)
        outputs = [folder / (c.name + (".amc" if c.format == "asf" else ".bvh")) for c in infos]
        _check_folder(folder, outputs, args.force, (source,), "decompress")
        for c in infos:  # every clip's bytes, index entry and header checked before anything is written
            lib.check(c.name)
        made = _MadeFolder(folder)
        made.make()
        progress = _progress_bar(args, "unpack", len(infos))
        new_files = []  # what this call wrote where nothing was: removed if a later clip fails
        try:
            for i, (c, out) in enumerate(zip(infos, outputs)):
                progress.update(i, note=c.name)
                decoded = lib.decode(c.name, tuple(args.frames) if args.frames else None)
                existed = {p for p in (out, out.with_suffix(".asf")) if os.path.lexists(p)}
                written = save(decoded.motion, out, force=args.force, inputs=(source,))
                new_files += [p for p in written if p not in existed]
                progress.print(f"{c.name} -> {', '.join(map(str, written))}: {decoded.motion.num_frames} frames")
        except BaseException:
            progress.clear()
            made.undo(new_files)
            raise
        progress.update(len(infos), note="done")
        progress.close()
    return 0


def _info_jmoc(path) -> None:
    from .codec import describe_file

    print(describe_file(path))


def _info(args) -> int:
    files = [_input(path) for path in args.files]
    skeleton = _skeleton(args, files)
    for path in files:
        if path.suffix.lower() == ".jmoc":
            _info_jmoc(path)
            continue
        m = _load(path, skeleton, args)
        s = m.skeleton
        print(f"{path}")
        print(f"  format      {s.source_format}")
        print(f"  frames      {m.num_frames} at {m.frame_rate:.3f} fps ({m.duration:.2f} s)")
        print(f"  joints      {s.num_joints} ({len(s.end_sites)} End Sites, {s.num_points} points)")
        print(f"  channels    {s.num_channels}")
        print(f"  unit        {_unit_note(m, args)}")
        print(f"  height      {s.height():.4g} units = {s.height() * s.cm_per_unit:.1f} cm")
        if args.joints:
            for j, name in enumerate(s.names):
                parent = s.names[s.parents[j]] if s.parents[j] >= 0 else "-"
                print(f"    {j:3d} {name:<20} parent {parent:<20} {' '.join(s.channels[j])}")
    return 0


def _add_read_flags(p):
    """How a verb that reads BVH or AMC files reads them: the unit, and strictness."""
    from .skeleton import UNITS

    unit = p.add_mutually_exclusive_group()
    unit.add_argument("--unit", choices=tuple(UNITS), help="the motion files' unit (default: guessed from the "
                                                           "skeleton's height; cmu is the CMU database's 5.64 cm)")
    unit.add_argument("--cm-per-unit", type=float, metavar="X", help="centimetres per file unit (instead of --unit)")
    p.add_argument("--strict", action="store_true",
                   help="refuse a BVH whose Frames: count disagrees with its frame lines, trailing lines that are "
                        "not frames, and text that is not UTF-8 (default: read them, with a warning)")


def _add_run_flags(p):
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress line on the terminal")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jaxmoc", description="Motion-capture compression with PGA and IK.")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("info", help="describe motion files (BVH, AMC) or .jmoc files")
    p.add_argument("files", nargs="+")
    p.add_argument("--skeleton", help="ASF skeleton for AMC files")
    p.add_argument("--joints", action="store_true", help="list every joint")
    _add_read_flags(p)
    p.set_defaults(run=_info)

    p = sub.add_parser("compress", help="compress BVH or AMC files to .jmoc: IN OUT, or IN... --output-dir DIR")
    p.add_argument("paths", nargs="+", metavar="PATH", help="IN.bvh|IN.amc OUT.jmoc, or inputs with --output-dir")
    p.add_argument("--output-dir", "-O", metavar="DIR", help="write each input's DIR/NAME.jmoc (one process for all)")
    _add_codec_flags(p)
    _add_run_flags(p)
    p.set_defaults(run=_compress)

    p = sub.add_parser("decompress", help="decode .jmoc files to BVH (or AMC + ASF when the source was AMC)")
    p.add_argument("paths", nargs="+", metavar="PATH", help="IN.jmoc OUT.bvh|OUT.amc, or inputs with --output-dir")
    p.add_argument("--output-dir", "-O", metavar="DIR",
                   help="write each input's DIR/NAME.bvh (or .amc + .asf for AMC sources)")
    p.add_argument("--frames", nargs=2, type=int, metavar=("START", "STOP"),
                   help="decode frames START..STOP-1 only (an error-bounded file computes only what they need)")
    _add_run_flags(p)
    p.set_defaults(run=_decompress)

    p = sub.add_parser("eval", help="compress + decompress in memory and print every measure")
    p.add_argument("files", nargs="+")
    _add_codec_flags(p)
    p.add_argument("--json", action="store_true", help="one JSON object per file")
    p.add_argument("--plot", metavar="OUT.png", help="also write the rate-distortion picture of the first file")
    p.add_argument("--force", action="store_true", help="overwrite the plot")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress line on the terminal")
    p.set_defaults(run=_eval)

    p = sub.add_parser("edit", help="edit a .jmoc: through its stored trajectories (PGA/IK), or its decoded motion "
                                    "by IK on the edited joints' chains (error-bounded); writes .jmoc, .bvh or .amc")
    p.add_argument("input")
    p.add_argument("output")
    p.add_argument("--pin-feet", action="store_true", help="hold each foot still while it is on the ground")
    p.add_argument("--move", nargs=4, action="append", metavar=("NAME", "DX", "DY", "DZ"),
                   help="translate an end joint's path by DX DY DZ cm (over --frames)")
    p.add_argument("--offset-root", nargs=3, metavar=("DX", "DY", "DZ"), help="move the whole body, cm")
    p.add_argument("--frames", nargs=2, type=int, metavar=("START", "STOP"), help="frame range of --move/--offset-root")
    p.add_argument("--blend", type=int, default=10, help="frames to ease in and out of the range (default 10)")
    p.add_argument("--max-error-cm", type=float, metavar="CM",
                   help="an error-bounded file: the bound it is encoded again at (default: its own)")
    p.add_argument("--force", action="store_true", help="overwrite the output")
    p.set_defaults(run=_edit)

    p = sub.add_parser("view", help="write a self-contained HTML page that plays a motion in 3D "
                                    "(with --compare, beside its original, bones coloured by error)")
    p.add_argument("input", metavar="FILE", help="a .jmoc (decoded for the page), .bvh or .amc")
    p.add_argument("--compare", metavar="ORIGINAL", help="the motion FILE was made from (.bvh or .amc): shown beside it, "
                                                         "errors coloured")
    p.add_argument("--output", "-o", metavar="PAGE.html", help="the page to write (default: FILE's name with .html, here)")
    p.add_argument("--skeleton", help="ASF skeleton for AMC files (default: the ASF beside the AMC)")
    p.add_argument("--frames", nargs=2, type=int, metavar=("START", "STOP"), help="show frames START..STOP-1 only")
    p.add_argument("--error-scale", type=float, metavar="CM",
                   help="error at the top of the colour scale (default: the largest, rounded up)")
    p.add_argument("--title", help="the page's title (default: FILE's name)")
    _add_read_flags(p)
    p.add_argument("--force", action="store_true", help="overwrite the page")
    p.set_defaults(run=_view)

    p = sub.add_parser("pack", help="compress motion files (or folders of them) into one .jmlib library")
    p.add_argument("inputs", nargs="+", metavar="DIR|FILE", help="BVH/AMC files, or folders searched for them")
    p.add_argument("--output", "-o", required=True, metavar="LIB.jmlib", help="the library to write")
    p.add_argument("--workers", type=int, metavar="N",
                   help="compress on a local Dask cluster of N worker processes (0: in this process; "
                        "default: one per core where Dask is installed)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="compress on the Dask cluster at ADDRESS (tcp://HOST:PORT)")
    p.add_argument("--pose-model", choices=("auto", "clip", "shared"), default="auto",
                   help="PGA clips of one hierarchy share a pose model fitted on them all: 'auto' where it makes the "
                        "library smaller at the targets (without a target: never), 'shared' for every clip of a "
                        "family of two or more, 'clip' never (default auto)")
    _add_codec_flags(p)
    _add_run_flags(p)
    p.set_defaults(run=_pack)

    p = sub.add_parser("ls", help="list the clips of a .jmlib library")
    p.add_argument("library", metavar="LIB.jmlib")
    p.add_argument("--json", action="store_true", help="one JSON object per clip")
    p.set_defaults(run=_ls)

    p = sub.add_parser("unpack", help="decode clips of a .jmlib library to BVH (or AMC + ASF for AMC sources)")
    p.add_argument("library", metavar="LIB.jmlib")
    p.add_argument("--clip", action="append", metavar="NAME", help="a clip to decode (repeat it; default: all)")
    p.add_argument("--frames", nargs=2, type=int, metavar=("START", "STOP"), help="decode frames START..STOP-1 only")
    p.add_argument("--output-dir", "-O", required=True, metavar="DIR", help="write DIR/NAME.bvh (or .amc + .asf)")
    _add_run_flags(p)
    p.set_defaults(run=_unpack)

    p = sub.add_parser("demo", help="the main job on the bundled sample: compress, decode, measure")
    p.add_argument("--output", default="jaxmoc-demo", help="folder for the .jmoc and decoded .bvh (default jaxmoc-demo)")
    p.add_argument("--target-distortion", type=float, default=5.1, help="distortion target (default 5.1, the paper's)")
    _add_run_flags(p)
    p.set_defaults(run=_demo)
    return parser


def _on_interrupt(signum, frame):
    if INTERRUPTED.is_set():  # a second Ctrl-C: stop now (every output is written atomically: none is half-made)
        exit_interrupted()
    INTERRUPTED.set()  # kept even where the exception below is swallowed (see jaxmoc.errors)
    raise KeyboardInterrupt


def _unraisable(hook):
    """A ``sys.unraisablehook`` that drops the interrupts Python swallowed (in a garbage collector's
    callback, say): :data:`INTERRUPTED` keeps them, and the next write or trial acts on them."""
    def drop_interrupts(unraisable):
        if not isinstance(unraisable.exc_value, KeyboardInterrupt):
            hook(unraisable)
    return drop_interrupts


def main(argv: list[str] | None = None) -> int:
    """Run the command line on ``argv``; the exit status: 0, 2 (an error, one line on stderr) or 130 (Ctrl-C)."""
    import signal

    INTERRUPTED.clear()
    previous, hook = None, sys.unraisablehook
    in_main_thread = threading.current_thread() is threading.main_thread()
    if in_main_thread:  # until the heavy imports are done, Ctrl-C stops at once: an interrupt inside an
        previous = signal.signal(signal.SIGINT, exit_interrupted)  # extension's import becomes a traceback
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        import jax  # noqa: F401  (and NumPy: what every verb imports, whose import an interrupt would break)

        if in_main_thread:
            signal.signal(signal.SIGINT, _on_interrupt)
            sys.unraisablehook = _unraisable(hook)
        if args.command not in ("info", "ls"):
            enable_compilation_cache()
        with warnings.catch_warnings(record=True) as read_leniently:  # numpy's overflow warnings would break
            warnings.simplefilter("ignore", RuntimeWarning)             # the one-line contract
            warnings.simplefilter("always", MotionFormatWarning)  # every file's, each time
            code = args.run(args)
        check_interrupted()
        # what was read leniently, one line each, once the verb has run (a refusal stays one line)
        said = set()  # a file read twice (an ASF for each of its AMCs, a plot's clip) warns once
        for caught in read_leniently:
            line = f"jaxmoc: warning: {_one_line(str(caught.message))}"
            if issubclass(caught.category, MotionFormatWarning) and line not in said:
                said.add(line)
                print(line, file=sys.stderr)
        return code
    except BaseException as e:
        # an interrupt may surface as another exception (an extension module's import fails on it)
        if isinstance(e, KeyboardInterrupt) or INTERRUPTED.is_set():
            print("jaxmoc: interrupted", file=sys.stderr)
            return 130
        if not isinstance(e, (JaxmocError, OSError, MemoryError)):
            raise
        if isinstance(e, MemoryError):
            e = JaxmocError(f"out of memory{': ' + str(e) if str(e) else ''}")
        print(_error_line(e), file=sys.stderr)
        return 2
    finally:
        INTERRUPTED.clear()  # a later call in this process starts afresh
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
            sys.unraisablehook = hook


if __name__ == "__main__":
    sys.exit(main())
