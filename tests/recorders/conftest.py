"""Shared simulator fixtures: building a robosuite env costs seconds, so tests share a few."""

from __future__ import annotations

import pytest

from recorders.sim import SimConfig, SimEnv

LIFT_CAMERAS = ("agentview", "robot0_eye_in_hand")


@pytest.fixture(scope="session")
def lift_sim():
    """Lift with two tiny RGB-D cameras (64x64), shared by the fast tests."""
    sim = SimEnv(SimConfig(task="Lift", cameras=LIFT_CAMERAS, image_size=(64, 64)))
    yield sim
    sim.close()


@pytest.fixture(scope="session")
def stack_sim():
    sim = SimEnv(SimConfig(task="Stack", cameras=()))
    yield sim
    sim.close()
