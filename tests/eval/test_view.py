"""srvt-view: an episode and a policy's view of it logged to a rerun .rrd file that rerun itself reads."""

from __future__ import annotations

import re
import subprocess
import sys
from collections import Counter
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from lerobot.configs.types import FeatureType, PolicyFeature

from srvt_data.mcap_io import read_episode, write_episode
from srvt_data.sample import make_sample_episode
from srvt_model.configuration_srvt import SRVTConfig, camera_keys
from srvt_model.live import batch_from_step
from srvt_model.view import main, policy_views, view_episode

RERUN = str(Path(sys.executable).parent / "rerun")


@pytest.fixture(scope="module")
def episode(tmp_path_factory) -> Path:
    return write_episode(tmp_path_factory.mktemp("view") / "sample.mcap", make_sample_episode(steps=12, image_size=24, seed=3))


@pytest.fixture(scope="module")
def checkpoint(episode, tmp_path_factory) -> Path:
    from srvt_model.modeling_srvt import SRVTPolicy

    info = read_episode(episode).info
    feats = {}
    for cam, ci in info.cameras.items():
        keys = camera_keys(cam)
        feats[keys["rgb"]] = PolicyFeature(FeatureType.VISUAL, (3, ci.height, ci.width))
        feats[keys["depth"]] = PolicyFeature(FeatureType.VISUAL, (1, ci.height, ci.width))
        feats[keys["intrinsics"]] = PolicyFeature(FeatureType.STATE, (9,))
        feats[keys["extrinsics"]] = PolicyFeature(FeatureType.STATE, (16,))
    config = SRVTConfig(preset="cpu", device="cpu", input_features=feats, bounds=(-0.3, -0.3, 0.7, 0.3, 0.3, 1.3),
                        output_features={"action": PolicyFeature(FeatureType.ACTION, (8,))})
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "pretrained_model"
    SRVTPolicy(config).save_pretrained(path)
    return path


def rrd_entities(path: Path) -> Counter:
    """Entity path -> number of logged rows, as rerun's own reader sees the file (after verifying it)."""
    verify = subprocess.run([RERUN, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    printed = subprocess.run([RERUN, "rrd", "print", "-v", str(path)], capture_output=True, text=True, timeout=120)
    assert printed.returncode == 0, printed.stderr
    rows: Counter = Counter()
    for match in re.finditer(r"^Chunk\(\S+\) with (\d+) rows .*? - (/\S*) - ", printed.stdout, flags=re.M):
        rows[match.group(2)] += int(match.group(1))
    assert rows, printed.stdout[:2000]
    return rows


def test_episode_view_has_cameras_cloud_and_key_poses(episode, tmp_path, capsys):
    out = tmp_path / "ep.rrd"
    assert main([str(episode), "--out", str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out and not out.with_name("ep.rrd.part").exists()
    entities = rrd_entities(out)
    cams = read_episode(episode).info.cameras
    for cam in cams:
        assert f"/world/cameras/{cam}/rgb" in entities and f"/world/cameras/{cam}/depth" in entities
    for name in ("/world/points", "/world/eef", "/world/expert_waypoints", "/world/eef_trajectory", "/robot/gripper_width"):
        assert name in entities, name
    assert not any(e.startswith("/policy") for e in entities)


def test_policy_view_at_key_poses(episode, checkpoint, tmp_path):
    out = tmp_path / "policy.rrd"
    assert main([str(episode), "--policy.path", str(checkpoint), "--policy-at", "keyposes", "--out", str(out)]) == 0
    entities = rrd_entities(out)
    ep = read_episode(episode)
    marked = {k.index for k in ep.expert_waypoints + ep.key_poses}
    with_cameras = {s.index for s in ep.steps if s.cameras}
    expected = len(marked & with_cameras)
    assert expected >= 2
    for view in ("top", "front", "right", "down"):
        assert entities[f"/policy/views/{view}/rgb"] == expected
        assert entities[f"/policy/views/{view}/heatmap"] == expected
    assert entities["/world/policy/predicted"] == expected


def test_policy_views_match_the_policy(episode, checkpoint):
    from srvt_model.checkpoint import load_policy

    policy = load_policy(str(checkpoint))
    ep = read_episode(episode)
    batch = batch_from_step(ep.steps[0], ep.info, policy.config.camera_names(), policy.config.depth_unit)
    seen = policy_views(policy, batch)
    size = policy.net.config.image_size
    heat = policy.net.config.heatmap_size
    assert seen["views"].shape == (4, size, size, 3) and seen["views"].dtype == np.uint8
    assert seen["views"].std() > 5  # the scene is drawn, not a blank image
    assert seen["heatmaps"].shape == (4, heat, heat) and 0 <= seen["heatmaps"].min() <= seen["heatmaps"].max() <= 1
    np.testing.assert_allclose(seen["action"], policy.select_action(batch)[0].numpy())


def test_clear_errors(episode, tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file")
    assert main([str(bad), "--out", str(tmp_path / "x.rrd")]) == 2
    assert str(bad) in capsys.readouterr().err
    # a policy trained on other cameras than the episode has
    stub = SimpleNamespace(config=SimpleNamespace(camera_names=lambda: ["agentview"], bounds=(-1, -1, 0, 1, 1, 2)))
    with pytest.raises(ValueError, match=r"the policy needs cameras \['agentview'\]"):
        view_episode(episode, tmp_path / "y.rrd", stub)
