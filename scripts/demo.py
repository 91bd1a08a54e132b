"""The main job on a small built-in default (run through scripts/demo.sh).

Stages, each through the same library calls the commands use:
  1. episodes: write a few sample episodes (synthetic reach-grasp-lift, no simulator needed)
  2. validate: srvt-doctor's invariant checks on every episode
  3. summary:  srvt-inspect's summary of every episode
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

from srvt_data.cli import summarize
from srvt_data.doctor import check_episode
from srvt_data.mcap_io import EpisodeReader, write_episode
from srvt_data.sample import make_sample_episode


def stage(name: str):
    print(f"\n== {name}", flush=True)
    return time.perf_counter()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("demo_out"), help="output directory (replaced)")
    ap.add_argument("--episodes", type=int, default=3)
    args = ap.parse_args(argv)

    if args.out.exists():
        shutil.rmtree(args.out)
    episodes = args.out / "episodes"
    episodes.mkdir(parents=True)

    t = stage(f"1/3 episodes -> {episodes}")
    files = [write_episode(episodes / f"episode_{i:04d}.mcap", make_sample_episode(seed=i)) for i in range(args.episodes)]
    print(f"wrote {len(files)} episodes in {time.perf_counter() - t:.1f} s")

    stage("2/3 validate (srvt-doctor)")
    problems = [line for f in files for line in check_episode(f)]
    for line in problems:
        print(line)
    if problems:
        return 1
    print(f"{len(files)} episodes ok")

    stage("3/3 summary (srvt-inspect)")
    for f in files:
        with EpisodeReader(f) as r:
            print(summarize(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
