"""srvt-eval: the evaluation loop, its aggregation, the policy pipeline and the command line."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from lerobot.configs.types import FeatureType, PolicyFeature

from srvt_model.configuration_srvt import SRVTConfig, camera_keys
from srvt_model.evaluate import SRVTAgent, evaluate, format_table, main, policy_cameras
from srvt_model.executor import KeyPoseTarget
from srvt_model.oracle import OraclePolicy

CAMERAS = {"agentview": (40, 48), "robot0_eye_in_hand": (32, 32)}


def srvt_config(cameras=CAMERAS) -> SRVTConfig:
    feats = {}
    for cam, (h, w) in cameras.items():
        keys = camera_keys(cam)
        feats[keys["rgb"]] = PolicyFeature(FeatureType.VISUAL, (3, h, w))
        feats[keys["depth"]] = PolicyFeature(FeatureType.VISUAL, (1, h, w))
        feats[keys["intrinsics"]] = PolicyFeature(FeatureType.STATE, (9,))
        feats[keys["extrinsics"]] = PolicyFeature(FeatureType.STATE, (16,))
    return SRVTConfig(preset="cpu", device="cpu", input_features=feats,
                      output_features={"action": PolicyFeature(FeatureType.ACTION, (8,))})


class OddSeedsFail(OraclePolicy):
    """The oracle on even seeds; on odd seeds it keeps proposing the current pose (never succeeds)."""

    name = "odd-fails"

    def start(self, sim, seed):
        super().start(sim, seed)
        self.fail = seed % 2 == 1

    def next_keypose(self, step, info):
        if self.fail:
            return KeyPoseTarget(step.eef_pose.translation, step.eef_pose.rotation, False)
        return super().next_keypose(step, info)


def test_oracle_results_over_repeats(lift_eval_sim):
    results = evaluate("oracle", "Lift", episodes=2, seed=40, repeats=2, sim=lift_eval_sim, progress=False)
    assert [(o.repeat, o.seed) for o in results.outcomes] == [(0, 40), (0, 41), (1, 42), (1, 43)]
    assert results.repeat_success == [1.0, 1.0] and results.success_mean == 1.0 and results.success_std == 0.0
    assert all(o.keyposes == 3 and o.reached == 3 and o.mean_pos_error < 0.01 for o in results.outcomes)
    again = evaluate("oracle", "Lift", episodes=1, seed=41, sim=lift_eval_sim, progress=False).outcomes[0]
    first = results.outcomes[1]
    assert (again.steps, again.mean_pos_error) == (first.steps, first.mean_pos_error)  # same seed, same rollout


def test_failures_run_to_the_key_pose_limit_and_aggregate(lift_eval_sim):
    results = evaluate(OddSeedsFail(), "Lift", episodes=2, seed=50, repeats=2, max_keyposes=4, sim=lift_eval_sim,
                       progress=False)
    by_seed = {o.seed: o for o in results.outcomes}
    assert [by_seed[s].success for s in (50, 51, 52, 53)] == [True, False, True, False]
    assert by_seed[51].keyposes == 4 and by_seed[50].keyposes == 3
    assert results.repeat_success == [0.5, 0.5] and results.success_mean == 0.5
    table = format_table([results])
    assert "| Lift | odd-fails | 50.0 +- 0.0 | 2 x 2 |" in table


class FixedPosePolicy:
    """Stands in for SRVTPolicy: records the batch it sees and proposes a fixed key pose."""

    def __init__(self, config, action):
        self.config, self.action, self.batches = config, torch.tensor([action], dtype=torch.float32), []

    def reset(self):
        pass

    def select_action(self, batch):
        self.batches.append(batch)
        return self.action


def test_policy_sees_its_cameras_and_its_key_pose_is_executed(lift_eval_sim):
    sim = lift_eval_sim
    sim.reset(60)
    start = sim.eef_pose()
    goal = start.translation + np.array([0.05, -0.04, -0.06])
    policy = FixedPosePolicy(srvt_config(), [*goal, *start.rotation, 1.0])
    agent = SRVTAgent(policy, device="cpu")
    assert agent.cameras == CAMERAS == policy_cameras(policy.config)
    results = evaluate(agent, "Lift", episodes=1, seed=60, max_keyposes=2, sim=sim, progress=False)
    assert results.outcomes[0].keyposes == 2 and not results.outcomes[0].success
    np.testing.assert_allclose(sim.eef_pose().translation, goal, atol=0.01)
    assert sim.gripper_width() < 0.06  # the gripper_closed=1 of the action was applied
    batch = policy.batches[0]
    assert batch["task"] == ["lift the red cube off the table"]
    assert batch["observation.images.agentview"].shape == (1, 3, 40, 48)
    assert batch["observation.images.robot0_eye_in_hand"].shape == (1, 3, 32, 32)
    depth = batch["observation.depth.agentview"]
    assert depth.shape == (1, 1, 40, 48) and 300 < float(depth.median()) < 5000  # millimetres
    ext = batch["observation.camera.robot0_eye_in_hand.extrinsics"].view(4, 4)
    assert torch.linalg.norm(ext[:3, 3] - torch.tensor(start.translation, dtype=torch.float32)) < 0.2  # wrist camera
    # the second observation is rendered after the first key pose: the wrist camera moved with the hand
    ext2 = policy.batches[1]["observation.camera.robot0_eye_in_hand.extrinsics"].view(4, 4)
    assert torch.linalg.norm(ext2[:3, 3] - ext[:3, 3]) > 0.04


def test_cli_runs_a_checkpoint_and_writes_results(tmp_path, capsys):
    from srvt_model.modeling_srvt import SRVTPolicy

    torch.manual_seed(0)
    ckpt = tmp_path / "ckpt"
    SRVTPolicy(srvt_config({"agentview": (32, 32)})).save_pretrained(ckpt)
    out = tmp_path / "results.json"
    rc = main(["--policy.path", str(ckpt), "--task", "Lift", "--episodes", "1", "--seed", "7", "--max-keyposes", "1",
               "--out", str(out)])
    assert rc == 0
    assert "| Lift | srvt |" in capsys.readouterr().out
    data = json.loads(out.read_text())
    assert data["policy"] == str(ckpt)
    (task,) = data["results"]
    assert task["task"] == "Lift" and task["outcomes"][0]["seed"] == 7 and task["outcomes"][0]["keyposes"] == 1


def test_cli_oracle_with_video(tmp_path, capsys):
    from PIL import Image

    rc = main(["--oracle", "--task", "Lift", "--episodes", "1", "--seed", "3", "--video", str(tmp_path / "vid"),
               "--out", str(tmp_path / "r.json")])
    assert rc == 0 and "| Lift | oracle | 100.0 +- 0.0 | 1 x 1 |" in capsys.readouterr().out
    (gif,) = (tmp_path / "vid").iterdir()
    assert gif.name == "Lift_oracle_seed000003_success.gif"
    with Image.open(gif) as im:
        assert im.n_frames > 10 and im.size == (128, 128)


def test_cli_bad_checkpoint_is_a_clear_error(tmp_path, capsys):
    assert main(["--policy.path", str(tmp_path / "nope"), "--task", "Lift"]) == 2
    assert f"{tmp_path / 'nope'}: not a policy checkpoint" in capsys.readouterr().err


def test_evaluate_rejects_bad_arguments(lift_eval_sim):
    with pytest.raises(ValueError, match="episodes, repeats and max_keyposes must be >= 1"):
        evaluate("oracle", "Lift", episodes=0, sim=lift_eval_sim)
    with pytest.raises(ValueError, match="built for Lift, not Stack"):
        evaluate("oracle", "Stack", episodes=1, sim=lift_eval_sim)
    with pytest.raises(ValueError, match="pass a policy object"):
        evaluate("random", "Lift", episodes=1, sim=lift_eval_sim)


def test_rollouts_are_recorded_as_episodes(lift_eval_sim, tmp_path):
    from srvt_data.mcap_io import read_episode

    sim = lift_eval_sim
    sim.reset(61)
    start = sim.eef_pose()
    policy = FixedPosePolicy(srvt_config({"agentview": (24, 32)}), [*(start.translation + [0, 0, -0.05]), *start.rotation, 0])
    results = evaluate(SRVTAgent(policy, device="cpu"), "Lift", episodes=1, seed=61, max_keyposes=3, sim=sim,
                       record_dir=tmp_path / "rollouts", progress=False)
    (outcome,) = results.outcomes
    ep = read_episode(tmp_path / "rollouts" / "Lift_srvt_seed000061.mcap")
    assert ep.meta.success is False and ep.meta.seed == 61 and ep.meta.source == "evaluation"
    assert len(ep.steps) == outcome.steps + 1  # every control step and the final state
    asked = [k.index for k in ep.key_poses]
    # asked at the start and once at the reached pose: the third query needs no motion, same step
    assert len(asked) == 2 and asked[0] == 0 and all(k.method == "policy" for k in ep.key_poses)
    assert outcome.keyposes == 3 and len(policy.batches) == 3
    assert [s.index for s in ep.steps if s.cameras] == asked
    # the recorded frames are the ones the policy saw
    seen = policy.batches[1]["observation.images.agentview"][0].permute(1, 2, 0).mul(255).round().byte().numpy()
    np.testing.assert_array_equal(ep.steps[asked[1]].cameras["agentview"].rgb, seen)
    assert "model.xml" in ep.info.attachments and ep.info.cameras["agentview"].height == 24
