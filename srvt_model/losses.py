"""Losses of S-RVT: focal heatmap loss (eq. 1), rotation/gripper cross-entropy (eq. 2) and
Kendall et al.'s uncertainty weighting (eq. 3).

Each per-term function returns one value per sample, shape (B,); the caller averages over the
batch. Ablation switches: ``focal=False`` replaces eq. 1 by RVT's per-view softmax cross-entropy,
``uncertainty=False`` replaces eq. 3 by the plain sum of the terms.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

TASKS = ("trans", "rot", "grip")


def focal_heatmap_loss(logits: torch.Tensor, target: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0) -> torch.Tensor:
    """Eq. 1 summed over views and pixels.

    logits: (B, V, H, W) heatmap logits, h_hat = sigmoid(logits).
    target: (B, V, H, W) ground truth h in [0, 1] (one-hot, or a peak-1 Gaussian).
    Returns (B,): -sum[alpha (1-h_hat)^gamma h log h_hat + (1-alpha) h_hat^gamma (1-h) log(1-h_hat)].
    """
    if logits.shape != target.shape:
        raise ValueError(f"focal loss: logits {tuple(logits.shape)} and target {tuple(target.shape)} differ")
    p = torch.sigmoid(logits)
    log_p, log_not_p = F.logsigmoid(logits), F.logsigmoid(-logits)
    pos = alpha * (1.0 - p).pow(gamma) * target * log_p
    neg = (1.0 - alpha) * p.pow(gamma) * (1.0 - target) * log_not_p
    return -(pos + neg).flatten(1).sum(dim=1)


def softmax_heatmap_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """RVT's heatmap loss: per-view softmax over pixels, cross-entropy with the target normalised
    to a distribution, summed over views. logits, target: (B, V, H, W). Returns (B,)."""
    if logits.shape != target.shape:
        raise ValueError(f"heatmap loss: logits {tuple(logits.shape)} and target {tuple(target.shape)} differ")
    log_q = torch.log_softmax(logits.flatten(2), dim=-1)
    t = target.flatten(2)
    t = t / t.sum(dim=-1, keepdim=True).clamp_min(1e-12)
    return -(t * log_q).sum(dim=-1).sum(dim=-1)


def rotation_loss(rot_logits: torch.Tensor, rot_bins: torch.Tensor) -> torch.Tensor:
    """Cross-entropy per Euler axis, summed over the 3 axes. (B, 3, K) logits, (B, 3) bins -> (B,)."""
    b, axes, k = rot_logits.shape
    ce = F.cross_entropy(rot_logits.reshape(b * axes, k), rot_bins.reshape(-1).long(), reduction="none")
    return ce.view(b, axes).sum(dim=1)


def gripper_loss(grip_logits: torch.Tensor, grip_target: torch.Tensor) -> torch.Tensor:
    """Two-class cross-entropy (0 = closed, 1 = open). (B, 2) logits, (B,) targets -> (B,)."""
    return F.cross_entropy(grip_logits, grip_target.long(), reduction="none")


class UncertaintyWeighting(nn.Module):
    """Eq. 3: L = sum_i l_i / (2 sigma_i^2) + ln sigma_i, with s_i = ln sigma_i learned (init 0).

    With ``enabled=False`` the module holds no parameter and returns the plain sum.
    """

    def __init__(self, tasks: tuple[str, ...] = TASKS, enabled: bool = True) -> None:
        super().__init__()
        self.tasks = tasks
        self.enabled = enabled
        self.log_sigma = nn.Parameter(torch.zeros(len(tasks))) if enabled else None

    def forward(self, terms: dict[str, torch.Tensor]) -> torch.Tensor:
        """terms: task name -> scalar loss. Returns the scalar total."""
        stacked = torch.stack([terms[t] for t in self.tasks])
        if not self.enabled:
            return stacked.sum()
        s = self.log_sigma
        return (0.5 * torch.exp(-2.0 * s) * stacked + s).sum()

    def sigmas(self) -> dict[str, torch.Tensor]:
        """Current sigma_i per task (empty when disabled)."""
        if not self.enabled:
            return {}
        return {f"sigma_{t}": torch.exp(s).detach() for t, s in zip(self.tasks, self.log_sigma)}
