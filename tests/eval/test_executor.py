"""The key-pose executor reaches commanded poses within tolerance, holds the gripper, and stops at its cap."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from srvt_model.executor import CLOSE, OPEN, ExecutorConfig, KeyPoseExecutor, KeyPoseTarget


class ActionLog:
    def __init__(self) -> None:
        self.actions: list[np.ndarray] = []

    def __call__(self, sim, action) -> None:
        self.actions.append(np.array(action))


def offset_target(sim, dpos, euler_deg, closed=False) -> KeyPoseTarget:
    pose = sim.eef_pose()
    rot = Rotation.from_euler("xyz", euler_deg, degrees=True) * Rotation.from_quat(pose.rotation)
    return KeyPoseTarget(pose.translation + np.asarray(dpos, dtype=float), rot.as_quat(), closed)


def pose_errors(sim, target: KeyPoseTarget) -> tuple[float, float]:
    pose = sim.eef_pose()
    pos = float(np.linalg.norm(pose.translation - target.position))
    rot = float((Rotation.from_quat(target.quat_xyzw) * Rotation.from_quat(pose.rotation).inv()).magnitude())
    return pos, rot


@pytest.mark.parametrize("dpos, euler", [
    ((0.10, -0.08, -0.12), (0, 0, 35)),   # down and sideways with a yaw
    ((-0.05, 0.12, 0.05), (12, -8, -20)),  # up with a tilt
])
def test_executor_reaches_commanded_pose(lift_eval_sim, dpos, euler):
    sim = lift_eval_sim
    sim.reset(seed=0)
    log = ActionLog()
    config = ExecutorConfig()
    executor = KeyPoseExecutor(sim, config, hook=log)
    executor.reset()
    target = offset_target(sim, dpos, euler)
    result = executor.execute(target)
    pos_err, rot_err = pose_errors(sim, target)
    assert result.reached, result
    assert pos_err <= config.pos_tol and rot_err <= config.rot_tol
    assert result.pos_error == pytest.approx(pos_err) and result.rot_error == pytest.approx(rot_err)
    assert 0 < result.steps < config.max_steps and result.steps == len(log.actions) == executor.steps
    arm = np.array(log.actions)[:, :6]
    assert np.abs(arm).max() <= config.speed + 1e-12  # per-step deltas within the controller's input range
    # interpolated: the first command aims one path increment ahead, not at the far target
    assert np.linalg.norm(arm[0, :3]) * config.pos_scale <= 2 * config.step_pos


def test_gripper_is_applied_after_the_motion_and_held_while_moving(lift_eval_sim):
    sim = lift_eval_sim
    sim.reset(seed=1)
    log = ActionLog()
    executor = KeyPoseExecutor(sim, ExecutorConfig(gripper_steps=12), hook=log)
    executor.reset()
    first = executor.execute(offset_target(sim, (0.0, 0.0, 0.05), (0, 0, 0), closed=True))
    grip = np.array(log.actions)[:, -1]
    moving = first.steps - 12
    assert np.all(grip[:moving] == OPEN) and np.all(grip[moving:] == CLOSE)
    width_closed = sim.gripper_width()
    log.actions.clear()
    second = executor.execute(offset_target(sim, (0.08, 0.05, 0.0), (0, 0, 20), closed=True))
    assert second.reached
    assert len(log.actions) == second.steps and all(a[-1] == CLOSE for a in log.actions)  # closed stays closed
    assert sim.gripper_width() <= width_closed + 1e-3
    log.actions.clear()
    executor.execute(offset_target(sim, (0.0, 0.0, 0.0), (0, 0, 0), closed=False))
    assert log.actions[-1][-1] == OPEN and sim.gripper_width() > width_closed + 0.02


def test_unreachable_pose_stops_at_the_step_cap(lift_eval_sim):
    sim = lift_eval_sim
    sim.reset(seed=2)
    config = ExecutorConfig(max_steps=40)
    executor = KeyPoseExecutor(sim, config)
    executor.reset()
    table_top = sim.env.model.mujoco_arena.table_offset[2]
    target = offset_target(sim, (0.0, 0.0, 0.0), (0, 0, 0))
    target = KeyPoseTarget(np.r_[target.position[:2], table_top - 0.3], target.quat_xyzw, False)  # under the table
    result = executor.execute(target)
    assert not result.reached and result.steps == config.max_steps
    assert result.pos_error > 0.1


def test_key_pose_from_policy_action():
    t = KeyPoseTarget.from_action([0.1, 0.2, 0.9, 0.0, 0.0, 0.0, 2.0, 1.0])
    np.testing.assert_allclose(t.quat_xyzw, [0, 0, 0, 1])
    assert t.gripper_closed and not KeyPoseTarget.from_action([0, 0, 1, 0, 0, 0, 1, 0.2]).gripper_closed
    np.testing.assert_allclose(KeyPoseTarget.from_action(t.as_action()).as_action(), t.as_action())
    with pytest.raises(ValueError, match="8 finite values"):
        KeyPoseTarget.from_action([0.0] * 7)
    with pytest.raises(ValueError, match="8 finite values"):
        KeyPoseTarget.from_action([np.nan] + [0.0] * 7)
    with pytest.raises(ValueError, match="zero norm"):
        KeyPoseTarget.from_action([0.0] * 8)


def test_symmetric_gripper_takes_the_nearer_half_turn(lift_eval_sim):
    sim = lift_eval_sim
    sim.reset(seed=3)
    executor = KeyPoseExecutor(sim)
    executor.reset()
    current = Rotation.from_quat(sim.eef_pose().rotation)
    target = current * Rotation.from_euler("z", 170, degrees=True)  # 170 degrees about the approach axis
    goal = executor.goal_rotation(target, current)
    assert np.degrees((goal * current.inv()).magnitude()) == pytest.approx(10.0, abs=1e-6)
    near = current * Rotation.from_euler("z", 40, degrees=True)
    assert (executor.goal_rotation(near, current) * near.inv()).magnitude() < 1e-9
    plain = KeyPoseExecutor(sim, ExecutorConfig(symmetric_gripper=False))
    assert (plain.goal_rotation(target, current) * target.inv()).magnitude() < 1e-9
    result = executor.execute(KeyPoseTarget(sim.eef_pose().translation, target.as_quat(), False))
    assert result.reached and result.steps < 30
    final = Rotation.from_quat(sim.eef_pose().rotation)
    assert np.degrees((goal * final.inv()).magnitude()) < 3.0
