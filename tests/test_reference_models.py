"""The fast models against their reference page, in float64.

methods/waffleiron/reference.py is the WaffleIron family's backbone written plainly
(nn.BatchNorm, convolutions, scatter/gather planes, autograd's own gradients). The fast
model (folded BatchNorm, hand-written gradients, compiled CPU loops, or with
HARNESS_GENERIC_KERNELS=1 the path a GPU takes) must load the same state dict and give
the same logits, the same gradient of every parameter and the same running estimates,
in training mode (batch statistics, DropPath) and in eval mode (running estimates), on
the toy split and on a real PandaSet frame.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from harness.compiled import GENERIC_KERNELS
from harness.data import pandaset, semantickitti
from harness.data.batch import collate
from harness.data.preprocess import preprocess
from harness.data.splits import load_split
from harness.train.method import get_method, resolve_config
from methods.waffleiron.reference import ReferenceSegmenter
from methods.waffleiron.segmenter import Segmenter

METHODS = ["3pnet", "waffleiron", "waffleandrange"]
# The two sum in float64 in other orders (the fast model's BatchNorm statistics in closed
# form; both keep the authors' float32 cell weights): 1e-9 of the largest value is far below any
# difference of computation (a dropped term, a wrong statistic: 1e-3 and more).
FLOAT64_RELATIVE = 1e-9
SMALL_GRIDS = "model.grids={polar: [32, 256], xy: [100, 100], xz: [100, 8], yz: [100, 8], range: [32, 512]}"  # fmt: skip


def _pair(method, config, split):
    """The fast model with its parameters and running estimates moved off their initial
    values (BatchNorm scales 1, biases 0, mean 0, variance 1), and the reference page
    loaded from its state dict."""
    torch.manual_seed(0)
    fast = method.build_model(config, split).double()
    with torch.no_grad():
        for p in fast.parameters():
            p.add_(torch.randn_like(p) * 0.1)
        for name, b in fast.named_buffers():
            if name.endswith("running_mean"):
                b.copy_(torch.randn_like(b) * 0.1)
            elif name.endswith("running_var"):
                b.copy_(torch.rand_like(b) + 0.5)
    m = config.model
    reference = ReferenceSegmenter(
        fast.embed.norm.num_features, m.channels, len(split.classes), m.depth,
        [tuple(m.grids[p]) for p in m.planes], m.drop_path, m.gate, m.layer_skip, m.head_skip,
    ).double()  # fmt: skip
    reference.load_state_dict(fast.state_dict())  # strict: the same names and shapes
    return fast, reference


def _step(model, batch, train: bool, grad: bool):
    """One forward (and backward of a fixed random weighting of the logits, which reaches
    every parameter) -> logits, gradients by name, floating buffers by name."""
    model.train(train)
    for p in model.parameters():
        p.grad = None
    torch.manual_seed(1)  # the DropPath masks: drawn in the same order by both models
    args = (batch.features.double(), batch.cells, batch.occupied.double(), batch.neighbors)
    with torch.set_grad_enabled(grad):
        logits = model(*args)
        if grad:
            weights = torch.randn(logits.shape, generator=torch.Generator().manual_seed(2),
                                  dtype=logits.dtype)  # fmt: skip
            (logits * weights).sum().backward()
    grads = {n: p.grad for n, p in model.named_parameters()} if grad else {}
    buffers = {n: b.clone() for n, b in model.named_buffers() if b.is_floating_point()}
    return logits.detach(), grads, buffers


def relative_error(a: torch.Tensor, b: torch.Tensor, floor: float = 0.0) -> float:
    """max |a - b| / max(max |b|, floor) (0 for two zero tensors)."""
    scale = max(float(b.abs().max()), floor)
    diff = float((a - b).abs().max())
    return diff / scale if scale else diff


def _errors(fast, reference, batch, train, grad) -> dict:
    got, want = _step(fast, batch, train, grad), _step(reference, batch, train, grad)
    errors = {"logits": relative_error(got[0], want[0])}
    assert got[1].keys() == want[1].keys()
    # A gradient that is 0 in exact arithmetic (the bias of a BatchNorm whose shift the next
    # BatchNorm removes) is rounding noise in both: measured against 1e-3 of the largest.
    floor = 1e-3 * max((float(g.abs().max()) for g in want[1].values()), default=0.0)
    for name, g in want[1].items():
        assert g is not None and got[1][name] is not None, name
        errors[name] = relative_error(got[1][name], g, floor)
    for name, b in want[2].items():  # running estimates: updated in training, kept in eval
        errors[name] = relative_error(got[2][name], b)
    return errors


def _check(method_name, split_name, batch_of, overrides, generic, monkeypatch):
    monkeypatch.setenv(GENERIC_KERNELS, generic)
    split, method = load_split(split_name), get_method(method_name)
    config = resolve_config(method, split, overrides)
    batch = collate(batch_of(method.preprocess_config(config, split)))
    fast, reference = _pair(method, config, split)
    for train, grad in ((True, True), (False, True), (False, False)):
        errors = _errors(fast, reference, batch, train, grad)
        worst = sorted(errors.items(), key=lambda item: -item[1])[:3]
        print(f"{method_name} {split_name} train={train} grad={grad} "
              f"N={batch.features.shape[2]}: worst {worst}")  # fmt: skip
        assert max(errors.values()) <= FLOAT64_RELATIVE, (train, grad, worst)
    assert config.model.drop_path > 0  # the training step drew DropPath masks


@pytest.mark.parametrize("generic", ["0", "1"])
@pytest.mark.parametrize("name", METHODS)
def test_the_fast_model_equals_the_reference_page_on_the_toy(name, generic, toy_root, monkeypatch):
    def samples(pp):
        return [preprocess(semantickitti.read_scan(toy_root, "00", f), pp,
                           np.random.default_rng(f)) for f in (0, 1)]  # fmt: skip

    _check(name, "toy", samples, ["model.depth=4", "model.channels=8"], generic, monkeypatch)


@pytest.fixture(scope="module")
def pandaset_root(shared_data):
    folder = shared_data / "pandaset-002"
    if not folder.is_dir():
        pytest.skip("../shared/data/pandaset-002 is not present")
    return folder


@pytest.mark.parametrize("name", METHODS)
def test_the_fast_model_equals_the_reference_page_on_a_real_frame(name, pandaset_root, monkeypatch):
    """Two training crops of 4,000 points of PandaSet frame 40 (the toy's batch holds
    the padding), on the compiled CPU path."""
    scan = pandaset.read_scan(pandaset_root, "002", "40")

    def samples(pp):
        return [preprocess(scan, pp, np.random.default_rng(seed)) for seed in (0, 1)]

    overrides = ["model.depth=3", "model.channels=16", SMALL_GRIDS, "data.max_points=4000"]
    _check(name, "pandaset_002", samples, overrides, "0", monkeypatch)


@pytest.mark.parametrize("setting, built", [("reference", ReferenceSegmenter), ("1", Segmenter),
                                            ("0", Segmenter)])  # fmt: skip
def test_the_switch_builds_the_reference_page_only_when_asked(setting, built, monkeypatch):
    monkeypatch.setenv(GENERIC_KERNELS, setting)
    split = load_split("toy")
    for name in METHODS:
        method = get_method(name)
        config = resolve_config(method, split, ["model.depth=2", "model.channels=8"])
        assert type(method.build_model(config, split)) is built, name
