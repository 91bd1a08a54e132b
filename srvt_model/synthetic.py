"""Tiny synthetic table scenes (coloured boxes as point clouds) for tests and benchmarks.

A grey table plane with three axis-aligned boxes (red, green, blue) at random non-overlapping
positions; the instruction names one box and the target is that box's centre, rotated by the
box's yaw; the gripper target is 1 (open) for the red box and 0 otherwise. Also random unimodal multi-view
heatmaps for the HSP tests and benchmark.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from srvt_model.renderer import OrthographicViews

COLOURS = {"red": (0.9, 0.1, 0.1), "green": (0.1, 0.8, 0.2), "blue": (0.1, 0.2, 0.9)}


@dataclass(frozen=True)
class BoxScenes:
    bounds: tuple[float, float, float, float, float, float] = (-0.2, -0.2, 0.0, 0.2, 0.2, 0.4)
    table_z: float = 0.05
    box_size: float = 0.04
    table_points: int = 1500
    points_per_box: int = 400
    num_boxes: int = 3  # the first num_boxes of red, green, blue

    def sample(self, batch: int, rng: np.random.Generator):
        """-> points (B, N, 3), colours (B, N, 3), mask (B, N), instructions [B], target_pos (B, 3),
        target_quat (B, 4) xyzw, target_gripper (B,)."""
        lo, hi = np.array(self.bounds[:3]), np.array(self.bounds[3:])
        pts_all, col_all, texts, pos, quat, grip = [], [], [], [], [], []
        names = list(COLOURS)[: self.num_boxes]
        for _ in range(batch):
            xy = lo[:2] + 0.1 * (hi[:2] - lo[:2]) + rng.random((self.table_points, 2)) * 0.8 * (hi[:2] - lo[:2])
            pts = [np.c_[xy, np.full(len(xy), self.table_z)]]
            cols = [np.full((len(xy), 3), 0.6) + rng.normal(0, 0.02, (len(xy), 3))]
            centres = []
            while len(centres) < len(names):
                c = lo[:2] + 0.2 * (hi[:2] - lo[:2]) + rng.random(2) * 0.6 * (hi[:2] - lo[:2])
                if all(np.linalg.norm(c - o) > 2.5 * self.box_size for o in centres):
                    centres.append(c)
            yaws = rng.uniform(-np.pi / 4, np.pi / 4, len(names))
            for name, c, yaw in zip(names, centres, yaws):
                local = (rng.random((self.points_per_box, 3)) - 0.5) * self.box_size
                face = rng.integers(0, 3, self.points_per_box)  # put each point on one face
                local[np.arange(self.points_per_box), face] = np.sign(local[np.arange(self.points_per_box), face]) * self.box_size / 2
                rot = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
                centre = np.r_[c, self.table_z + self.box_size / 2]
                pts.append(local @ rot.T + centre)
                cols.append(np.tile(COLOURS[name], (self.points_per_box, 1)))
            k = int(rng.integers(len(names)))
            texts.append(f"touch the {names[k]} box")
            pos.append(np.r_[centres[k], self.table_z + self.box_size / 2])
            quat.append([0.0, 0.0, np.sin(yaws[k] / 2), np.cos(yaws[k] / 2)])
            grip.append(1 if names[k] == "red" else 0)
            pts_all.append(np.concatenate(pts))
            col_all.append(np.clip(np.concatenate(cols), 0, 1))
        points = torch.tensor(np.stack(pts_all), dtype=torch.float32)
        colors = torch.tensor(np.stack(col_all), dtype=torch.float32)
        mask = torch.ones(points.shape[:2], dtype=torch.bool)
        return (points, colors, mask, texts, torch.tensor(np.array(pos), dtype=torch.float32),
                torch.tensor(np.array(quat), dtype=torch.float32), torch.tensor(grip))


def unimodal_heatmaps(views: OrthographicViews, size: int, batch: int, g: torch.Generator) -> torch.Tensor:
    """Per-view anisotropic Gaussian blobs around the projections of one random 3-D point, each view's
    peak jittered by up to 1.5 px, plus a little noise; normalised per view."""
    cube = torch.rand(batch, 3, generator=g) * 1.8 - 0.9
    uv, _ = views.project(cube, size)
    uv = uv + (torch.rand(uv.shape, generator=g) - 0.5) * 3.0
    sig = 1.0 + torch.rand(batch, views.num_views, 2, generator=g) * size / 8
    c = torch.arange(size) + 0.5
    du = (c.view(1, 1, 1, size) - uv[..., 0, None, None]) / sig[..., 0, None, None]
    dv = (c.view(1, 1, size, 1) - uv[..., 1, None, None]) / sig[..., 1, None, None]
    hm = torch.exp(-0.5 * (du**2 + dv**2)) + 1e-3 * torch.rand(batch, views.num_views, size, size, generator=g)
    return hm / hm.flatten(2).sum(-1)[..., None, None]
