"""S-RVT through LeRobot's own training loop: lerobot-train --policy.type=srvt, checkpoints, reload."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from converters.lerobot import ExportConfig, convert
from srvt_data.mcap_io import write_episode
from srvt_data.sample import make_sample_episode

LEROBOT_TRAIN = str(Path(sys.executable).parent / "lerobot-train")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("srvt_ds")
    files = [write_episode(d / "eps" / f"ep{i}.mcap", make_sample_episode(steps=30, image_size=24, seed=i)) for i in range(3)]
    return convert(files, ExportConfig(repo_id="test/srvt", root=d / "ds"), progress=False)


def train(out: Path, dataset: Path, *extra: str, steps: int = 3) -> subprocess.CompletedProcess:
    cmd = [LEROBOT_TRAIN, "--dataset.repo_id=test/srvt", f"--dataset.root={dataset}", f"--steps={steps}",
           "--batch_size=2", "--num_workers=0", "--wandb.enable=false", "--save_freq=3", "--log_freq=1",
           f"--output_dir={out}", "--policy.device=cpu", "--policy.push_to_hub=false", *extra]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=900)  # inherits the worker's thread share
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return result


def sample_batch(dataset: Path, n: int = 2) -> dict:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("test/srvt", root=dataset)
    items = [ds[i] for i in range(n)]
    batch = {k: torch.stack([it[k] for it in items]) for k, v in items[0].items() if isinstance(v, torch.Tensor)}
    batch["task"] = [it["task"] for it in items]
    return batch


def test_lerobot_train_srvt_checkpoint_reload_and_resume(dataset, tmp_path):
    from lerobot.policies.factory import get_policy_class

    from srvt_model.modeling_srvt import SRVTPolicy

    assert get_policy_class("srvt") is SRVTPolicy
    out = tmp_path / "run"
    log = train(out, dataset, "--policy.type=srvt", "--policy.preset=cpu")
    text = log.stdout + log.stderr
    for term in ("trans:", "rot:", "grip:", "sigma_trans:"):
        assert term in text, f"{term} not logged"

    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    files = sorted(p.name for p in ckpt.iterdir())
    assert "model.safetensors" in files and not [f for f in files if f.endswith((".pt", ".pth", ".bin", ".pkl"))]
    assert json.loads((ckpt / "config.json").read_text())["preset"] == "cpu"

    batch = sample_batch(dataset)
    policy = SRVTPolicy.from_pretrained(ckpt)
    a = policy.select_action(batch)
    assert a.shape == (2, 8) and torch.isfinite(a).all()
    # a second load (and a save/load round trip) gives bit-identical actions
    again = tmp_path / "again"
    SRVTPolicy.from_pretrained(ckpt).save_pretrained(again)
    b = SRVTPolicy.from_pretrained(again).select_action(batch)
    assert torch.equal(a, b)
    # training moved the weights away from a fresh initialisation
    fresh = SRVTPolicy(policy.config)
    assert any(not torch.equal(p, q) for p, q in zip(policy.state_dict().values(), fresh.state_dict().values()))

    # resume from the last checkpoint for two more steps, then fine-tune from it with --policy.path
    train(out, dataset, "--resume=true", f"--config_path={ckpt / 'train_config.json'}", steps=5)
    assert (out / "checkpoints" / "000005").is_dir()
    train(tmp_path / "finetune", dataset, f"--policy.path={ckpt}", steps=3)
    assert (tmp_path / "finetune" / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").exists()


def test_srvt_rejects_a_step_mode_dataset(tmp_path):
    files = [write_episode(tmp_path / "eps" / "ep.mcap", make_sample_episode(steps=20, image_size=16))]
    ds = convert(files, ExportConfig(repo_id="test/srvt", root=tmp_path / "ds", action_mode="step", samples="all"),
                 progress=False)
    cmd = [LEROBOT_TRAIN, "--dataset.repo_id=test/srvt", f"--dataset.root={ds}", "--steps=1", "--batch_size=2",
           "--policy.type=srvt", "--policy.device=cpu", "--policy.push_to_hub=false", "--wandb.enable=false",
           f"--output_dir={tmp_path / 'out'}"]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert result.returncode != 0
    assert "S-RVT predicts the next key pose" in result.stdout + result.stderr


def make_policy(dataset: Path):
    from lerobot.configs.types import FeatureType
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.utils.feature_utils import dataset_to_policy_features

    from srvt_model.configuration_srvt import SRVTConfig
    from srvt_model.modeling_srvt import SRVTPolicy

    feats = dataset_to_policy_features(LeRobotDatasetMetadata("test/srvt", root=dataset).features)
    cfg = SRVTConfig(preset="cpu", device="cpu")
    cfg.input_features = {k: v for k, v in feats.items() if v.type is not FeatureType.ACTION}
    cfg.output_features = {"action": feats["action"]}
    return SRVTPolicy(cfg)


def test_occluders_are_computed_once_per_frame(dataset, monkeypatch):
    policy = make_policy(dataset)
    batch = sample_batch(dataset, n=2)
    calls = []
    original = policy.net.occluders
    monkeypatch.setattr(policy.net, "occluders", lambda *a: calls.append(a[0].shape[0]) or original(*a))
    policy.train()
    policy.forward(batch)
    policy.forward(batch)
    assert calls == [2]  # the second step reuses the cached masks
    points, colors, mask = policy._cloud(batch)
    assert torch.equal(policy._occluders(batch, points, colors, mask), original(points, colors, mask))
    assert policy._occluders({}, points, colors, mask).shape == mask.shape  # live input: computed directly


def test_config_presets_and_switches():
    from srvt_model.configuration_srvt import SRVTConfig

    paper = SRVTConfig().model_config()
    assert (paper.image_size, paper.dim, paper.depth, paper.sr, paper.num_views) == (224, 512, 8, 4, 4)
    assert paper.spr and paper.hsp and paper.focal and paper.uncertainty
    cpu = SRVTConfig(preset="cpu").model_config()
    assert (cpu.image_size, cpu.sr) == (32, 2)
    rvt_row = SRVTConfig(preset="cpu", spr=False, hsp=False, focal=False, uncertainty=False, num_views=3, sr=1)
    m = rvt_row.model_config()
    assert (m.spr, m.hsp, m.focal, m.uncertainty, m.num_views, m.sr) == (False, False, False, False, 3, 1)
    with pytest.raises(ValueError, match="preset"):
        SRVTConfig(preset="huge")
    with pytest.raises(ValueError, match="sr must be"):
        SRVTConfig(sr=3)
