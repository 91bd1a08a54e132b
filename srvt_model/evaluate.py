"""srvt-eval: closed-loop evaluation of a key-pose policy in robosuite.

Per episode: reset the task from a seed, then up to ``max_keyposes`` times render the policy's
cameras, ask the policy for the next key pose and execute it (``srvt_model.executor``); the
episode succeeds as soon as the task's own ``_check_success()`` holds after a key pose. Repeat
``r`` of a run uses seeds ``seed + r * episodes ... seed + (r + 1) * episodes - 1``, so the spread
over repeats is a spread over scenes. Use evaluation seeds disjoint from the seeds the training
demos were recorded with (``srvt-record`` starts at 0).

    srvt-eval --policy.path CKPT --task Lift --episodes 25 --seed 1000 --repeats 3 --out results.json
    srvt-eval --oracle --task Lift Stack --episodes 5        # the expert's key poses, same loop
    srvt-eval --policy.path CKPT --task Lift --episodes 2 --video vids --record rollouts

In Python (the demo script calls this in-process)::

    results = evaluate(policy, "Lift", episodes=25, seed=1000)   # policy: SRVTPolicy, agent or "oracle"
    print(format_table([results]))
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
import torch
from tqdm import tqdm

from recorders.experts import EXPERTS, make_expert
from recorders.sim import SimConfig, SimEnv
from srvt_data.episode import EpisodeInfo, EpisodeMeta, KeyPose, Step
from srvt_model.checkpoint import load_policy
from srvt_model.executor import ExecutionResult, ExecutorConfig, KeyPoseExecutor, KeyPoseTarget
from srvt_model.live import batch_from_step
from srvt_model.oracle import OraclePolicy


# --- agents: what proposes key poses ----------------------------------------------------------------
class KeyPoseAgent(Protocol):
    """Proposes key poses. ``cameras`` maps each camera it needs to its (H, W) image size.

    ``start(sim, seed)`` is called before the sim is reset to ``seed`` for an episode;
    ``next_keypose(step, info)`` sees the current state with the cameras rendered and returns the
    next key pose, or None to end the episode.
    """

    name: str
    cameras: dict[str, tuple[int, int]]

    def start(self, sim: SimEnv, seed: int) -> None: ...

    def next_keypose(self, step: Step, info: EpisodeInfo) -> KeyPoseTarget | None: ...


def policy_cameras(config) -> dict[str, tuple[int, int]]:
    """Camera name -> (H, W) the policy was trained with (from its ``observation.images.C`` shapes)."""
    cameras = {}
    for cam in config.camera_names():
        shape = tuple(config.input_features[f"observation.images.{cam}"].shape)
        if len(shape) != 3:
            raise ValueError(f"observation.images.{cam}: expected a (C, H, W) shape, got {shape}")
        cameras[cam] = (int(shape[1]), int(shape[2]))
    return cameras


class SRVTAgent:
    """An ``SRVTPolicy`` (or any policy with its ``select_action`` contract) as a key-pose agent.

    ``name`` labels its rows in the results table (e.g. ``srvt`` and ``rvt-ablation``).
    """

    def __init__(self, policy, device: str | None = None, name: str = "srvt") -> None:
        self.policy = policy
        self.name = name
        self.cameras = policy_cameras(policy.config)
        self.device = device or str(next(policy.parameters()).device)

    def start(self, sim: SimEnv, seed: int) -> None:
        self.policy.reset()

    def next_keypose(self, step: Step, info: EpisodeInfo) -> KeyPoseTarget:
        batch = batch_from_step(step, info, list(self.cameras), self.policy.config.depth_unit, self.device)
        with torch.no_grad():
            action = self.policy.select_action(batch)
        return KeyPoseTarget.from_action(action[0].detach().cpu().double().numpy())


def as_agent(policy) -> KeyPoseAgent:
    """``"oracle"``, a :class:`KeyPoseAgent` (used as it is) or a policy (wrapped in :class:`SRVTAgent`)."""
    if isinstance(policy, str):
        if policy != "oracle":
            raise ValueError(f"policy {policy!r}: pass a policy object, an agent or 'oracle'")
        return OraclePolicy()
    if hasattr(policy, "next_keypose"):
        return policy
    if hasattr(policy, "select_action"):
        return SRVTAgent(policy)
    raise TypeError(f"{type(policy).__name__} is neither a key-pose agent nor a policy with select_action")


# --- results ------------------------------------------------------------------------------------
@dataclass
class EpisodeOutcome:
    """One evaluation episode: success, key poses executed, control steps, executor accuracy."""

    seed: int
    repeat: int
    success: bool
    keyposes: int
    steps: int
    reached: int  # key poses whose motion ended within the executor's tolerance
    mean_pos_error: float  # m, over the executed key poses
    seconds: float
    video: str | None = None


@dataclass
class TaskResults:
    """Every episode of one task, with the success rate of each repeat and their mean and std."""

    task: str
    policy: str
    episodes: int
    repeats: int
    seed: int
    max_keyposes: int
    outcomes: list[EpisodeOutcome] = field(default_factory=list)

    @property
    def repeat_success(self) -> list[float]:
        return [float(np.mean([o.success for o in self.outcomes if o.repeat == r])) for r in range(self.repeats)]

    @property
    def success_mean(self) -> float:
        return float(np.mean(self.repeat_success))

    @property
    def success_std(self) -> float:
        return float(np.std(self.repeat_success))

    def summary(self) -> dict:
        return {"task": self.task, "policy": self.policy, "episodes": self.episodes, "repeats": self.repeats,
                "seed": self.seed, "max_keyposes": self.max_keyposes, "success_mean": self.success_mean,
                "success_std": self.success_std, "repeat_success": self.repeat_success,
                "mean_keyposes": float(np.mean([o.keyposes for o in self.outcomes])),
                "outcomes": [asdict(o) for o in self.outcomes]}


def format_table(results: list[TaskResults]) -> str:
    """A Markdown table: task, policy, success mean +- std over repeats (percent), episodes."""
    lines = ["| task | policy | success % (mean +- std over repeats) | episodes x repeats | key poses / episode |",
             "|---|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r.task} | {r.policy} | {100 * r.success_mean:.1f} +- {100 * r.success_std:.1f} | "
                     f"{r.episodes} x {r.repeats} | {np.mean([o.keyposes for o in r.outcomes]):.1f} |")
    return "\n".join(lines)


def write_json(path: Path, data) -> Path:
    """Atomic: write ``path.part`` then rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)
    return path


# --- videos -------------------------------------------------------------------------------------
class VideoRecorder:
    """Collects frames of one camera every ``every`` control steps (an executor hook); saves a GIF."""

    def __init__(self, camera: str = "agentview", size: tuple[int, int] = (128, 128), every: int = 2,
                 fps: float = 10.0) -> None:
        self.camera, self.size, self.every, self.fps = camera, size, every, fps
        self.frames: list[np.ndarray] = []
        self._count = 0

    def reset(self) -> None:
        self.frames, self._count = [], 0

    def grab(self, sim: SimEnv) -> None:
        self.frames.append(sim.render_cameras((self.camera,), self.size)[self.camera].rgb)

    def __call__(self, sim: SimEnv, action: np.ndarray) -> None:
        if self._count % self.every == 0:
            self.grab(sim)
        self._count += 1

    def save(self, path: Path) -> Path:
        from PIL import Image

        if not self.frames:
            raise ValueError(f"{path}: no frames recorded")
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        images = [Image.fromarray(f) for f in self.frames]
        tmp = path.with_name(path.name + ".part")
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                       duration=int(1000 / self.fps), loop=0)
        os.replace(tmp, path)
        return path


class RolloutRecorder:
    """Writes evaluation rollouts as episode files (an executor hook), for srvt-view and srvt-render.

    State first, as ``srvt-record`` does: every control step is written; the camera frames the
    policy saw go on the step where it was asked for a key pose, and those steps are annotated
    as key poses (method ``policy``). A rollout is kept whether it succeeded or not.
    """

    def __init__(self, out: Path | str, compression: str = "lz4") -> None:
        self.out, self.compression = Path(out), compression
        self.writer = None

    def start(self, sim: SimEnv, info: EpisodeInfo, name: str) -> None:
        """After ``sim.reset``: open ``OUT/name.mcap`` (written as ``.part`` until finished)."""
        from srvt_data.mcap_io import EpisodeWriter

        full = sim.episode_info(episode_id=info.meta.id, instruction=info.instruction, source="evaluation")
        full.cameras = dict(info.cameras)  # each camera at the size the policy renders it
        self.out.mkdir(parents=True, exist_ok=True)
        self.writer = EpisodeWriter(self.out / f"{name}.mcap", full, compression=self.compression)
        self.steps = 0  # the executor's step count: observations and control steps share indices
        self.pending: dict = {}
        self.key_poses: list[KeyPose] = []

    def observed(self, step: Step) -> None:
        """The policy is asked for a key pose at ``step``: its frames go on the next written step.

        A query at the same step as the previous one (the previous key pose needed no motion) is
        one key pose."""
        self.pending = step.cameras
        if not self.key_poses or self.key_poses[-1].index != step.index:
            self.key_poses.append(KeyPose(step.index, step.time_ns, "policy", "policy queried"))

    def __call__(self, sim: SimEnv, action: np.ndarray) -> None:
        if self.writer is None:
            return
        step = sim.observe(self.steps, action)
        step.cameras, self.pending = self.pending, {}
        self.writer.write_step(step)
        self.steps += 1

    def finish(self, sim: SimEnv, gripper: float, success: bool) -> Path:
        """Write the final state (the gripper command held) and close the file."""
        action = np.zeros(7)
        action[-1] = gripper
        self(sim, action)
        path = self.writer.finish(success=success, key_poses=self.key_poses)
        self.writer = None
        return path

    def abort(self) -> None:
        if self.writer is not None:
            self.writer.abort()
            self.writer = None


# --- the loop -----------------------------------------------------------------------------------
def episode_info(sim: SimEnv, cameras: dict[str, tuple[int, int]], instruction: str, seed: int) -> EpisodeInfo:
    """The little of an ``EpisodeInfo`` a policy batch needs: instruction and camera calibration."""
    assert sim.renderer is not None
    infos = {cam: sim.renderer.camera_info(cam, h, w) for cam, (h, w) in cameras.items()}
    meta = EpisodeMeta(id=f"eval-{sim.config.task}-seed{seed}", task=sim.config.task, seed=seed, source="evaluation")
    return EpisodeInfo(meta=meta, instruction=instruction, cameras=infos)


def observe(sim: SimEnv, executor: KeyPoseExecutor, cameras: dict[str, tuple[int, int]]) -> Step:
    """The current state as a Step, with every camera rendered at its own size."""
    action = np.zeros(7)
    action[-1] = executor.gripper
    step = sim.observe(executor.steps, action)
    for cam, size in cameras.items():
        step.cameras.update(sim.render_cameras((cam,), size))
    return step


def run_episode(sim: SimEnv, executor: KeyPoseExecutor, agent: KeyPoseAgent, seed: int, max_keyposes: int,
                instruction: str, recorder: RolloutRecorder | None = None,
                name: str = "") -> tuple[bool, list[ExecutionResult]]:
    """One episode from ``seed``: key poses until success, the agent stops, or ``max_keyposes``.

    With a ``recorder`` (which must also be the executor's hook) the rollout is written to
    ``recorder.out / name.mcap``.
    """
    agent.start(sim, seed)
    sim.reset(seed)
    executor.reset()
    info = episode_info(sim, agent.cameras, instruction, seed)
    if recorder is not None:
        recorder.start(sim, info, name)
    executed: list[ExecutionResult] = []
    try:
        success = sim.success()
        while not success and len(executed) < max_keyposes:
            step = observe(sim, executor, agent.cameras)
            if recorder is not None:
                recorder.observed(step)
            target = agent.next_keypose(step, info)
            if target is None:
                break
            executed.append(executor.execute(target))
            success = sim.success()
        if recorder is not None:
            recorder.finish(sim, executor.gripper, success)
    finally:
        if recorder is not None:
            recorder.abort()  # no-op after finish
    return success, executed


def chain_hooks(*hooks):
    """One executor hook calling each of ``hooks`` (None entries skipped) in order; None if none."""
    active = [h for h in hooks if h is not None]
    if not active:
        return None

    def hook(sim: SimEnv, action: np.ndarray) -> None:
        for h in active:
            h(sim, action)

    return hook


def sim_config_for(task: str, agent: KeyPoseAgent) -> SimConfig:
    size = next(iter(agent.cameras.values()), (128, 128))
    return SimConfig(task=task, cameras=tuple(agent.cameras), image_size=size)


def evaluate(policy, task: str, episodes: int = 25, seed: int = 1000, repeats: int = 1, max_keyposes: int = 25,
             video_dir: Path | str | None = None, video_camera: str = "agentview",
             record_dir: Path | str | None = None, executor_config: ExecutorConfig = ExecutorConfig(),
             instruction: str | None = None, sim: SimEnv | None = None, name: str | None = None,
             progress: bool = True) -> TaskResults:
    """Evaluate ``policy`` (an ``SRVTPolicy``, a :class:`KeyPoseAgent` or ``"oracle"``) on ``task``.

    ``instruction`` defaults to the task expert's (the one the training demos were recorded with).
    ``sim`` may be passed to reuse a built environment (it must be configured for ``task``).
    ``video_dir``: one GIF per episode; ``record_dir``: one rollout episode (.mcap) per episode.
    ``name`` labels the policy in the results (default: the agent's name, ``srvt`` or ``oracle``).
    """
    if episodes < 1 or repeats < 1 or max_keyposes < 1:
        raise ValueError(f"episodes, repeats and max_keyposes must be >= 1 (got {episodes}, {repeats}, {max_keyposes})")
    agent = as_agent(policy)
    label = name or agent.name
    if instruction is None:
        instruction = make_expert(task).instruction if task in EXPERTS else task
    own_sim = sim is None
    if sim is None:
        sim = SimEnv(sim_config_for(task, agent))
    elif sim.config.task != task:
        raise ValueError(f"the sim passed is built for {sim.config.task}, not {task}")
    video = VideoRecorder(video_camera) if video_dir is not None else None
    recorder = RolloutRecorder(record_dir) if record_dir is not None else None
    executor = KeyPoseExecutor(sim, executor_config, hook=chain_hooks(video, recorder))
    results = TaskResults(task, label, episodes, repeats, seed, max_keyposes)
    try:
        runs = [(r, seed + r * episodes + e) for r in range(repeats) for e in range(episodes)]
        bar = tqdm(runs, desc=f"eval {task} ({label})", disable=not progress, unit="ep")
        for repeat, episode_seed in bar:
            start = time.perf_counter()
            if video is not None:
                video.reset()
            stem = f"{task}_{label}_seed{episode_seed:06d}"
            success, executed = run_episode(sim, executor, agent, episode_seed, max_keyposes, instruction,
                                            recorder, stem)
            path = None
            if video is not None:
                video.grab(sim)
                path = str(video.save(Path(video_dir) / f"{stem}_{'success' if success else 'fail'}.gif"))
            results.outcomes.append(EpisodeOutcome(
                seed=episode_seed, repeat=repeat, success=success, keyposes=len(executed),
                steps=sum(x.steps for x in executed), reached=sum(x.reached for x in executed),
                mean_pos_error=float(np.mean([x.pos_error for x in executed])) if executed else float("nan"),
                seconds=time.perf_counter() - start, video=path))
            done = results.outcomes
            bar.set_postfix(success=f"{sum(o.success for o in done)}/{len(done)}")
    finally:
        if own_sim:
            sim.close()
    return results


# --- command line -------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="srvt-eval", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    who = ap.add_mutually_exclusive_group(required=True)
    who.add_argument("--policy.path", dest="policy_path", help="checkpoint directory (pretrained_model)")
    who.add_argument("--oracle", action="store_true", help="replay the task expert's key poses instead")
    ap.add_argument("--task", nargs="+", default=["Lift"], help="robosuite task(s), e.g. Lift Stack")
    ap.add_argument("--episodes", type=int, default=25)
    ap.add_argument("--seed", type=int, default=1000, help="first evaluation seed (keep clear of the demo seeds)")
    ap.add_argument("--repeats", type=int, default=1, help="repeats on further seeds, for the spread")
    ap.add_argument("--max-keyposes", type=int, default=25)
    ap.add_argument("--video", type=Path, default=None, metavar="DIR", help="write one GIF per episode here")
    ap.add_argument("--video-camera", default="agentview")
    ap.add_argument("--record", type=Path, default=None, metavar="DIR",
                    help="write each rollout as an episode .mcap here (view it with srvt-view)")
    ap.add_argument("--out", type=Path, default=None, help="results JSON")
    ap.add_argument("--name", default=None, help="label of the policy in the table (default: srvt or oracle)")
    ap.add_argument("--device", default="cpu")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.device == "cpu":
        torch.set_num_threads(max(1, int(os.environ.get("OMP_NUM_THREADS", "2"))))
    try:
        policy = "oracle" if args.oracle else load_policy(args.policy_path, args.device)
        all_results = [evaluate(policy, task, args.episodes, args.seed, args.repeats, args.max_keyposes,
                                video_dir=args.video, video_camera=args.video_camera, record_dir=args.record,
                                name=args.name)
                       for task in args.task]
    except (FileNotFoundError, ValueError) as exc:
        print(f"srvt-eval: {exc}", file=sys.stderr)
        return 2
    print(format_table(all_results))
    if args.out is not None:
        write_json(args.out, {"policy": args.policy_path or "oracle", "results": [r.summary() for r in all_results]})
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
