"""The README's results table: S-RVT against the RVT-style ablation, per task, in closed loop.

For each task: record ``--demos`` scripted-expert demos (cameras rendered at the expert's
waypoints), build the key-pose dataset from the expert's waypoints (``--keyposes awe``: from AWE
key poses rendered by replay instead), train S-RVT (all switches on, the paper's Table 2 row 11)
and the RVT-style ablation (no S-PR, no HSP, no focal loss, no uncertainty weighting, 3 views,
sr 1: row 20) with the same budget and scene box (``TASK_BOUNDS``), and evaluate both on the same
unseen seeds. Prints a Markdown table (success mean +- std over repeats) with the budget, and
writes it to ``--out/results.md``.

    .venv/bin/python benchmarks/results.py [--tasks Lift Stack ...] [--demos 40] [--steps 2000]
        [--episodes 20] [--repeats 1] [--device cpu] [--variants S-RVT RVT-style S-RVT2]
"""

from __future__ import annotations

import argparse
import fcntl
import json
import os
import shutil
import time
from pathlib import Path

TASKS = ["Lift", "Stack", "PickPlaceCan", "NutAssemblySquare", "Door"]
# Scene box per task (metres, world frame), the same for both variants. The cube map scales by half
# the largest extent, so a 0.4 m box gives 2.5x finer views and heatmaps than the 1 m default:
# 1.25 cm per pixel of a 32 px view instead of 3 cm, which is what tells Stack's 4 cm cubes apart.
# Each box holds the table top and every expert key pose of the task's demos, with margin (Stack's
# poses span x, y in +-0.09 and z 0.82-0.98; the nut and its peg x -0.18..0.28, y 0.04..0.27,
# z 0.83-1.08). Lift works with the default box; PickPlaceCan's bins and the door need its width.
TASK_BOUNDS = {"Stack": (-0.2, -0.2, 0.76, 0.2, 0.2, 1.16),
               "NutAssemblySquare": (-0.25, -0.15, 0.76, 0.35, 0.45, 1.36)}
VARIANTS = {
    "S-RVT": ("--policy.preset=cpu",),
    "RVT-style ablation (row 20)": ("--policy.preset=cpu", "--policy.spr=false", "--policy.hsp=false",
                                    "--policy.focal=false", "--policy.uncertainty=false",
                                    "--policy.num_views=3", "--policy.sr=1"),
    # Not in the default table: S-RVT with RVT-2's zoom-in stage (a second S-MVT around the first
    # stage's point), for the tasks whose box cannot shrink (``--variants S-RVT S-RVT2``).
    "S-RVT2 (two-stage)": ("--policy.preset=cpu", "--policy.two_stage=true"),
}
DEFAULT_VARIANTS = ["S-RVT", "RVT-style"]


def short_name(variant: str) -> str:
    """What ``--variants`` takes, and the stem of the variant's files: the name's first word."""
    return variant.split()[0]


def load_done(path: Path, budget: dict) -> dict | None:
    """A finished (task, variant) result of an earlier run with the same budget, so that a rerun resumes."""
    if not path.exists():
        return None
    row = json.loads(path.read_text())
    return row if all(row.get(k) == v for k, v in budget.items()) else None


def table(rows: list[dict]) -> str:
    """Markdown: task, policy, success (mean +- std over repeats), episodes, key poses, training time."""
    lines = ["| task | policy | success % | episodes x repeats | key poses / episode | training samples | train s |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['task']} | {r['policy']} | {100 * r['success_mean']:.0f} +- {100 * r['success_std']:.0f} | "
                     f"{r['episodes']} x {r['repeats']} | {r['mean_keyposes']:.1f} | {r['samples']} | "
                     f"{r['train_seconds']:.0f} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", default=TASKS)
    ap.add_argument("--demos", type=int, default=40)
    ap.add_argument("--image-size", type=int, default=64)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--seed", type=int, default=1000, help="first evaluation seed (demos use 0..demos-1)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--keyposes", default="expert", choices=["expert", "awe"],
                    help="training key poses: the expert's waypoints, or AWE's (the product's default extractor)")
    ap.add_argument("--prepare-only", action="store_true",
                    help="only record, annotate and convert (e.g. in a second process while another one trains)")
    ap.add_argument("--variants", nargs="+", default=DEFAULT_VARIANTS, choices=[short_name(n) for n in VARIANTS],
                    help="which policies to train and evaluate per task (first word of their names)")
    ap.add_argument("--out", type=Path, default=Path("results_out"),
                    help="work folder; a finished task/variant is kept and skipped on a rerun")
    args = ap.parse_args()
    if args.seed < args.demos:
        raise SystemExit(f"--seed {args.seed} overlaps the demo seeds 0..{args.demos - 1}")
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("HF_HOME", str((args.out / "hf").resolve()))
    os.environ.setdefault("HF_HUB_OFFLINE", "1")

    from srvt_model import pipeline
    from srvt_model.evaluate import evaluate, format_table, write_json
    from srvt_model.modeling_srvt import SRVTPolicy
    from srvt_model.pointcloud import DEFAULT_BOUNDS

    budget = {"steps": args.steps, "batch": args.batch, "demos": args.demos, "device": args.device,
              "episodes": args.episodes, "repeats": args.repeats, "seed": args.seed, "keyposes": args.keyposes}
    variants = {name: flags for name, flags in VARIANTS.items() if short_name(name) in args.variants}
    rows = []
    for task in args.tasks:
        work = args.out / task
        bounds = TASK_BOUNDS.get(task, DEFAULT_BOUNDS)
        task_budget = {**budget, "bounds": list(bounds)}
        bounds_arg = "--policy.bounds=[" + ",".join(str(v) for v in bounds) + "]"
        pending = {name: work / f"{short_name(name).lower()}.json" for name in variants}
        finished = {name: load_done(path, task_budget) for name, path in pending.items()}
        if all(row is not None for row in finished.values()):
            rows += list(finished.values())
            continue
        repo_id = f"srvt-results/{task.lower()}"
        dataset = prepare(task, work, args.demos, args.image_size, repo_id, args.keyposes)
        if args.prepare_only:
            continue
        samples = dataset_size(dataset)
        for name, policy_args in variants.items():
            if finished[name] is not None:
                rows.append(finished[name])
                continue
            run = work / short_name(name).lower()
            shutil.rmtree(run, ignore_errors=True)  # a run of another budget, or an interrupted one
            t = time.perf_counter()
            ckpt = pipeline.train(repo_id, dataset, run, args.steps, args.batch, work / f"{run.name}.log",
                                  (*policy_args, bounds_arg), args.device)
            train_seconds = time.perf_counter() - t
            policy = SRVTPolicy.from_pretrained(ckpt).to(args.device)
            result = evaluate(policy, task=task, episodes=args.episodes, seed=args.seed, repeats=args.repeats,
                              name=name)
            print(format_table([result]), flush=True)
            row = {**result.summary(), "samples": samples, "train_seconds": train_seconds, **task_budget}
            write_json(pending[name], row)
            rows.append(row)

    footer = (f"Budget per model: {args.demos} scripted-expert demos ({args.keyposes} key poses), "
              f"{args.steps} steps of batch {args.batch} on {args.device} (CPU preset, {args.image_size} px cameras), "
              f"evaluated on {args.episodes} unseen seeds from {args.seed} x {args.repeats} repeats. "
              f"Scene box (m): default {list(DEFAULT_BOUNDS)}"
              + "".join(f", {t} {list(b)}" for t, b in TASK_BOUNDS.items() if t in args.tasks) + ".")
    text = table(rows) + "\n\n" + footer + "\n"
    write_json(args.out / "results.json", rows)
    (args.out / "results.md").write_text(text)
    print(text)


def prepare(task: str, work: Path, demos: int, image_size: int, repo_id: str, keyposes: str) -> Path:
    """Demos -> key poses (rendered) -> dataset, once: a finished dataset is reused on a rerun."""
    dataset, done = work / "dataset", work / "dataset.done"
    work.mkdir(parents=True, exist_ok=True)
    with open(work / "prepare.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # a --prepare-only process may be on this task right now
        stamp = f"{demos} demos, {image_size} px, {keyposes} key poses\n"
        if not done.exists() or done.read_text() != stamp:
            _prepare(task, work, demos, image_size, repo_id, keyposes)
            done.write_text(stamp)
    return dataset


def _prepare(task: str, work: Path, demos: int, image_size: int, repo_id: str, keyposes: str) -> None:
    from srvt_model import pipeline

    files, summary = pipeline.record_demos(task, demos, work / "episodes", image_size)
    print(f"{task}: {summary}", flush=True)
    if keyposes == "awe":
        _, _, problems = pipeline.annotate(files, image_size)
        if problems:
            raise SystemExit("\n".join(problems))
    pipeline.build_dataset(files, repo_id, work / "dataset", "annotations" if keyposes == "awe" else "expert")


def dataset_size(root: Path) -> int:
    """Frames (key-pose samples) in a converted dataset, from its info.json."""
    import json

    return int(json.loads((Path(root) / "meta" / "info.json").read_text())["total_frames"])


if __name__ == "__main__":
    main()
