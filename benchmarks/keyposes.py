"""Key-pose extractors scored against the scripted experts' waypoints, per task.

    python benchmarks/keyposes.py DIR [DIR ...]          # every *.mcap below the folders
    python benchmarks/keyposes.py --record 3              # record 3 episodes per task first

For every episode with expert waypoints, each extractor's key poses are matched one-to-one to
the expert's within +-``--tolerance`` frames (``srvt_data.keyposes.match_keyposes``); matches
are pooled over a task's episodes. The table gives precision, recall, the mean number of key
poses per episode and the mean extraction time. ``--budgets`` adds AWE rows at other error
budgets (used to choose the default).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from srvt_data import keyposes as kp

METHODS: dict[str, tuple[str, dict]] = {
    "peract": ("peract", {}),
    "awe-dp": ("awe", {}),
    "awe-greedy": ("awe", {"variant": "greedy"}),
}


@dataclass
class Cell:
    score: kp.MatchScore = field(default_factory=lambda: kp.MatchScore(0, 0, 0))
    episodes: int = 0
    seconds: float = 0.0


def load(path: Path) -> tuple[str, kp.Trajectory, list[int]] | None:
    """(task, trajectory, expert waypoint indices) of one episode, None without waypoints."""
    from srvt_data.mcap_io import EpisodeReader

    with EpisodeReader(path) as reader:
        expert = sorted(k.index for k in reader.expert_waypoints)
        if not expert:
            return None
        return reader.info.meta.task, kp.Trajectory.from_steps(reader.iter_steps(images=False)), expert


def score(paths: list[Path], methods: dict[str, tuple[str, dict]], tolerance: int):
    """Pooled scores: {task: {method name: Cell}} and the number of episodes skipped."""
    table: dict[str, dict[str, Cell]] = defaultdict(lambda: defaultdict(Cell))
    configs = {name: (method, kp.make_config(method, **params)) for name, (method, params) in methods.items()}
    skipped = 0
    for path in tqdm(paths, desc="episodes", unit="ep", file=sys.stderr):
        loaded = load(path)
        if loaded is None:
            skipped += 1
            continue
        task, traj, expert = loaded
        for name, (method, config) in configs.items():
            start = time.perf_counter()
            keys = [k.index for k in kp.extract_keyposes(traj, method, config)]
            cell = table[task][name]
            cell.seconds += time.perf_counter() - start
            cell.score = cell.score + kp.match_keyposes(keys, expert, tolerance)
            cell.episodes += 1
    return table, skipped


def print_table(table, methods, tolerance: int) -> None:
    print(f"\nprecision / recall within +-{tolerance} frames vs expert waypoints (pooled per task)")
    header = f"{'task':<18}{'eps':>4}{'expert/ep':>10}  {'method':<26}{'P':>6}{'R':>6}{'keys/ep':>9}{'ms/ep':>8}"
    print(header)
    print("-" * len(header))
    for task in sorted(table):
        for i, name in enumerate(methods):
            cell = table[task][name]
            s, n = cell.score, max(cell.episodes, 1)
            lead = f"{task:<18}{cell.episodes:>4}{s.true / n:>10.1f}" if i == 0 else " " * 32
            print(f"{lead}  {name:<26}{s.precision:>6.2f}{s.recall:>6.2f}{s.predicted / n:>9.1f}"
                  f"{1000 * cell.seconds / n:>8.0f}")


def record(out_dir: Path, tasks: list[str], episodes: int, seed: int, workers: int) -> list[Path]:
    """Record ``episodes`` successful-or-dropped expert episodes per task, state only (no cameras)."""
    from recorders.record import RecordConfig, RenderPolicy, record
    from recorders.sim import SimConfig

    paths: list[Path] = []
    for task in tasks:
        config = RecordConfig(sim=SimConfig(task=task, cameras=()), episodes=episodes, out=out_dir / task,
                              seed=seed, workers=workers, render=RenderPolicy("none"))
        results = list(tqdm(record(config), total=episodes, desc=f"record {task}", unit="ep", file=sys.stderr))
        paths += [r.path for r in results if r.path is not None]
        failed = sum(r.path is None for r in results)
        if failed:
            print(f"{task}: {failed}/{episodes} expert episodes failed and were dropped", file=sys.stderr)
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dirs", nargs="*", type=Path, help="folders of episode .mcap files")
    parser.add_argument("--record", type=int, default=0, metavar="N",
                        help="record N episodes per task with the scripted experts (into a temp dir)")
    parser.add_argument("--tasks", nargs="+", default=None, help="tasks to record (default: every expert)")
    parser.add_argument("--seed", type=int, default=1000, help="first seed to record (default 1000)")
    parser.add_argument("--workers", type=int, default=1, help="recording processes (default 1)")
    parser.add_argument("--tolerance", type=int, default=2, help="frames (default 2)")
    parser.add_argument("--budgets", nargs="*", type=float, default=[], metavar="M",
                        help="extra awe-dp rows at these error budgets (metres)")
    parser.add_argument("--errors", nargs="*", default=[], choices=["segment", "interpolation"],
                        help="extra awe-dp rows with these position errors")
    args = parser.parse_args(argv)

    methods = dict(METHODS)
    for budget in args.budgets:
        methods[f"awe-dp budget={budget:g}"] = ("awe", {"budget": budget})
    for error in args.errors:
        methods[f"awe-dp error={error}"] = ("awe", {"error": error})

    missing = [str(d) for d in args.dirs if not d.is_dir()]
    if missing:
        parser.error(f"not a folder: {', '.join(missing)}")
    with tempfile.TemporaryDirectory(prefix="srvt-keyposes-") as tmp:
        paths = [p for d in args.dirs for p in sorted(d.rglob("*.mcap"))]
        if args.record:
            from recorders.experts import EXPERTS

            paths += record(Path(tmp), args.tasks or sorted(EXPERTS), args.record, args.seed, args.workers)
        if not paths:
            parser.error("no episodes: give folders of .mcap files or --record N")
        table, skipped = score(paths, methods, args.tolerance)
    if skipped:
        print(f"skipped {skipped} episode(s) without expert waypoints", file=sys.stderr)
    if not table:
        print("no episode had expert waypoints", file=sys.stderr)
        return 1
    print_table(table, methods, args.tolerance)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
