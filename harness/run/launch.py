"""Launchers: several local processes (DistributedDataParallel) for one `harness run`,
and SLURM job arrays through submitit.

`harness run --processes N` spawns N workers on this machine, each joining a process
group on a free loopback port chosen for this run (never a fixed one), gloo on the
CPU and NCCL on GPUs. Under `torchrun` the environment already describes the group
and no spawning is needed. `--launcher submitit` sends each repeat as one task of a
job array (SLURM where available, else submitit's local executor).
"""

from __future__ import annotations

import dataclasses
import os
import socket
from pathlib import Path

import torch.distributed as dist
import torch.multiprocessing as mp

from harness.allocator import retain_freed_memory
from harness.errors import HarnessError
from harness.run.runner import RunRequest, run_repeats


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
    retain_freed_memory()  # a spawned interpreter, not the `harness` command's process
    try:
        run_repeats(request)  # joins the process group the environment now describes
    finally:
        dist.destroy_process_group()


def run_single_repeat(request: RunRequest, repeat: int) -> list:
    """One task of a job array: repeat `repeat` of the request."""
    retain_freed_memory()  # the task's own process, started by submitit
    return run_repeats(dataclasses.replace(request, only_repeat=repeat))


def submit_repeats(request: RunRequest, executor=None, timeout_min: int = 24 * 60, partition: str | None = None,
                   gpus: int = 0) -> list:  # fmt: skip
    """Submit every repeat as one task of a job array; returns the submitit jobs."""
    try:
        import submitit  # optional (the slurm extra): imported only when asked for
    except ImportError as exc:
        raise HarnessError(
            "--launcher submitit needs submitit: pip install 'lidar-harness[slurm]'"
        ) from exc
    if executor is None:
        executor = submitit.AutoExecutor(folder=Path(request.results) / "submitit" / "%j")
        parameters = {"timeout_min": timeout_min, "gpus_per_node": gpus, "tasks_per_node": 1}
        if partition:
            parameters["slurm_partition"] = partition
        executor.update_parameters(**parameters)
    with executor.batch():
        jobs = [executor.submit(run_single_repeat, request, r) for r in range(request.repeats)]
    return jobs
