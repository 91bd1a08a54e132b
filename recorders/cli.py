"""Command lines: ``srvt-record`` (scripted demonstrations) and ``srvt-render`` (replay rendering)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from srvt_data.cli import image_size_arg

from tqdm import tqdm


def _cameras(text: str) -> tuple[str, ...]:
    names = tuple(c for c in text.replace(",", " ").split() if c)
    return () if names in ((), ("none",)) else names


def record_parser() -> argparse.ArgumentParser:
    from recorders.experts import EXPERTS
    from recorders.sim import DEFAULT_CAMERAS

    p = argparse.ArgumentParser(
        prog="srvt-record",
        description="Record scripted-expert demonstrations in robosuite, one MCAP episode per seed. "
                    "Episodes already in --out are skipped, so an interrupted run resumes where it stopped.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--task", required=True, choices=sorted(EXPERTS), metavar="TASK",
                   help=f"robosuite task with a scripted expert: {', '.join(sorted(EXPERTS))}")
    p.add_argument("--episodes", type=int, default=10, help="number of seeds to record")
    p.add_argument("--out", type=Path, required=True, help="output folder for the .mcap episodes (created)")
    p.add_argument("--cameras", type=_cameras, default=",".join(DEFAULT_CAMERAS),
                   help="comma-separated robosuite camera names, or 'none'")
    p.add_argument("--image-size", type=image_size_arg, default="128", help="N or HEIGHTxWIDTH")
    p.add_argument("--seed", type=int, default=0, help="first seed (episode k uses seed + k)")
    p.add_argument("--controller", default=argparse.SUPPRESS,
                   help="composite controller name or .json path; its arm must be OSC_POSE with delta input "
                        "(default: the robot's own, OSC_POSE for Panda)")
    p.add_argument("--robot", default="Panda", help="robosuite robot (the experts are tuned for Panda)")
    p.add_argument("--horizon", type=int, default=500, help="maximum control steps per episode")
    p.add_argument("--workers", type=int, default=1, help="parallel worker processes")
    p.add_argument("--render", default="keyposes",
                   help="when to render cameras: every, every-N (e.g. every-5), keyposes, none "
                        "(srvt-render can add frames later from the recorded sim state)")
    p.add_argument("--keep-failed", action="store_true", help="also keep episodes where the expert failed")
    p.add_argument("--compression", default="lz4", choices=["none", "lz4", "zstd"])
    p.add_argument("--teleop", choices=["keyboard", "spacemouse"], default=None,
                   help="record a human with a robosuite device instead of the scripted expert "
                        "(one episode per device reset; needs a display or the device)")
    return p


def record_main(argv: list[str] | None = None) -> int:
    args = record_parser().parse_args(argv)
    from recorders.record import RecordConfig, RenderPolicy, record, summarize
    from recorders.sim import SimConfig

    try:
        render = RenderPolicy.parse(args.render)
    except ValueError as exc:
        print(f"srvt-record: {exc}", file=sys.stderr)
        return 2
    if args.episodes < 1 or args.workers < 1:
        print("srvt-record: --episodes and --workers must be at least 1", file=sys.stderr)
        return 2
    config = RecordConfig(
        sim=SimConfig(task=args.task, robot=args.robot, controller=getattr(args, "controller", None),
                      cameras=args.cameras,
                      image_size=args.image_size, horizon=args.horizon),
        episodes=args.episodes, out=args.out, seed=args.seed, workers=args.workers, render=render,
        keep_failed=args.keep_failed, compression=args.compression,
    )
    if args.teleop:
        return _teleop(config, args.teleop)
    results, start = [], time.perf_counter()
    bar = tqdm(total=args.episodes, desc=f"record {args.task}", unit="episode")
    try:
        for result in record(config):
            results.append(result)
            run = [r for r in results if not r.skipped]
            ok = sum(r.success for r in run)
            bar.set_postfix_str(f"success {ok}/{len(run)}" if run else "resuming")
            bar.update()
    except KeyboardInterrupt:
        bar.close()
        print(f"interrupted: {len([r for r in results if r.path])} finished episodes kept in {args.out}",
              file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError) as exc:
        bar.close()
        print(f"srvt-record: {exc}", file=sys.stderr)
        return 2
    bar.close()
    print(summarize(results, time.perf_counter() - start))
    return 0


def _teleop(config, kind: str) -> int:
    from recorders.experts import make_expert
    from recorders.record import episode_path, summarize
    from recorders.sim import SimEnv
    from recorders.teleop import RobosuiteDevice, record_teleop

    sim = SimEnv(config.sim)
    results, start = [], time.perf_counter()
    try:
        sim.reset(config.seed)
        device = RobosuiteDevice(sim, kind)
        for seed in range(config.seed, config.seed + config.episodes):
            path = episode_path(config.out, config.sim.task, seed).with_suffix(".teleop.mcap")
            results.append(record_teleop(sim, device, seed, path, make_expert(config.sim.task).instruction,
                                         config.render, keep_failed=config.keep_failed))
            print(f"episode {seed}: {'success' if results[-1].success else 'failure'}, {results[-1].steps} steps")
    except RuntimeError as exc:
        print(f"srvt-record: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"interrupted: {len([r for r in results if r.path])} finished episodes kept", file=sys.stderr)
        return 130
    finally:
        sim.close()
    print(summarize(results, time.perf_counter() - start))
    return 0


def render_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="srvt-render",
        description="Render camera frames into recorded episodes from their /sim/state and model.xml "
                    "(the file is rewritten atomically).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("episodes", nargs="+", type=Path, help=".mcap episode files")
    p.add_argument("--cameras", type=_cameras, default="agentview", help="comma-separated camera names")
    p.add_argument("--size", type=image_size_arg, default="128", help="N or HEIGHTxWIDTH")
    p.add_argument("--steps", default="every", help="every, every-N or keyposes")
    return p


def render_main(argv: list[str] | None = None) -> int:
    args = render_parser().parse_args(argv)
    from recorders.replay import RenderRequest, render_episode
    from srvt_data.mcap_io import EpisodeFormatError

    if not args.cameras:
        print("srvt-render: --cameras is empty", file=sys.stderr)
        return 2
    request = RenderRequest(cameras=args.cameras, size=args.size, steps=args.steps)
    for path in args.episodes:
        try:
            count = render_episode(path, request)
        except (EpisodeFormatError, ValueError, FileNotFoundError) as exc:
            message = str(exc) if isinstance(exc, EpisodeFormatError) else f"{path}: {exc}"
            print(f"srvt-render: {message}", file=sys.stderr)
            return 1
        print(f"{path}: rendered {', '.join(request.cameras)} at {request.size[0]}x{request.size[1]} "
              f"on {count} steps")
    return 0
