"""The ``jaxmoc`` command line: a thin shell over the library.

Every error jaxmoc raises on purpose is printed as one line on stderr with exit status 2; no
traceback, and no output file is left half-written.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

from .errors import JaxmocError

__all__ = ["main"]


def enable_compilation_cache() -> str:
    """Turn on JAX's persistent compilation cache (``$JAXMOC_CACHE``, else ``~/.cache/jaxmoc/xla``).

    The IK solve takes seconds to compile; cached, later runs only trace it.
    """
    import jax

    path = os.environ.get("JAXMOC_CACHE") or str(Path.home() / ".cache" / "jaxmoc" / "xla")
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return path


def _progress(message: str) -> None:
    if sys.stderr.isatty():
        print(f"jaxmoc: {message}", file=sys.stderr, flush=True)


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
    p.add_argument("--target-distortion", type=float, metavar="D",
                   help="rate control: smallest file with distortion d <= D (DESIGN.md metric)")
    p.add_argument("--max-error-cm", type=float, metavar="CM", help="rate control: end-joint max error <= CM")
    p.add_argument("--geodesics", "-k", type=int, metavar="K", help="principal geodesics of the pose model (default 12)")
    p.add_argument("--drop-levels", type=int, metavar="L", help="finest pyramid levels to drop (default 0)")
    p.add_argument("--levels", type=int, metavar="L", help="pyramid levels (default: all but the last two)")
    p.add_argument("--step", type=float, metavar="CM", help="end-joint (and root) position step in cm (default 0.5)")
    p.add_argument("--root-step", type=float, metavar="CM", help="root position step in cm")
    p.add_argument("--rotation-step", type=float, metavar="DEG", help="root rotation step in degrees (default 0.5)")
    p.add_argument("--end-joints", metavar="SET", help="'merged' (default), 'leaves', or comma-separated point names")
    p.add_argument("--form", choices=("sum", "product"), help="pose map: exp of sum (default) or the paper's product")


def _compress_motion(motion, args):
    from .codec import encode
    from .rate import choose_settings

    settings, fixed = _settings(args)
    if args.target_distortion is not None or args.max_error_cm is not None:
        _progress("rate control: searching settings (each trial is a real decode)")
        return choose_settings(motion, args.target_distortion, args.max_error_cm, settings, fixed).encoded
    return encode(motion, settings)


def _compress(args) -> int:
    from .io import atomic_write, load

    out = Path(args.output)
    if out.exists() and not args.force:
        raise JaxmocError(f"{out}: file exists; pass --force to overwrite it")
    _progress(f"reading {args.input}")
    motion = load(args.input, args.skeleton)
    encoded = _compress_motion(motion, args)
    atomic_write(out, encoded.data, force=args.force)
    from .metrics import compression_ratio

    ratio = compression_ratio(motion.num_frames, motion.skeleton.num_channels, len(encoded.data))
    print(f"{args.input} -> {out}: {len(encoded.data)} bytes, ratio {ratio:.1f}:1, k = {encoded.settings.geodesics}")
    return 0


def _decompress(args) -> int:
    from .codec import decode
    from .io import save

    out = Path(args.output)
    if out.exists() and not args.force:
        raise JaxmocError(f"{out}: file exists; pass --force to overwrite it")
    path = Path(args.input)
    if not path.exists():
        raise JaxmocError(f"{path}: no such file")
    _progress(f"decoding {path} (the first run compiles the IK solve)")
    decoded = decode(path.read_bytes(), path)
    written = save(decoded.motion, out, force=args.force)
    print(f"{path} -> {', '.join(map(str, written))}: {decoded.motion.num_frames} frames in {decoded.decode_s:.2f} s")
    return 0


_TABLE = [("file", "{}"), ("frames", "{}"), ("geodesics", "{}"), ("ratio", "{:.1f}"), ("compressed_bytes", "{}"),
          ("distortion", "{:.2f}"), ("mean_error_cm", "{:.2f}"), ("max_error_cm", "{:.2f}"),
          ("end_joint_max_error_cm", "{:.2f}"), ("decode_ms_per_frame", "{:.3f}"), ("compile_s", "{:.1f}")]


def _print_table(rows):
    heads = [h for h, _ in _TABLE]
    cells = [[fmt.format(r[h]) if r.get(h) is not None else "-" for h, fmt in _TABLE] for r in rows]
    widths = [max(len(h), *(len(c[i]) for c in cells)) for i, h in enumerate(heads)]
    print("  ".join(h.ljust(w) for h, w in zip(heads, widths)))
    for c in cells:
        print("  ".join(x.ljust(w) for x, w in zip(c, widths)))


def _eval(args) -> int:
    from .evaluation import evaluate
    from .io import load

    rows = []
    settings, fixed = _settings(args)
    for path in args.files:
        _progress(f"evaluating {path}")
        motion = load(path, args.skeleton)
        overrides = {f: getattr(settings, f) for f in fixed}
        row = {"file": str(path)}
        row.update(evaluate(motion, target_distortion=args.target_distortion, max_error_cm=args.max_error_cm,
                            **overrides))
        rows.append(row)
        if args.json:
            print(json.dumps(row), flush=True)
    if not args.json:
        _print_table(rows)
    if args.plot:
        from .plotting import rate_distortion_figure

        rate_distortion_figure(load(args.files[0], args.skeleton), args.plot, force=args.force)
        print(f"rate-distortion picture written to {args.plot}")
    return 0


def _demo(args) -> int:
    from .codec import decode
    from .evaluation import evaluate
    from .io import atomic_write, load, sample_path, save

    folder = Path(args.output)
    folder.mkdir(parents=True, exist_ok=True)
    source = sample_path("walk")
    motion = load(source)
    jmoc = folder / "131_02_walk.jmoc"
    bvh = folder / "131_02_walk_decoded.bvh"
    for f in (jmoc, bvh):
        if f.exists() and not args.force:
            raise JaxmocError(f"{f}: file exists; pass --force to overwrite it")
    print(f"sample: {source} (CMU 131_02, {motion.num_frames} frames; data from mocap.cs.cmu.edu)")
    print(f"compressing with rate control to distortion <= {args.target_distortion} ...", flush=True)
    from .rate import choose_settings

    start = time.perf_counter()
    chosen = choose_settings(motion, args.target_distortion, None)
    atomic_write(jmoc, chosen.encoded.data, force=args.force)
    print(f"  chose k = {chosen.encoded.settings.geodesics}, {chosen.encoded.settings.end_joints} end joints, "
          f"{chosen.encoded.settings.drop_levels} dropped levels, steps {chosen.encoded.settings.position_step_cm:.2f} cm / "
          f"{chosen.encoded.settings.rotation_step_deg:.2f} deg "
          f"({len(chosen.trials)} trial decodes, {time.perf_counter() - start:.1f} s)")
    decoded = decode(chosen.encoded.data, jmoc)
    save(decoded.motion, bvh, force=args.force)
    print(f"wrote {jmoc} ({len(chosen.encoded.data)} bytes) and {bvh}")
    s = chosen.encoded.settings
    row = {"file": source.name}
    row.update(evaluate(motion, s))
    _print_table([row])
    return 0


def _edit(args) -> int:
    from . import editing
    from .io import atomic_write, save

    out = Path(args.output)
    if out.exists() and not args.force:
        raise JaxmocError(f"{out}: file exists; pass --force to overwrite it")
    stored = editing.load(args.input)
    if not (args.pin_feet or args.move or args.offset_root):
        raise JaxmocError("no edit given: use --pin-feet, --move NAME DX DY DZ or --offset-root DX DY DZ")
    cm = stored.skeleton.cm_per_unit
    frames = tuple(args.frames) if args.frames else None
    for name, dx, dy, dz in args.move or []:
        offset = [float(dx) / cm, float(dy) / cm, float(dz) / cm]
        stored = editing.move_end_joint(stored, name, offset, frames, args.blend)
    if args.offset_root:
        stored = editing.offset_root(stored, [v / cm for v in args.offset_root], frames, args.blend)
    if args.pin_feet:
        stored = editing.pin_feet(stored)
    if out.suffix.lower() == ".jmoc":
        atomic_write(out, editing.to_jmoc(stored), force=args.force)
        written = [out]
    else:
        written = save(editing.apply(stored), out, force=args.force)
    print(f"{args.input} -> {', '.join(map(str, written))}")
    return 0


def _info_jmoc(path) -> None:
    from .codec import describe_file

    print(describe_file(path))


def _info(args) -> int:
    from .io import load

    for path in args.files:
        if str(path).endswith(".jmoc"):
            if not Path(path).exists():
                raise JaxmocError(f"{path}: no such file")
            _info_jmoc(path)
            continue
        m = load(path, args.skeleton)
        s = m.skeleton
        print(f"{path}")
        print(f"  format      {s.source_format}")
        print(f"  frames      {m.num_frames} at {m.frame_rate:.3f} fps ({m.duration:.2f} s)")
        print(f"  joints      {s.num_joints} ({len(s.end_sites)} End Sites, {s.num_points} points)")
        print(f"  channels    {s.num_channels}")
        print(f"  unit        {s.cm_per_unit:.4g} cm per file unit; height {s.height():.4g} units "
              f"= {s.height() * s.cm_per_unit:.1f} cm")
        if args.joints:
            for j, name in enumerate(s.names):
                parent = s.names[s.parents[j]] if s.parents[j] >= 0 else "-"
                print(f"    {j:3d} {name:<20} parent {parent:<20} {' '.join(s.channels[j])}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jaxmoc", description="Motion-capture compression with PGA and IK.")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("info", help="describe motion files (BVH, AMC) or .jmoc files")
    p.add_argument("files", nargs="+")
    p.add_argument("--skeleton", help="ASF skeleton for AMC files")
    p.add_argument("--joints", action="store_true", help="list every joint")
    p.set_defaults(run=_info)

    p = sub.add_parser("compress", help="compress a BVH or AMC file to .jmoc")
    p.add_argument("input")
    p.add_argument("output")
    _add_codec_flags(p)
    p.add_argument("--force", action="store_true", help="overwrite the output")
    p.set_defaults(run=_compress)

    p = sub.add_parser("decompress", help="decode a .jmoc file to BVH (or AMC + ASF when the source was AMC)")
    p.add_argument("input")
    p.add_argument("output", help="OUT.bvh or OUT.amc")
    p.add_argument("--force", action="store_true", help="overwrite the output")
    p.set_defaults(run=_decompress)

    p = sub.add_parser("eval", help="compress + decompress in memory and print every measure")
    p.add_argument("files", nargs="+")
    _add_codec_flags(p)
    p.add_argument("--json", action="store_true", help="one JSON object per file")
    p.add_argument("--plot", metavar="OUT.png", help="also write the rate-distortion picture of the first file")
    p.add_argument("--force", action="store_true", help="overwrite the plot")
    p.set_defaults(run=_eval)

    p = sub.add_parser("edit", help="edit a .jmoc through its stored trajectories (writes .jmoc, .bvh or .amc)")
    p.add_argument("input")
    p.add_argument("output")
    p.add_argument("--pin-feet", action="store_true", help="hold each foot still while it is on the ground")
    p.add_argument("--move", nargs=4, action="append", metavar=("NAME", "DX", "DY", "DZ"),
                   help="translate an end joint's path by DX DY DZ cm (over --frames)")
    p.add_argument("--offset-root", nargs=3, type=float, metavar=("DX", "DY", "DZ"), help="move the whole body, cm")
    p.add_argument("--frames", nargs=2, type=int, metavar=("START", "STOP"), help="frame range of --move/--offset-root")
    p.add_argument("--blend", type=int, default=10, help="frames to ease in and out of the range (default 10)")
    p.add_argument("--force", action="store_true", help="overwrite the output")
    p.set_defaults(run=_edit)

    p = sub.add_parser("demo", help="the main job on the bundled sample: compress, decode, measure")
    p.add_argument("--output", default="jaxmoc-demo", help="folder for the .jmoc and decoded .bvh (default jaxmoc-demo)")
    p.add_argument("--target-distortion", type=float, default=5.1, help="distortion target (default 5.1, the paper's)")
    p.add_argument("--force", action="store_true", help="overwrite earlier demo output")
    p.set_defaults(run=_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command != "info":
            enable_compilation_cache()
        return args.run(args)
    except JaxmocError as e:
        print(f"jaxmoc: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("jaxmoc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
