"""Data-loader processes shared by training and scoring: how many, at what priority."""

from __future__ import annotations

import functools
import os

import torch

from harness.allocator import release_before_fork
from harness.config import RunConfig
from harness.data.preprocess import warm_up
from harness.seeding import worker_init


def loader_workers(config: RunConfig, device: torch.device, training: bool = True) -> int:
    """Loader processes: train.num_workers, or when it is unset one beside a CPU model in
    training and up to four beside a GPU. On a CPU the model's threads take every core, so
    its worker runs at the lowest priority on the cycles they leave idle (2 cores, toy 3PNet
    run: 1 worker at normal priority cost 7-13 s a run, at the lowest priority it saved
    2-10 s); scoring, with no augmentation to hide, stays in-process there (starting and
    stopping a worker took 0.5-0.8 s, more than the 8 toy validation scans it overlapped)."""
    if config.train.num_workers is not None:
        return config.train.num_workers
    cores = os.cpu_count() or 1
    if device.type == "cpu":
        return 1 if training and cores > 1 else 0
    return max(1, min(4, cores - 1))


def _worker_init(worker_id: int, lowest_priority: bool) -> None:
    worker_init(worker_id)
    if lowest_priority:
        os.nice(19)


def loader_options(config: RunConfig, device: torch.device, training: bool) -> dict:
    """DataLoader settings shared by training and scoring."""
    workers = loader_workers(config, device, training)
    if workers:
        warm_up()  # the workers fork with the compiled preprocessing loops in them
        release_before_fork()
    options = {
        "num_workers": workers,
        "worker_init_fn": functools.partial(_worker_init, lowest_priority=device.type == "cpu"),
    }
    if workers and training and device.type == "cpu":
        # The lowest-priority worker runs mostly while the model waits (validation's
        # in-process loading, checkpoints): there it may prepare that many batches ahead
        # (a whole toy epoch), in any CPU training.
        options["prefetch_factor"] = CPU_TRAINING_PREFETCH
    return options


CPU_TRAINING_PREFETCH = 8  # batches a worker prepares ahead beside a CPU model (torch: 2)
