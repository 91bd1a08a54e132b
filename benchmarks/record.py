"""Recorder cost, measured in one run on the same episodes (Lift expert, same cameras):

1. overhead of ``record_episode`` (state + cameras every step, written to MCAP) over bare
   robosuite ``env.step`` with the same cameras as observations (target <= 10%);
2. speed-up of key-pose-only rendering over every-step rendering.

    .venv/bin/python benchmarks/record.py [--episodes 3] [--cameras agentview,robot0_eye_in_hand] [--size 128]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import robosuite

from recorders.experts import make_expert
from recorders.record import RenderPolicy, record_episode
from recorders.sim import SimConfig, SimEnv


def expert_actions(task: str, seeds: list[int]) -> dict[int, list[np.ndarray]]:
    """The expert's action sequence per seed, from a run without cameras."""
    sim = SimEnv(SimConfig(task=task, cameras=()))
    out = {}
    for seed in seeds:
        sim.reset(seed)
        expert = make_expert(task)
        expert.reset(sim)
        actions = []
        while (decision := expert.act(sim)) is not None:
            actions.append(decision.action)
            if expert.done:
                break
            sim.step(decision.action)
        out[seed] = actions
    sim.close()
    return out


def make_bare_env(task: str, cameras: list[str], size: int, controller: dict):
    """robosuite alone, cameras (RGB-D) as observations at every env.step."""
    env = robosuite.make(task, robots="Panda", controller_configs=controller, has_renderer=False,
                         has_offscreen_renderer=True, use_camera_obs=True, camera_names=cameras,
                         camera_heights=size, camera_widths=size, camera_depths=True, control_freq=20,
                         horizon=500, ignore_done=True, hard_reset=False, reward_shaping=False)
    env.reset()  # build the render context outside the timing, as SimEnv does before its first episode
    return env


def bare_episode(env, seed: int, actions: list[np.ndarray]) -> float:
    start = time.perf_counter()
    np.random.seed(seed)
    env.reset()
    for action in actions:
        env.step(action)
    return time.perf_counter() - start


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="Lift")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--cameras", default="agentview,robot0_eye_in_hand")
    parser.add_argument("--size", type=int, default=128)
    args = parser.parse_args(argv)
    cameras = args.cameras.split(",")
    seeds = list(range(args.episodes))
    actions = expert_actions(args.task, seeds)
    steps = sum(len(a) for a in actions.values())
    recorders = {render: SimEnv(SimConfig(task=args.task, cameras=tuple(cameras), image_size=(args.size, args.size)))
                 for render in ("every", "keyposes")}
    bare_env = make_bare_env(args.task, cameras, args.size, recorders["every"].controller_config)
    for sim in recorders.values():
        sim.reset(seeds[0])  # render contexts built outside the timing
    seconds = {"bare": 0.0, "every": 0.0, "keyposes": 0.0}
    rendered = {"every": 0, "keyposes": 0}
    with tempfile.TemporaryDirectory() as tmp:
        for seed in seeds:  # interleaved, so a change in machine load hits every variant alike
            seconds["bare"] += bare_episode(bare_env, seed, actions[seed])
            for render, sim in recorders.items():
                result = record_episode(sim, make_expert(args.task), seed, Path(tmp) / f"{render}_{seed}.mcap",
                                        RenderPolicy.parse(render))
                seconds[render] += result.seconds
                rendered[render] += result.rendered_steps
        size_every = sum(p.stat().st_size for p in Path(tmp).glob("every_*.mcap"))
    bare_env.close()
    for sim in recorders.values():
        sim.close()
    bare, every, keyposes = seconds["bare"], seconds["every"], seconds["keyposes"]
    n_every, n_key = rendered["every"], rendered["keyposes"]
    print(f"{args.task}, {args.episodes} episodes, {steps} steps, cameras {cameras} at {args.size}x{args.size} RGB-D")
    print(f"bare robosuite env.step with camera obs : {bare:7.2f} s  {steps / bare:6.1f} steps/s")
    print(f"recorder, render every step (MCAP)      : {every:7.2f} s  {steps / every:6.1f} steps/s  "
          f"({n_every} rendered steps, {size_every / 1e6:.1f} MB)")
    print(f"recorder, render key poses only         : {keyposes:7.2f} s  {steps / keyposes:6.1f} steps/s  "
          f"({n_key} rendered steps)")
    print(f"recorder overhead vs bare env.step      : {100 * (every / bare - 1):+6.1f} %  (target <= +10 %)")
    print(f"key-pose rendering speed-up over every  : {every / keyposes:6.2f} x")


if __name__ == "__main__":
    main()
