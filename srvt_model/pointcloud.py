"""Point-cloud preparation: fuse cameras, crop to the scene bounds, map to the [-1, 1] cube and
back, and the SE(3) augmentation applied consistently to points and target pose.

The cube map is a uniform scaling (as RVT's ``place_pc_in_cube`` with scene bounds): the centre
of the bounds goes to 0 and half the largest extent to 1, so angles and distances keep their
ratios and 1 cube unit = ``SceneBounds.half_size`` metres on every axis.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import numpy as np
import torch

from srvt_data.geometry import depth_to_points, matrix_to_quat_xyzw, quat_xyzw_to_matrix

# A robosuite table workspace (world frame, metres): the table top is at z = 0.8 and the arena
# table spans +-0.4 m around the origin; this box holds the table surface, the objects and the
# gripper above them. Half of the largest extent is 0.5 m, so 1 cube unit = 0.5 m.
DEFAULT_BOUNDS = (-0.5, -0.5, 0.75, 0.5, 0.5, 1.45)


@dataclass(frozen=True)
class SceneBounds:
    """Axis-aligned scene box (x_min, y_min, z_min, x_max, y_max, z_max) in metres."""

    box: tuple[float, float, float, float, float, float] = DEFAULT_BOUNDS

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.box[:3]), np.asarray(self.box[3:])
        if len(self.box) != 6 or not np.all(hi > lo):
            raise ValueError(f"scene bounds must be (x_min, y_min, z_min, x_max, y_max, z_max) with max > min, got {self.box}")

    @property
    def lo(self) -> torch.Tensor:
        return torch.tensor(self.box[:3], dtype=torch.float32)

    @property
    def hi(self) -> torch.Tensor:
        return torch.tensor(self.box[3:], dtype=torch.float32)

    @property
    def centre(self) -> torch.Tensor:
        return (self.lo + self.hi) / 2

    @property
    def extent(self) -> torch.Tensor:
        return self.hi - self.lo

    @property
    def half_size(self) -> float:
        """Metres per cube unit: half of the largest extent."""
        return float(self.extent.max()) / 2

    def to_cube(self, points: torch.Tensor) -> torch.Tensor:
        """(..., 3) world metres -> (..., 3) cube coordinates."""
        return (points - self.centre.to(points)) / self.half_size

    def from_cube(self, cube: torch.Tensor) -> torch.Tensor:
        """(..., 3) cube coordinates -> (..., 3) world metres."""
        return cube * self.half_size + self.centre.to(cube)

    def contains(self, points: torch.Tensor) -> torch.Tensor:
        """(..., 3) world points -> (...,) bool, inside the box (boundary included)."""
        return ((points >= self.lo.to(points)) & (points <= self.hi.to(points))).all(dim=-1)

    def clamp(self, points: torch.Tensor) -> torch.Tensor:
        """(..., 3) world points clamped into the box."""
        return torch.maximum(torch.minimum(points, self.hi.to(points)), self.lo.to(points))


def fuse_cameras(frames: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Fuse RGB-D cameras into one world point cloud.

    frames: (rgb (H, W, 3) uint8, depth (H, W) metres, K (3, 3), cam_to_world (4, 4) OpenCV axes).
    Returns points (N, 3) float32 world metres and colours (N, 3) float32 in [0, 1]; pixels with
    invalid depth are dropped.
    """
    all_points, all_colors = [], []
    for rgb, depth, K, cam_to_world in frames:
        if rgb.shape[:2] != depth.shape:
            raise ValueError(f"fuse_cameras: rgb {rgb.shape} and depth {depth.shape} sizes differ")
        pts = depth_to_points(depth, K, cam_to_world)
        valid = np.isfinite(pts).all(axis=1)
        all_points.append(pts[valid].astype(np.float32))
        all_colors.append(rgb.reshape(-1, 3)[valid].astype(np.float32) / 255.0)
    return np.concatenate(all_points), np.concatenate(all_colors)


def crop_to_bounds(points: np.ndarray, colors: np.ndarray, bounds: SceneBounds) -> tuple[np.ndarray, np.ndarray]:
    """Keep the (N, 3) points (and their colours) inside the scene box."""
    keep = bounds.contains(torch.from_numpy(np.asarray(points, np.float32))).numpy()
    return points[keep], colors[keep]


def pad_batch(clouds: list[tuple[np.ndarray, np.ndarray]], max_points: int | None = None,
              generator: np.random.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Stack variable-size clouds into padded tensors.

    clouds: list of (points (N_i, 3), colours (N_i, 3)). Clouds larger than ``max_points`` are
    randomly subsampled. Returns points (B, N, 3), colours (B, N, 3) and mask (B, N) bool.
    """
    rng = generator or np.random.default_rng(0)
    picked = []
    for pts, cols in clouds:
        if max_points is not None and len(pts) > max_points:
            idx = rng.choice(len(pts), max_points, replace=False)
            pts, cols = pts[idx], cols[idx]
        picked.append((pts, cols))
    n = max(1, max(len(p) for p, _ in picked))
    points = torch.zeros(len(picked), n, 3)
    colors = torch.zeros(len(picked), n, 3)
    mask = torch.zeros(len(picked), n, dtype=torch.bool)
    for i, (pts, cols) in enumerate(picked):
        points[i, : len(pts)] = torch.as_tensor(pts, dtype=torch.float32)
        colors[i, : len(pts)] = torch.as_tensor(cols, dtype=torch.float32)
        mask[i, : len(pts)] = True
    return points, colors, mask


@dataclass(frozen=True)
class AugmentConfig:
    """RVT's SE(3) augmentation: translation U(+-trans_frac x extent), yaw U(+-yaw_deg) about the
    target gripper position; the target is clamped to the bounds."""

    trans_frac: float = 0.125
    yaw_deg: float = 45.0


def yaw_matrix(theta: torch.Tensor) -> torch.Tensor:
    """(B,) angles in radians -> (B, 3, 3) rotations about the world z axis."""
    c, s = torch.cos(theta), torch.sin(theta)
    zero, one = torch.zeros_like(theta), torch.ones_like(theta)
    return torch.stack([c, -s, zero, s, c, zero, zero, zero, one], dim=-1).view(-1, 3, 3)


def augment_scene(points: torch.Tensor, target_pos: torch.Tensor, target_quat: torch.Tensor, bounds: SceneBounds,
                  config: AugmentConfig = AugmentConfig(), generator: torch.Generator | None = None
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Apply one random yaw + translation per sample to points and target pose.

    points (B, N, 3) world, target_pos (B, 3) world, target_quat (B, 4) xyzw.
    Each sample: p' = R (p - g) + g + t with g = target_pos, R a yaw U(+-yaw_deg) and t
    U(+-trans_frac x extent) per axis, t clipped so that g + t stays inside the bounds; the target
    becomes (g + t, R q). Returns (points', target_pos', target_quat').
    """
    b = points.shape[0]
    device = points.device
    u = torch.rand(b, 4, generator=generator).to(device)
    theta = (2 * u[:, 0] - 1) * np.deg2rad(config.yaw_deg)
    shift = (2 * u[:, 1:] - 1) * config.trans_frac * bounds.extent.to(device)
    new_pos = bounds.clamp(target_pos + shift)
    shift = new_pos - target_pos
    rot = yaw_matrix(theta)
    new_points = torch.einsum("bij,bnj->bni", rot, points - target_pos[:, None]) + new_pos[:, None]
    quat_np = target_quat.detach().cpu().double().numpy()
    new_rot = rot.detach().cpu().double().numpy() @ quat_xyzw_to_matrix(quat_np)
    new_quat = torch.from_numpy(matrix_to_quat_xyzw(new_rot)).to(target_quat)
    return new_points, new_pos, new_quat
