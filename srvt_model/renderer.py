"""S-PR: orthographic multi-view point renderer in pure torch (CPU and GPU).

Cameras look at the [-1, 1] cube from fixed directions; each view is an orthonormal frame with
OpenCV axes (x right, y down, z forward). A cube point p projects to continuous pixel coordinates
``u = (x_cam + 1) * S / 2``, ``v = (y_cam + 1) * S / 2`` and depth ``1 + z_cam`` in [0, 2] (0 at
the eye plane). One pixel convention everywhere: pixel (row i, column j) covers [j, j+1) x [i, i+1)
and its centre is (j + 0.5, i + 0.5); the same holds for heatmaps at sr x S.

Rendering: every point is a screen-space disc of ``splat_radius_px``; each pixel whose centre lies
in the disc (and always the pixel containing the point) receives a fragment; the z-buffer keeps
the nearest fragment per pixel by a scatter-min over a packed int64 key (quantised depth << 32 |
point index), so ties are broken by index, deterministically.

Channels (10): cube xyz of the visible point, RGB in [-1, 1], depth minus the mean depth of the
view's covered pixels (background -1), and 3 pixel-location channels (view index, row, column,
each in [-1, 1]). Background pixels are 0 except the depth channel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

# name -> (direction from the cube centre to the eye, image up direction), world axes
VIEW_DIRECTIONS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "top": ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0)),
    "front": ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
    "right": ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
    "down": ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0)),
    "left": ((0.0, -1.0, 0.0), (0.0, 0.0, 1.0)),
    "back": ((-1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
}
# number of views -> views (3 = RVT-2's, 4 = S-RVT's, 5 = the paper's 5-view ablation)
VIEW_SETS: dict[int, tuple[str, ...]] = {
    3: ("top", "front", "right"),
    4: ("top", "front", "right", "down"),
    5: ("top", "front", "right", "down", "left"),
    6: ("top", "front", "right", "down", "left", "back"),
}
NUM_CHANNELS = 10
BACKGROUND_DEPTH = -1.0
_KEY_DEPTH_LEVELS = 2**30  # depth in [0, 2] quantised to 31 bits, index in the low 32 bits


def view_rotation(name: str) -> torch.Tensor:
    """(3, 3) rotation whose rows are the camera x, y, z axes in cube coordinates."""
    if name not in VIEW_DIRECTIONS:
        raise ValueError(f"unknown view {name!r}; known views: {sorted(VIEW_DIRECTIONS)}")
    eye, up = (torch.tensor(v, dtype=torch.float64) for v in VIEW_DIRECTIONS[name])
    z = -eye
    y = -up
    x = torch.linalg.cross(y, z)
    return torch.stack([x, y, z]).float()


class OrthographicViews:
    """Projection between cube coordinates and the pixels of a set of orthographic views."""

    def __init__(self, views: tuple[str, ...], image_size: int) -> None:
        self.names = tuple(views)
        self.image_size = int(image_size)
        self.rotations = torch.stack([view_rotation(v) for v in self.names])  # (V, 3, 3)

    @property
    def num_views(self) -> int:
        return len(self.names)

    def project(self, cube: torch.Tensor, image_size: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(..., 3) cube points -> uv (..., V, 2) continuous pixel coords (column, row) and depth (..., V).

        ``image_size`` overrides the view size, e.g. sr x S for heatmap coordinates.
        """
        size = self.image_size if image_size is None else image_size
        cam = torch.einsum("vij,...j->...vi", self.rotations.to(cube), cube)
        uv = (cam[..., :2] + 1.0) * (size / 2.0)
        return uv, cam[..., 2] + 1.0

    def unproject(self, uv: torch.Tensor, depth: torch.Tensor, image_size: int | None = None) -> torch.Tensor:
        """Inverse of ``project``: uv (..., V, 2) and depth (..., V) -> cube points (..., V, 3)."""
        size = self.image_size if image_size is None else image_size
        cam = torch.cat([uv / (size / 2.0) - 1.0, (depth - 1.0)[..., None]], dim=-1)
        return torch.einsum("vji,...vj->...vi", self.rotations.to(uv), cam)

    def heatmap_target(self, cube_target: torch.Tensor, size: int, sigma_px: float = 0.0) -> torch.Tensor:
        """Ground-truth heatmaps (B, V, size, size) for cube targets (B, 3).

        sigma_px = 0: one-hot at the pixel containing the projection; otherwise a peak-1 Gaussian of
        the distance from each pixel centre to the projection (in heatmap pixels).
        """
        uv, _ = self.project(cube_target, size)  # (B, V, 2)
        b, v = uv.shape[:2]
        if sigma_px <= 0:
            idx = uv.floor().long().clamp(0, size - 1)
            flat = idx[..., 1] * size + idx[..., 0]
            hm = torch.zeros(b, v, size * size, device=uv.device)
            hm.scatter_(2, flat[..., None], 1.0)
            return hm.view(b, v, size, size)
        centres = torch.arange(size, device=uv.device, dtype=uv.dtype) + 0.5
        du = (centres.view(1, 1, 1, size) - uv[..., 0, None, None]) ** 2
        dv = (centres.view(1, 1, size, 1) - uv[..., 1, None, None]) ** 2
        return torch.exp(-(du + dv) / (2 * sigma_px**2))


@dataclass(frozen=True)
class RendererConfig:
    views: tuple[str, ...] = VIEW_SETS[4]
    image_size: int = 224
    splat_radius_px: float = 1.34


class PointRenderer:
    """Renders (B, N) coloured cube points into (B, V, 10, S, S) images."""

    def __init__(self, config: RendererConfig = RendererConfig()) -> None:
        self.config = config
        self.views = OrthographicViews(config.views, config.image_size)
        r = config.splat_radius_px
        k = int(math.floor(r + 0.5))  # farthest pixel offset whose centre can lie in the disc
        d = torch.arange(-k, k + 1)
        self._offsets = torch.stack(torch.meshgrid(d, d, indexing="xy"), dim=-1).reshape(-1, 2)  # (O, 2) (dx, dy)

    @torch.no_grad()
    def zbuffer(self, cube: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Nearest point per pixel.

        cube (B, N, 3), mask (B, N) or (B, V, N) bool (per-view masks, e.g. the occlusion filter).
        Returns index (B, V, S, S) int64 of the visible point (-1 = background) and depth (B, V, S, S).
        """
        b, n, _ = cube.shape
        s, nv = self.config.image_size, self.views.num_views
        if n >= 2**32:
            raise ValueError(f"renderer: at most 2**32 points per cloud, got {n}")
        if mask.dim() == 2:
            mask = mask[:, None].expand(b, nv, n)
        inside = (cube.abs() <= 1.0).all(dim=-1)[:, None] & mask  # (B, V, N)
        uv, depth = self.views.project(cube)  # (B, N, V, 2), (B, N, V)
        u, v = uv[..., 0].transpose(1, 2), uv[..., 1].transpose(1, 2)  # (B, V, N)
        depth = depth.transpose(1, 2)
        bu, bv = u.floor().long(), v.floor().long()
        dq = (depth.clamp(0, 2) * (_KEY_DEPTH_LEVELS / 2)).long()
        key = ((dq << 32) | torch.arange(n, device=cube.device)).reshape(-1)
        plane = (torch.arange(b * nv, device=cube.device) * (s * s)).view(b, nv, 1)
        empty = torch.iinfo(torch.int64).max
        dummy = b * nv * s * s  # one extra slot collects the fragments that fall outside
        best = torch.full((dummy + 1,), empty, dtype=torch.int64, device=cube.device)
        r2 = self.config.splat_radius_px**2
        for dx, dy in self._offsets.tolist():
            pu, pv = bu + dx, bv + dy
            ok = inside & (pu >= 0) & (pu < s) & (pv >= 0) & (pv < s)
            if dx or dy:  # the pixel containing the point is always covered
                ok &= (pu + 0.5 - u) ** 2 + (pv + 0.5 - v) ** 2 <= r2
            target = torch.where(ok, plane + pv * s + pu, dummy).reshape(-1)
            best.scatter_reduce_(0, target, key, reduce="amin", include_self=True)
        best = best[:dummy]
        hit = best != empty
        index = torch.where(hit, best & 0xFFFFFFFF, torch.full_like(best, -1)).view(b, nv, s, s)
        zdepth = torch.where(hit, (best >> 32).float() * (2.0 / _KEY_DEPTH_LEVELS), torch.zeros((), device=cube.device))
        return index, zdepth.view(b, nv, s, s)

    @torch.no_grad()
    def render(self, cube: torch.Tensor, colors: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """cube (B, N, 3), colours (B, N, 3) in [0, 1], mask (B, N) or (B, V, N) -> (B, V, 10, S, S)."""
        b, n, _ = cube.shape
        s, nv = self.config.image_size, self.views.num_views
        index, depth = self.zbuffer(cube, mask)
        hit = index >= 0
        feats = torch.cat([cube, colors * 2.0 - 1.0], dim=-1)  # (B, N, 6)
        flat = index.clamp_min(0).view(b, -1)
        img = torch.gather(feats, 1, flat[..., None].expand(-1, -1, 6)).view(b, nv, s, s, 6)
        img = img * hit[..., None]
        count = hit.flatten(2).sum(-1).clamp_min(1)
        mean_depth = (depth * hit).flatten(2).sum(-1) / count
        dch = torch.where(hit, depth - mean_depth[..., None, None], torch.full_like(depth, BACKGROUND_DEPTH))
        return torch.cat([img.permute(0, 1, 4, 2, 3), dch[:, :, None], self.pixel_location(b, cube.device)], dim=2)

    def pixel_location(self, batch: int, device: torch.device | str = "cpu") -> torch.Tensor:
        """(B, V, 3, S, S) channels: view index, row centre, column centre, each scaled to [-1, 1]."""
        s, nv = self.config.image_size, self.views.num_views
        view = torch.linspace(-1, 1, nv, device=device) if nv > 1 else torch.zeros(1, device=device)
        centres = (torch.arange(s, device=device) + 0.5) / s * 2 - 1
        loc = torch.stack([
            view.view(nv, 1, 1).expand(nv, s, s),
            centres.view(1, s, 1).expand(nv, s, s),
            centres.view(1, 1, s).expand(nv, s, s),
        ], dim=1)
        return loc[None].expand(batch, -1, -1, -1, -1)


def numpy_zbuffer(uv: "np.ndarray", depth: "np.ndarray", image_size: int, splat_radius_px: float) -> "np.ndarray":
    """Plain NumPy reference z-buffer for one view (benchmarks and tests).

    uv (N, 2) pixel coords, depth (N,) -> (S, S) int64 index of the nearest point per pixel
    (-1 = background), ties broken by the lower index; same splat rule as ``PointRenderer``.
    """
    import numpy as np

    k = int(math.floor(splat_radius_px + 0.5))
    d = np.arange(-k, k + 1)
    offs = np.stack(np.meshgrid(d, d, indexing="xy"), axis=-1).reshape(-1, 2)
    base = np.floor(uv).astype(np.int64)
    pix = base[:, None, :] + offs[None]
    dist2 = ((pix + 0.5 - uv[:, None, :]) ** 2).sum(-1)
    keep = (dist2 <= splat_radius_px**2) | (offs == 0).all(-1)[None]
    keep &= ((pix >= 0) & (pix < image_size)).all(-1)
    point, off = np.nonzero(keep)
    flat = pix[point, off, 1] * image_size + pix[point, off, 0]
    order = np.lexsort((point, depth[point], flat))  # by pixel, then depth, then index
    flat, point = flat[order], point[order]
    first = np.r_[True, flat[1:] != flat[:-1]]
    out = np.full(image_size * image_size, -1, dtype=np.int64)
    out[flat[first]] = point[first]
    return out.reshape(image_size, image_size)
