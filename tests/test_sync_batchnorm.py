"""SyncBatchNorm's branch with two gloo processes: the engine converts the model, every
BatchNorm runs its own (synchronised) forward, and each rank's half of a batch gives what
one process computes on the whole batch: the logits of its sample, the whole batch's
gradients (DistributedDataParallel averages them over the ranks, so half of them) and
its running estimates. torch's SyncBatchNorm refuses CPU tensors, so the test's stand-in
all-reduces the same statistics over gloo."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
import torch
import torch.distributed as dist
import torch.distributed.nn.functional as dist_nn

from harness.data import semantickitti
from harness.data.batch import collate
from harness.data.preprocess import preprocess
from harness.data.splits import load_split
from harness.train.method import CPU, get_method, resolve_config

# Two ranks take about 40 s on 2 loaded cores; one that hangs (a collective the other rank
# never joins) would otherwise hold CI for gloo's 30-minute timeout.
RANK_DEADLINE_S = 300
OVERRIDES = ["model.depth=3", "model.channels=8", "model.drop_path=0.0", "data.max_points=800"]


class GlooSyncBatchNorm(torch.nn.SyncBatchNorm):
    """BatchNorm in training mode over every rank's values: sums, sums of squares and
    counts all-reduced (with their gradient, as torch's CUDA kernel has)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not (self.training and dist.is_initialized()):
            return super().forward(x)
        dims = [0, *range(2, x.dim())]
        shape = [1, -1] + [1] * (x.dim() - 2)
        count = x.new_tensor([x.numel() // x.shape[1]])
        totals = dist_nn.all_reduce(torch.cat([x.sum(dims), (x * x).sum(dims), count]))
        channels, n = x.shape[1], totals[-1]
        mean = totals[:channels] / n
        var = totals[channels : 2 * channels] / n - mean * mean
        with torch.no_grad():
            self.num_batches_tracked.add_(1)
            self.running_mean.lerp_(mean, self.momentum)
            self.running_var.lerp_(var * n / (n - 1), self.momentum)
        normalised = (x - mean.view(shape)) * torch.rsqrt(var + self.eps).view(shape)
        return normalised * self.weight.view(shape) + self.bias.view(shape)


def _problem(toy_root):
    """3PNet in float64, two training crops of 800 points (no padding) and a fixed
    weighting of the logits as the loss."""
    split, method = load_split("toy"), get_method("3pnet")
    config = resolve_config(method, split, OVERRIDES)
    pp = method.preprocess_config(config, split)
    samples = [preprocess(semantickitti.read_scan(toy_root, "00", f), pp, np.random.default_rng(f))
               for f in (0, 1)]  # fmt: skip
    assert len(samples[0]) == len(samples[1]) == 800
    batch = collate(samples)
    weights = torch.randn(2, len(split.classes), 800, dtype=torch.float64,
                          generator=torch.Generator().manual_seed(3))  # fmt: skip
    return method, split, config, batch, weights


class _Float64:
    def __init__(self, method):
        self.method = method

    def __getattr__(self, name):  # the rest (reads, sizes, options) is the method's
        if name == "method":  # not yet set while unpickling in a spawned rank
            raise AttributeError(name)
        return getattr(self.method, name)

    def build_model(self, config, split, device=CPU):
        torch.manual_seed(0)
        return self.method.build_model(config, split, device).double()


def _step(model, batch, weights, rows):
    logits = model(batch.features[rows].double(), batch.cells[rows],
                   batch.occupied[rows].double(), batch.neighbors[rows])  # fmt: skip
    (logits * weights[rows]).sum().backward()
    return logits.detach()


def _rank_worker(rank, toy_root, folder, port, parent):
    import harness.train.engine as engine
    from harness.train.distributed import Distributed, init_distributed_from_env

    from .two_ranks import check_one_checkout

    check_one_checkout(parent)

    os.environ.update({"RANK": str(rank), "LOCAL_RANK": str(rank), "WORLD_SIZE": "2",
                       "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port)})  # fmt: skip
    init_distributed_from_env("cpu")
    torch.nn.SyncBatchNorm = GlooSyncBatchNorm  # what convert_sync_batchnorm makes
    # DistributedDataParallel refuses torch's SyncBatchNorm on a CPU module by this name.
    torch.nn.modules.SyncBatchNorm = type("NoneOnThisCpu", (), {})
    engine.SYNC_BATCHNORM_DEVICES = ("cpu",)
    try:
        method, split, config, batch, weights = _problem(toy_root)
        ddp = engine._model(_Float64(method), split, config, torch.device("cpu"),
                            Distributed.current())  # fmt: skip
        model = ddp.module.train()
        norms = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
        called = []
        for norm in norms:
            norm.register_forward_hook(lambda *_: called.append(1))
        logits = _step(ddp, batch, weights, [rank])
        result = {
            "logits": logits[0],
            "all_sync": all(isinstance(n, GlooSyncBatchNorm) for n in norms),
            "calls": len(called),
            "norms": len(norms),
            **{f"grad/{n}": p.grad for n, p in model.named_parameters()},
            **{f"buffer/{n}": b for n, b in model.named_buffers() if b.is_floating_point()},
        }
        torch.save(result, folder / f"rank{rank}.pt")
    finally:
        dist.destroy_process_group()


# With the other gloo tests on one xdist worker: two gloo spawns side by side hung once in
# a fresh-clone CI run, 2026-12-24 (both pick ports by free_port, which can meet).
@pytest.mark.xdist_group("two_rank_runs")
def test_two_gloo_ranks_with_sync_batchnorm_compute_the_whole_batch(toy_root, tmp_path):
    import multiprocessing

    from torch.multiprocessing import start_processes

    from harness.run.launch import free_port

    from .two_ranks import harness_checkout

    # Forked from a server that has imported torch and the harness and run nothing (as
    # tests/two_ranks.py's ranks, whose server it shares where that one started first).
    multiprocessing.set_forkserver_preload([__name__])
    ranks = start_processes(_rank_worker, nprocs=2, join=False, start_method="forkserver",
                            args=(toy_root, tmp_path, free_port(), harness_checkout()))  # fmt: skip
    deadline = time.monotonic() + RANK_DEADLINE_S
    while not ranks.join(timeout=5):  # raises where a rank failed
        if time.monotonic() > deadline:  # a rank stuck (a collective the other never joins)
            for process in ranks.processes:
                process.kill()
            pytest.fail(f"the gloo ranks did not finish in {RANK_DEADLINE_S} s")
    method, split, config, batch, weights = _problem(toy_root)
    reference = _Float64(method).build_model(config, split).train()
    logits = _step(reference, batch, weights, [0, 1])
    for rank in (0, 1):
        result = torch.load(tmp_path / f"rank{rank}.pt", weights_only=True)
        assert result["all_sync"] and result["calls"] >= result["norms"] > 0
        torch.testing.assert_close(result["logits"], logits[rank], rtol=1e-9, atol=1e-10)
        for name, p in reference.named_parameters():
            torch.testing.assert_close(2 * result[f"grad/{name}"], p.grad, rtol=1e-8, atol=1e-11,
                                       msg=name)  # fmt: skip
        for name, b in reference.named_buffers():
            if b.is_floating_point():
                torch.testing.assert_close(result[f"buffer/{name}"], b, rtol=1e-9, atol=1e-12,
                                           msg=name)  # fmt: skip
