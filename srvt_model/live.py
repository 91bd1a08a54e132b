"""A live observation (an episode ``Step`` with camera frames) -> the batch a policy expects.

It produces exactly what ``LeRobotDataset`` delivers for a dataset made by
``srvt-convert lerobot``: RGB (1, 3, H, W) float in [0, 1], depth (1, 1, H, W) float32 in
``depth_unit``, intrinsics (1, 9) and camera-to-world extrinsics (1, 16), ``task`` a list.
"""

from __future__ import annotations

import numpy as np
import torch

from srvt_data.episode import EpisodeInfo, Step
from srvt_data.geometry import depth_in_metres
from srvt_model.configuration_srvt import camera_keys


def batch_from_step(step: Step, info: EpisodeInfo, cameras: list[str], depth_unit: str = "mm",
                    device: torch.device | str = "cpu") -> dict:
    batch: dict = {"task": [info.instruction or info.meta.task]}
    for cam in cameras:
        frame = step.cameras.get(cam)
        if frame is None or frame.rgb is None or frame.depth is None:
            raise ValueError(f"step {step.index}: camera {cam!r} needs both an RGB and a depth image")
        cam_info = info.cameras[cam]
        extrinsic = cam_info.extrinsic if cam_info.extrinsic is not None else frame.extrinsic
        depth_m = depth_in_metres(frame.depth, cam_info.depth_scale)
        depth = depth_m * np.float32(1000.0) if depth_unit == "mm" else depth_m
        keys = camera_keys(cam)
        batch[keys["rgb"]] = torch.from_numpy(np.array(frame.rgb)).permute(2, 0, 1)[None].float().div(255.0)
        batch[keys["depth"]] = torch.from_numpy(np.ascontiguousarray(depth))[None, None]
        batch[keys["intrinsics"]] = torch.from_numpy(cam_info.K.reshape(1, 9).astype(np.float32))
        batch[keys["extrinsics"]] = torch.from_numpy(extrinsic.matrix().reshape(1, 16).astype(np.float32))
    return {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
