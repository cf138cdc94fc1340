"""Launchers: several local processes (DistributedDataParallel) for one `harness run`,
repeats side by side on this machine's CPU, and SLURM job arrays through submitit.

`harness run --processes N` spawns N workers on this machine, each joining a process
group on a free loopback port chosen for this run (never a fixed one), gloo on the
CPU and NCCL on GPUs. Under `torchrun` the environment already describes the group
and no spawning is needed. `--launcher submitit` sends each repeat as one task of a
job array (SLURM where available, else submitit's local executor). `harness run --jobs N`
trains up to N repeats at once, each in a process of its own.
"""

from __future__ import annotations

import contextlib
import dataclasses
import multiprocessing
import os
import signal
import socket
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from functools import partial
from pathlib import Path

import torch.distributed as dist
import torch.multiprocessing as mp

from harness.allocator import retain_freed_memory
from harness.errors import HarnessError
from harness.run.runner import RepeatOutcome, RunRequest, run_repeats
from harness.run.tracking import make_sink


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


# Each process's OpenMP threads sleep at a barrier instead of spinning: two toy 3PNet
# repeats side by side on 2 cores, 2 threads each, took 34 s together this way and 74 s
# spinning (one alone: 24 s). Read once, when a process loads torch; it changes no number.
SIDE_BY_SIDE_ENVIRONMENT = {"OMP_WAIT_POLICY": "PASSIVE"}


def run_side_by_side(
    request: RunRequest, jobs: int, on_outcome: Callable[[RepeatOutcome], None] | None = None
) -> list[RepeatOutcome]:
    """Every repeat of `request`, up to `jobs` at once, each in a fresh process of this
    machine: the run locks and seeds make them the runs `run_repeats` would train one after
    the other (each process takes the next repeat nobody has taken, with the numerics'
    threads and variables it would have alone). `on_outcome` hears of each repeat as it
    ends, in the order they end; this process logs them to the request's tracking sink. An
    error or Ctrl-C here stops every repeat still training (each resumes from its last
    checkpoint when run again)."""
    sink = make_sink(request.track, request.results, request.track_uri)
    task = partial(run_single_repeat, dataclasses.replace(request, progress=False, track=None))
    with _environment(SIDE_BY_SIDE_ENVIRONMENT):  # the processes copy it when they start
        pool = ProcessPoolExecutor(
            min(jobs, request.repeats), multiprocessing.get_context("spawn"), _stopped_from_here
        )
        futures = {pool.submit(task, repeat): repeat for repeat in range(request.repeats)}
    outcomes = []
    try:
        for future in as_completed(futures):
            try:
                (outcome,) = future.result()
            except BrokenProcessPool as exc:
                raise HarnessError(
                    f"repeat {futures[future] + 1}: a process training repeats side by side "
                    "ended without a result (killed, or out of memory?); the same command "
                    "resumes every unfinished repeat"
                ) from exc
            if sink is not None and outcome.record is not None:
                sink.log_run(outcome.record, outcome.folder)
            outcomes.append(outcome)
            if on_outcome:
                on_outcome(outcome)
    except BaseException:
        for worker in multiprocessing.active_children():
            os.kill(worker.pid, signal.SIGTERM)
        raise
    finally:
        pool.shutdown(cancel_futures=True)
    return sorted(outcomes, key=lambda o: o.repeat)


@contextlib.contextmanager
def _environment(variables: dict[str, str]) -> Iterator[None]:
    previous = {k: os.environ.get(k) for k in variables}
    os.environ.update(variables)
    try:
        yield
    finally:
        for key, value in previous.items():
            if value is None:
                del os.environ[key]
            else:
                os.environ[key] = value


def _stopped_from_here() -> None:
    """A side-by-side process ignores Ctrl-C at the terminal, which the process that started
    it hears, and unwinds as from Ctrl-C at its SIGTERM (its run's lock freed)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _interrupt)


def _interrupt(signum, frame):
    raise KeyboardInterrupt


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
