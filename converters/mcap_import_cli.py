"""``srvt-convert mcap``: ROS bags and robomimic/robosuite hdf5 demos -> MCAP episodes.

    srvt-convert mcap --inspect BAG
    srvt-convert mcap --from rosbag BAG... --mapping mapping.yaml --out DIR
    srvt-convert mcap --from robomimic FILE.hdf5... --out DIR [--render agentview --size 128]

Errors are one line on stderr (exit status 1); nothing is left half-written in ``--out``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from srvt_data.cli import image_size_arg


def _names(text: str) -> tuple[str, ...]:
    return tuple(n for n in (s.strip() for s in text.split(",")) if n)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="srvt-convert mcap",
        description="Import ROS1 .bag / rosbag2 (sqlite3, mcap) / bare ROS2 .mcap recordings, or robomimic/"
                    "robosuite hdf5 demo files, as MCAP episodes.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("inputs", nargs="+", type=Path, help="bags (files or rosbag2 folders) or hdf5 files")
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--inspect", action="store_true", help="print each bag's topics and a proposed mapping")
    mode.add_argument("--from", dest="source", choices=("rosbag", "robomimic"), help="input kind")
    p.add_argument("--mapping", type=Path, help="mapping YAML (rosbag; see --inspect)")
    p.add_argument("--out", type=Path, help="folder for the episodes")
    p.add_argument("--compression", choices=("lz4", "zstd", "none"), default="lz4")
    p.add_argument("--rgb-format", choices=("raw", "png"), default="raw", help="colour images in the episode (rosbag)")
    p.add_argument("--demos", type=_names, help="comma-separated demo names (robomimic; default all)")
    p.add_argument("--render", type=_names, default=(), help="cameras to render by replay (robomimic)")
    p.add_argument("--size", type=image_size_arg, default=(128, 128), help="render size N or HEIGHTxWIDTH (robomimic)")
    p.add_argument("--render-steps", default="every", help="every, every-N or keyposes (robomimic)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def mcap_main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    from converters.mapping import MappingError
    from converters.robomimic import RobomimicError
    from converters.rosbag import BagError

    try:
        if args.inspect:
            return _inspect(args)
        if args.out is None:
            raise BagError("--out is required")
        if args.source == "rosbag":
            return _rosbag(args)
        return _robomimic(args)
    except (BagError, MappingError, RobomimicError) as e:
        print(f"srvt-convert mcap: error: {e}", file=sys.stderr)
        return 1


def _inspect(args) -> int:
    from converters.rosbag import Bag, inspect_text

    for path in args.inputs:
        with Bag(path) as bag:
            print(inspect_text(bag, progress=not args.quiet))
    return 0


def _rosbag(args) -> int:
    from converters.mapping import load_mapping
    from converters.rosbag import BagError, import_bags

    if args.mapping is None:
        raise BagError("--from rosbag needs --mapping (write one from `srvt-convert mcap --inspect BAG`)")
    mapping = load_mapping(args.mapping)
    reports = import_bags(args.inputs, mapping, args.out, compression=args.compression, rgb_format=args.rgb_format,
                          progress=not args.quiet)
    for r in reports:
        print(r)
    total = sum(len(r.episodes) for r in reports)
    print(f"wrote {total} episode(s) to {args.out}")
    return 0


def _robomimic(args) -> int:
    from converters.robomimic import RobomimicOptions, import_robomimic

    options = RobomimicOptions(demos=list(args.demos) if args.demos else None, cameras=tuple(args.render),
                               image_size=args.size, render_steps=args.render_steps, compression=args.compression)
    reports = import_robomimic(args.inputs, args.out, options, progress=not args.quiet)
    for r in reports:
        print(r)
    print(f"wrote {len(reports)} episode(s) to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(mcap_main())
