"""Repeats side by side: `harness run --jobs N` trains up to N repeats of one request at once,
each in a process of its own on this machine's CPU, with the numerics it would have alone.

The run locks and seeds make them the runs `run_repeats` trains one after the other: each
process takes the next repeat nobody has taken. This module loads no torch when imported:
a process's initializer, unpickled from here, sets its environment before torch loads.
"""

from __future__ import annotations

import contextlib
import itertools
import multiprocessing
import os
import signal
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from functools import partial
from typing import TYPE_CHECKING

from harness.errors import HarnessError

if TYPE_CHECKING:
    from harness.run.runner import RepeatOutcome, RunRequest

# Each process's OpenMP threads sleep at a barrier instead of spinning, where another
# process's threads wait for the core: two toy 3PNet repeats of 2 threads side by side on 2
# cores took 34 s this way and 74 s spinning (docs/performance.md, Repeats side by side).
# OpenMP reads it once, when a process loads torch; it changes no number.
PROCESS_ENVIRONMENT = {"OMP_WAIT_POLICY": "PASSIVE"}


def run_side_by_side(
    request: RunRequest, jobs: int, on_outcome: Callable[[RepeatOutcome], None] | None = None
) -> list[RepeatOutcome]:
    """Every repeat of `request`, up to `jobs` at once; the outcomes in repeat order.
    `on_outcome` hears of each repeat as it ends, in the order they end; this process logs
    them to the request's tracking sink. An error or Ctrl-C here stops every repeat still
    training, as Ctrl-C stops `harness run` (each resumes from its last checkpoint when run
    again), and hands out no other; the repeats that ended beside the error are reported
    first."""
    import dataclasses

    from harness.run.tracking import make_sink

    sink = make_sink(request.track, request.results, request.track_uri)
    task = partial(_stoppable_repeat, dataclasses.replace(request, progress=False, track=None))
    workers = min(jobs, request.repeats)
    pool = process_pool(workers)
    waiting = iter(range(request.repeats))
    outcomes = []
    try:
        # A repeat is handed out only when a process is free, so that none waits in a
        # process that is being stopped.
        running = {pool.submit(task, r) for r in itertools.islice(waiting, workers)}
        while running:
            ended, running = wait(running, return_when=FIRST_COMPLETED)
            failures = []
            for future in ended:
                try:
                    outcome = _outcome(future)
                except HarnessError as exc:
                    failures.append(exc)
                    continue
                if sink is not None and outcome.record is not None:
                    sink.log_run(outcome.record, outcome.folder)
                outcomes.append(outcome)
                if on_outcome:
                    on_outcome(outcome)
            if failures:
                raise failures[0]
            running |= {pool.submit(task, r) for r in itertools.islice(waiting, len(ended))}
    except BaseException:
        # Each process leads a group of its own, its loader processes in it, which a Ctrl-C
        # at the terminal does not reach: each process hears it once, from here, and shuts
        # its loaders down itself. Interrupted as well, a loader died mid-batch, and the
        # process's shutdown printed a traceback (5 stops in 10; this way 2 in 14 printed
        # a resource sharer's, from a batch in flight).
        for process in multiprocessing.active_children():
            with contextlib.suppress(ProcessLookupError):  # one that has just ended
                os.kill(process.pid, signal.SIGINT)
        raise
    finally:
        pool.shutdown(cancel_futures=True)
    return sorted(outcomes, key=lambda o: o.repeat)


def process_pool(workers: int) -> ProcessPoolExecutor:
    """Processes started fresh (never forked from this one, whose torch has read its
    environment), each through _process_start."""
    return ProcessPoolExecutor(workers, multiprocessing.get_context("spawn"), _process_start)


def _process_start() -> None:
    """A side-by-side process's start, before it loads torch: its environment, a process
    group of its own, and Ctrl-C ignored but while it trains (an idle process stopped by it
    would break the pool, which then kills the others mid-run)."""
    os.environ.update(PROCESS_ENVIRONMENT)
    os.setpgrp()
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _stoppable_repeat(request: RunRequest, repeat: int) -> list[RepeatOutcome]:
    """run_single_repeat in a side-by-side process. A SIGINT from the process that started it
    ends the run here as at Ctrl-C (its loader processes shut down, not killed as the process
    exits) and leaves no outcome. A harness error comes back as its message: the pickled
    error of a subclass with other arguments would not load in the parent."""
    from harness.run.launch import run_single_repeat

    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return run_single_repeat(request, repeat)
    except KeyboardInterrupt:
        return []
    except HarnessError as exc:
        raise HarnessError(str(exc)) from None
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def _outcome(future: Future) -> RepeatOutcome:
    try:
        found = future.result()
    except BrokenProcessPool as exc:  # the pool stops the other processes with it
        raise HarnessError(_ENDED) from exc
    if not found:
        raise HarnessError(_ENDED)
    return found[0]


_ENDED = (
    "a process training repeats side by side ended without a result (killed, out of memory "
    "or interrupted?); the same command resumes every unfinished repeat"
)
