"""Load a trained S-RVT checkpoint (a ``pretrained_model`` directory: config.json + model.safetensors)."""

from __future__ import annotations

from pathlib import Path


def load_policy(path: str | Path, device: str = "cpu"):
    """The ``SRVTPolicy`` saved at ``path``, in eval mode on ``device`` (weights from safetensors only)."""
    from srvt_model.modeling_srvt import SRVTPolicy

    p = Path(path)
    if not (p / "config.json").is_file() or not (p / "model.safetensors").is_file():
        raise FileNotFoundError(f"{path}: not a policy checkpoint (needs config.json and model.safetensors; "
                                "use .../checkpoints/last/pretrained_model)")
    policy = SRVTPolicy.from_pretrained(p)
    policy.to(device).eval()
    return policy
