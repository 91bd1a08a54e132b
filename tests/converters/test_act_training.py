"""Ecosystem check: lerobot's own ACT trains on a step-mode dataset made from recorded demos."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from converters.lerobot import ExportConfig, convert

BIN = Path(sys.executable).parent


def test_lerobot_train_act_on_recorded_demos(tmp_path):
    record = subprocess.run(
        [str(BIN / "srvt-record"), "--task", "Lift", "--episodes", "2", "--out", str(tmp_path / "eps"),
         "--cameras", "agentview", "--image-size", "32", "--render", "every-5"],
        capture_output=True, text=True, timeout=600)
    assert record.returncode == 0, record.stderr[-2000:]
    files = sorted((tmp_path / "eps").glob("*.mcap"))
    assert len(files) == 2
    root = convert(files, ExportConfig(repo_id="test/act", root=tmp_path / "ds", action_mode="step",
                                       samples="every:5", depth="none"), progress=False)
    out = tmp_path / "act"
    train = subprocess.run(
        [str(BIN / "lerobot-train"), "--policy.type=act", "--dataset.repo_id=test/act", f"--dataset.root={root}",
         "--steps=2", "--batch_size=2", "--num_workers=0", "--policy.device=cpu", "--policy.push_to_hub=false",
         "--wandb.enable=false", f"--output_dir={out}", "--save_freq=2", "--log_freq=1", "--policy.chunk_size=2",
         "--policy.n_action_steps=2", "--policy.dim_model=32", "--policy.n_heads=2", "--policy.dim_feedforward=32",
         "--policy.n_encoder_layers=1", "--policy.n_decoder_layers=1", "--policy.pretrained_backbone_weights=null"],
        capture_output=True, text=True, timeout=900)
    assert train.returncode == 0, train.stdout[-2000:] + train.stderr[-2000:]
    assert "l1_loss" in train.stdout + train.stderr
    assert (out / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").exists()
