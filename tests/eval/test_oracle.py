"""The oracle policy (expert waypoints replayed through the executor) solves every task with an expert.

This validates the executor independently of learning. One seed per task runs by default;
more seeds are marked slow.
"""

from __future__ import annotations

import numpy as np
import pytest

from recorders.experts import make_expert
from recorders.record import RenderPolicy, record_episode
from recorders.sim import SimConfig, SimEnv
from srvt_model.evaluate import evaluate
from srvt_model.executor import KeyPoseExecutor
from srvt_model.oracle import episode_keyposes, expert_keyposes

TASKS = ["Lift", "Stack", "PickPlaceCan", "NutAssemblySquare", "Door"]


def oracle_success(task: str, seeds: list[int]) -> list[bool]:
    sim = SimEnv(SimConfig(task=task, cameras=()))
    try:
        results = evaluate("oracle", task, episodes=len(seeds), seed=seeds[0], sim=sim, progress=False)
    finally:
        sim.close()
    assert [o.seed for o in results.outcomes] == seeds
    for o in results.outcomes:
        assert o.keyposes >= 3 and o.reached >= 2, o  # the executor really moved to the expert's poses
    return [o.success for o in results.outcomes]


@pytest.mark.parametrize("task", TASKS)
def test_oracle_succeeds_on_one_seed(task):
    assert oracle_success(task, [11]) == [True]


@pytest.mark.slow
@pytest.mark.parametrize("task", TASKS)
def test_oracle_succeeds_on_more_seeds(task):
    assert all(oracle_success(task, [20, 21, 22, 23, 24]))


def test_recorded_waypoints_replay_and_match_a_fresh_expert_run(lift_eval_sim, tmp_path):
    """Key poses from a recorded episode equal a fresh expert run's, and replaying them succeeds."""
    sim = lift_eval_sim
    path = tmp_path / "lift.mcap"
    assert record_episode(sim, make_expert("Lift"), 5, path, RenderPolicy("none")).success
    recorded = episode_keyposes(path)
    fresh, expert_ok = expert_keyposes(sim, 5)
    assert expert_ok and len(recorded) == len(fresh) == 3
    for a, b in zip(recorded, fresh):
        np.testing.assert_allclose(a.position, b.position, atol=1e-9)
        np.testing.assert_allclose(a.quat_xyzw, b.quat_xyzw, atol=1e-9)
        assert a.gripper_closed == b.gripper_closed
    assert [k.gripper_closed for k in recorded] == [False, True, True]  # pre-grasp, grasp (then close), lifted
    sim.reset(5)
    executor = KeyPoseExecutor(sim)
    executor.reset()
    for target in recorded:
        executor.execute(target)
    assert sim.success()


def test_episode_without_waypoints_is_a_clear_error(lift_eval_sim, tmp_path):
    path = tmp_path / "lift.mcap"
    record_episode(lift_eval_sim, make_expert("Lift"), 6, path, RenderPolicy("none"))
    with pytest.raises(ValueError, match="no key_poses key poses to replay"):
        episode_keyposes(path, which="key_poses")
