"""Cross-entropy plus Lovász-softmax (Berman et al., 2018), ignoring unlabelled points."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from harness.data.labels import IGNORE


def lovasz_softmax(probabilities: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Lovász extension of the Jaccard loss, averaged over the classes present in `labels`.

    probabilities: (P, C) softmax outputs of the labelled points; labels: (P,).
    The present classes are sorted and summed as one (classes, P) tensor: one sort call
    instead of one per class.
    """
    if probabilities.numel() == 0:
        return probabilities.sum()
    present = torch.unique(labels)
    foreground = (labels[None, :] == present[:, None]).to(probabilities.dtype)
    errors = (foreground - probabilities[:, present].T).abs()
    errors, order = torch.sort(errors, dim=1, descending=True)
    steps = _jaccard_steps(torch.gather(foreground, 1, order))
    return (errors * steps).sum(dim=1).mean()


def _jaccard_steps(sorted_foreground: torch.Tensor) -> torch.Tensor:
    """Δ_J(first i) - Δ_J(first i-1) along each row, the points sorted by decreasing error."""
    total = sorted_foreground.sum(dim=1, keepdim=True)
    intersection = total - sorted_foreground.cumsum(1)
    union = total + (1.0 - sorted_foreground).cumsum(1)
    jaccard = 1.0 - intersection / union
    return torch.cat([jaccard[:, :1], jaccard[:, 1:] - jaccard[:, :-1]], dim=1)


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
