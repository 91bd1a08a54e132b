"""Execute key poses in robosuite: OSC_POSE motion to a target gripper pose, then the gripper command.

A key pose is a target grip-site pose in the world frame plus a gripper state. Executing it:

1. **Move** along a straight line in position and a slerp in orientation from the current pose to
   the target, advancing an intermediate waypoint by at most ``step_pos`` metres / ``step_rot``
   radians per control step. Each step commands the OSC_POSE delta towards the waypoint, scaled
   to the controller's input range (``output_max``: 0.05 m and 0.5 rad per unit) and capped at
   ``speed``. The gripper command of the previous key pose is held while moving (closed stays
   closed, so a grasped object travels along).
2. **Settle** on the target until the position and angle errors are within ``pos_tol`` /
   ``rot_tol`` or ``max_steps`` control steps have passed in total.
3. **Gripper**: if the key pose's gripper state differs from the held one, command it for
   ``gripper_steps`` steps while holding the pose.

A parallel gripper looks the same after a half turn about its approach axis; with
``symmetric_gripper`` the executor drives to whichever of the two equivalent orientations is the
smaller rotation away (a predicted yaw beyond the wrist's joint limit then stays reachable).

OSC_POSE's delta input is expressed in the robot base frame; for the single-arm Panda tasks the
base and world axes coincide (checked at construction), so world-frame errors are sent as is.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from recorders.sim import SimEnv

OPEN, CLOSE = -1.0, 1.0


@dataclass(frozen=True)
class KeyPoseTarget:
    """A key pose to execute: position (3,) world m, quaternion (4,) xyzw world, gripper state."""

    position: np.ndarray
    quat_xyzw: np.ndarray
    gripper_closed: bool

    @classmethod
    def from_action(cls, action) -> KeyPoseTarget:
        """From a policy action (8,) ``[x, y, z, qx, qy, qz, qw, gripper_closed]``."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (8,) or not np.all(np.isfinite(a)):
            raise ValueError(f"a key-pose action needs 8 finite values [x, y, z, qx, qy, qz, qw, closed], got {a}")
        quat = a[3:7]
        norm = np.linalg.norm(quat)
        if norm < 1e-6:
            raise ValueError(f"key-pose quaternion {quat} has zero norm")
        return cls(a[:3].copy(), quat / norm, bool(a[7] > 0.5))

    def as_action(self) -> np.ndarray:
        return np.concatenate([self.position, self.quat_xyzw, [float(self.gripper_closed)]])


@dataclass(frozen=True)
class ExecutorConfig:
    """Motion limits and stopping rule of one key pose (see the module docstring)."""

    step_pos: float = 0.015  # m the interpolated waypoint advances per control step
    step_rot: float = 0.08  # rad the interpolated waypoint advances per control step
    speed: float = 1.0  # cap on each commanded delta, as a fraction of the controller's input range
    pos_tol: float = 0.005  # m
    rot_tol: float = 0.05  # rad
    max_steps: int = 120  # control steps for moving + settling, per key pose
    symmetric_gripper: bool = True  # a half turn about the grip-site z axis gives the same grasp
    gripper_steps: int = 10  # control steps the new gripper command is applied
    pos_scale: float = 0.05  # OSC_POSE output_max, position (m per unit input)
    rot_scale: float = 0.5  # OSC_POSE output_max, axis-angle (rad per unit input)


@dataclass
class ExecutionResult:
    """What executing one key pose gave: tolerance reached, control steps used, final errors.

    Errors are measured against the orientation driven to (with ``symmetric_gripper``, possibly
    the target's half-turn twin); ``steps`` counts motion and gripper steps.
    """

    reached: bool
    steps: int
    pos_error: float  # m, after the motion (before the gripper steps)
    rot_error: float  # rad, after the motion
    final_pos_error: float  # m, after the gripper steps


StepHook = Callable[[SimEnv, np.ndarray], None]
"""Called before every control step with the sim and the action (7,) about to be applied."""


class KeyPoseExecutor:
    """Drives one :class:`SimEnv` through key poses; call :meth:`reset` after every ``sim.reset``.

    ``hook`` (optional) sees every control step, e.g. to record it with ``sim.observe`` or to grab
    video frames.
    """

    def __init__(self, sim: SimEnv, config: ExecutorConfig = ExecutorConfig(), hook: StepHook | None = None) -> None:
        self.sim = sim
        self.config = config
        self.hook = hook
        self.gripper = OPEN
        self.steps = 0  # control steps since reset

    def reset(self) -> None:
        """After ``sim.reset``: robosuite starts every episode with the gripper open."""
        self._check_base_frame()
        self.gripper = OPEN
        self.steps = 0

    def _check_base_frame(self) -> None:
        robot = self.sim.robot
        body = self.sim.env.sim.model.body_name2id(robot.robot_model.root_body)
        base = self.sim.env.sim.data.xmat[body].reshape(3, 3)
        if not np.allclose(base, np.eye(3), atol=1e-6):
            raise ValueError(f"{self.sim.config.task}/{self.sim.config.robot}: the robot base is rotated against the "
                             "world; OSC_POSE deltas in the base frame would need rotating (not supported)")

    # --- errors and single steps -----------------------------------------------------------------
    def errors(self, position: np.ndarray, rotation: Rotation) -> tuple[np.ndarray, np.ndarray]:
        """World-frame position error (3,) m and rotation error as a rotation vector (3,) rad."""
        pose = self.sim.eef_pose()
        pos_err = np.asarray(position, dtype=np.float64) - pose.translation
        rot_err = (rotation * Rotation.from_quat(pose.rotation).inv()).as_rotvec()
        return pos_err, rot_err

    def _servo(self, position: np.ndarray, rotation: Rotation, gripper: float) -> None:
        cfg = self.config
        pos_err, rot_err = self.errors(position, rotation)
        action = np.concatenate([
            np.clip(pos_err / cfg.pos_scale, -cfg.speed, cfg.speed),
            np.clip(rot_err / cfg.rot_scale, -cfg.speed, cfg.speed),
            [gripper],
        ])
        if self.hook is not None:
            self.hook(self.sim, action)
        self.sim.step(action)
        self.steps += 1

    # --- one key pose ----------------------------------------------------------------------------
    def execute(self, target: KeyPoseTarget) -> ExecutionResult:
        """Move to ``target`` (holding the current gripper command), then apply its gripper state."""
        cfg = self.config
        start = self.sim.eef_pose()
        start_rot = Rotation.from_quat(start.rotation)
        goal_rot = self.goal_rotation(Rotation.from_quat(target.quat_xyzw), start_rot)
        distance = float(np.linalg.norm(target.position - start.translation))
        angle = float((goal_rot * start_rot.inv()).magnitude())
        n = max(1, math.ceil(distance / cfg.step_pos), math.ceil(angle / cfg.step_rot))
        slerp = Slerp([0.0, 1.0], Rotation.concatenate([start_rot, goal_rot]))
        used = 0
        # move along the interpolated path, then settle on the target
        while used < cfg.max_steps:
            s = min(1.0, (used + 1) / n)
            if s >= 1.0 and self._within(target.position, goal_rot):
                break
            waypoint = start.translation + s * (target.position - start.translation)
            self._servo(waypoint, slerp([s])[0], self.gripper)
            used += 1
        pos_err, rot_err = (float(np.linalg.norm(e)) for e in self.errors(target.position, goal_rot))
        reached = pos_err <= cfg.pos_tol and rot_err <= cfg.rot_tol
        command = CLOSE if target.gripper_closed else OPEN
        if command != self.gripper:
            self.gripper = command
            for _ in range(cfg.gripper_steps):
                self._servo(target.position, goal_rot, command)
                used += 1
        final = float(np.linalg.norm(self.errors(target.position, goal_rot)[0]))
        return ExecutionResult(reached, used, pos_err, rot_err, final)

    def goal_rotation(self, target: Rotation, current: Rotation) -> Rotation:
        """The target orientation, or its half-turn twin about its own z axis when that is nearer."""
        if not self.config.symmetric_gripper:
            return target
        twin = target * Rotation.from_rotvec([0.0, 0.0, np.pi])
        return twin if (twin * current.inv()).magnitude() < (target * current.inv()).magnitude() else target

    def _within(self, position: np.ndarray, rotation: Rotation) -> bool:
        pos_err, rot_err = self.errors(position, rotation)
        return float(np.linalg.norm(pos_err)) <= self.config.pos_tol and float(np.linalg.norm(rot_err)) <= self.config.rot_tol
