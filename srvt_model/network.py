"""SRVTNetwork: S-PR rendering + S-MVT + HSP composed, with its loss and its prediction.

Coordinates: inputs and outputs are world metres; internally everything lives in the [-1, 1]
cube of ``SceneBounds`` (see pointcloud.py). With ``two_stage`` (S-RVT2) a second S-MVT sees the
points re-rendered around the first stage's point, zoomed ``zoom`` times (training: around the
ground truth plus U(+-zoom_noise) cube units, as RVT-2), and gives the final translation,
rotation and gripper.

Typical use (a policy wrapper does exactly this)::

    net = SRVTNetwork(SRVTModelConfig())
    text, text_valid = net.encode_instructions(["lift the red cube"] * B)
    points, pos, quat = augment_scene(points, pos, quat, net.bounds)          # training only
    out = net(points, colors, mask, text, text_valid, target_pos=pos)         # training
    total, terms = net.loss(out, pos, quat, gripper)
    pos, quat, gripper = net.predict(points, colors, mask, text, text_valid)  # inference
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from srvt_model.hsp import HSPConfig, dense_argmax, hierarchical_argmax
from srvt_model.losses import (UncertaintyWeighting, focal_heatmap_loss, gripper_loss, rotation_loss,
                               softmax_heatmap_loss)
from srvt_model.mvt import MultiViewTransformer
from srvt_model.occlusion import OcclusionConfig, occluder_mask
from srvt_model.pointcloud import DEFAULT_BOUNDS, SceneBounds
from srvt_model.renderer import VIEW_SETS, PointRenderer, RendererConfig
from srvt_model.rotation import logits_to_quat, quat_to_bins
from srvt_model.text import InstructionEncoder, TextConfig

OCCLUDED_VIEWS = ("right", "down")  # views rendered without the table-like occluders (S-PR)


@dataclass(frozen=True)
class SRVTModelConfig:
    """Architecture and ablation switches; defaults are the paper's best row (Table 2, row 11)."""

    # ablation switches (paper Table 2)
    spr: bool = True  # occlusion filter for the right and down views
    hsp: bool = True  # hierarchical sampling; False = dense argmax on a dense_res^3 lattice
    focal: bool = True  # focal heatmap loss; False = RVT's per-view softmax cross-entropy
    uncertainty: bool = True  # Kendall weighting; False = plain sum
    num_views: int = 4  # 3 (top, front, right), 4 (+down), 5 (+left)
    sr: int = 4  # heatmap super-resolution factor: 1, 2 or 4
    two_stage: bool = False  # S-RVT2 zoom stage
    # geometry and rendering
    bounds: tuple[float, float, float, float, float, float] = DEFAULT_BOUNDS
    image_size: int = 224
    splat_radius_px: float = 1.34
    # transformer
    patch_size: int = 14
    dim: int = 512
    depth: int = 8
    heads: int = 8
    prep_channels: int = 64
    decoder_channels: int = 64
    # losses and training-time augmentation
    focal_alpha: float = 0.25
    focal_gamma: float = 2.0
    heatmap_sigma_px: float = 0.0  # GT heatmap: 0 = one-hot pixel, else peak-1 Gaussian (fine px)
    rgb_noise: float = 0.05  # U(-a, a) on rendered colour in [0, 1] units, training only
    # decoding
    hsp_coarse_res: int = 32
    hsp_refine_factor: int = 4
    hsp_window: int = 2
    dense_res: int | None = None  # lattice of the HSP-off ablation (default: image_size)
    # S-RVT2
    zoom: float = 4.0
    zoom_noise: float = 0.1
    text: TextConfig = field(default_factory=TextConfig)
    occlusion: OcclusionConfig = field(default_factory=OcclusionConfig)

    def __post_init__(self) -> None:
        if self.num_views not in VIEW_SETS:
            raise ValueError(f"num_views must be one of {sorted(VIEW_SETS)}, got {self.num_views}")
        if self.sr not in (1, 2, 4, 8):
            raise ValueError(f"sr must be 1, 2, 4 or 8, got {self.sr}")

    @property
    def views(self) -> tuple[str, ...]:
        return VIEW_SETS[self.num_views]

    @property
    def heatmap_size(self) -> int:
        return self.image_size * self.sr

    @classmethod
    def paper(cls, **overrides) -> "SRVTModelConfig":
        """The paper's S-RVT: 224 px, patch 14, dim 512, 8 layers, sr 4, 4 views."""
        return cls(**overrides)

    @classmethod
    def cpu_small(cls, **overrides) -> "SRVTModelConfig":
        """A config that trains on a CPU in minutes: 32 px views, patch 4, dim 64, 2 layers, sr 2."""
        base = dict(image_size=32, patch_size=4, dim=64, depth=2, heads=4, prep_channels=32, decoder_channels=32,
                    sr=2, hsp_coarse_res=8, text=TextConfig(encoder="small", width=64, layers=1, heads=4, context_length=32))
        base.update(overrides)
        return cls(**base)


@dataclass
class SRVTOutputs:
    """Per stage s: heat_logits[s] (B, V, sr S, sr S) and centres[s] (B, 3) cube point the stage is
    zoomed on (zeros for stage 1, scale 1). rot_logits (B, 3, 72), grip_logits (B, 2) from the
    last stage; point_cube (B, 3) the cube point the heads were conditioned on."""

    heat_logits: list[torch.Tensor]
    centres: list[torch.Tensor]
    scales: list[float]
    rot_logits: torch.Tensor
    grip_logits: torch.Tensor
    point_cube: torch.Tensor


class SRVTNetwork(nn.Module):
    def __init__(self, config: SRVTModelConfig = SRVTModelConfig()) -> None:
        super().__init__()
        self.config = config
        self.bounds = SceneBounds(config.bounds)
        self.renderer = PointRenderer(RendererConfig(config.views, config.image_size, config.splat_radius_px))
        self.views = self.renderer.views
        self.heatmap_views = self.views  # same cameras; heatmaps use image_size = sr x S
        self.text_encoder = InstructionEncoder(config.text)
        n_stages = 2 if config.two_stage else 1
        self.stages = nn.ModuleList([
            MultiViewTransformer(len(config.views), config.image_size, self.text_encoder.out_dim,
                                 patch_size=config.patch_size, dim=config.dim, depth=config.depth, heads=config.heads,
                                 prep_channels=config.prep_channels, decoder_channels=config.decoder_channels,
                                 sr=config.sr)
            for _ in range(n_stages)])
        self.weighting = UncertaintyWeighting(enabled=config.uncertainty)
        self.hsp_config = HSPConfig(config.hsp_coarse_res, config.hsp_refine_factor, config.hsp_window)
        view_mask = torch.tensor([name in OCCLUDED_VIEWS for name in config.views])
        self.register_buffer("occluded_views", view_mask, persistent=False)

    # ---- inputs -------------------------------------------------------------------------------
    def encode_instructions(self, texts: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """B instructions -> token ids (B, L) for the trainable encoder (features are computed in
        forward so they get gradients), or cached frozen features (B, L, D); and (B, L) validity."""
        device = next(self.parameters()).device
        if self.text_encoder.encoder.trainable:
            ids = self.text_encoder.token_ids(texts).to(device)
            return ids, ids != 0
        return self.text_encoder.encode(texts, device)

    def occluders(self, points: torch.Tensor, colors: torch.Tensor, point_mask: torch.Tensor) -> torch.Tensor:
        """(B, N) bool occluder mask (table-like clusters) computed per sample with open3d on the CPU."""
        out = torch.zeros(point_mask.shape, dtype=torch.bool)
        pts, cols, msk = points.detach().cpu().numpy(), colors.detach().cpu().numpy(), point_mask.cpu().numpy()
        for i in range(points.shape[0]):
            keep = np.flatnonzero(msk[i])
            out[i, keep] = torch.from_numpy(occluder_mask(pts[i, keep], cols[i, keep], self.config.occlusion))
        return out.to(point_mask.device)

    def _view_masks(self, point_mask: torch.Tensor, occluder: torch.Tensor | None) -> torch.Tensor:
        """(B, N) -> (B, V, N): occluders removed from the right and down views when S-PR is on."""
        masks = point_mask[:, None].expand(-1, len(self.config.views), -1)
        if not self.config.spr or occluder is None or not bool(self.occluded_views.any()):
            return masks
        return masks & ~(occluder[:, None] & self.occluded_views[None, :, None])

    def _render(self, cube: torch.Tensor, colors: torch.Tensor, masks: torch.Tensor) -> torch.Tensor:
        images = self.renderer.render(cube, colors, masks)
        if self.training and self.config.rgb_noise > 0:
            noise = (torch.rand_like(images[:, :, 3:6]) * 2 - 1) * (2 * self.config.rgb_noise)  # [-1,1] colour scale
            images = torch.cat([images[:, :, :3], (images[:, :, 3:6] + noise).clamp(-1, 1), images[:, :, 6:]], dim=2)
        return images

    def _text_features(self, text: torch.Tensor, text_valid: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        if text.dtype in (torch.int32, torch.int64):
            feats, valid = self.text_encoder(text)
            return feats, valid if text_valid is None else text_valid
        if text_valid is None:
            text_valid = torch.ones(text.shape[:2], dtype=torch.bool, device=text.device)
        return text, text_valid

    # ---- forward ------------------------------------------------------------------------------
    def decode_translation(self, heat_logits: torch.Tensor) -> torch.Tensor:
        """(B, V, H, W) heatmap logits -> (B, 3) point in the stage's cube (HSP or dense argmax)."""
        if self.config.focal:
            prob = torch.sigmoid(heat_logits)
        else:
            prob = torch.softmax(heat_logits.flatten(2), dim=-1).view_as(heat_logits)
        if self.config.hsp:
            return hierarchical_argmax(prob, self.views, config=self.hsp_config)
        return dense_argmax(prob, self.views, self.config.dense_res or self.config.image_size)

    def forward(self, points: torch.Tensor, colors: torch.Tensor, point_mask: torch.Tensor, text: torch.Tensor,
                text_valid: torch.Tensor | None = None, target_pos: torch.Tensor | None = None,
                occluder: torch.Tensor | None = None) -> SRVTOutputs:
        """points (B, N, 3) world m, colors (B, N, 3) in [0, 1], point_mask (B, N) bool,
        text (B, L) token ids or (B, L, D) features, text_valid (B, L) bool,
        target_pos (B, 3) world m (training: heads conditioned on it; None: on the decoded point),
        occluder (B, N) bool (precomputed S-PR occluders; computed here when None and spr is on)."""
        if points.dim() != 3 or points.shape[-1] != 3 or colors.shape != points.shape or point_mask.shape != points.shape[:2]:
            raise ValueError(f"expected points/colors (B, N, 3) and point_mask (B, N), got {tuple(points.shape)}, "
                             f"{tuple(colors.shape)}, {tuple(point_mask.shape)}")
        if self.config.spr and occluder is None and bool(self.occluded_views.any()):
            occluder = self.occluders(points, colors, point_mask)
        masks = self._view_masks(point_mask.bool(), occluder)
        text_feats, text_valid = self._text_features(text, text_valid)
        cube = self.bounds.to_cube(points)
        target_cube = None if target_pos is None else self.bounds.to_cube(self.bounds.clamp(target_pos))
        b = points.shape[0]
        centre = torch.zeros(b, 3, device=points.device)
        scale = 1.0
        heats, centres, scales = [], [], []
        for i, stage in enumerate(self.stages):
            if i > 0:  # S-RVT2 zoom around the previous point
                if target_cube is not None:
                    centre = target_cube + (torch.rand_like(target_cube) * 2 - 1) * self.config.zoom_noise
                else:
                    centre = point
                centre = centre.clamp(-1, 1).detach()
                scale = self.config.zoom
            local = (cube - centre[:, None]) * scale
            heat, feats = stage(self._render(local, colors, masks), text_feats, text_valid)
            heats.append(heat)
            centres.append(centre)
            scales.append(scale)
            if target_cube is None:
                point = centre + self.decode_translation(heat.detach()) / scale
        cond = target_cube if target_cube is not None else point
        uv, _ = self.views.project((cond - centre) * scale)
        rot, grip = self.stages[-1].action_heads(feats, uv)
        return SRVTOutputs(heats, centres, scales, rot, grip, cond)

    # ---- loss and prediction ------------------------------------------------------------------
    def loss(self, outputs: SRVTOutputs, target_pos: torch.Tensor, target_quat: torch.Tensor,
             target_gripper: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """target_pos (B, 3) world, target_quat (B, 4) xyzw, target_gripper (B,) class (1 = open).
        Returns the total (eq. 3 or the plain sum) and the terms (trans, rot, grip, sigma_*)."""
        cfg = self.config
        target_cube = self.bounds.to_cube(self.bounds.clamp(target_pos))
        trans = 0.0
        for heat, centre, scale in zip(outputs.heat_logits, outputs.centres, outputs.scales):
            local = ((target_cube - centre) * scale).clamp(-1, 1)
            gt = self.views.heatmap_target(local, heat.shape[-1], cfg.heatmap_sigma_px)
            per = (focal_heatmap_loss(heat, gt, cfg.focal_alpha, cfg.focal_gamma) if cfg.focal
                   else softmax_heatmap_loss(heat, gt))
            trans = trans + per.mean()
        bins = quat_to_bins(target_quat).to(outputs.rot_logits.device)
        terms = {"trans": trans, "rot": rotation_loss(outputs.rot_logits, bins).mean(),
                 "grip": gripper_loss(outputs.grip_logits, target_gripper.to(outputs.grip_logits.device)).mean()}
        total = self.weighting(terms)
        report = {k: v.detach() for k, v in terms.items()}
        report.update(self.weighting.sigmas())
        return total, report

    @torch.no_grad()
    def predict(self, points: torch.Tensor, colors: torch.Tensor, point_mask: torch.Tensor, text: torch.Tensor,
                text_valid: torch.Tensor | None = None, occluder: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """-> position (B, 3) world m (clamped to the scene bounds), quaternion (B, 4) xyzw (w >= 0),
        gripper class (B,) (1 = open)."""
        out = self.forward(points, colors, point_mask, text, text_valid, target_pos=None, occluder=occluder)
        pos = self.bounds.clamp(self.bounds.from_cube(out.point_cube))
        return pos, logits_to_quat(out.rot_logits).to(pos), out.grip_logits.argmax(dim=-1)
