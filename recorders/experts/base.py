"""Scripted experts: state machines over privileged object poses, executed with OSC_POSE deltas.

An expert is a sequence of :class:`Phase` s. Each phase computes, when it starts, a target
gripper pose (position + orientation) and a gripper command from the simulator's true object
poses, then servoes the end effector to it. The step at which a phase's target is reached is an
*expert waypoint*: the ground-truth key pose (the step whose state is at the target and whose
action carries the next gripper command).

Orientation convention: ``top_down(yaw)`` is the grip-site rotation pointing straight down with
the fingers closing along the world-xy direction ``(cos yaw, sin yaw)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from recorders.sim import SimEnv

OPEN, CLOSE = -1.0, 1.0
POS_SCALE, ROT_SCALE = 0.05, 0.5  # OSC_POSE output_max: metres / radians per unit input


def top_down(yaw: float) -> np.ndarray:
    """(3, 3) grip-site rotation: z down, fingers closing along (cos yaw, sin yaw, 0)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def body_yaw(quat_wxyz: np.ndarray) -> float:
    """Yaw (rad) of a MuJoCo body quaternion (w, x, y, z): the angle of its x axis in world xy."""
    m = Rotation.from_quat(np.roll(np.asarray(quat_wxyz, dtype=np.float64), -1)).as_matrix()
    return float(np.arctan2(m[1, 0], m[0, 0]))


def nearest_yaw(yaw: float, reference: float, period: float) -> float:
    """The angle ``yaw + k * period`` closest to ``reference``."""
    return yaw + period * np.round((reference - yaw) / period)


def gripper_yaw(rotation: np.ndarray) -> float:
    """Yaw of a grip-site rotation's finger axis (its x column)."""
    return float(np.arctan2(rotation[1, 0], rotation[0, 0]))


@dataclass
class Target:
    """A gripper pose to reach: position (3,), rotation (3, 3), gripper command (-1 open, +1 close)."""

    position: np.ndarray
    rotation: np.ndarray
    gripper: float


def pose_error(sim: SimEnv, target: Target) -> tuple[np.ndarray, np.ndarray]:
    """(position error (3,) m, rotation error as a world-frame rotation vector (3,) rad) to ``target``."""
    pose = sim.eef_pose()
    pos_err = target.position - pose.translation
    rot_err = (Rotation.from_matrix(target.rotation) * Rotation.from_quat(pose.rotation).inv()).as_rotvec()
    return pos_err, rot_err


def servo_action(sim: SimEnv, target: Target, speed: float = 1.0, gain: float = 1.0) -> np.ndarray:
    """The OSC_POSE delta action (7,) that moves the grip site towards ``target`` this step.

    Position and rotation errors are scaled to the controller's per-step maximum (0.05 m, 0.5 rad),
    multiplied by ``gain`` and clipped to ``speed`` (position) and 1 (rotation).
    """
    pos_err, rot_err = pose_error(sim, target)
    dpos = np.clip(gain * pos_err / POS_SCALE, -speed, speed)
    drot = np.clip(rot_err / ROT_SCALE, -1.0, 1.0)
    return np.concatenate([dpos, drot, [target.gripper]])


def drive_to(sim: SimEnv, target: Target, pos_tol: float = 0.01, rot_tol: float = 0.1, max_steps: int = 100,
             speed: float = 1.0) -> tuple[bool, int]:
    """Servo until ``target`` is within tolerance or ``max_steps`` pass; returns (reached, steps).

    For executing predicted key poses (closed-loop evaluation) with the experts' controller.
    """
    for steps in range(max_steps):
        pos_err, rot_err = pose_error(sim, target)
        if np.linalg.norm(pos_err) <= pos_tol and np.linalg.norm(rot_err) <= rot_tol:
            return True, steps
        sim.step(servo_action(sim, target, speed))
    pos_err, rot_err = pose_error(sim, target)
    return bool(np.linalg.norm(pos_err) <= pos_tol and np.linalg.norm(rot_err) <= rot_tol), max_steps


@dataclass
class Phase:
    """One stage of an expert.

    ``plan(sim, expert)`` returns the :class:`Target`, called once when the phase starts.
    The phase ends when the target is within ``pos_tol`` (m) and ``rot_tol`` (rad) and at least
    ``min_steps`` steps passed, or after ``max_steps`` steps. ``waypoint`` names the key pose
    recorded where it ends (None: not a key pose, e.g. waiting for the gripper to close).
    ``speed`` caps the commanded delta (fraction of the controller's per-step maximum).
    """

    name: str
    plan: Callable[[SimEnv, "Expert"], Target]
    pos_tol: float = 0.01
    rot_tol: float = 0.1
    min_steps: int = 0
    max_steps: int = 100
    waypoint: str | None = None
    speed: float = 1.0
    gain: float = 1.0


@dataclass
class ExpertAction:
    """What the expert does at one step: the OSC_POSE action (7,) and the waypoint reached here."""

    action: np.ndarray
    waypoint: str | None = None


@dataclass
class Expert:
    """Runs its phases in order; :meth:`act` returns None once the last phase is done.

    Subclasses set ``task``, ``instruction`` and ``phases()``; ``memory`` holds values measured
    during the episode (e.g. where the object sits in the hand after the grasp).
    """

    task: str = ""
    instruction: str = ""
    memory: dict = field(default_factory=dict)

    def phases(self) -> list[Phase]:
        raise NotImplementedError

    # -- the state machine ------------------------------------------------------------------------
    def reset(self, sim: SimEnv) -> None:
        self.memory = {}
        self._phases = self.phases()
        self._index = 0
        self._steps = 0
        self._target: Target | None = None
        self._last_gripper = OPEN
        self.reached: list[str] = []

    @property
    def done(self) -> bool:
        return self._index >= len(self._phases)

    def act(self, sim: SimEnv) -> ExpertAction | None:
        """The action at the current state, or None when the plan is finished."""
        if self.done:
            return None
        waypoint = None
        while True:
            phase = self._phases[self._index]
            if self._target is None:
                self._target = phase.plan(sim, self)
                self._steps = 0
            if not self._finished(sim, phase):
                break
            self.reached.append(phase.name)
            waypoint = phase.waypoint or waypoint
            self._index += 1
            self._target = None
            if self.done:
                # hold still at the final pose, keeping the last gripper command
                return ExpertAction(self._hold_action(), waypoint)
        self._steps += 1
        action = servo_action(sim, self._target, phase.speed, phase.gain)
        self._last_gripper = self._target.gripper
        return ExpertAction(action, waypoint)

    def _finished(self, sim: SimEnv, phase: Phase) -> bool:
        if self._steps >= phase.max_steps:
            return True
        if self._steps < phase.min_steps:
            return False
        pos_err, rot_err = pose_error(sim, self._target)
        return float(np.linalg.norm(pos_err)) <= phase.pos_tol and float(np.linalg.norm(rot_err)) <= phase.rot_tol

    def _hold_action(self) -> np.ndarray:
        action = np.zeros(7)
        action[-1] = self._last_gripper
        return action


# -- phase helpers used by several experts -----------------------------------------------------------
def hold(gripper: float) -> Callable[[SimEnv, Expert], Target]:
    """Stay where the gripper is now, with ``gripper`` commanded (used to close or open)."""

    def plan(sim: SimEnv, expert: Expert) -> Target:
        pose = sim.eef_pose()
        return Target(pose.translation.copy(), Rotation.from_quat(pose.rotation).as_matrix(), gripper)

    return plan


def retreat_up(height: float) -> Callable[[SimEnv, Expert], Target]:
    """Open the gripper and rise ``height`` metres straight up from where it is now."""

    def plan(sim: SimEnv, expert: Expert) -> Target:
        pose = sim.eef_pose()
        return Target(pose.translation + np.array([0.0, 0.0, height]), Rotation.from_quat(pose.rotation).as_matrix(), OPEN)

    return plan

