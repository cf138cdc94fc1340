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
import itertools
import multiprocessing
import os
import signal
import socket
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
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


# Each process's OpenMP threads sleep at a barrier instead of spinning, where another
# process's threads wait for the core: two toy 3PNet repeats of 2 threads side by side on 2
# cores took 34 s this way and 74 s spinning (docs/performance.md, Repeats side by side).
# Read once, when a process loads torch; it changes no number.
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
    checkpoint when run again) and hands out no other."""
    sink = make_sink(request.track, request.results, request.track_uri)
    task = partial(_stoppable_repeat, dataclasses.replace(request, progress=False, track=None))
    workers = min(jobs, request.repeats)
    with _environment(SIDE_BY_SIDE_ENVIRONMENT):  # the processes copy it when they start
        pool = ProcessPoolExecutor(workers, multiprocessing.get_context("spawn"), os.setpgrp)
    waiting = iter(range(request.repeats))
    # A repeat is handed out only when a process is free, so that none is queued in a
    # process that is being stopped.
    running = {pool.submit(task, r) for r in itertools.islice(waiting, workers)}
    outcomes = []
    try:
        while running:
            ended, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in ended:
                running.remove(future)
                outcome = _outcome(future)
                if (repeat := next(waiting, None)) is not None:
                    running.add(pool.submit(task, repeat))
                if sink is not None and outcome.record is not None:
                    sink.log_run(outcome.record, outcome.folder)
                outcomes.append(outcome)
                if on_outcome:
                    on_outcome(outcome)
    except BaseException:
        # Each process leads a group of its own, its loader processes in it, which a Ctrl-C
        # at the terminal does not reach: each group hears it once, from here, and stops as
        # `harness run` does at Ctrl-C.
        for process in multiprocessing.active_children():
            with contextlib.suppress(ProcessLookupError):  # one that has just ended
                os.killpg(process.pid, signal.SIGINT)
        raise
    finally:
        pool.shutdown(cancel_futures=True)
    return sorted(outcomes, key=lambda o: o.repeat)


def _stoppable_repeat(request: RunRequest, repeat: int) -> list[RepeatOutcome]:
    """run_single_repeat in a side-by-side process, which the SIGINT of the process that
    started it stops: the run ends here as at Ctrl-C (its loader processes shut down, not
    killed as the process exits) and leaves no outcome."""
    try:
        return run_single_repeat(request, repeat)
    except KeyboardInterrupt:
        return []


def _outcome(future: Future) -> RepeatOutcome:
    try:
        found = future.result()
    except BrokenProcessPool:  # the others are stopped with it
        found = []
    if not found:
        raise HarnessError(
            "a process training repeats side by side ended without a result (killed, out of "
            "memory or interrupted?); the same command resumes every unfinished repeat"
        )
    return found[0]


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
