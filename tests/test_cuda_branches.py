"""The branches only a CUDA run takes, run on a CPU: the autocast-decorated functions under
CPU autocast with their custom backward, the engine's mixed-precision step (its GradScaler
given for the CPU), the scaler's skip of a non-finite step, and the loader a GPU run gets.
SyncBatchNorm's branch with two processes is in tests/test_sync_batchnorm.py."""

from __future__ import annotations

import sys

import numpy as np
import pytest
import torch

import methods.waffleiron.layers as layers
from harness.data import semantickitti
from harness.data.batch import collate
from harness.data.preprocess import preprocess
from harness.data.splits import load_split
from harness.train.engine import Optimisation, Training, loader_workers
from harness.train.loaders import loader_options
from harness.train.method import get_method, resolve_config

TINY = [
    "model.depth=3",
    "model.channels=16",
    "train.epochs=1",
    "optim.warmup_epochs=0.5",
    "train.batch_size=2",
]


def _toy(name, toy_root, overrides=()):
    split, method = load_split("toy"), get_method(name)
    config = resolve_config(method, split, TINY + list(overrides))
    pp = method.preprocess_config(config, split)
    scans = [semantickitti.read_scan(toy_root, "00", f) for f in (0, 1)]
    batch = collate([preprocess(s, pp, np.random.default_rng(i)) for i, s in enumerate(scans)])
    return method, split, config, batch


@pytest.mark.parametrize("name", ["3pnet", "waffleiron"])
def test_custom_functions_under_cpu_autocast_keep_their_precision_in_backward(
    name, toy_root, monkeypatch
):
    """Under bfloat16 autocast, _NormalisedLinear casts its inputs to float32 and runs
    without autocast, forward and backward; _ChunkedNeighbourhoodMax runs under autocast,
    and so does its backward although loss.backward() is called outside the autocast
    region (custom_bwd restores its forward's state). The step stays within bfloat16's
    rounding of the float32 step."""
    seen: dict[str, set] = {}

    def spy(fn):
        def run(x, *args):
            caller = sys._getframe(1).f_code.co_qualname
            seen.setdefault(caller, set()).add((torch.is_autocast_enabled("cpu"), x.dtype))
            return fn(x, *args)

        return run

    monkeypatch.setattr(layers, "linear", spy(layers.linear))
    monkeypatch.setattr(layers, "_hidden", spy(layers._hidden))
    method, split, config, batch = _toy(name, toy_root)
    steps = []
    for amp in (False, True):
        torch.manual_seed(0)
        model = method.build_model(config, split).train()
        torch.manual_seed(1)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=amp):
            logits = model(batch.features, batch.cells, batch.occupied, batch.neighbors)
        assert logits.dtype == (torch.bfloat16 if amp else torch.float32)
        logits.float().pow(2).mean().backward()
        steps.append((logits.detach().float(), {n: p.grad for n, p in model.named_parameters()}))
        if not amp:
            seen.clear()
    assert seen["_NormalisedLinear.forward"] == {(False, torch.float32)}
    assert seen["_NormalisedLinear.backward"] == {(False, torch.float32)}
    for caller in ("_neighbourhood_forward", "_ChunkedNeighbourhoodMax.backward"):
        assert {enabled for enabled, _ in seen[caller]} == {True}, caller
    (reference, grads), (mixed, mixed_grads) = steps
    assert float((mixed - reference).abs().max() / reference.abs().max()) < 0.03
    for n, g in grads.items():
        if g.abs().max() > 0:  # the embedding's first bias cancels in the differences
            cosine = torch.nn.functional.cosine_similarity(g.flatten(), mixed_grads[n].flatten(), 0)
            assert cosine > 0.99, (n, float(cosine))


def _built(toy_root, tmp_path, overrides=()):
    split, method = load_split("toy"), get_method("3pnet")
    config = resolve_config(method, split, TINY + ["train.num_workers=0"] + list(overrides))
    return Training.build(method, split, toy_root, config, 7, torch.device("cpu"),
                          tmp_path / "cache")  # fmt: skip


def test_the_mixed_precision_training_step_runs_with_a_cpu_scaler(toy_root, tmp_path):
    """The engine's step with its scaler enabled (what train.amp gives on CUDA): the
    forward runs under float16 autocast, the loss is scaled, the weights move."""
    training = _built(toy_root, tmp_path)
    training.optimisation.scaler = torch.amp.GradScaler("cpu", init_scale=2.0**10)
    dtypes = []
    training.model.register_forward_hook(lambda m, i, out: dtypes.append(out.dtype))
    before = [p.detach().clone() for p in training.model.parameters()]
    training.fit(tmp_path / "run", progress=False)
    assert dtypes and set(dtypes) == {torch.float16}
    assert np.isfinite(training.state["history"][0]["loss"])
    moved = [not torch.equal(a, b) for a, b in zip(before, training.model.parameters())]
    assert sum(moved) > len(moved) // 2
    assert training.optimisation.scaler.get_scale() <= 2.0**10


def test_the_scaler_skips_a_non_finite_step_and_lowers_its_scale():
    torch.manual_seed(0)
    model = torch.nn.Linear(3, 2)
    optimizer = torch.optim.AdamW(model.parameters(), lr=0.1)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: 1.0)
    optimisation = Optimisation(optimizer, scheduler, torch.amp.GradScaler("cpu", init_scale=64.0))
    before = [p.detach().clone() for p in model.parameters()]
    handle = model.weight.register_hook(lambda g: torch.full_like(g, float("inf")))
    optimisation.step(model(torch.ones(4, 3)).sum())  # no TrainingDiverged: the scaler's signal
    assert all(torch.equal(a, b) for a, b in zip(before, model.parameters()))
    assert optimisation.scaler.get_scale() == 32.0  # backoff_factor 0.5
    handle.remove()
    optimisation.step(model(torch.ones(4, 3)).sum())
    assert not torch.equal(before[0], model.weight)


def test_a_gpu_run_gets_several_loader_workers_at_normal_priority(toy_root, tmp_path):
    """The loader a CUDA device gets: up to four workers (one per spare core), not lowered
    in priority, giving the batches of in-process loading (two workers here). The engine
    pins no memory: pinning needs a CUDA runtime, which a CPU-only torch refuses."""
    import os

    split, method = load_split("toy"), get_method("3pnet")
    unset = resolve_config(method, split, TINY)
    cores = os.cpu_count() or 1
    assert loader_workers(unset, torch.device("cuda")) == max(1, min(4, cores - 1))
    options = loader_options(unset, torch.device("cuda"), training=True)
    assert not options["worker_init_fn"].keywords["lowest_priority"]
    losses = []
    for workers in (0, 2):
        run = _built(toy_root, tmp_path, [f"train.num_workers={workers}"])
        run.fit(tmp_path / f"w{workers}", progress=False)
        losses.append([h["loss"] for h in run.state["history"]])
    assert losses[0] == losses[1]


def test_the_sparse_convolution_computes_in_float32_under_cpu_autocast():
    """The sparse backend's product under bfloat16 autocast: float32 inputs, autocast off,
    the plain float32 result bit for bit, forward and backward (its CUDA test's check)."""
    from methods.voxel.sparse import sparse_modules
    from tests.test_sparse_conv import SHAPE, _random_input

    harness = sparse_modules("harness")
    features, sites = _random_input(seed=21, channels=16, fraction=0.5)
    layer = harness.SubMConv3d(16, 16, 3)
    results = []
    for amp in (False, True):
        inputs = features.detach().float().requires_grad_()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=amp):
            out = layer(harness.SparseConvTensor(inputs, sites, SHAPE, 2)).features
        out.sum().backward()
        results.append((out.detach(), inputs.grad))
        layer.zero_grad()
    (plain, plain_grad), (mixed, mixed_grad) = results
    assert mixed.dtype == torch.float32 and torch.equal(mixed, plain)
    assert torch.equal(mixed_grad, plain_grad)
