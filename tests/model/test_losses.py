import math

import torch
import torch.nn.functional as F

from srvt_model.losses import (UncertaintyWeighting, focal_heatmap_loss, gripper_loss, rotation_loss,
                               softmax_heatmap_loss)


def test_focal_loss_matches_hand_computation():
    # two pixels: p = 0.5 on the positive, p = 0.75 on a negative; alpha 0.25, gamma 2
    logits = torch.tensor([0.0, math.log(3.0)]).view(1, 1, 1, 2)
    target = torch.tensor([1.0, 0.0]).view(1, 1, 1, 2)
    expected = -(0.25 * 0.5**2 * math.log(0.5) + 0.75 * 0.75**2 * math.log(0.25))
    assert math.isclose(expected, 0.6281646, rel_tol=1e-6)
    got = focal_heatmap_loss(logits, target, alpha=0.25, gamma=2.0)
    assert got.shape == (1,) and math.isclose(got.item(), expected, rel_tol=1e-5)


def test_focal_loss_without_focusing_is_weighted_bce_per_sample():
    logits = torch.randn(3, 4, 5, 5)
    target = (torch.rand(3, 4, 5, 5) > 0.9).float()
    got = focal_heatmap_loss(logits, target, alpha=0.5, gamma=0.0)
    bce = F.binary_cross_entropy_with_logits(logits, target, reduction="none").flatten(1).sum(1)
    assert torch.allclose(got, 0.5 * bce, rtol=1e-5)


def test_focal_loss_down_weights_easy_negatives():
    target = torch.zeros(1, 1, 1, 1)
    easy = focal_heatmap_loss(torch.full((1, 1, 1, 1), -4.0), target)
    hard = focal_heatmap_loss(torch.full((1, 1, 1, 1), 4.0), target)
    bce_ratio = math.log1p(math.exp(4.0)) / math.log1p(math.exp(-4.0))
    assert hard.item() / easy.item() > 100 * bce_ratio


def test_softmax_heatmap_loss_matches_hand_computation():
    logits = torch.log(torch.tensor([1.0, 2.0, 1.0, 4.0])).view(1, 1, 2, 2)  # softmax = [1, 2, 1, 4] / 8
    target = torch.tensor([0.0, 2.0, 0.0, 0.0]).view(1, 1, 2, 2)  # normalised to one-hot
    got = softmax_heatmap_loss(torch.cat([logits, logits], 1), torch.cat([target, target], 1))
    assert math.isclose(got.item(), 2 * -math.log(2 / 8), rel_tol=1e-6)


def test_rotation_and_gripper_cross_entropy():
    assert math.isclose(rotation_loss(torch.zeros(2, 3, 72), torch.zeros(2, 3, dtype=torch.long))[0].item(),
                        3 * math.log(72), rel_tol=1e-6)
    logits = torch.tensor([[math.log(1.0), math.log(3.0)]])
    assert math.isclose(gripper_loss(logits, torch.tensor([1])).item(), -math.log(0.75), rel_tol=1e-6)


def test_uncertainty_weighting_matches_eq3():
    w = UncertaintyWeighting()
    with torch.no_grad():
        w.log_sigma.copy_(torch.log(torch.tensor([2.0, 1.0, 0.5])))
    terms = {"trans": torch.tensor(1.0), "rot": torch.tensor(2.0), "grip": torch.tensor(3.0)}
    expected = 1 / (2 * 4) * 1 + 1 / 2 * 2 + 1 / (2 * 0.25) * 3 + math.log(2) + 0 + math.log(0.5)
    assert math.isclose(w(terms).item(), expected, rel_tol=1e-6)
    assert math.isclose(w.sigmas()["sigma_trans"].item(), 2.0, rel_tol=1e-6)
    off = UncertaintyWeighting(enabled=False)
    assert off.log_sigma is None and off(terms).item() == 6.0 and off.sigmas() == {}


def test_learned_sigma_converges_to_sqrt_of_loss():
    # d/ds [0.5 exp(-2 s) l + s] = 0  <=>  sigma^2 = l
    w = UncertaintyWeighting()
    terms = {"trans": torch.tensor(4.0), "rot": torch.tensor(0.25), "grip": torch.tensor(1.0)}
    opt = torch.optim.Adam(w.parameters(), lr=0.05)
    for _ in range(400):
        opt.zero_grad()
        w(terms).backward()
        opt.step()
    sig = w.sigmas()
    assert abs(sig["sigma_trans"].item() - 2.0) < 0.02 and abs(sig["sigma_rot"].item() - 0.5) < 0.02
    assert abs(sig["sigma_grip"].item() - 1.0) < 0.02
