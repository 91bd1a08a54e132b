"""Camera observations of a LeRobot batch -> one world point cloud per sample (torch, batched).

Same geometry as ``srvt_data.geometry.depth_to_points`` (pixel centres at u + 0.5, OpenCV axes,
camera-to-world extrinsics), written for (B, ...) tensors so it runs on the policy's device.
"""

from __future__ import annotations

import torch

from srvt_model.pointcloud import SceneBounds


def backproject(depth_m: torch.Tensor, K: torch.Tensor, cam_to_world: torch.Tensor) -> torch.Tensor:
    """depth (B, H, W) metres, K (B, 3, 3), cam_to_world (B, 4, 4) -> world points (B, H*W, 3)."""
    b, h, w = depth_m.shape
    v, u = torch.meshgrid(torch.arange(h, device=depth_m.device, dtype=depth_m.dtype) + 0.5,
                          torch.arange(w, device=depth_m.device, dtype=depth_m.dtype) + 0.5, indexing="ij")
    z = depth_m.reshape(b, -1)
    fx, fy, cx, cy = K[:, 0, 0, None], K[:, 1, 1, None], K[:, 0, 2, None], K[:, 1, 2, None]
    x = (u.reshape(1, -1) - cx) * z / fx
    y = (v.reshape(1, -1) - cy) * z / fy
    cam = torch.stack([x, y, z], dim=-1)
    return cam @ cam_to_world[:, :3, :3].transpose(1, 2) + cam_to_world[:, None, :3, 3]


def batch_point_cloud(batch: dict, cameras: dict[str, dict[str, str]], depth_scale: float, bounds: SceneBounds,
                      max_points: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Fuse the cameras of a batch into points (B, N, 3), colours (B, N, 3) in [0, 1], mask (B, N).

    ``cameras`` maps a camera name to its batch keys (rgb (B, 3, H, W) in [0, 1], depth
    (B, 1, H, W) in units of ``depth_scale`` metres, intrinsics (B, 9), extrinsics (B, 16)).
    Points with no depth or outside ``bounds`` are masked out; when more than ``max_points``
    remain, a fixed pseudo-random subset is kept (the same inputs always give the same cloud).
    """
    points, colors = [], []
    for keys in cameras.values():
        rgb, depth = batch[keys["rgb"]], batch[keys["depth"]]
        b = rgb.shape[0]
        K = batch[keys["intrinsics"]].reshape(b, 3, 3).to(depth.dtype)
        T = batch[keys["extrinsics"]].reshape(b, 4, 4).to(depth.dtype)
        points.append(backproject(depth[:, 0] * depth_scale, K, T))
        colors.append(rgb.flatten(2).transpose(1, 2))
    points = torch.cat(points, dim=1)
    colors = torch.cat(colors, dim=1).to(points.dtype)
    valid = torch.isfinite(points).all(-1) & bounds.contains(torch.nan_to_num(points, nan=1e9))
    points = torch.where(valid[..., None], points, torch.zeros_like(points))
    if points.shape[1] > max_points:
        # valid points first, in a fixed shuffled order, then keep the first max_points
        gen = torch.Generator().manual_seed(0)
        order = torch.randperm(points.shape[1], generator=gen).to(points.device)
        rank = (~valid[:, order]).to(torch.int8)
        keep = order[torch.sort(rank, dim=1, stable=True).indices[:, :max_points]]
        points = torch.gather(points, 1, keep[..., None].expand(-1, -1, 3))
        colors = torch.gather(colors, 1, keep[..., None].expand(-1, -1, 3))
        valid = torch.gather(valid, 1, keep)
    return points, colors, valid
