"""S-MVT: the multi-view transformer with a super-resolution heatmap decoder.

images (B, V, 10, S, S) -> 1x1 conv "prep" features -> patchify (patch P, tokens S/P x S/P per
view) -> ``depth // 2`` within-view attention layers -> language tokens appended -> the remaining
layers attend across all views and words -> tokens unpatchified to S x S by a pixel shuffle, fused
with the prep features (skip) -> log2(sr) EUCB stages to sr x S -> one heatmap logit per pixel.

EUCB (Rahman et al., EMCAD), per x2 stage: nearest upsample, depthwise 3x3 conv, norm, GELU,
pointwise 1x1 conv. GroupNorm is used as the norm so small batches and eval mode behave alike.

Rotation (3 x 72 bins) and gripper (2 classes) come from MLPs on, per view, the S x S decoder
features bilinearly sampled at the projected translation concatenated with the view's max-pooled
features.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from srvt_model.rotation import NUM_BINS


def _group_norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(math.gcd(8, channels), channels)


class EUCB(nn.Module):
    """Efficient up-convolution block: x2 upsample, depthwise 3x3, norm, GELU, pointwise 1x1."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.up = nn.Upsample(scale_factor=2, mode="nearest")
        self.depthwise = nn.Conv2d(in_channels, in_channels, 3, padding=1, groups=in_channels)
        self.norm = _group_norm(in_channels)
        self.act = nn.GELU()
        self.pointwise = nn.Conv2d(in_channels, out_channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, C_in, H, W) -> (N, C_out, 2H, 2W)."""
        return self.pointwise(self.act(self.norm(self.depthwise(self.up(x)))))


def _layers(dim: int, heads: int, count: int) -> nn.TransformerEncoder | None:
    if count == 0:
        return None
    layer = nn.TransformerEncoderLayer(dim, heads, 4 * dim, dropout=0.0, activation="gelu", batch_first=True, norm_first=True)
    return nn.TransformerEncoder(layer, count, enable_nested_tensor=False)


class MultiViewTransformer(nn.Module):
    """One S-MVT stage. See the module docstring for the data flow."""

    def __init__(self, num_views: int, image_size: int, text_dim: int, in_channels: int = 10, patch_size: int = 14,
                 dim: int = 512, depth: int = 8, heads: int = 8, prep_channels: int = 64, decoder_channels: int = 64,
                 sr: int = 4, heatmap_prior: float | None = None) -> None:
        super().__init__()
        if image_size % patch_size:
            raise ValueError(f"image size {image_size} is not a multiple of the patch size {patch_size}")
        if sr < 1 or sr & (sr - 1):
            raise ValueError(f"super-resolution factor must be a power of two, got {sr}")
        self.num_views, self.image_size, self.patch_size, self.sr = num_views, image_size, patch_size, sr
        grid = image_size // patch_size
        self.grid = grid
        self.prep = nn.Sequential(nn.Conv2d(in_channels, prep_channels, 1), nn.GELU())
        self.patchify = nn.Conv2d(prep_channels, dim, patch_size, stride=patch_size)
        self.pos = nn.Parameter(torch.randn(num_views, grid * grid, dim) * 0.02)
        self.text_proj = nn.Linear(text_dim, dim)
        self.within = _layers(dim, heads, depth // 2)
        self.across = _layers(dim, heads, depth - depth // 2)
        self.norm = nn.LayerNorm(dim)
        self.unpatch = nn.Sequential(nn.Conv2d(dim, decoder_channels * patch_size**2, 1), nn.PixelShuffle(patch_size))
        self.fuse = nn.Sequential(nn.Conv2d(decoder_channels + prep_channels, decoder_channels, 3, padding=1),
                                  _group_norm(decoder_channels), nn.GELU())
        stages, ch = [], decoder_channels
        for _ in range(int(math.log2(sr))):
            stages.append(EUCB(ch, max(ch // 2, 8)))
            ch = max(ch // 2, 8)
        self.upsample = nn.Sequential(*stages)
        self.to_heat = nn.Conv2d(ch, 1, 1)
        # start from a near-uniform small probability (RetinaNet's prior) so focal loss starts sane
        prior = heatmap_prior if heatmap_prior is not None else 1.0 / (image_size * sr) ** 2
        nn.init.constant_(self.to_heat.bias, -math.log((1 - prior) / prior))
        feat = decoder_channels
        self.feature_dim = 2 * feat * num_views
        hidden = max(256, feat * num_views)
        self.rot_head = nn.Sequential(nn.Linear(self.feature_dim, hidden), nn.GELU(), nn.Linear(hidden, 3 * NUM_BINS))
        self.grip_head = nn.Sequential(nn.Linear(self.feature_dim, hidden), nn.GELU(), nn.Linear(hidden, 2))

    def forward(self, images: torch.Tensor, text: torch.Tensor, text_valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """images (B, V, C, S, S), text (B, L, D_text), text_valid (B, L) bool ->
        heatmap logits (B, V, sr S, sr S) and decoder features (B, V, F, S, S)."""
        b, v, c, s, _ = images.shape
        if v != self.num_views or s != self.image_size:
            raise ValueError(f"MVT built for {self.num_views} views of {self.image_size} px, got {v} views of {s} px")
        prep = self.prep(images.reshape(b * v, c, s, s))
        tokens = self.patchify(prep).flatten(2).transpose(1, 2)  # (B V, g^2, D)
        tokens = tokens + self.pos.repeat(b, 1, 1)
        if self.within is not None:
            tokens = self.within(tokens)
        n = tokens.shape[1]
        seq = torch.cat([tokens.reshape(b, v * n, -1), self.text_proj(text)], dim=1)
        pad = torch.cat([torch.zeros(b, v * n, dtype=torch.bool, device=seq.device), ~text_valid], dim=1)
        if self.across is not None:
            seq = self.across(seq, src_key_padding_mask=pad)
        tokens = self.norm(seq[:, : v * n]).reshape(b * v, self.grid, self.grid, -1).permute(0, 3, 1, 2)
        feats = self.fuse(torch.cat([self.unpatch(tokens), prep], dim=1))  # (B V, F, S, S)
        heat = self.to_heat(self.upsample(feats))
        hs = s * self.sr
        return heat.view(b, v, hs, hs), feats.view(b, v, -1, s, s)

    def action_heads(self, feats: torch.Tensor, uv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """feats (B, V, F, S, S), uv (B, V, 2) pixel coords in the S x S views ->
        rotation logits (B, 3, 72) and gripper logits (B, 2)."""
        b, v, f, s, _ = feats.shape
        grid = (uv / s * 2.0 - 1.0).reshape(b * v, 1, 1, 2)
        local = F.grid_sample(feats.reshape(b * v, f, s, s), grid, mode="bilinear", padding_mode="border", align_corners=False)
        pooled = feats.reshape(b * v, f, -1).amax(dim=-1)
        x = torch.cat([local.view(b * v, f), pooled], dim=-1).view(b, -1)
        return self.rot_head(x).view(b, 3, NUM_BINS), self.grip_head(x)
