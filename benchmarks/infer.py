"""S-RVT inference latency per key pose (``select_action``) for the CPU and the paper configs.

One run on whatever device is given: a synthetic observation of 4 RGB-D cameras (a table-top
scene built by ``srvt_data.sample``'s renderer geometry) is fused, rendered, run through S-MVT
and decoded with HSP; the time per call is the median of ``--repeats`` after a warm-up.
For reference, RVT-2 reports 20.6 predictions/s on a GPU.

    .venv/bin/python benchmarks/infer.py [--device cpu|cuda] [--repeats 5] [--image-size 128]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch


def make_policy(preset: str, cameras: list[str], size: int, device: str):
    from lerobot.configs.types import FeatureType, PolicyFeature

    from srvt_model.configuration_srvt import SRVTConfig, camera_keys
    from srvt_model.modeling_srvt import SRVTPolicy

    feats = {}
    for c in cameras:
        keys = camera_keys(c)
        feats[keys["rgb"]] = PolicyFeature(FeatureType.VISUAL, (3, size, size))
        feats[keys["depth"]] = PolicyFeature(FeatureType.VISUAL, (1, size, size))
        feats[keys["intrinsics"]] = PolicyFeature(FeatureType.STATE, (9,))
        feats[keys["extrinsics"]] = PolicyFeature(FeatureType.STATE, (16,))
    cfg = SRVTConfig(preset=preset, device=device, depth_unit="m")
    cfg.input_features = feats
    cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (8,))}
    return SRVTPolicy(cfg).to(device).eval()


def make_batch(cameras: list[str], size: int, device: str) -> dict:
    """Downward cameras above a table at z = 0.8 (points inside the default scene bounds)."""
    from srvt_data.sample import TABLE_Z, look_down_extrinsic, pinhole_intrinsics, render_table
    from srvt_model.configuration_srvt import camera_keys

    batch = {"task": ["lift the red cube"]}
    K = pinhole_intrinsics(size)
    for i, c in enumerate(cameras):
        pose = look_down_extrinsic(np.array([0.1 * i - 0.15, 0.05 * i, TABLE_Z + 0.6]))
        rgb, depth = render_table(pose.translation, K, size, np.array([0.02, -0.03]))
        keys = camera_keys(c)
        batch[keys["rgb"]] = torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255
        batch[keys["depth"]] = torch.from_numpy(depth)[None, None]
        batch[keys["intrinsics"]] = torch.from_numpy(K.reshape(1, 9)).float()
        batch[keys["extrinsics"]] = torch.from_numpy(pose.matrix().reshape(1, 16)).float()
    return {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--image-size", type=int, default=128, help="camera resolution (4 cameras)")
    args = ap.parse_args()
    cameras = ["front", "left_shoulder", "right_shoulder", "overhead"]
    batch = make_batch(cameras, args.image_size, args.device)
    print(f"device {args.device}, 4 RGB-D cameras {args.image_size}x{args.image_size}, "
          f"torch {torch.__version__}, {torch.get_num_threads()} CPU threads")
    for preset in ("cpu", "paper"):
        policy = make_policy(preset, cameras, args.image_size, args.device)
        params = sum(p.numel() for p in policy.parameters())
        policy.select_action(batch)  # warm-up (allocations, open3d, kernels)
        times = []
        for _ in range(args.repeats):
            if args.device.startswith("cuda"):
                torch.cuda.synchronize()
            t = time.perf_counter()
            policy.select_action(batch)
            if args.device.startswith("cuda"):
                torch.cuda.synchronize()
            times.append(time.perf_counter() - t)
        med = statistics.median(times)
        print(f"{preset:>5}: {params / 1e6:6.2f} M params, {1000 * med:8.1f} ms per key pose "
              f"({1 / med:6.2f} predictions/s), median of {args.repeats}")


if __name__ == "__main__":
    main()
