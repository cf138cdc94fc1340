"""Launchers: several local processes (DistributedDataParallel) for one `harness run`.

`harness run --processes N` spawns N workers on this machine, each joining a process
group on a free loopback port chosen for this run (never a fixed one), gloo on the
CPU and NCCL on GPUs. Under `torchrun` the environment already describes the group
and no spawning is needed.
"""

from __future__ import annotations

import os
import socket

import torch.distributed as dist
import torch.multiprocessing as mp

from harness.runner import RunRequest, init_distributed_from_env, run_repeats


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def spawn_local(request: RunRequest, processes: int) -> None:
    port = free_port()
    mp.spawn(_worker, args=(request, processes, port), nprocs=processes, join=True)


def _worker(rank: int, request: RunRequest, processes: int, port: int) -> None:
    os.environ.update(
        {
            "RANK": str(rank),
            "LOCAL_RANK": str(rank),
            "WORLD_SIZE": str(processes),
            "MASTER_ADDR": "127.0.0.1",
            "MASTER_PORT": str(port),
        }
    )
    init_distributed_from_env(request.device)
    try:
        run_repeats(request)
    finally:
        dist.destroy_process_group()
