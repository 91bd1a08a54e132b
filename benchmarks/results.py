"""The README's results table: S-RVT against the RVT-style ablation, per task, in closed loop.

For each task: record ``--demos`` scripted-expert demos, extract AWE key poses (rendered by
replay), build the key-pose dataset, train S-RVT (all switches on, the paper's Table 2 row 11)
and the RVT-style ablation (no S-PR, no HSP, no focal loss, no uncertainty weighting, 3 views,
sr 1: row 20) with the same budget, and evaluate both on the same unseen seeds. Prints a Markdown
table (success mean +- std over repeats) with the budget, and writes it to ``--out/results.md``.

    .venv/bin/python benchmarks/results.py [--tasks Lift Stack ...] [--demos 20] [--steps 2000]
        [--episodes 25] [--repeats 1] [--device cpu]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

TASKS = ["Lift", "Stack", "PickPlaceCan", "NutAssemblySquare", "Door"]
VARIANTS = {
    "S-RVT": ("--policy.preset=cpu",),
    "RVT-style ablation (row 20)": ("--policy.preset=cpu", "--policy.spr=false", "--policy.hsp=false",
                                    "--policy.focal=false", "--policy.uncertainty=false",
                                    "--policy.num_views=3", "--policy.sr=1"),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", default=TASKS)
    ap.add_argument("--demos", type=int, default=20)
    ap.add_argument("--image-size", type=int, default=64)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--episodes", type=int, default=25)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--seed", type=int, default=1000, help="first evaluation seed (demos use 0..demos-1)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", type=Path, default=Path("results_out"))
    args = ap.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("HF_HOME", str((args.out / "hf").resolve()))
    os.environ.setdefault("HF_HUB_OFFLINE", "1")

    from srvt_model import pipeline
    from srvt_model.evaluate import evaluate, format_table
    from srvt_model.modeling_srvt import SRVTPolicy

    rows = []
    for task in args.tasks:
        work = args.out / task
        files, summary = pipeline.record_demos(task, args.demos, work / "episodes", args.image_size)
        print(f"{task}: {summary}", flush=True)
        _, _, problems = pipeline.annotate(files, args.image_size)
        if problems:
            raise SystemExit("\n".join(problems))
        repo_id = f"srvt-results/{task.lower()}"
        dataset = pipeline.build_dataset(files, repo_id, work / "dataset")
        for name, policy_args in VARIANTS.items():
            run = work / name.split()[0].lower()
            t = time.perf_counter()
            ckpt = pipeline.train(repo_id, dataset, run, args.steps, args.batch, work / f"{run.name}.log",
                                  policy_args, args.device)
            policy = SRVTPolicy.from_pretrained(ckpt).to(args.device)
            result = evaluate(policy, task=task, episodes=args.episodes, seed=args.seed, repeats=args.repeats,
                              name=name)
            rows.append(result)
            print(f"{task} / {name}: trained in {time.perf_counter() - t:.0f} s", flush=True)
            print(format_table([result]), flush=True)

    budget = (f"Budget per model: {args.demos} scripted-expert demos, {args.steps} steps of batch {args.batch} "
              f"on {args.device} (CPU preset), evaluated on {args.episodes} unseen seeds x {args.repeats} repeats.")
    table = format_table(rows) + "\n\n" + budget + "\n"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.md").write_text(table)
    print(table)


if __name__ == "__main__":
    main()
