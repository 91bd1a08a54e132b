"""Stack: pick the red cube (A) and place it on the green cube (B)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from recorders.experts.base import (
    CLOSE,
    OPEN,
    Expert,
    Phase,
    Target,
    body_yaw,
    gripper_yaw,
    hold,
    retreat_up,
    nearest_yaw,
    top_down,
)
from recorders.experts.lift import cube_grasp_rotation
from recorders.sim import SimEnv


@dataclass
class StackExpert(Expert):
    task: str = "Stack"
    instruction: str = "stack the red cube on top of the green cube"
    carry_height: float = 0.1
    drop_clearance: float = 0.008

    def phases(self) -> list[Phase]:
        return [
            Phase("pre_grasp", self._above_a(0.08), pos_tol=0.01, rot_tol=0.05, max_steps=80,
                  waypoint="pre-grasp above the red cube"),
            Phase("grasp", self._above_a(0.0), pos_tol=0.006, rot_tol=0.05, max_steps=60, speed=0.5,
                  waypoint="grasp pose at the red cube"),
            Phase("close", hold(CLOSE), pos_tol=1.0, rot_tol=10.0, min_steps=10, max_steps=10),
            Phase("lift", self._lift, pos_tol=0.015, rot_tol=0.1, max_steps=60, waypoint="red cube lifted"),
            Phase("pre_place", self._over_b(self.carry_height), pos_tol=0.008, rot_tol=0.05, max_steps=100,
                  waypoint="red cube above the green cube"),
            Phase("place", self._over_b(self.drop_clearance), pos_tol=0.005, rot_tol=0.05, max_steps=60,
                  speed=0.4, waypoint="red cube on the green cube"),
            Phase("open", hold(OPEN), pos_tol=1.0, rot_tol=10.0, min_steps=8, max_steps=8),
            Phase("retreat", retreat_up(0.08), pos_tol=0.02, rot_tol=0.2, max_steps=40, waypoint="gripper retreated"),
        ]

    def _above_a(self, height: float):
        """Above cube A, fingers closing across the line to cube B so they never land on B
        (the cubes may start side by side)."""

        def plan(sim: SimEnv, expert: Expert) -> Target:
            data = sim.env.sim.data
            a, b = data.body_xpos[sim.env.cubeA_body_id], data.body_xpos[sim.env.cubeB_body_id]
            if "grasp_yaw" not in expert.memory:
                to_b = (b - a)[:2] / max(np.linalg.norm((b - a)[:2]), 1e-9)
                base = body_yaw(data.body_xquat[sim.env.cubeA_body_id])
                yaws = [nearest_yaw(base + k * np.pi / 2, gripper_yaw(sim.eef_pose().matrix()[:3, :3]), np.pi)
                        for k in (0, 1)]
                expert.memory["grasp_yaw"] = min(yaws, key=lambda y: abs(np.cos(y) * to_b[0] + np.sin(y) * to_b[1]))
            return Target(a + np.array([0.0, 0.0, height]), top_down(expert.memory["grasp_yaw"]), OPEN)

        return plan

    def _lift(self, sim: SimEnv, expert: Expert) -> Target:
        pose = sim.eef_pose()
        target = pose.translation.copy()
        target[2] = sim.env.sim.data.body_xpos[sim.env.cubeB_body_id][2] + self.carry_height + 0.05
        return Target(target, pose.matrix()[:3, :3], CLOSE)

    def _over_b(self, clearance: float):
        """Grip site such that cube A's bottom is ``clearance`` above cube B's top, aligned with B."""

        def plan(sim: SimEnv, expert: Expert) -> Target:
            data = sim.env.sim.data
            a, b = data.body_xpos[sim.env.cubeA_body_id], data.body_xpos[sim.env.cubeB_body_id]
            eef = sim.eef_pose().translation
            in_hand = a - eef  # cube A's centre relative to the grip site, kept while carrying
            a_goal = b + np.array([0.0, 0.0, sim.env.cubeB.size[2] + sim.env.cubeA.size[2] + clearance])
            return Target(a_goal - in_hand, cube_grasp_rotation(sim, sim.env.cubeB_body_id), CLOSE)

        return plan

