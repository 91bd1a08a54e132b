"""The toolkit's stages as plain functions: demos -> key poses -> dataset -> trained policy.

The main job (scripts/demo.py) and the results script (benchmarks/results.py) chain these; each
is the same library call or command a user runs by hand.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

CAMERAS = ("agentview", "frontview", "birdview")


def record_demos(task: str, episodes: int, out: Path, image_size: int, cameras=CAMERAS, seed: int = 0,
                 workers: int = 2) -> tuple[list[Path], str]:
    """srvt-record: scripted-expert demos, cameras rendered at the expert's key poses."""
    from recorders.record import RecordConfig, RenderPolicy, record, summarize
    from recorders.sim import SimConfig

    t = time.perf_counter()
    sim = SimConfig(task=task, cameras=tuple(cameras), image_size=(image_size, image_size))
    results = list(record(RecordConfig(sim=sim, episodes=episodes, out=out, seed=seed,
                                       render=RenderPolicy("keyposes"), workers=workers)))
    return sorted(r.path for r in results if r.path is not None), summarize(results, time.perf_counter() - t)


def annotate(files: list[Path], image_size: int, cameras=CAMERAS) -> tuple[list[int], int, list[str]]:
    """srvt-keyposes (default method), srvt-render at those key poses, srvt-doctor.

    Returns the key-pose count per episode, the number of steps rendered and the problems found.
    """
    from recorders.replay import RenderRequest, render_episode
    from srvt_data.doctor import check_episode
    from srvt_data.keyposes import annotate_episode

    counts = [len(annotate_episode(f)) for f in files]
    request = RenderRequest(cameras=tuple(cameras), size=(image_size, image_size), steps="keyposes")
    rendered = sum(render_episode(f, request, progress=False) for f in files)
    problems = [line for f in files for line in check_episode(f)]
    return counts, rendered, problems


def build_dataset(files: list[Path], repo_id: str, root: Path, keyposes: str = "annotations") -> Path:
    """srvt-convert lerobot: a key-pose dataset from the annotated key poses (or the expert's waypoints)."""
    from converters.lerobot import ExportConfig, convert

    return convert(files, ExportConfig(repo_id=repo_id, root=root, keyposes=keyposes, overwrite=True),
                   progress=False)


def train(repo_id: str, dataset: Path, out: Path, steps: int, batch: int, log: Path,
          policy_args: tuple[str, ...] = ("--policy.preset=cpu",), device: str = "cpu") -> Path:
    """lerobot-train --policy.type=srvt; returns the last checkpoint (raises with the log's tail)."""
    cmd = [str(Path(sys.executable).parent / "lerobot-train"), "--policy.type=srvt", *policy_args,
           f"--dataset.repo_id={repo_id}", f"--dataset.root={dataset}", f"--steps={steps}", f"--batch_size={batch}",
           f"--policy.device={device}", f"--output_dir={out}", "--policy.push_to_hub=false", f"--save_freq={steps}",
           f"--log_freq={max(steps // 10, 1)}", "--num_workers=0", "--wandb.enable=false",
           "--policy.optimizer_lr=5e-4", f"--policy.scheduler_warmup_steps={max(steps // 50, 1)}",
           f"--policy.scheduler_decay_steps={steps}"]
    with open(log, "w") as f:
        proc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT)
    if proc.returncode != 0:
        raise RuntimeError(f"lerobot-train failed; last lines of {log}:\n" + "\n".join(log.read_text().splitlines()[-20:]))
    return out / "checkpoints" / "last" / "pretrained_model"


def training_lines(log: Path) -> list[str]:
    """The periodic ``step:...`` lines of a lerobot-train log."""
    return [line[line.index("step:"):] for line in log.read_text().splitlines() if " step:" in line]
