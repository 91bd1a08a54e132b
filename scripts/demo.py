"""The main job on a small built-in default (run through scripts/demo.sh): the whole pipeline.

  1. record    srvt-record: scripted-expert Lift demos in robosuite (state every step, cameras
               rendered at the expert's key poses)
  2. key poses srvt-keyposes (AWE) writes key poses into each episode; srvt-render renders the
               cameras at those key poses by replaying the recorded sim state; srvt-doctor checks
  3. dataset   srvt-convert lerobot: a key-pose LeRobot v3 dataset
  4. train     lerobot-train --policy.type=srvt (CPU preset) on that dataset
  5. evaluate  srvt-eval: closed-loop episodes in robosuite on unseen seeds, success table

Every stage is the same library call or command a user runs (srvt_model.pipeline); outputs go
to --out.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path


def stage(title: str) -> float:
    print(f"\n== {title}", flush=True)
    return time.perf_counter()


def done(t0: float, what: str) -> None:
    print(f"-- {what} ({time.perf_counter() - t0:.0f} s)", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("demo_out"), help="output directory (replaced)")
    ap.add_argument("--task", default="Lift")
    ap.add_argument("--demos", type=int, default=20, help="expert demos to record")
    ap.add_argument("--image-size", type=int, default=64)
    ap.add_argument("--steps", type=int, default=1000, help="training steps")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--eval-episodes", type=int, default=5)
    ap.add_argument("--eval-seed", type=int, default=1000, help="first evaluation seed (unseen in training)")
    args = ap.parse_args(argv)

    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("HF_HOME", str((args.out / "hf").resolve()))
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    if args.out.exists():
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True)
    episodes, dataset, run = args.out / "episodes", args.out / "dataset", args.out / "train"
    repo_id = f"srvt-demo/{args.task.lower()}"
    start = time.perf_counter()

    from srvt_model import pipeline

    t = stage(f"1/5 record {args.demos} {args.task} demos -> {episodes}")
    files, summary = pipeline.record_demos(args.task, args.demos, episodes, args.image_size)
    print(summary)
    done(t, "recorded")

    t = stage("2/5 key poses (AWE), render them by replay, validate")
    counts, rendered, problems = pipeline.annotate(files, args.image_size)
    print(f"{sum(counts)} key poses in {len(files)} episodes ({min(counts)}-{max(counts)} per episode)")
    print(f"rendered {rendered} key-pose steps from the recorded sim state")
    print("\n".join(problems) if problems else f"srvt-doctor: {len(files)} episodes ok")
    if problems:
        return 1
    done(t, "annotated")

    t = stage(f"3/5 LeRobot dataset -> {dataset}")
    pipeline.build_dataset(files, repo_id, dataset)
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(repo_id, root=dataset)
    print(f"{meta.total_episodes} episodes, {meta.total_frames} key-pose samples, features: "
          + ", ".join(sorted(k for k in meta.features if k.startswith(("observation", "action")))))
    done(t, "converted")

    t = stage(f"4/5 lerobot-train --policy.type=srvt ({args.steps} steps, batch {args.batch}, CPU preset)")
    log = args.out / "train.log"
    try:
        checkpoint = pipeline.train(repo_id, dataset, run, args.steps, args.batch, log)
    except RuntimeError as e:
        print(e)
        return 1
    for line in pipeline.training_lines(log):
        print(line[:160])
    done(t, "trained")

    from srvt_model.evaluate import evaluate, format_table
    from srvt_model.modeling_srvt import SRVTPolicy

    t = stage(f"5/5 evaluate in robosuite: {args.eval_episodes} {args.task} episodes from seed {args.eval_seed}")
    policy = SRVTPolicy.from_pretrained(checkpoint)
    result = evaluate(policy, task=args.task, episodes=args.eval_episodes, seed=args.eval_seed)
    print(format_table([result]))
    done(t, "evaluated")
    print(f"\nwhole pipeline: {time.perf_counter() - start:.0f} s; outputs in {args.out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
