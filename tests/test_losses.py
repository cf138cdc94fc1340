import itertools

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from harness.train.losses import lovasz_softmax, segmentation_loss


def _jaccard_loss_of_set(mispredicted: set[int], foreground: np.ndarray) -> float:
    """Δ_J(M) = |M| / |y ∪ M| for the set M of mispredicted points."""
    if not mispredicted:
        return 0.0
    union = set(np.where(foreground)[0]) | mispredicted
    return len(mispredicted) / len(union)


def _lovasz_by_choquet_integral(errors: np.ndarray, foreground: np.ndarray) -> float:
    """The Lovász extension as ∫_0^1 Δ({j: m_j >= t}) dt, integrated exactly over the level sets."""
    levels = np.unique(np.concatenate([[0.0], errors]))
    total = 0.0
    for lo, hi in itertools.pairwise(levels):
        members = set(np.where(errors >= hi)[0])
        total += (hi - lo) * _jaccard_loss_of_set(members, foreground)
    return total


def test_lovasz_matches_brute_force_on_tiny_inputs():
    rng = np.random.default_rng(0)
    for _ in range(20):
        n, c = rng.integers(2, 7), rng.integers(2, 4)
        probs = torch.softmax(torch.tensor(rng.normal(size=(n, c))), dim=1)
        labels = torch.tensor(rng.integers(0, c, n))
        expected = []
        for k in np.unique(labels.numpy()):
            fg = labels.numpy() == k
            errors = np.abs(fg.astype(float) - probs[:, k].numpy())
            expected.append(_lovasz_by_choquet_integral(errors, fg))
        assert lovasz_softmax(probs, labels).item() == pytest.approx(np.mean(expected), abs=1e-9)


def test_lovasz_is_zero_for_perfect_predictions():
    labels = torch.tensor([0, 1, 2, 1])
    assert lovasz_softmax(F.one_hot(labels, 3).double(), labels).item() == 0.0


def test_segmentation_loss_ignores_unlabelled_points():
    torch.manual_seed(0)
    logits = torch.randn(1, 4, 6)
    labels = torch.tensor([[0, 1, -1, 2, -1, 3]])
    keep = labels[0] != -1
    flat = logits[0].T[keep]
    ce = F.cross_entropy(flat, labels[0][keep])
    lov = lovasz_softmax(torch.softmax(flat, 1), labels[0][keep])
    assert segmentation_loss(logits, labels).item() == pytest.approx((ce + lov).item(), rel=1e-6)
    assert segmentation_loss(logits, labels, lovasz_weight=0).item() == pytest.approx(
        ce.item(), rel=1e-6
    )
    assert segmentation_loss(logits, torch.full((1, 6), -1)).item() == 0.0
