"""Cross-entropy plus Lovász-softmax (Berman et al., 2018), ignoring unlabelled points."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from harness.data.labels import IGNORE


def lovasz_softmax(probabilities: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Lovász extension of the Jaccard loss, averaged over the classes present in `labels`.

    probabilities: (P, C) softmax outputs of the labelled points; labels: (P,).
    """
    if probabilities.numel() == 0:
        return probabilities.sum()
    losses = []
    for c in torch.unique(labels):
        foreground = (labels == c).to(probabilities.dtype)
        errors = (foreground - probabilities[:, c]).abs()
        errors, order = torch.sort(errors, descending=True)
        losses.append(torch.dot(errors, _jaccard_steps(foreground[order])))
    return torch.stack(losses).mean()


def _jaccard_steps(sorted_foreground: torch.Tensor) -> torch.Tensor:
    """Δ_J(first i) - Δ_J(first i-1) for the points sorted by decreasing error."""
    total = sorted_foreground.sum()
    intersection = total - sorted_foreground.cumsum(0)
    union = total + (1.0 - sorted_foreground).cumsum(0)
    jaccard = 1.0 - intersection / union
    return torch.cat([jaccard[:1], jaccard[1:] - jaccard[:-1]])


def segmentation_loss(
    logits: torch.Tensor, labels: torch.Tensor, lovasz_weight: float = 1.0
) -> torch.Tensor:
    """logits (B, C, N), labels (B, N) with IGNORE -> CE + weight * Lovász-softmax, in fp32."""
    logits = logits.float()
    flat_logits = logits.transpose(1, 2).reshape(-1, logits.shape[1])
    flat_labels = labels.reshape(-1)
    keep = flat_labels != IGNORE
    if not keep.any():
        return flat_logits.sum() * 0.0
    ce = F.cross_entropy(flat_logits[keep], flat_labels[keep])
    if lovasz_weight == 0:
        return ce
    lovasz = lovasz_softmax(F.softmax(flat_logits[keep], dim=1), flat_labels[keep])
    return ce + lovasz_weight * lovasz
