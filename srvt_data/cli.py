"""Command-line tools over episode files: srvt-inspect, srvt-doctor, srvt-keyposes.

Every tool takes files or directories (a directory means its ``*.mcap`` files, sorted), prints
one line per bad file naming the file and the problem, and exits 1 when any file was bad.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from srvt_data import topics as T
from srvt_data.mcap_io import EpisodeFormatError, EpisodeReader, salvage


def command(main: Callable[..., int]) -> Callable[..., int]:
    """Console-script wrapper: a closed pipe (``| head``) ends quietly, Ctrl-C exits 130."""

    @functools.wraps(main)
    def run(argv: Sequence[str] | None = None) -> int:
        try:
            return main(argv)
        except BrokenPipeError:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
            return 1
        except KeyboardInterrupt:
            print(f"{Path(sys.argv[0]).name}: interrupted", file=sys.stderr)
            return 130

    return run


def image_size_arg(text: str) -> tuple[int, int]:
    """argparse type: ``128`` or ``HEIGHTxWIDTH`` -> (height, width)."""
    parts = text.lower().split("x")
    if len(parts) not in (1, 2) or not all(p.isdigit() and int(p) > 0 for p in parts):
        raise argparse.ArgumentTypeError(f"image size {text!r}: use N or HEIGHTxWIDTH with positive numbers, e.g. 128 or 96x128")
    return int(parts[0]), int(parts[-1])


def episode_files(paths: Sequence[str]) -> list[Path]:
    """Expand directories to their ``*.mcap`` files; report unfinished ``.part`` files."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(p.glob("*.mcap"))
            for part in sorted(p.glob("*.mcap.part")):
                print(f"{part}: unfinished recording (recover it with `srvt-doctor --salvage {part}`)", file=sys.stderr)
            if not found:
                print(f"{p}: no .mcap episodes in this directory", file=sys.stderr)
            out += found
        else:
            out.append(p)  # a missing file is reported by the tool that opens it
    return out


def _fmt_keyposes(kps) -> str:
    if not kps:
        return "none"
    methods = sorted({k.method for k in kps})
    idx = ", ".join(str(k.index) for k in kps[:12]) + (", ..." if len(kps) > 12 else "")
    return f"{len(kps)} ({'/'.join(methods)}) at steps [{idx}]"


def summarize(reader: EpisodeReader, show_topics: bool = False) -> str:
    """The multi-line summary that srvt-inspect prints for one episode."""
    info, meta = reader.info, reader.info.meta
    stats = reader.summary.statistics
    counts = reader.topic_counts
    duration = (stats.message_end_time - stats.message_start_time) / 1e9 if stats and stats.message_count else 0.0
    success = {True: "yes", False: "no", None: "unknown"}[meta.success]
    lines = [
        f"{reader.path}",
        f"  episode {meta.id!r}  task {meta.task}  env {meta.env or '-'}  robot {meta.robot or '-'}  source {meta.source or '-'}",
        f"  steps {meta.steps}  duration {duration:.2f} s  fps {meta.fps:g}  seed {meta.seed}  success {success}",
        f"  instruction: {info.instruction!r}",
    ]
    for cam in info.cameras.values():
        kind = "moving" if cam.extrinsic is None else "fixed"
        rgb, depth = counts.get(T.color_topic(cam.name), 0), counts.get(T.depth_topic(cam.name), 0)
        lines.append(f"  camera {cam.name}: {cam.width}x{cam.height} {kind}, {rgb} rgb / {depth} depth frames")
    lines.append(f"  key poses: {_fmt_keyposes(reader.key_poses)}")
    lines.append(f"  expert waypoints: {_fmt_keyposes(reader.expert_waypoints)}")
    if info.attachments:
        lines.append("  attachments: " + ", ".join(f"{n} ({len(d)} B)" for n, d in info.attachments.items()))
    if show_topics:
        lines += [f"  {topic:<40} {n:>8}" for topic, n in sorted(counts.items())]
    return "\n".join(lines)


@command
def inspect_main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="srvt-inspect",
        description="Summarise MCAP episodes: steps, duration, cameras, success, key poses.",
    )
    parser.add_argument("paths", nargs="+", metavar="FILE|DIR", help="episode files or directories of them")
    parser.add_argument("--topics", action="store_true", help="also list every topic with its message count")
    args = parser.parse_args(argv)
    bad = 0
    files = episode_files(args.paths)
    for path in files:
        try:
            with EpisodeReader(path) as r:
                print(summarize(r, args.topics))
        except EpisodeFormatError as e:
            print(f"srvt-inspect: {e}", file=sys.stderr)
            bad += 1
    if len(files) > 1:
        print(f"{len(files)} files, {bad} unreadable")
    return 1 if bad or not files else 0


@command
def doctor_main(argv: Sequence[str] | None = None) -> int:
    from srvt_data.doctor import check_episode

    parser = argparse.ArgumentParser(
        prog="srvt-doctor",
        description="Check episode invariants (monotonic times, one step = one time, image sizes vs "
        "camera info, finite numbers); with --salvage, recover the complete steps of a killed or "
        "truncated recording. Exit status 1 when any problem is found.",
    )
    parser.add_argument("paths", nargs="+", metavar="FILE|DIR")
    parser.add_argument("--salvage", action="store_true",
                        help="recover FILE (e.g. ep.mcap.part) up to its last complete chunk")
    parser.add_argument("-o", "--output", help="with --salvage and one FILE: where to write the recovered episode")
    parser.add_argument("--overwrite", action="store_true", help="with --salvage: replace an existing output")
    args = parser.parse_args(argv)

    if args.salvage:
        if args.output and len(args.paths) != 1:
            parser.error("--output needs exactly one FILE")
        status = 0
        for p in args.paths:
            try:
                print(salvage(p, args.output, overwrite=args.overwrite))
            except (EpisodeFormatError, FileExistsError, OSError) as e:
                print(f"srvt-doctor: {e}", file=sys.stderr)
                status = 1
        return status

    files = episode_files(args.paths)
    bad = 0
    for path in files:
        problems = check_episode(path)
        for line in problems:
            print(line)
        bad += bool(problems)
        if not problems:
            print(f"{path}: ok")
    return 1 if bad or not files else 0


@command
def keyposes_main(argv: Sequence[str] | None = None) -> int:
    from tqdm import tqdm

    from srvt_data import keyposes

    parser = argparse.ArgumentParser(
        prog="srvt-keyposes",
        description="Extract key poses and write them into each episode's /annotations/key_poses "
        "(atomic rewrite); prints the count per episode.",
    )
    parser.add_argument("paths", nargs="+", metavar="DIR|FILE")
    parser.add_argument("--method", default=keyposes.DEFAULT_METHOD, choices=sorted(keyposes.METHODS),
                        help=f"extraction method (default {keyposes.DEFAULT_METHOD})")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="override a parameter of the method's config, e.g. --set budget=0.01 "
                        "(awe: budget, variant, rot_scale, error; peract: stop_velocity, stop_buffer, ...)")
    args = parser.parse_args(argv)
    try:
        params = dict(_parse_setting(s) for s in args.set)
        keyposes.make_config(args.method, **params)
    except ValueError as e:
        parser.error(str(e))
    files = episode_files(args.paths)
    bad = 0
    for path in tqdm(files, desc="key poses", unit="episode", disable=len(files) < 2):
        try:
            kps = keyposes.annotate_episode(path, method=args.method, **params)
            tqdm.write(f"{path}: {len(kps)} key poses ({args.method}) at steps {[k.index for k in kps]}")
        except (EpisodeFormatError, ValueError) as e:
            tqdm.write(f"srvt-keyposes: {e}", file=sys.stderr)
            bad += 1
    return 1 if bad or not files else 0


def _parse_setting(text: str) -> tuple[str, object]:
    """``name=value`` with the value read as JSON when it parses (numbers, booleans), else a string."""
    import json

    name, sep, value = text.partition("=")
    if not sep or not name:
        raise ValueError(f"--set wants NAME=VALUE, got {text!r}")
    try:
        return name, json.loads(value)
    except json.JSONDecodeError:
        return name, value
