"""Door: grasp the lever handle, turn it down to release the latch, and pull the door open."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from recorders.experts.base import CLOSE, OPEN, Expert, Phase, Target, hold
from recorders.sim import SimEnv


def rotate_about(point: np.ndarray, rotation: np.ndarray, anchor: np.ndarray, axis: np.ndarray,
                 angle: float) -> tuple[np.ndarray, np.ndarray]:
    """A pose (point (3,), rotation (3, 3)) turned by ``angle`` about the line (anchor, axis)."""
    turn = Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()
    return anchor + turn @ (point - anchor), turn @ rotation


@dataclass
class DoorExpert(Expert):
    """Side grasp of the lever (rolling the wrist first if the turn would hit its joint limit),
    lever turned down about the latch axis, door swung about its hinge while holding the lever."""

    task: str = "Door"
    instruction: str = "turn the handle and pull the door open"
    handle_turn: float = 1.45  # rad the lever is pressed down (the latch releases past ~1.3)
    door_open: float = 0.45  # rad the door is pulled (success needs > 0.3)
    turn_steps: int = 3
    pull_steps: int = 3

    def phases(self) -> list[Phase]:
        phases = [
            Phase("pre_grasp", self._at_handle(0.08), pos_tol=0.01, rot_tol=0.05, max_steps=100),
            Phase("wrist_0", self._wrist_room(0), pos_tol=0.01, rot_tol=0.1, max_steps=40),
            Phase("wrist_1", self._wrist_room(1), pos_tol=0.01, rot_tol=0.1, max_steps=40,
                  waypoint="pre-grasp in front of the handle"),
            Phase("grasp", self._at_handle(0.0), pos_tol=0.006, rot_tol=0.05, max_steps=60, speed=0.5,
                  waypoint="grasp pose at the handle"),
            Phase("close", hold(CLOSE), pos_tol=1.0, rot_tol=10.0, min_steps=10, max_steps=10),
        ]
        # the lever and the door move along arcs: follow each in a few chords
        for i in range(self.turn_steps):
            lever = self.handle_turn * (i + 1) / self.turn_steps
            phases.append(Phase(f"turn_{i}", self._turn_handle(lever), pos_tol=0.01, rot_tol=0.1, max_steps=40,
                                waypoint="handle turned down" if i == self.turn_steps - 1 else None))
        for i in range(self.pull_steps):
            door = self.door_open * (i + 1) / self.pull_steps
            phases.append(Phase(f"pull_{i}", self._pull(door), pos_tol=0.015, rot_tol=0.15, max_steps=30,
                                speed=0.5, gain=2.0,
                                waypoint="door pulled open" if i == self.pull_steps - 1 else None))
        return phases

    def _handle(self, sim: SimEnv) -> np.ndarray:
        env = sim.env
        return env.sim.data.site_xpos[env.sim.model.site_name2id(env.door.important_sites["handle"])].copy()

    def _joint(self, sim: SimEnv, name: str) -> tuple[np.ndarray, np.ndarray]:
        model, data = sim.env.sim.model, sim.env.sim.data
        jid = model.joint_name2id(f"{sim.env.door.naming_prefix}{name}")
        return data.xanchor[jid].copy(), data.xaxis[jid].copy()

    def _at_handle(self, back_off: float):
        """A side grasp: approach along the panel normal, fingers closing vertically around the lever
        (of the two such grasps, the one nearest the current hand orientation)."""

        def plan(sim: SimEnv, expert: Expert) -> Target:
            approach = self._approach(sim)
            current = sim.eef_pose().matrix()[:3, :3]
            options = []
            for up in (1.0, -1.0):
                fingers = np.array([0.0, 0.0, up])
                options.append(np.column_stack([fingers, np.cross(approach, fingers), approach]))
            rotation = min(options, key=lambda r: np.linalg.norm(Rotation.from_matrix(r @ current.T).as_rotvec()))
            return Target(self._handle(sim) - back_off * approach, rotation, OPEN)

        return plan

    def _approach(self, sim: SimEnv) -> np.ndarray:
        door = sim.env.sim.data.xmat[sim.env.object_body_ids["door"]].reshape(3, 3)
        approach = door[:, 1] * np.array([1.0, 1.0, 0.0])  # the panel's thin axis, towards the door
        return approach / np.linalg.norm(approach)

    def _wrist_room(self, quarter: int):
        """Roll the hand half a turn (two quarter turns) about the approach axis if turning the lever
        from this grasp would push the last arm joint past its limit; otherwise stay."""

        def plan(sim: SimEnv, expert: Expert) -> Target:
            pose = sim.eef_pose()
            rotation = pose.matrix()[:3, :3]
            approach = rotation[:, 2]
            if quarter == 0:
                model, data = sim.env.sim.model, sim.env.sim.data
                wrist = model.joint_name2id(sim.robot.robot_joints[-1])
                q = float(data.qpos[model.jnt_qposadr[wrist]])
                low, high = model.jnt_range[wrist]
                anchor, axis = self._joint(sim, "latch_joint")
                handle = self._handle(sim)
                lowering = min((1.0, -1.0), key=lambda s: rotate_about(handle, np.eye(3), anchor, axis, s)[0][2])
                dq = lowering * self.handle_turn * float(axis @ approach) * float(data.xaxis[wrist] @ approach)
                margin = 0.15
                expert.memory["wrist_roll"] = 0.0 if low + margin < q + dq < high - margin else -np.sign(dq) * np.pi / 2
            roll = expert.memory["wrist_roll"]
            if roll == 0.0:
                return Target(pose.translation.copy(), rotation, OPEN)
            sign = float(np.sign(sim.env.sim.data.xaxis[sim.env.sim.model.joint_name2id(sim.robot.robot_joints[-1])]
                                 @ approach))
            turn = Rotation.from_rotvec(approach * roll * sign).as_matrix()
            return Target(pose.translation.copy(), turn @ rotation, OPEN)

        return plan

    def _turn_handle(self, lever_angle: float):
        """Turn the grasped lever about the latch axis, lowering it, until it is ``lever_angle`` (rad)
        down; planned from the lever's actual angle, which lags the hand a little."""

        def plan(sim: SimEnv, expert: Expert) -> Target:
            anchor, axis = self._joint(sim, "latch_joint")
            angle = max(lever_angle - abs(float(sim.env.sim.data.qpos[sim.env.handle_qpos_addr])), 0.0)
            pose = sim.eef_pose()
            options = [rotate_about(pose.translation, pose.matrix()[:3, :3], anchor, axis, s * angle) for s in (1, -1)]
            position, rotation = min(options, key=lambda option: option[0][2])
            return Target(position, rotation, CLOSE)

        return plan

    def _pull(self, door_angle: float):
        """Swing the gripper about the door hinge until the door is open by ``door_angle`` (rad).

        The swing is planned from the door's actual angle, so a door lagging behind the gripper
        is pulled further by the next phase."""

        def plan(sim: SimEnv, expert: Expert) -> Target:
            anchor, axis = self._joint(sim, "hinge")
            hinge = float(sim.env.sim.data.qpos[sim.env.hinge_qpos_addr])
            pose = sim.eef_pose()
            position, rotation = rotate_about(pose.translation, pose.matrix()[:3, :3], anchor, axis,
                                              max(door_angle - hinge, 0.0))
            return Target(position, rotation, CLOSE)

        return plan
