"""The ``jaxmoc`` command line: a thin shell over the library.

Every error jaxmoc raises on purpose is printed as one line on stderr with exit status 2; no
traceback, and no output file is left half-written.
"""

from __future__ import annotations

import argparse
import json
import sys

from .errors import JaxmocError

__all__ = ["main"]


def _info(args) -> int:
    from .io import load

    for path in args.files:
        if str(path).endswith(".jmoc"):
            from .codec import describe_file

            print(describe_file(path))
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
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except JaxmocError as e:
        print(f"jaxmoc: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("jaxmoc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
