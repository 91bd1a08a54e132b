"""Success rate of every scripted expert over 50 seeds (no cameras), the issue's >= 90% check.

    .venv/bin/python benchmarks/experts.py [--tasks Lift Stack ...] [--seeds 50]

Prints one line per task: successes, rate, mean steps and steps/s, then exits non-zero if any
task is below the threshold.
"""

from __future__ import annotations

import argparse
import sys
import time

from tqdm import tqdm

from recorders.experts import EXPERTS, make_expert
from recorders.record import RenderPolicy, record_episode
from recorders.sim import SimConfig, SimEnv


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=sorted(EXPERTS), choices=sorted(EXPERTS))
    parser.add_argument("--seeds", type=int, default=50, help="seeds 0..N-1 per task (default 50)")
    parser.add_argument("--threshold", type=float, default=0.9)
    args = parser.parse_args(argv)
    failing = []
    for task in args.tasks:
        sim = SimEnv(SimConfig(task=task, cameras=()))
        results, start = [], time.perf_counter()
        for seed in tqdm(range(args.seeds), desc=task, leave=False):
            results.append(record_episode(sim, make_expert(task), seed, None, RenderPolicy("none")))
        sim.close()
        wall = time.perf_counter() - start
        ok = sum(r.success for r in results)
        steps = sum(r.steps for r in results)
        failed = [r.seed for r in results if not r.success]
        print(f"{task:18s} {ok:3d}/{len(results)} = {ok / len(results):6.1%}  "
              f"{steps / len(results):5.0f} steps/episode  {steps / wall:5.0f} steps/s"
              + (f"  failed seeds {failed}" if failed else ""), flush=True)
        if ok / len(results) < args.threshold:
            failing.append(task)
    if failing:
        print(f"below {args.threshold:.0%}: {', '.join(failing)}")
    return 1 if failing else 0


if __name__ == "__main__":
    sys.exit(main())
