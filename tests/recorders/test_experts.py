"""Scripted experts succeed, stop at their waypoints, and are deterministic per seed."""

from __future__ import annotations

import numpy as np
import pytest

from recorders.experts import EXPERTS, make_expert
from recorders.record import RenderPolicy, record_episode
from recorders.sim import SimConfig, SimEnv
from srvt_data.mcap_io import read_episode


@pytest.mark.parametrize("seed", [0, 1])
def test_lift_expert_succeeds(lift_sim, seed):
    result = record_episode(lift_sim, make_expert("Lift"), seed, None, RenderPolicy("none"))
    assert result.success
    assert 20 < result.steps < 200


@pytest.mark.parametrize("seed", [0, 7])
def test_stack_expert_succeeds(stack_sim, seed):
    result = record_episode(stack_sim, make_expert("Stack"), seed, None, RenderPolicy("none"))
    assert result.success


def test_waypoints_are_expert_key_poses(lift_sim, tmp_path):
    """Waypoints land on the steps where the gripper command changes and on the last step."""
    path = tmp_path / "lift.mcap"
    record_episode(lift_sim, make_expert("Lift"), 2, path, RenderPolicy("none"))
    ep = read_episode(path)
    assert ep.meta.success and ep.meta.seed == 2 and ep.info.instruction
    indices = [k.index for k in ep.expert_waypoints]
    assert indices == sorted(indices) and indices[-1] == ep.steps[-1].index
    closed = np.array([s.gripper_closed for s in ep.steps])
    first_close = int(np.argmax(closed))
    assert first_close in indices  # the grasp pose is where the close command starts
    assert all(k.time_ns == ep.steps[k.index].time_ns for k in ep.expert_waypoints)
    # the cube really is lifted at the last key pose: the gripper is closed and above its grasp height
    assert ep.steps[-1].gripper_closed
    assert ep.steps[-1].eef_pose.translation[2] > ep.steps[first_close].eef_pose.translation[2] + 0.1


def test_same_seed_same_episode(lift_sim, tmp_path):
    """A seed gives the same episode after other episodes and in a freshly built environment."""
    record_episode(lift_sim, make_expert("Lift"), 4, tmp_path / "a.mcap", RenderPolicy("none"))
    record_episode(lift_sim, make_expert("Lift"), 5, tmp_path / "other.mcap", RenderPolicy("none"))
    fresh = SimEnv(SimConfig(task="Lift", cameras=()))
    try:
        record_episode(fresh, make_expert("Lift"), 4, tmp_path / "b.mcap", RenderPolicy("none"))
    finally:
        fresh.close()
    a, b, other = (read_episode(tmp_path / n) for n in ("a.mcap", "b.mcap", "other.mcap"))
    assert len(a.steps) == len(b.steps)
    for sa, sb in zip(a.steps, b.steps):
        np.testing.assert_array_equal(sa.sim_state, sb.sim_state)
        np.testing.assert_array_equal(sa.action, sb.action)
    assert not np.array_equal(a.steps[0].sim_state, other.steps[0].sim_state)
    assert a.info.attachments["model.xml"] == b.info.attachments["model.xml"]


def test_every_task_has_an_instruction():
    for task in EXPERTS:
        expert = make_expert(task)
        assert expert.task == task and len(expert.instruction.split()) >= 3


def test_unknown_task_is_a_clear_error():
    with pytest.raises(ValueError, match="no scripted expert for task 'Wipe'"):
        make_expert("Wipe")


@pytest.mark.slow
@pytest.mark.parametrize("task", ["PickPlaceCan", "NutAssemblySquare", "Door"])
def test_other_experts_succeed(task):
    sim = SimEnv(SimConfig(task=task, cameras=()))
    try:
        results = [record_episode(sim, make_expert(task), seed, None, RenderPolicy("none")) for seed in (0, 1)]
    finally:
        sim.close()
    assert all(r.success for r in results)


def test_drive_to_reaches_a_target_pose(lift_sim):
    """The servo the experts use, as the evaluation drives predicted key poses."""
    from recorders.experts.base import Target, drive_to, top_down

    lift_sim.reset(0)
    start = lift_sim.eef_pose().translation
    target = Target(start + np.array([0.05, -0.1, 0.08]), top_down(np.pi / 4), -1.0)
    reached, steps = drive_to(lift_sim, target, pos_tol=0.01, rot_tol=0.05, max_steps=150)
    assert reached and 0 < steps < 150
    assert np.linalg.norm(lift_sim.eef_pose().translation - target.position) <= 0.01
