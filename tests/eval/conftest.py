"""Simulator fixtures for the evaluation tests: building a robosuite env costs seconds, so share one."""

from __future__ import annotations

import pytest

from recorders.sim import SimConfig, SimEnv


@pytest.fixture(scope="session")
def lift_eval_sim():
    """Lift without cameras in the observation config (tests render what they need)."""
    sim = SimEnv(SimConfig(task="Lift", cameras=()))
    yield sim
    sim.close()
