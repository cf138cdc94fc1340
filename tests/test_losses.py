import itertools
import warnings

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


# Two labelled points, classes 0 and 1 present, class 2 absent; probabilities chosen by hand.
TINY_PROBS = [[0.7, 0.2, 0.1], [0.3, 0.6, 0.1]]
TINY_LABELS = [0, 1]


def _tiny_lovasz() -> float:
    """The Lovász-softmax of TINY_PROBS by hand.

    Class 0: fg = (1, 0), errors |1 - 0.7| = 0.3, |0 - 0.3| = 0.3; sorted (a tie, either
    order gives the same sum): first point 0 (fg): Δ = 1/1 -> 1, then point 1: Δ = 2/2 = 1
    -> step 0; loss 0.3 * 1 + 0.3 * 0 = 0.3. Or point 1 first: Δ = 1/2, then 2/2: 0.3 * 0.5 +
    0.3 * 0.5 = 0.3.
    Class 1: fg = (0, 1), errors 0.2, 0.4; sorted point 1 (fg, 0.4): Δ = 1, then point 0:
    Δ = 2/2 = 1, step 0; loss 0.4.
    Class 2 is absent from the labels: not averaged. Mean (0.3 + 0.4) / 2 = 0.35."""
    return 0.35


def test_lovasz_of_a_tiny_example_by_hand():
    probs = torch.tensor(TINY_PROBS, dtype=torch.float64)
    assert lovasz_softmax(probs, torch.tensor(TINY_LABELS)).item() == pytest.approx(_tiny_lovasz())


def test_lovasz_orders_errors_decreasingly():
    # One class, fg = (1, 0), errors 0.1 (fg) and 0.6 (background). Decreasing order:
    # background first, Δ = 1/2, then the foreground, Δ = 2/2: 0.6 * 0.5 + 0.1 * 0.5 = 0.35.
    # (Increasing order would give 0.1 * 1 + 0.6 * 0 = 0.1.)
    probs = torch.tensor([[0.9, 0.1], [0.6, 0.4]], dtype=torch.float64)
    assert lovasz_softmax(probs, torch.tensor([0, 1])).item() == pytest.approx(
        (0.6 * 0.5 + 0.1 * 0.5 + 0.6 * 1.0) / 2
    )  # class 1: fg (0, 1), errors 0.1 and 0.6 (fg first): 0.6 * 1 + 0.1 * 0


def test_lovasz_of_no_points_is_zero():
    assert lovasz_softmax(torch.zeros(0, 3), torch.zeros(0, dtype=torch.long)).item() == 0.0


def test_segmentation_loss_is_cross_entropy_plus_weighted_lovasz_by_hand():
    # logits = log(probabilities): the softmax gives TINY_PROBS back. Two batches, the
    # labelled points spread over them and three ignored points with other logits.
    probs = torch.tensor(TINY_PROBS, dtype=torch.float64)
    logits = torch.zeros(2, 3, 3, dtype=torch.float64)
    logits[0, :, 1] = probs[0].log()
    logits[1, :, 2] = probs[1].log()
    logits[0, :, 0] = torch.tensor([5.0, -1.0, 2.0])
    labels = torch.tensor([[-1, 0, -1], [-1, -1, 1]])
    ce = -(np.log(0.7) + np.log(0.6)) / 2
    for weight in (1.0, 0.5, 2.0):
        loss = segmentation_loss(logits, labels, lovasz_weight=weight)
        assert loss.dtype == torch.float32  # computed in fp32 whatever the logits' dtype
        assert loss.item() == pytest.approx(ce + weight * _tiny_lovasz(), rel=1e-6)
    assert segmentation_loss(logits, labels, lovasz_weight=0).item() == pytest.approx(ce, rel=1e-6)


def test_the_lovasz_term_changes_the_gradient():
    # Dropping the Lovász term must show: the gradient of CE + Lovász differs from CE's.
    probs = torch.tensor(TINY_PROBS)
    logits = probs.log().T[None].clone().requires_grad_(True)
    labels = torch.tensor([TINY_LABELS])
    segmentation_loss(logits, labels).backward()
    with_lovasz = logits.grad.clone()
    logits.grad = None
    segmentation_loss(logits, labels, lovasz_weight=0).backward()
    # CE's gradient w.r.t. logits is (p - onehot) / P, by hand
    onehot = F.one_hot(torch.tensor(TINY_LABELS), 3).float()
    np.testing.assert_allclose(logits.grad[0].T, (probs - onehot) / 2, atol=1e-6)
    assert (with_lovasz - logits.grad).abs().max() > 1e-3


def test_lovasz_of_one_point():
    # One point of its class with probability 0.25: error 0.75, Δ of the point = 1.
    assert lovasz_softmax(torch.tensor([[0.25, 0.75]]), torch.tensor([0])).item() == 0.75
    assert lovasz_softmax(torch.tensor([[0.25]]), torch.tensor([0])).item() == 0.75


def test_segmentation_loss_warns_of_nothing():
    logits = torch.randn(2, 3, 5, generator=torch.Generator().manual_seed(1))
    labels = torch.tensor([[0, 1, 2, -1, 0], [2, 2, -1, 1, 0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # e.g. torch's implicit softmax dimension
        segmentation_loss(logits, labels)
