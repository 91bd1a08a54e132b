"""srvt-convert lerobot: the dataset loads with lerobot's own LeRobotDataset and holds the truth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from converters.lerobot import ConversionError, ExportConfig, convert, select_samples
from srvt_data.episode import KeyPose
from srvt_data.geometry import depth_to_points
from srvt_data.mcap_io import read_episode, write_episode
from srvt_data.sample import make_sample_episode


@pytest.fixture(scope="module")
def episodes(tmp_path_factory) -> list[Path]:
    d = tmp_path_factory.mktemp("episodes")
    files = []
    for i in range(3):
        ep = make_sample_episode(steps=30, image_size=24, seed=i)
        if i == 1:  # annotated key poses take precedence over expert waypoints
            ep.key_poses = [KeyPose(k, ep.steps[k].time_ns, "peract", "") for k in (5, 12, 20, 29)]
        files.append(write_episode(d / f"ep{i}.mcap", ep))
    return files


def load(root: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("test/srvt", root=root, depth_output_unit="m")


def test_select_samples():
    assert select_samples(30, [7, 14, 29], None, True) == {0: 7, 7: 14, 14: 29}
    assert select_samples(10, [4, 9], 3, True) == {0: 4, 3: 4, 6: 9}
    assert select_samples(10, [4, 9], 3, False) == {0: 4, 3: 4, 6: 9, 9: -1}


def test_keypose_dataset_matches_episodes(episodes, tmp_path):
    root = convert(episodes, ExportConfig(repo_id="test/srvt", root=tmp_path / "ds"), progress=False)
    ds = load(root)
    sources = json.loads((root / "meta" / "srvt_sources.json").read_text())["episodes"]
    assert [s["file"] for s in sources] == ["ep0.mcap", "ep1.mcap", "ep2.mcap"]
    assert ds.meta.total_episodes == 3
    checked = 0
    for i in range(len(ds)):
        item = ds[i]
        ep = read_episode(episodes[int(item["episode_index"])])
        kps = [k.index for k in (ep.key_poses or ep.expert_waypoints)]
        src = int(item["keypose.source_step"])
        nxt = int(item["keypose.next_step"])
        assert nxt == min(k for k in kps if k > src)
        assert bool(item["keypose.is_keypose"]) == (src in kps)
        target = ep.steps[nxt]
        want = np.concatenate([target.eef_pose.translation, target.eef_pose.rotation, [float(target.gripper_closed)]])
        np.testing.assert_array_equal(item["action"].numpy(), want.astype(np.float32))
        step = ep.steps[src]
        for cam in ("overhead", "wrist"):
            stored = step.cameras[cam].depth
            got = item[f"observation.depth.{cam}"].numpy()[0]
            assert got.dtype == np.float32 and np.array_equal(got, stored), "depth must be lossless"
            rgb = (item[f"observation.images.{cam}"].numpy().transpose(1, 2, 0) * 255).round().astype(np.uint8)
            assert np.array_equal(rgb, step.cameras[cam].rgb)
            K = item[f"observation.camera.{cam}.intrinsics"].numpy().reshape(3, 3).astype(np.float64)
            T = item[f"observation.camera.{cam}.extrinsics"].numpy().reshape(4, 4).astype(np.float64)
            ext = ep.info.cameras[cam].extrinsic or step.cameras[cam].extrinsic
            from_dataset = depth_to_points(got, K, T)
            from_episode = depth_to_points(stored, ep.info.cameras[cam].K, ext.matrix())
            np.testing.assert_allclose(from_dataset, from_episode, atol=2e-6)
        checked += 1
    assert checked == len(ds) == 12  # per episode: step 0 and 3 of its 4 key poses
    assert item["task"] == "lift the red cube"


def test_step_mode_every_n_without_depth(episodes, tmp_path):
    cfg = ExportConfig(repo_id="test/srvt", root=tmp_path / "ds", action_mode="step", samples="every:5",
                       depth="none", cameras=["overhead"])
    ds = load(convert(episodes, cfg, progress=False))
    assert len(ds) == 3 * 6
    assert "observation.depth.overhead" not in ds.meta.features and "observation.images.wrist" not in ds.meta.features
    ep = read_episode(episodes[0])
    for i in range(6):
        item = ds[i]
        assert int(item["keypose.source_step"]) == 5 * i
        np.testing.assert_array_equal(item["action"].numpy(), ep.steps[5 * i].action.astype(np.float32))


def test_parallel_shards_equal_serial(episodes, tmp_path):
    serial = load(convert(episodes, ExportConfig(repo_id="test/srvt", root=tmp_path / "a"), progress=False))
    parallel = load(convert(episodes, ExportConfig(repo_id="test/srvt", root=tmp_path / "b", workers=2), progress=False))
    assert len(serial) == len(parallel) and serial.meta.total_episodes == parallel.meta.total_episodes
    a_sources = json.loads((tmp_path / "a" / "meta" / "srvt_sources.json").read_text())["episodes"]
    b_sources = json.loads((tmp_path / "b" / "meta" / "srvt_sources.json").read_text())["episodes"]
    by_file = {s["file"]: i for i, s in enumerate(a_sources)}
    offsets_a = np.cumsum([0] + [s["frames"] for s in a_sources])
    offsets_b = np.cumsum([0] + [s["frames"] for s in b_sources])
    for j, s in enumerate(b_sources):
        i = by_file[s["file"]]
        for k in range(s["frames"]):
            x, y = serial[int(offsets_a[i] + k)], parallel[int(offsets_b[j] + k)]
            for key in ("action", "observation.state", "observation.depth.wrist", "keypose.source_step"):
                assert np.array_equal(x[key].numpy(), y[key].numpy()), key


def test_refuses_existing_root_and_leaves_no_half_dataset(episodes, tmp_path):
    root = tmp_path / "ds"
    root.mkdir()
    with pytest.raises(ConversionError, match="exists"):
        convert(episodes, ExportConfig(repo_id="test/srvt", root=root), progress=False)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap")
    with pytest.raises(ConversionError, match="bad.mcap"):
        convert([*episodes, bad], ExportConfig(repo_id="test/srvt", root=root, overwrite=True), progress=False)
    assert list(root.iterdir()) == []  # the old root is untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.mcap", "ds"]  # no temporary left


def test_missing_images_are_a_clear_error(tmp_path):
    ep = make_sample_episode(steps=20, image_size=8, camera_every=3)
    f = write_episode(tmp_path / "ep.mcap", ep)
    with pytest.raises(ConversionError, match="has no rgb image for camera"):
        convert([f], ExportConfig(repo_id="test/srvt", root=tmp_path / "ds"), progress=False)


def test_cli(episodes, tmp_path, capsys):
    from converters.cli import main

    assert main(["lerobot", str(episodes[0].parent), "--repo-id", "test/srvt", "--root", str(tmp_path / "ds")]) == 0
    assert "3 episodes, 12 frames" in capsys.readouterr().out
    assert main(["lerobot", str(episodes[0].parent), "--repo-id", "test/srvt", "--root", str(tmp_path / "ds")]) == 1
    assert "exists" in capsys.readouterr().err
