"""S-PR occlusion filter: find the table-like occluder so the right and down views see past it.

Per frame (world coordinates, metres):
1. voxel-downsample the cloud (mean position and colour per occupied voxel);
2. DBSCAN (open3d ``cluster_dbscan``) on the voxels' RGB: colours are quantised to a grid of
   rgb_eps / 2 and the distinct colours clustered (min_points=1, i.e. colours linked within
   rgb_eps), which keeps the cost independent of how many voxels share a colour; clusters with
   fewer than ``min_points`` voxels are noise; with ``spatial_eps > 0`` each colour
   cluster is then split into spatially connected parts by a second DBSCAN on xyz (open3d's
   DBSCAN is 3-D only, so "RGB + xyz" clustering is done as colour, then space);
3. RANSAC plane (open3d ``segment_plane``) on the voxel positions; if the plane is roughly
   horizontal, every cluster lying mostly on it (inlier fraction >= ``min_inlier_fraction``) is
   table-like; its voxels at or below the plane (height <= ``plane_distance``: the top and the
   sides) are occluders, as are unclustered voxels on the plane. Table-coloured parts well above
   the plane (a white arm whose voxels chain to the table in colour and space) are kept;
4. voxel labels are broadcast back to the original points.
Objects standing on the table and the robot arm form their own clusters and are kept.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import open3d as o3d


@dataclass(frozen=True)
class OcclusionConfig:
    voxel_size: float = 0.01  # metres
    rgb_eps: float = 0.06  # DBSCAN radius in RGB [0, 1] units
    min_points: int = 8
    spatial_eps: float = 0.03  # metres; 0 = colour clusters only
    plane_distance: float = 0.008  # RANSAC inlier distance, metres
    min_plane_normal_z: float = 0.9  # |n_z| of a table plane
    min_inlier_fraction: float = 0.5
    ransac_iterations: int = 200
    seed: int = 0


def _voxelise(points: np.ndarray, colors: np.ndarray, size: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean position and colour per occupied voxel, and each point's voxel index."""
    keys = np.floor(points / size).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    pos = np.zeros((len(counts), 3))
    col = np.zeros((len(counts), 3))
    np.add.at(pos, inverse, points)
    np.add.at(col, inverse, colors)
    return pos / counts[:, None], col / counts[:, None], inverse


def _dbscan(xyz: np.ndarray, eps: float, min_points: int) -> np.ndarray:
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(xyz, dtype=np.float64)))
    return np.asarray(cloud.cluster_dbscan(eps=eps, min_points=min_points, print_progress=False))


def cluster_voxels(pos: np.ndarray, col: np.ndarray, config: OcclusionConfig) -> np.ndarray:
    """(M,) cluster label per voxel (-1 = noise): colour DBSCAN, then optional spatial split."""
    q = np.round(col / (config.rgb_eps / 2)).astype(np.int64)
    distinct, colour_of_voxel = np.unique(q, axis=0, return_inverse=True)
    colour_labels = _dbscan(distinct * (config.rgb_eps / 2), config.rgb_eps * 1.0001, 1)
    labels = colour_labels[colour_of_voxel.reshape(-1)]
    sizes = np.bincount(labels, minlength=labels.max() + 1)
    labels = np.where(sizes[labels] >= config.min_points, labels, -1)
    if config.spatial_eps <= 0:
        return labels
    out = np.full(len(labels), -1, dtype=np.int64)
    next_label = 0
    for lab in np.unique(labels[labels >= 0]):
        members = np.flatnonzero(labels == lab)
        sub = _dbscan(pos[members], config.spatial_eps, config.min_points)
        for s in np.unique(sub[sub >= 0]):
            out[members[sub == s]] = next_label
            next_label += 1
    return out


def occluder_mask(points: np.ndarray, colors: np.ndarray, config: OcclusionConfig = OcclusionConfig()) -> np.ndarray:
    """(N, 3) world points, (N, 3) colours in [0, 1] -> (N,) bool, True for table-like occluders."""
    points = np.asarray(points, dtype=np.float64)
    colors = np.asarray(colors, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or colors.shape != points.shape:
        raise ValueError(f"occluder_mask: points {points.shape} and colors {colors.shape} must both be (N, 3)")
    if len(points) < 3:
        return np.zeros(len(points), dtype=bool)
    pos, col, inverse = _voxelise(points, colors, config.voxel_size)
    if len(pos) < 3:
        return np.zeros(len(points), dtype=bool)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pos))
    o3d.utility.random.seed(config.seed)
    plane, inliers = cloud.segment_plane(config.plane_distance, 3, config.ransac_iterations)
    if abs(plane[2]) / max(np.linalg.norm(plane[:3]), 1e-12) < config.min_plane_normal_z:
        return np.zeros(len(points), dtype=bool)
    on_plane = np.zeros(len(pos), dtype=bool)
    on_plane[np.asarray(inliers, dtype=np.int64)] = True
    labels = cluster_voxels(pos, col, config)
    normal = np.asarray(plane[:3]) * np.sign(plane[2]) / np.linalg.norm(plane[:3])
    height = pos @ normal + plane[3] * np.sign(plane[2]) / np.linalg.norm(plane[:3])
    low = height <= config.plane_distance
    occluder_voxel = on_plane & (labels < 0)
    for lab in np.unique(labels[labels >= 0]):
        members = labels == lab
        if on_plane[members].mean() >= config.min_inlier_fraction:
            occluder_voxel |= members & low
    return occluder_voxel[inverse]


def timed_occluder_mask(points: np.ndarray, colors: np.ndarray, config: OcclusionConfig = OcclusionConfig()) -> tuple[np.ndarray, float]:
    """``occluder_mask`` and its wall time in seconds."""
    start = time.perf_counter()
    mask = occluder_mask(points, colors, config)
    return mask, time.perf_counter() - start
