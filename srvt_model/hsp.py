"""Hierarchical Sampling Policy: the 3-D point that maximises the sum over views of the heatmap
probabilities at its projections, found coarse to fine instead of over a dense grid.

Both methods search the same lattice: ``res`` cells per cube axis, cell centres
``-1 + (i + 0.5) * 2 / res`` (i integer), i.e. at equal effective resolution (res = heatmap size)
every lattice point projects onto a heatmap pixel centre in every axis-aligned view. Scores are
bilinear samples (``grid_sample``, align_corners=False, which uses the same pixel convention:
pixel i covers [i, i+1)).

The dense reference scores all res^3 points at once (the naive method of the paper). HSP scores
a coarse sub-lattice of stride ``ceil(res / coarse_res)``, then, per level, a window of
+-``window`` previous-level steps around the best point at a stride ``refine_factor`` times finer,
until the stride is 1. A level of stride s > 1 scores max-pooled heatmaps (the coarse level: the
max of each point's s x s block; refinement levels: a 2 floor(s/2) + 1 window), so a peak narrower than the coarse stride (e.g. a one-hot label) is not
stepped over; the last level scores the heatmaps themselves, i.e. the dense method's scores.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from srvt_model.renderer import OrthographicViews


@dataclass(frozen=True)
class HSPConfig:
    coarse_res: int = 32
    refine_factor: int = 4
    window: int = 2


def lattice_to_cube(index: torch.Tensor, res: int) -> torch.Tensor:
    """Integer lattice indices (..., 3) -> cube coordinates of the cell centres."""
    return (index.to(torch.float32) + 0.5) * (2.0 / res) - 1.0


def sample_heatmaps(heat: torch.Tensor, views: OrthographicViews, cube: torch.Tensor) -> torch.Tensor:
    """Sum over views of bilinearly sampled heatmaps.

    heat (B, V, H, W) probabilities (H == W), cube (B, P, 3) points -> (B, P) scores.
    """
    b, v, h, w = heat.shape
    uv, _ = views.project(cube, image_size=w)  # (B, P, V, 2) in heatmap pixels
    grid = (uv / w * 2.0 - 1.0).permute(0, 2, 1, 3).reshape(b * v, 1, -1, 2)
    samples = F.grid_sample(heat.reshape(b * v, 1, h, w), grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return samples.view(b, v, -1).sum(dim=1)


def _pooled(heat: torch.Tensor, stride: int) -> torch.Tensor:
    """Max over a (2 floor(stride/2) + 1)^2 window per pixel (separable, stride 1); identity for stride 1."""
    if stride <= 1:
        return heat
    half = stride // 2
    b, v, h, w = heat.shape
    x = F.max_pool2d(heat.reshape(b * v, 1, h, w), (2 * half + 1, 1), stride=1, padding=(half, 0))
    return F.max_pool2d(x, (1, 2 * half + 1), stride=1, padding=(0, half)).view(b, v, h, w)


def _block_max(heat: torch.Tensor, stride: int) -> torch.Tensor:
    """Max over the stride x stride block containing each pixel (blocks start at 0): the footprint
    of the coarse lattice point stride // 2 + stride k, cheap at any stride."""
    if stride <= 1:
        return heat
    b, v, h, w = heat.shape
    x = F.max_pool2d(heat.reshape(b * v, 1, h, w), stride, stride=stride, ceil_mode=True)
    x = x.repeat_interleave(stride, dim=2).repeat_interleave(stride, dim=3)[..., :h, :w]
    return x.reshape(b, v, h, w)


def _axis_grid(axes: torch.Tensor) -> torch.Tensor:
    """(B, 3, K) per-axis indices -> (B, K^3, 3) all combinations."""
    b, _, k = axes.shape
    x = axes[:, 0, :, None, None].expand(b, k, k, k)
    y = axes[:, 1, None, :, None].expand(b, k, k, k)
    z = axes[:, 2, None, None, :].expand(b, k, k, k)
    return torch.stack([x, y, z], dim=-1).reshape(b, -1, 3)


def dense_argmax(heat: torch.Tensor, views: OrthographicViews, res: int | None = None) -> torch.Tensor:
    """Reference: score every point of the res^3 lattice at once. (B, V, H, W) -> (B, 3) cube."""
    b = heat.shape[0]
    res = heat.shape[-1] if res is None else res
    axes = torch.arange(res, device=heat.device).view(1, 1, res).expand(b, 3, res)
    index = _axis_grid(axes)
    scores = sample_heatmaps(heat, views, lattice_to_cube(index, res))
    best = scores.argmax(dim=1)
    return lattice_to_cube(index[torch.arange(b), best], res)


def hierarchical_argmax(heat: torch.Tensor, views: OrthographicViews, res: int | None = None,
                        config: HSPConfig = HSPConfig()) -> torch.Tensor:
    """HSP: coarse-to-fine search of the res^3 lattice. (B, V, H, W) -> (B, 3) cube coordinates."""
    b = heat.shape[0]
    device = heat.device
    res = heat.shape[-1] if res is None else res
    stride = max(1, math.ceil(res / config.coarse_res))
    axis = torch.arange(stride // 2, res, stride, device=device)
    index = _axis_grid(axis.view(1, 1, -1).expand(b, 3, -1))
    best = index[torch.arange(b), sample_heatmaps(_block_max(heat, stride), views, lattice_to_cube(index, res)).argmax(dim=1)]
    while stride > 1:
        finer = max(1, math.ceil(stride / config.refine_factor))
        half = math.ceil(config.window * stride / finer)
        steps = torch.arange(-half, half + 1, device=device) * finer
        axes = (best[:, :, None] + steps).clamp(0, res - 1)  # (B, 3, K)
        index = _axis_grid(axes)
        scores = sample_heatmaps(_pooled(heat, finer), views, lattice_to_cube(index, res))
        best = index[torch.arange(b), scores.argmax(dim=1)]
        stride = finer
    return lattice_to_cube(best, res)


def hsp_num_points(res: int, config: HSPConfig = HSPConfig()) -> int:
    """Lattice points scored per sample by ``hierarchical_argmax`` (the dense method scores res^3)."""
    stride = max(1, math.ceil(res / config.coarse_res))
    total = len(range(stride // 2, res, stride)) ** 3
    while stride > 1:
        finer = max(1, math.ceil(stride / config.refine_factor))
        total += (2 * math.ceil(config.window * stride / finer) + 1) ** 3
        stride = finer
    return total
