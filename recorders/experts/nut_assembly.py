"""NutAssemblySquare / NutAssemblyRound: grasp the nut by its handle and fit it over its peg."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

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


def _rz(angle: float) -> np.ndarray:
    return Rotation.from_rotvec([0.0, 0.0, angle]).as_matrix()


@dataclass
class NutAssemblySquareExpert(Expert):
    """``symmetry`` is the nut's rotational symmetry (rad) used to align it with the peg; None for
    a round nut, which needs no alignment."""

    task: str = "NutAssemblySquare"
    instruction: str = "fit the square nut onto the square peg"
    nut_name: str = "SquareNut"
    peg_body: str = "peg1"
    symmetry: float | None = np.pi / 2
    carry_z: float = 1.08
    release_height: float = 0.05  # nut centre above the table when released (peg top is 0.13 up)

    def phases(self) -> list[Phase]:
        return [
            Phase("pre_grasp", self._at_handle(0.08), pos_tol=0.01, rot_tol=0.05, min_steps=10, max_steps=100,
                  waypoint="pre-grasp above the nut handle"),
            Phase("grasp", self._at_handle(0.0), pos_tol=0.005, rot_tol=0.05, max_steps=60, speed=0.4,
                  waypoint="grasp pose at the nut handle"),
            Phase("close", hold(CLOSE), pos_tol=1.0, rot_tol=10.0, min_steps=10, max_steps=10),
            Phase("lift", self._lift, pos_tol=0.02, rot_tol=0.1, max_steps=60, waypoint="nut lifted"),
            Phase("pre_place", self._over_peg(None), pos_tol=0.006, rot_tol=0.03, max_steps=150,
                  waypoint="nut above the peg, aligned"),
            Phase("place", self._over_peg(self.release_height), pos_tol=0.01, rot_tol=0.05, max_steps=60,
                  speed=0.4, waypoint="nut lowered onto the peg"),
            Phase("open", hold(OPEN), pos_tol=1.0, rot_tol=10.0, min_steps=8, max_steps=8),
            Phase("retreat", retreat_up(0.1), pos_tol=0.02, rot_tol=0.2, max_steps=40, waypoint="gripper retreated"),
        ]

    def _nut(self, sim: SimEnv) -> tuple[np.ndarray, float, np.ndarray]:
        """Nut centre (3,), nut yaw, handle site position (3,)."""
        env, data = sim.env, sim.env.sim.data
        body = env.obj_body_id[self.nut_name]
        handle = data.site_xpos[env.sim.model.site_name2id(f"{self.nut_name}_handle_site")].copy()
        return data.body_xpos[body].copy(), body_yaw(data.body_xquat[body]), handle

    def _at_handle(self, height: float):
        def plan(sim: SimEnv, expert: Expert) -> Target:
            _, nut_yaw, handle = self._nut(sim)
            current = gripper_yaw(sim.eef_pose().matrix()[:3, :3])
            yaw = nearest_yaw(nut_yaw + np.pi / 2, current, np.pi)  # fingers across the handle
            return Target(handle + np.array([0.0, 0.0, height]), top_down(yaw), OPEN)

        return plan

    def _lift(self, sim: SimEnv, expert: Expert) -> Target:
        pose = sim.eef_pose()
        target = pose.translation.copy()
        target[2] = self.carry_z
        return Target(target, pose.matrix()[:3, :3], CLOSE)

    def _over_peg(self, nut_height: float | None):
        """Turn the nut to the peg's yaw (90 degree symmetry) and put its centre over the peg."""

        def plan(sim: SimEnv, expert: Expert) -> Target:
            env, data = sim.env, sim.env.sim.data
            centre, nut_yaw, _ = self._nut(sim)
            peg_id = env.sim.model.body_name2id(self.peg_body)
            peg = data.body_xpos[peg_id].copy()
            turn = 0.0
            if self.symmetry is not None:
                turn = nearest_yaw(body_yaw(data.body_xquat[peg_id]), nut_yaw, self.symmetry) - nut_yaw
            eef = sim.eef_pose()
            in_hand = _rz(turn) @ (centre - eef.translation)
            target = peg - in_hand
            target[2] = self.carry_z if nut_height is None else env.table_offset[2] + nut_height - in_hand[2]
            return Target(target, _rz(turn) @ eef.matrix()[:3, :3], CLOSE)

        return plan



@dataclass
class NutAssemblyRoundExpert(NutAssemblySquareExpert):
    task: str = "NutAssemblyRound"
    instruction: str = "fit the round nut onto the round peg"
    nut_name: str = "RoundNut"
    peg_body: str = "peg2"
    symmetry: float | None = None
