"""robomimic / robosuite hdf5 import: the real robosuite 1.4 and 1.0 demo files, a robomimic-layout file."""

from __future__ import annotations

import json

import h5py
import mujoco
import numpy as np
import pytest

from converters.mcap_import_cli import mcap_main
from converters.robomimic import RobomimicError, RobomimicOptions, import_robomimic, read_demo_file
from recorders.experts import EXPERTS
from srvt_data.mcap_io import read_episode

LIFT = "robosuite/lift_v1.4_3demos.hdf5"
STACK = "robosuite/stack_panda_v1.0.hdf5"


def mujoco_replay(xml: str, state: np.ndarray, site: str):
    """Independent replay with plain mujoco: qpos from the flattened state, then the site position."""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    data.qpos[:] = state[1:1 + model.nq]
    data.qvel[:] = state[1 + model.nq:1 + model.nq + model.nv]
    mujoco.mj_forward(model, data)
    return model, data, data.site(site).xpos.copy()


def test_lift_v14_replayed_on_its_stored_model(shared_fixtures, tmp_path):
    path = shared_fixtures / LIFT
    info = read_demo_file(path)
    assert (info.env_name, info.layout, info.demos) == ("Lift", "robosuite-1.4", ["demo_1", "demo_2", "demo_3"])
    reports = import_robomimic([path], tmp_path / "out", RobomimicOptions(demos=["demo_2"]))
    assert [r.path.name for r in reports] == ["lift_v1.4_3demos_demo_2.mcap"]
    assert reports[0].state_source == "replay" and reports[0].model == "stored model_file"
    ep = read_episode(reports[0].path)
    with h5py.File(path, "r") as f:
        states, actions = f["data/demo_2/states"][:], f["data/demo_2/actions"][:]
    assert len(ep.steps) == len(states) == ep.meta.steps
    assert ep.meta.task == "Lift" and ep.meta.fps == 20.0
    assert ep.info.instruction == EXPERTS["Lift"].instruction  # the recorder's wording
    xml = ep.info.attachments["model.xml"].decode()
    model, data, _ = mujoco_replay(xml, states[0], "gripper0_grip_site")
    arm = [model.joint(f"robot0_joint{i}").qposadr[0] for i in range(1, 8)]
    for i in (0, 150, len(states) - 1):
        step = ep.steps[i]
        np.testing.assert_array_equal(step.sim_state, states[i])
        np.testing.assert_array_equal(step.action, actions[i])
        assert step.time_ns == i * 50_000_000
        assert step.gripper_closed == bool(actions[i, -1] > 0)
        _, data, site = mujoco_replay(xml, states[i], "gripper0_grip_site")
        np.testing.assert_allclose(step.eef_pose.translation, site, atol=1e-9)
        np.testing.assert_allclose(step.joint_positions[:7], data.qpos[arm])
        fingers = [data.joint(n).qpos[0] for n in ("gripper0_finger_joint1", "gripper0_finger_joint2")]
        assert step.gripper_width == pytest.approx(abs(fingers[0] - fingers[1]))
    assert ep.info.joint_names[:7] == [f"robot0_joint{i}" for i in range(1, 8)]
    assert ep.info.cameras == {}  # the file holds no observations; render them by replay


def test_stack_v10_without_its_model_file(shared_fixtures, tmp_path):
    path = shared_fixtures / STACK
    reports = import_robomimic([path], tmp_path / "out")
    r = reports[0]
    assert r.state_source == "replay" and r.model.startswith("robosuite ")
    assert any("'model_1.xml' is only a name" in w for w in r.warnings)
    ep = read_episode(r.path)
    with h5py.File(path, "r") as f:
        states, torques = f["data/demo_1/states"][:], f["data/demo_1/joint_torques"][:]
    assert len(ep.steps) == len(states) == 532
    np.testing.assert_array_equal(ep.steps[10].sim_state, states[10])
    np.testing.assert_array_equal(ep.steps[10].joint_efforts[:7], torques[10])
    _, _, site = mujoco_replay(ep.info.attachments["model.xml"].decode(), states[10], "gripper0_right_grip_site")
    np.testing.assert_allclose(ep.steps[10].eef_pose.translation, site, atol=1e-9)


def test_missing_cameras_rendered_by_replay(shared_fixtures, tmp_path):
    options = RobomimicOptions(demos=["demo_3"], cameras=("agentview",), image_size=(16, 16), render_steps="every-100")
    r = import_robomimic([shared_fixtures / LIFT], tmp_path / "out", options)[0]
    assert r.cameras == ["agentview"]
    ep = read_episode(r.path)
    rendered = [s.index for s in ep.steps if "agentview" in s.cameras]
    assert rendered == [0, 100, 200, 300]
    frame = ep.steps[100].cameras["agentview"]
    assert frame.rgb.shape == (16, 16, 3) and frame.rgb.std() > 1
    assert frame.depth.dtype == np.float32 and np.all(frame.depth[np.isfinite(frame.depth)] > 0)


def test_robomimic_layout_with_observations(shared_fixtures, tmp_path):
    """A robomimic-style file: env_args, obs/ with images (bottom-up) and low-dim robot state."""
    src = shared_fixtures / LIFT
    path = tmp_path / "image.hdf5"
    rng = np.random.default_rng(0)
    T = 12
    with h5py.File(src, "r") as f, h5py.File(path, "w") as g:
        data = g.create_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": "Lift", "type": 1,
                                             "env_kwargs": {"robots": ["Panda"], "control_freq": 10}})
        demo = data.create_group("demo_0")
        demo.attrs["model_file"] = f["data/demo_1"].attrs["model_file"]
        demo.create_dataset("states", data=f["data/demo_1/states"][:T])
        demo.create_dataset("actions", data=f["data/demo_1/actions"][:T])
        images = rng.integers(0, 256, (T, 8, 10, 3), dtype=np.uint8)
        demo.create_dataset("obs/agentview_image", data=images)
        demo.create_dataset("obs/robot0_eye_in_hand_image", data=images[:, ::-1])
    r = import_robomimic([path], tmp_path / "out")[0]
    ep = read_episode(r.path)
    assert ep.meta.fps == 10.0 and ep.steps[1].time_ns == 100_000_000
    assert set(ep.info.cameras) == {"agentview", "robot0_eye_in_hand"}
    agent = ep.info.cameras["agentview"]
    assert (agent.width, agent.height) == (10, 8) and agent.extrinsic is not None
    assert ep.info.cameras["robot0_eye_in_hand"].extrinsic is None  # on the arm: per frame
    for i, step in enumerate(ep.steps):
        np.testing.assert_array_equal(step.cameras["agentview"].rgb, images[i][::-1])  # flipped to top-down
        assert step.cameras["robot0_eye_in_hand"].extrinsic is not None


def test_obs_only_file_without_model(tmp_path):
    """No model (unknown env, no model_file): the robot state comes from obs/ as stored."""
    path = tmp_path / "obs.hdf5"
    rng = np.random.default_rng(1)
    T = 6
    with h5py.File(path, "w") as g:
        data = g.create_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": "NoSuchTask", "env_kwargs": {}})
        demo = data.create_group("demo_7")
        demo.create_dataset("states", data=rng.normal(size=(T, 5)))
        demo.create_dataset("actions", data=rng.normal(size=(T, 7)))
        obs = {"robot0_joint_pos": rng.normal(size=(T, 7)), "robot0_eef_pos": rng.normal(size=(T, 3)),
               "robot0_eef_quat": np.tile([0.0, 0.0, 0.0, 1.0], (T, 1)), "robot0_gripper_qpos": rng.normal(size=(T, 2))}
        for k, v in obs.items():
            demo.create_dataset(f"obs/{k}", data=v)
    r = import_robomimic([path], tmp_path / "out")[0]
    assert r.state_source == "obs" and r.model == "none"
    assert any("could not build 'NoSuchTask'" in w for w in r.warnings)
    ep = read_episode(r.path)
    assert "model.xml" not in ep.info.attachments
    for i, step in enumerate(ep.steps):
        np.testing.assert_array_equal(step.joint_positions, obs["robot0_joint_pos"][i])
        np.testing.assert_array_equal(step.eef_pose.translation, obs["robot0_eef_pos"][i])
        g = obs["robot0_gripper_qpos"][i]
        assert step.gripper_width == pytest.approx(abs(g[0] - g[1]))


def test_bad_files_are_one_line_errors(tmp_path, capsys):
    empty = tmp_path / "empty.hdf5"
    with h5py.File(empty, "w") as g:
        g.create_group("other")
    with pytest.raises(RobomimicError, match=r"empty.hdf5: no 'data' group"):
        import_robomimic([empty], tmp_path / "out")
    not_hdf5 = tmp_path / "x.hdf5"
    not_hdf5.write_text("hello")
    assert mcap_main(["--from", "robomimic", str(not_hdf5), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("srvt-convert mcap: error:") and "not a readable hdf5 file" in err and "\n" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty.hdf5", "x.hdf5"]  # nothing written


def test_unknown_demo_name(shared_fixtures, tmp_path):
    with pytest.raises(RobomimicError, match=r"no demo\(s\) \['demo_9'\]; it has demo_1, demo_2, demo_3"):
        import_robomimic([shared_fixtures / LIFT], tmp_path / "out", RobomimicOptions(demos=["demo_9"]))
    assert not (tmp_path / "out").exists()
