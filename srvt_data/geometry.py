"""Geometry shared by every room: quaternions (x, y, z, w), transforms, depth -> points.

Camera conventions are OpenCV's: a pixel (u, v) covers [u, u+1) x [v, v+1) with its centre at
(u + 0.5, v + 0.5); camera axes x right, y down, z forward; ``K`` maps camera coordinates to
pixel coordinates, so pixel centres are back-projected at ``(u + 0.5 - cx) * z / fx``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def quat_xyzw_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternion xyzw -> (..., 3, 3) rotation matrix (float64)."""
    return Rotation.from_quat(np.asarray(q, dtype=np.float64)).as_matrix()


def matrix_to_quat_xyzw(m: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrix -> (..., 4) quaternion xyzw with w >= 0 (float64)."""
    q = Rotation.from_matrix(np.asarray(m, dtype=np.float64)).as_quat()
    return np.where(q[..., 3:4] < 0, -q, q)


def transform_points(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (N, 3) points."""
    return points @ matrix[:3, :3].T + matrix[:3, 3]


def depth_to_points(depth_m: np.ndarray, K: np.ndarray, cam_to_world: np.ndarray | None = None) -> np.ndarray:
    """Back-project a metric depth image to an (H*W, 3) float64 point cloud.

    Points are in the camera frame, or in the world frame when ``cam_to_world`` (4x4) is given.
    Pixels with depth <= 0 or non-finite depth give NaN rows, so pixel order is kept.
    """
    depth = np.asarray(depth_m, dtype=np.float64)
    h, w = depth.shape
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    z = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan)
    x = (u - K[0, 2]) * z / K[0, 0]
    y = (v - K[1, 2]) * z / K[1, 1]
    pts = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    if cam_to_world is not None:
        pts = transform_points(np.asarray(cam_to_world, dtype=np.float64), pts)
    return pts


def depth_in_metres(depth: np.ndarray, depth_scale: float) -> np.ndarray:
    """Depth as stored (float32 m or uint16 mm) -> float32 metres."""
    return depth.astype(np.float32) * np.float32(depth_scale)
