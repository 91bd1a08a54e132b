"""The main job on a small built-in default (run through scripts/demo.sh): the whole pipeline.

  1. record    srvt-record: scripted-expert Lift demos in robosuite (state every step, cameras
               rendered at the expert's key poses)
  2. key poses srvt-keyposes (AWE) writes key poses into each episode; srvt-render renders the
               cameras at those key poses by replaying the recorded sim state; srvt-doctor checks
  3. dataset   srvt-convert lerobot: a key-pose LeRobot v3 dataset
  4. train     lerobot-train --policy.type=srvt (CPU preset) on that dataset
  5. evaluate  srvt-eval: closed-loop episodes in robosuite on unseen seeds, success table

Every stage is the same library call or command a user runs; outputs go to --out.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

CAMERAS = ("agentview", "frontview", "birdview")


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
    bin_dir = Path(sys.executable).parent
    start = time.perf_counter()

    from recorders.record import RecordConfig, RenderPolicy, record, summarize
    from recorders.sim import SimConfig

    t = stage(f"1/5 record {args.demos} {args.task} demos -> {episodes}")
    sim = SimConfig(task=args.task, cameras=CAMERAS, image_size=(args.image_size, args.image_size))
    results = list(record(RecordConfig(sim=sim, episodes=args.demos, out=episodes, render=RenderPolicy("keyposes"),
                                       workers=2)))
    print(summarize(results, time.perf_counter() - t))
    done(t, "recorded")

    from recorders.replay import RenderRequest, render_episode
    from srvt_data.doctor import check_episode
    from srvt_data.keyposes import DEFAULT_METHOD, annotate_episode

    t = stage(f"2/5 key poses ({DEFAULT_METHOD}), render them by replay, validate")
    files = sorted(episodes.glob("*.mcap"))
    counts = [len(annotate_episode(f)) for f in files]
    print(f"{sum(counts)} key poses in {len(files)} episodes ({min(counts)}-{max(counts)} per episode)")
    request = RenderRequest(cameras=CAMERAS, size=(args.image_size, args.image_size), steps="keyposes")
    rendered = sum(render_episode(f, request, progress=False) for f in files)
    print(f"rendered {rendered} key-pose steps from the recorded sim state")
    problems = [line for f in files for line in check_episode(f)]
    print("\n".join(problems) if problems else f"srvt-doctor: {len(files)} episodes ok")
    if problems:
        return 1
    done(t, "annotated")

    from converters.lerobot import ExportConfig, convert

    t = stage(f"3/5 LeRobot dataset -> {dataset}")
    convert(files, ExportConfig(repo_id=f"srvt-demo/{args.task.lower()}", root=dataset, keyposes="annotations"),
            progress=False)
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(f"srvt-demo/{args.task.lower()}", root=dataset)
    print(f"{meta.total_episodes} episodes, {meta.total_frames} key-pose samples, features: "
          + ", ".join(sorted(k for k in meta.features if k.startswith(("observation", "action")))))
    done(t, "converted")

    t = stage(f"4/5 lerobot-train --policy.type=srvt ({args.steps} steps, batch {args.batch}, CPU preset)")
    cmd = [str(bin_dir / "lerobot-train"), "--policy.type=srvt", "--policy.preset=cpu",
           f"--dataset.repo_id=srvt-demo/{args.task.lower()}", f"--dataset.root={dataset}", f"--steps={args.steps}",
           f"--batch_size={args.batch}", "--policy.device=cpu", f"--output_dir={run}", "--policy.push_to_hub=false",
           f"--save_freq={args.steps}", f"--log_freq={max(args.steps // 10, 1)}", "--num_workers=0",
           "--wandb.enable=false", "--policy.optimizer_lr=5e-4", f"--policy.scheduler_warmup_steps={max(args.steps // 50, 1)}",
           f"--policy.scheduler_decay_steps={args.steps}"]
    print(" ".join(cmd[:3] + ["..."]), flush=True)
    with open(args.out / "train.log", "w") as log:
        proc = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT)
    for line in (args.out / "train.log").read_text().splitlines():
        if " step:" in line:
            print(line[line.index("step:"):][:160])
    if proc.returncode != 0:
        print(f"training failed; see {args.out / 'train.log'}")
        return 1
    done(t, "trained")

    from srvt_model.evaluate import evaluate, format_table
    from srvt_model.modeling_srvt import SRVTPolicy

    t = stage(f"5/5 evaluate in robosuite: {args.eval_episodes} {args.task} episodes from seed {args.eval_seed}")
    policy = SRVTPolicy.from_pretrained(run / "checkpoints" / "last" / "pretrained_model")
    result = evaluate(policy, task=args.task, episodes=args.eval_episodes, seed=args.eval_seed)
    print(format_table([result]))
    done(t, "evaluated")
    print(f"\nwhole pipeline: {time.perf_counter() - start:.0f} s; outputs in {args.out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
