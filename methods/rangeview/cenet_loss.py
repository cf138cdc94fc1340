"""CENet's training loss (Cheng et al. 2022, Sec. 3.3) on range-image pixels.

Each head (the main one and the auxiliary ones) is scored with class-weighted
cross-entropy + lovasz_weight x Lovász-softmax + the boundary loss of Bokhovkin et al.
(2019); the auxiliary heads' terms are scaled by aux_weight. The class weights are
1 / (frequency + epsilon) (RangeNet++'s). Targets are output channels: with an
`unlabeled` channel (the authors' 20 outputs on SemanticKITTI) the harness's class c is
channel c + 1 and pixels without a label are channel 0, whose weight is 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from harness.data.labels import IGNORE
from harness.train.losses import lovasz_softmax

PROBABILITY_FLOOR = 1e-8  # log(p) of a probability below it is log(floor)
BOUNDARY_EPS = 1e-7


@dataclass(frozen=True)
class LossWeights:
    class_weights: torch.Tensor  # (channels,) per output channel
    unlabeled_channel: bool  # channel 0 holds the pixels without a label
    lovasz: float = 1.5
    aux: float = 1.0
    boundary: bool = True


def class_weights(
    frequencies: list[float], epsilon: float, unlabeled_channel: bool
) -> torch.Tensor:
    """1 / (frequency + epsilon) per class, with weight 0 for the unlabelled channel."""
    weights = 1.0 / (torch.tensor(frequencies, dtype=torch.float32) + epsilon)
    return torch.cat([torch.zeros(1), weights]) if unlabeled_channel else weights


def target_channels(labels: torch.Tensor, unlabeled_channel: bool) -> torch.Tensor:
    """Training ids (IGNORE where none) -> output channel per pixel (IGNORE stays IGNORE
    without an unlabelled channel)."""
    if not unlabeled_channel:
        return labels
    return torch.where(labels == IGNORE, 0, labels + 1)


def boundary_loss(
    probabilities: torch.Tensor, targets: torch.Tensor, kernel: int = 3
) -> torch.Tensor:
    """Mean over images and channels of 1 - the boundary F1 score.

    probabilities (B, C, H, W); targets (B, H, W) channels, IGNORE pixels on no channel.
    A pixel is on a channel's boundary where the channel's map is 1 there and 0 somewhere
    in its kernel x kernel neighbourhood (the max-pool of 1 - map, minus 1 - map)."""
    b, c = probabilities.shape[:2]
    valid = targets != IGNORE
    one_hot = F.one_hot(torch.where(valid, targets, 0), c).permute(0, 3, 1, 2)
    one_hot = (one_hot * valid[:, None]).to(probabilities.dtype)

    def boundary(maps: torch.Tensor) -> torch.Tensor:
        inverse = 1.0 - maps
        return F.max_pool2d(inverse, kernel, stride=1, padding=kernel // 2) - inverse

    predicted = boundary(probabilities).reshape(b, c, -1)
    truth = boundary(one_hot).reshape(b, c, -1)
    overlap = (predicted * truth).sum(dim=2)
    precision = overlap / (predicted.sum(dim=2) + BOUNDARY_EPS)
    recall = overlap / (truth.sum(dim=2) + BOUNDARY_EPS)
    f1 = 2 * precision * recall / (precision + recall + BOUNDARY_EPS)
    return (1.0 - f1).mean()


def head_loss(
    probabilities: torch.Tensor, targets: torch.Tensor, weights: LossWeights
) -> torch.Tensor:
    """Weighted cross-entropy + Lovász-softmax (+ boundary) of one head, (B, C, H, W)."""
    c = probabilities.shape[1]
    flat = probabilities.permute(0, 2, 3, 1).reshape(-1, c)
    flat_targets = targets.reshape(-1)
    keep = flat_targets != IGNORE
    log_p = torch.log(flat[keep].clamp(min=PROBABILITY_FLOOR))
    w = weights.class_weights.to(flat.device)
    picked = w[flat_targets[keep]]
    ce = -(picked * log_p.gather(1, flat_targets[keep, None])[:, 0]).sum() / picked.sum()
    # The unlabelled channel is never a Lovász class (the authors ignore label 0 there).
    scored = keep & (flat_targets != 0) if weights.unlabeled_channel else keep
    loss = ce + weights.lovasz * lovasz_softmax(flat[scored], flat_targets[scored])
    if weights.boundary:
        loss = loss + boundary_loss(probabilities, targets)
    return loss


def cenet_loss(
    heads: tuple[torch.Tensor, ...], targets: torch.Tensor, weights: LossWeights
) -> torch.Tensor:
    """heads: logits (B, C, H, W), the main one first; targets (B, H, W) channels."""
    total = torch.zeros((), device=targets.device)
    for index, logits in enumerate(heads):
        scale = 1.0 if index == 0 else weights.aux
        total = total + scale * head_loss(torch.softmax(logits.float(), dim=1), targets, weights)
    return total
