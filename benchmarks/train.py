"""Does S-RVT learn next-key-pose prediction from recorded Lift demos on this CPU?

One run: record ``--train + --held-out`` Lift demos with the scripted expert (3 RGB-D cameras,
rendered at the key poses), convert them with ``srvt-convert lerobot``, train with
``lerobot-train --policy.type=srvt`` on the training episodes only, then predict the next key pose
of every held-out sample. Prints the mean translation error against the best constant predictor
(the mean training target), the training speed and the budget used.
Targets: held-out error < 1 cm and < half of the constant predictor's.

    .venv/bin/python benchmarks/train.py [--train 20] [--held-out 6] [--steps 1500] [--batch 8]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run(cmd: list[str], **kw) -> None:
    result = subprocess.run(cmd, capture_output=True, text=True, **kw)
    if result.returncode != 0:
        sys.exit(f"failed: {' '.join(cmd)}\n{result.stdout[-2000:]}\n{result.stderr[-2000:]}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train", type=int, default=20)
    ap.add_argument("--held-out", type=int, default=6)
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--lr", type=float, default=5e-4)
    ap.add_argument("--preset", default="cpu", choices=["cpu", "paper"])
    ap.add_argument("--image-size", type=int, default=64)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--work", type=Path, default=None, help="working directory (default: a temp dir)")
    args = ap.parse_args()

    work = args.work or Path(tempfile.mkdtemp(prefix="srvt-bench-train-"))
    os.environ.setdefault("HF_HOME", str(work / "hf"))
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("MUJOCO_GL", "egl")
    bin_dir = Path(sys.executable).parent
    n = args.train + args.held_out

    t = time.perf_counter()
    run([str(bin_dir / "srvt-record"), "--task", "Lift", "--episodes", str(n), "--out", str(work / "eps"),
         "--cameras", "agentview,frontview,birdview", "--image-size", str(args.image_size), "--render", "keyposes",
         "--workers", "2"])
    run([str(bin_dir / "srvt-convert"), "lerobot", str(work / "eps"), "--repo-id", "bench/lift",
         "--root", str(work / "ds"), "--overwrite"])
    t_data = time.perf_counter() - t

    train_eps = ",".join(str(i) for i in range(args.train))
    t = time.perf_counter()
    run([str(bin_dir / "lerobot-train"), "--policy.type=srvt", f"--policy.preset={args.preset}",
         "--dataset.repo_id=bench/lift", f"--dataset.root={work / 'ds'}", f"--dataset.episodes=[{train_eps}]",
         f"--steps={args.steps}", f"--batch_size={args.batch}", f"--policy.device={args.device}",
         f"--output_dir={work / 'run'}", "--policy.push_to_hub=false", f"--save_freq={args.steps}",
         "--log_freq=100", "--num_workers=0", "--wandb.enable=false", f"--policy.optimizer_lr={args.lr}",
         f"--policy.scheduler_warmup_steps={max(args.steps // 50, 1)}", f"--policy.scheduler_decay_steps={args.steps}"])
    t_train = time.perf_counter() - t

    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from srvt_model.modeling_srvt import SRVTPolicy

    policy = SRVTPolicy.from_pretrained(work / "run" / "checkpoints" / "last" / "pretrained_model")
    policy.to(args.device)
    train_ds = LeRobotDataset("bench/lift", root=work / "ds", episodes=list(range(args.train)))
    test_ds = LeRobotDataset("bench/lift", root=work / "ds", episodes=list(range(args.train, n)))
    mean_target = torch.stack([train_ds[i]["action"][:3] for i in range(len(train_ds))]).mean(0)
    errors, const_errors = [], []
    t = time.perf_counter()
    for i in range(len(test_ds)):
        item = test_ds[i]
        batch = {k: v[None].to(args.device) for k, v in item.items() if isinstance(v, torch.Tensor)}
        batch["task"] = [item["task"]]
        pred = policy.select_action(batch)[0].cpu()
        errors.append(float((pred[:3] - item["action"][:3]).norm()))
        const_errors.append(float((mean_target - item["action"][:3]).norm()))
    t_infer = (time.perf_counter() - t) / max(len(test_ds), 1)
    err, const = sum(errors) / len(errors), sum(const_errors) / len(const_errors)
    params = sum(p.numel() for p in policy.parameters())
    print(f"data: {n} Lift demos ({args.train} train, {args.held_out} held out), {len(train_ds)} train / "
          f"{len(test_ds)} held-out samples, recorded and converted in {t_data:.0f} s")
    print(f"train: preset {args.preset} ({params / 1e6:.2f} M params), {args.steps} steps x batch {args.batch} "
          f"in {t_train:.0f} s ({args.steps / t_train:.2f} steps/s incl. start-up) on {args.device}")
    print(f"held-out translation error: {100 * err:.2f} cm (median {100 * sorted(errors)[len(errors) // 2]:.2f} cm); "
          f"constant predictor {100 * const:.2f} cm; ratio {err / const:.2f}")
    print(f"inference {1000 * t_infer:.0f} ms per key pose; targets: < 1 cm and ratio < 0.5")


if __name__ == "__main__":
    main()
