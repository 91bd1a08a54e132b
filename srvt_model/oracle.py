"""The oracle policy: replays a scripted expert's key poses (its waypoints) through the executor.

It validates the executor independently of learning: if the expert's own key poses, executed
open loop from the same seed, solve the task, a policy that predicts them well can too.
Key poses come from a fresh expert run on the episode's seed (no cameras, ~100 steps) or from a
recorded episode's expert waypoints; each is the grip-site pose at the waypoint step and the
gripper command of that step's action (the command the expert applies from there on).
"""

from __future__ import annotations

from pathlib import Path

from recorders.experts import make_expert
from recorders.sim import SimEnv
from srvt_data.episode import Episode, EpisodeInfo, Step
from srvt_data.mcap_io import read_episode
from srvt_model.executor import KeyPoseTarget


def step_target(step: Step) -> KeyPoseTarget:
    return KeyPoseTarget(step.eef_pose.translation.copy(), step.eef_pose.rotation.copy(), bool(step.gripper_closed))


def expert_keyposes(sim: SimEnv, seed: int) -> tuple[list[KeyPoseTarget], bool]:
    """Run the task's expert from ``seed`` and return its waypoints as key poses and its success.

    Leaves the sim mid-episode: reset it before executing the key poses.
    """
    expert = make_expert(sim.config.task)
    sim.reset(seed)
    expert.reset(sim)
    targets: list[KeyPoseTarget] = []
    for index in range(sim.config.horizon):
        decision = expert.act(sim)
        if decision is None:
            break
        if decision.waypoint is not None:
            targets.append(step_target(sim.observe(index, decision.action)))
        if expert.done:
            break
        sim.step(decision.action)
    return targets, sim.success()


def episode_keyposes(episode: Episode | str | Path, which: str = "expert") -> list[KeyPoseTarget]:
    """Key poses of a recorded episode: its ``expert`` waypoints or its extracted ``key_poses``."""
    if not isinstance(episode, Episode):
        episode = read_episode(episode)
    marks = episode.expert_waypoints if which == "expert" else episode.key_poses
    if not marks:
        raise ValueError(f"episode {episode.meta.id}: no {which} key poses to replay")
    by_index = {s.index: s for s in episode.steps}
    return [step_target(by_index[k.index]) for k in marks]


class OraclePolicy:
    """A key-pose agent for :func:`srvt_model.evaluate.evaluate` replaying expert waypoints.

    ``start(sim, seed)`` runs the expert on that seed (the evaluation resets the sim afterwards),
    ``next_keypose`` hands out the waypoints in order and None when they are used up.
    """

    name = "oracle"
    cameras: dict[str, tuple[int, int]] = {}
    instruction = ""

    def __init__(self) -> None:
        self._queue: list[KeyPoseTarget] = []
        self.expert_success: bool | None = None

    def start(self, sim: SimEnv, seed: int) -> None:
        self._queue, self.expert_success = expert_keyposes(sim, seed)

    def next_keypose(self, step: Step, info: EpisodeInfo) -> KeyPoseTarget | None:
        return self._queue.pop(0) if self._queue else None
