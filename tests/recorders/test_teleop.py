"""The teleop path: a scripted device with robosuite's command structure, recorded by the same writer."""

from __future__ import annotations

import numpy as np
import pytest

from recorders.experts import make_expert
from recorders.record import RenderPolicy, record_episode
from recorders.teleop import RobosuiteDevice, ScriptedDevice, command_to_action, record_teleop
from srvt_data.mcap_io import read_episode


def test_command_to_action_uses_delta_and_gripper():
    command = {"right_delta": np.arange(6) / 10, "right_gripper": np.array([1.0]), "right_abs": np.ones(6)}
    np.testing.assert_allclose(command_to_action(command), [0, 0.1, 0.2, 0.3, 0.4, 0.5, 1.0])


def test_scripted_teleop_replays_an_expert_demo(lift_sim, tmp_path):
    """Commands replayed through the device layer reproduce the expert's episode and its success."""
    record_episode(lift_sim, make_expert("Lift"), 6, tmp_path / "expert.mcap", RenderPolicy("none"))
    expert = read_episode(tmp_path / "expert.mcap")
    device = ScriptedDevice.from_actions([s.action for s in expert.steps])
    result = record_teleop(lift_sim, device, 6, tmp_path / "teleop.mcap", "lift the cube",
                           RenderPolicy("keyposes"), marked=[10])
    assert result.success and result.steps == len(expert.steps)
    teleop = read_episode(tmp_path / "teleop.mcap")
    assert teleop.meta.source == "teleop" and teleop.meta.device == "scripted"
    np.testing.assert_array_equal(teleop.steps[-1].sim_state, expert.steps[-1].sim_state)
    assert [k.index for k in teleop.expert_waypoints] == [10]
    assert sorted(s.index for s in teleop.steps if s.cameras) == [0, 10]


def test_device_reset_ends_the_episode(lift_sim, tmp_path):
    hold = {"right_delta": np.zeros(6), "right_gripper": np.array([-1.0]), "right_abs": np.zeros(6)}
    device = ScriptedDevice([hold, hold, hold, None, hold])
    result = record_teleop(lift_sim, device, 0, tmp_path / "t.mcap", "lift the cube", RenderPolicy("none"))
    assert result.steps == 3 and not result.success
    assert read_episode(tmp_path / "t.mcap").meta.success is False


def test_unknown_device_is_a_clear_error(lift_sim):
    with pytest.raises(ValueError, match="unknown teleop device 'joystick'"):
        RobosuiteDevice(lift_sim, "joystick")


def test_record_cli_teleop_without_a_device_is_a_clear_error(tmp_path, capsys):
    from recorders.cli import record_main

    code = record_main(["--task", "Lift", "--out", str(tmp_path), "--cameras", "none", "--teleop", "spacemouse"])
    err = capsys.readouterr().err
    assert code == 2 and "teleop device 'spacemouse' is unavailable" in err and len(err.strip().splitlines()) == 1
