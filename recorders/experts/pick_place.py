"""PickPlace{Can,Milk,Bread,Cereal}: pick the object and drop it into its bin of the target tray."""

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
from recorders.sim import SimEnv


@dataclass
class PickPlaceExpert(Expert):
    """Top-down grasp of the object's top, carried high, lowered into its bin and released."""

    task: str = "PickPlaceCan"
    instruction: str = "pick up the can and put it in its bin"
    object_name: str = "Can"
    grasp_depth: float = 0.01  # grip site below the object's top (m)
    carry_z: float = 1.05
    release_clearance: float = 0.03

    def phases(self) -> list[Phase]:
        thing = self.object_name.lower()
        return [
            Phase("pre_grasp", self._above_object(0.1), pos_tol=0.01, rot_tol=0.05, max_steps=100,
                  waypoint=f"pre-grasp above the {thing}"),
            Phase("grasp", self._above_object(0.0), pos_tol=0.006, rot_tol=0.05, max_steps=60, speed=0.5,
                  waypoint=f"grasp pose at the {thing}"),
            Phase("close", hold(CLOSE), pos_tol=1.0, rot_tol=10.0, min_steps=12, max_steps=12),
            Phase("lift", self._lift, pos_tol=0.02, rot_tol=0.1, max_steps=60, waypoint=f"{thing} lifted"),
            Phase("pre_place", self._over_bin(None), pos_tol=0.015, rot_tol=0.1, max_steps=120,
                  waypoint=f"{thing} above its bin"),
            Phase("place", self._over_bin(self.release_clearance), pos_tol=0.01, rot_tol=0.1, max_steps=60,
                  speed=0.5, waypoint=f"{thing} lowered into the bin"),
            Phase("open", hold(OPEN), pos_tol=1.0, rot_tol=10.0, min_steps=10, max_steps=10),
            Phase("retreat", retreat_up(0.1), pos_tol=0.02, rot_tol=0.2, max_steps=40, waypoint="gripper retreated"),
        ]

    def _object(self, sim: SimEnv):
        env = sim.env
        return env.objects[env.object_to_id[self.object_name.lower()]]

    def _object_pos(self, sim: SimEnv) -> np.ndarray:
        return sim.env.sim.data.body_xpos[sim.env.obj_body_id[self.object_name]].copy()

    def _above_object(self, height: float):
        def plan(sim: SimEnv, expert: Expert) -> Target:
            obj = self._object(sim)
            pos = self._object_pos(sim)
            pos[2] += obj.top_offset[2] - self.grasp_depth + height
            # fingers across the object's narrower horizontal side (any side of the can)
            body = sim.env.obj_body_id[self.object_name]
            yaw = body_yaw(sim.env.sim.data.body_xquat[body]) + self._narrow_axis(sim)
            current = gripper_yaw(sim.eef_pose().matrix()[:3, :3])
            return Target(pos, top_down(nearest_yaw(yaw, current, np.pi)), OPEN)

        return plan

    def _narrow_axis(self, sim: SimEnv) -> float:
        """0 if the object's collision geoms are narrower along its body x axis than y, else pi/2."""
        model, data = sim.env.sim.model, sim.env.sim.data
        body = sim.env.obj_body_id[self.object_name]
        rotation = data.body_xmat[body].reshape(3, 3)
        geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == body and model.geom_contype[g]]
        if not geoms:
            return 0.0
        extents = np.max([np.abs((data.geom_xpos[g] - data.body_xpos[body]) @ rotation)
                          + np.abs(rotation.T @ data.geom_xmat[g].reshape(3, 3)) @ model.geom_aabb[g][3:]
                          for g in geoms], axis=0)  # half-extents of the geoms' boxes in the body frame
        return 0.0 if extents[0] <= extents[1] else np.pi / 2

    def _lift(self, sim: SimEnv, expert: Expert) -> Target:
        pose = sim.eef_pose()
        target = pose.translation.copy()
        target[2] = self.carry_z
        return Target(target, pose.matrix()[:3, :3], CLOSE)

    def _over_bin(self, clearance: float | None):
        """Grip site over the bin centre; with ``clearance``, the object's bottom that high over the bin floor."""

        def plan(sim: SimEnv, expert: Expert) -> Target:
            env = sim.env
            goal = np.array(env.target_bin_placements[env.object_to_id[self.object_name.lower()]], dtype=float)
            eef = sim.eef_pose()
            in_hand = self._object_pos(sim) - eef.translation
            if clearance is None:
                target = np.array([goal[0] - in_hand[0], goal[1] - in_hand[1], self.carry_z])
            else:
                bottom = -self._object(sim).bottom_offset[2]
                target = goal + np.array([0.0, 0.0, bottom + clearance]) - in_hand
            return Target(target, eef.matrix()[:3, :3], CLOSE)

        return plan




@dataclass
class PickPlaceCanExpert(PickPlaceExpert):
    task: str = "PickPlaceCan"
    instruction: str = "pick up the can and put it in its bin"
    object_name: str = "Can"


@dataclass
class PickPlaceMilkExpert(PickPlaceExpert):
    task: str = "PickPlaceMilk"
    instruction: str = "pick up the milk carton and put it in its bin"
    object_name: str = "Milk"


@dataclass
class PickPlaceBreadExpert(PickPlaceExpert):
    task: str = "PickPlaceBread"
    instruction: str = "pick up the bread and put it in its bin"
    object_name: str = "Bread"


@dataclass
class PickPlaceCerealExpert(PickPlaceExpert):
    task: str = "PickPlaceCereal"
    instruction: str = "pick up the cereal box and put it in its bin"
    object_name: str = "Cereal"
