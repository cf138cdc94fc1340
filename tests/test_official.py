"""Our models against the authors' code, and loading their checkpoints.

The equivalence tests need checkouts of the official repositories (nothing of them is
vendored): set HARNESS_OFFICIAL_3PNET, HARNESS_OFFICIAL_WAFFLEIRON and
HARNESS_OFFICIAL_WAFFLEANDRANGE; each test skips without its variable.
"""

import os

import pytest
import torch

from harness.batch import collate
from harness.data import semantickitti
from harness.errors import HarnessError
from harness.method import get_method, resolve_config
from harness.preprocess import preprocess
from harness.splits import load_split
from methods.official import (
    REPOSITORIES,
    build_official_model,
    checkout_for,
    load_official_checkpoint,
)

SMALL = ["model.depth=7", "model.channels=16"]


def _batch(method, split, config, toy_root):
    pp = method.preprocess_config(config, split)
    return collate([preprocess(semantickitti.read_scan(toy_root, "00", f), pp) for f in (0, 1)])


@pytest.mark.parametrize("kind", ["3pnet", "waffleiron", "waffleandrange"])
def test_same_weights_same_logits_as_the_official_model(kind, toy_root, tmp_path):
    env = REPOSITORIES[kind].env
    if not os.environ.get(env):
        pytest.skip(f"{env} is not set")
    split = load_split("toy")
    ours_method = get_method(kind)
    config = resolve_config(ours_method, split, SMALL)
    torch.manual_seed(0)
    official = build_official_model(kind, checkout_for(kind), config, split)
    inner = getattr(official, "model", official)
    # Give BatchNorm non-trivial running statistics, then compare in eval mode.
    batch = _batch(ours_method, split, config, toy_root)
    inner.train()
    with torch.no_grad():
        official(batch.features, batch.cells, batch.occupied, batch.neighbors)
    path = tmp_path / "ckpt.pth"
    torch.save({"net": {"module." + k: v for k, v in inner.state_dict().items()}}, path)
    ours = ours_method.build_model(config, split)
    load_official_checkpoint(ours, path)
    official.eval()
    ours.eval()
    with torch.no_grad():
        theirs = official(batch.features, batch.cells, batch.occupied, batch.neighbors)
        mine = ours(batch.features, batch.cells, batch.occupied, batch.neighbors)
    n0, n1 = batch.sizes
    difference = max(
        (theirs[0, :, :n0] - mine[0, :, :n0]).abs().max(),
        (theirs[1, :, :n1] - mine[1, :, :n1]).abs().max(),
    )
    print(f"{kind}: largest logit difference {float(difference):.3g}")
    assert float(difference) < 1e-4


@pytest.mark.parametrize("kind", ["3pnet", "waffleiron", "waffleandrange"])
def test_same_weights_same_training_step_as_the_official_model(kind, toy_root):
    """Training mode (batch statistics, DropPath off): the same logits, the same gradient
    of every parameter and the same BatchNorm running estimates after one step. The
    official projections run in float32 whatever the input, so the comparison is in
    float32, as relative distances of whole tensors (rounding differs point by point).
    Some gradients are ill-conditioned: the gate's depthwise weight feeds a BatchNorm that
    almost cancels it (the official float32 gradient is 2.6 % from a float64 evaluation,
    ours 0.004 %), and the first BatchNorm's bias has a zero gradient up to rounding; so
    gradients get 5 % plus an absolute floor, far below what a wrong formula gives."""
    env = REPOSITORIES[kind].env
    if not os.environ.get(env):
        pytest.skip(f"{env} is not set")
    split = load_split("toy")
    ours_method = get_method(kind)
    config = resolve_config(ours_method, split, SMALL + ["model.drop_path=0.0"])
    torch.manual_seed(0)
    official = build_official_model(kind, checkout_for(kind), config, split)
    inner = getattr(official, "model", official)
    ours = ours_method.build_model(config, split)
    ours.load_state_dict(inner.state_dict())
    batch = _batch(ours_method, split, config, toy_root)
    n0, n1 = batch.sizes
    weights = torch.randn(2, len(split.classes), batch.features.shape[2])
    weights[1, :, n1:] = 0  # padding logits are never scored
    results = []
    for model in (official, ours):
        model.train()
        logits = model(batch.features, batch.cells, batch.occupied, batch.neighbors)
        (logits * weights).sum().backward()
        results.append(logits.detach())

    def distance(a, b, floor=1e-12):
        return float((a - b).norm() / b.norm().clamp(min=floor))

    assert distance(results[1][0, :, :n0], results[0][0, :, :n0]) < 1e-5
    assert distance(results[1][1, :, :n1], results[0][1, :, :n1]) < 1e-5
    theirs = dict(inner.named_parameters())
    for name, parameter in ours.named_parameters():
        assert distance(parameter.grad, theirs[name].grad, floor=1.0) < 5e-2, name
    theirs = inner.state_dict()
    for name, buffer in ours.state_dict().items():
        assert distance(buffer.double(), theirs[name].double(), floor=1e-3) < 1e-5, name


def test_checkpoint_with_wrong_keys_is_named(tmp_path):
    split = load_split("toy")
    method = get_method("waffleiron")
    model = method.build_model(resolve_config(method, split, SMALL), split)
    state = model.state_dict()
    state["extra.weight"] = state.pop("classif.weight")
    torch.save({"net": state}, tmp_path / "bad.pth")
    with pytest.raises(
        HarnessError,
        match=r"bad\.pth: does not fit the model: missing classif\.weight; unexpected extra\.weight",
    ):
        load_official_checkpoint(model, tmp_path / "bad.pth")
    torch.save({"weights": {}}, tmp_path / "none.pth")
    with pytest.raises(HarnessError, match="no weights under 'net'"):
        load_official_checkpoint(model, tmp_path / "none.pth")


def test_missing_or_wrong_checkout(tmp_path, monkeypatch):
    monkeypatch.delenv("HARNESS_OFFICIAL_3PNET", raising=False)
    with pytest.raises(HarnessError, match="set HARNESS_OFFICIAL_3PNET"):
        checkout_for("3pnet")
    (tmp_path / "waffleiron").mkdir()
    (tmp_path / "waffleiron" / "segmenter.py").write_text("class Segmenter: pass\n")
    with pytest.raises(HarnessError, match="no network/backbone.py"):
        checkout_for("3pnet", tmp_path)
    with pytest.raises(HarnessError, match="is not the one of WaffleAndRange"):
        checkout_for("waffleandrange", tmp_path)
    assert checkout_for("waffleiron", tmp_path) == tmp_path


@pytest.mark.parametrize("kind", ["3pnet", "waffleiron", "waffleandrange"])
def test_official_adapter_trains_through_the_harness(kind, toy_root, tmp_path):
    env = REPOSITORIES[kind].env
    if not os.environ.get(env):
        pytest.skip(f"{env} is not set")
    from harness.runner import RunRequest, run_repeats

    request = RunRequest(f"{kind}-official", "toy", toy_root, tmp_path, overrides=["model.depth=2", "model.channels=8", "train.epochs=1"],
                         progress=False, cache_dir=tmp_path / "c")  # fmt: skip
    [outcome] = run_repeats(request)
    record = outcome.record
    assert record["method"] == f"{kind}-official"
    assert record["method_provenance"]["official_checkout"] == os.environ[env]
    assert sum(map(sum, record["confusion"])) > 0
