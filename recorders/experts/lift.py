"""Lift: grasp the cube from above and raise it."""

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
    nearest_yaw,
    top_down,
)
from recorders.sim import SimEnv


def cube_grasp_rotation(sim: SimEnv, body_id: int) -> np.ndarray:
    """Top-down grasp aligned with a cube's faces (90 degree symmetry), nearest the current yaw."""
    cube_yaw = body_yaw(sim.env.sim.data.body_xquat[body_id])
    current = gripper_yaw(sim.eef_pose().matrix()[:3, :3])
    return top_down(nearest_yaw(cube_yaw, current, np.pi / 2))


def above_body(body_id: int, height: float, gripper: float):
    """Plan: the grip site ``height`` metres above a body's centre, cube-aligned."""

    def plan(sim: SimEnv, expert: Expert) -> Target:
        pos = sim.env.sim.data.body_xpos[body_id] + np.array([0.0, 0.0, height])
        return Target(pos, cube_grasp_rotation(sim, body_id), gripper)

    return plan


@dataclass
class LiftExpert(Expert):
    task: str = "Lift"
    instruction: str = "lift the red cube off the table"
    lift_height: float = 0.15

    def phases(self) -> list[Phase]:
        return [
            Phase("pre_grasp", self._above(0.08, OPEN), pos_tol=0.01, rot_tol=0.05, max_steps=80,
                  waypoint="pre-grasp above the cube"),
            Phase("grasp", self._above(0.0, OPEN), pos_tol=0.006, rot_tol=0.05, max_steps=60, speed=0.5,
                  waypoint="grasp pose at the cube"),
            Phase("close", hold(CLOSE), pos_tol=1.0, rot_tol=10.0, min_steps=10, max_steps=10),
            Phase("lift", self._lift, pos_tol=0.02, rot_tol=0.2, max_steps=80, waypoint="cube lifted"),
        ]

    def _above(self, height: float, gripper: float):
        def plan(sim: SimEnv, expert: Expert) -> Target:
            return above_body(sim.env.cube_body_id, height, gripper)(sim, expert)

        return plan

    def _lift(self, sim: SimEnv, expert: Expert) -> Target:
        pose = sim.eef_pose()
        return Target(pose.translation + np.array([0.0, 0.0, self.lift_height]), pose.matrix()[:3, :3], CLOSE)
