"""Runs that processes share: each trains the repeats no one holds, then waits for the
ones another process holds, so two commands asking for the same runs (two curves, two
tunes) split the work through the run locks and both end with every record."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Container
from pathlib import Path

from harness.run.locks import RunLock
from harness.run.records import LOCK, RECORD
from harness.run.runner import RepeatOutcome, RunRequest, run_repeats
from harness.train.distributed import Distributed

BUSY_POLL_SECONDS = 10.0  # between looks at runs another process trains


def _held(outcomes: list[RepeatOutcome]) -> dict[int, RepeatOutcome]:
    return {o.repeat: o for o in outcomes if o.status == "busy"}


def _any_freed(held: dict[int, RepeatOutcome]) -> bool:
    """Whether a held repeat has its record now or its lock is free or stale: only then is
    the request run again (a run set's setup costs about a second of CPU, which each look
    would otherwise take from the process that trains). Rank 0 looks for every rank."""
    ddp = Distributed.current()
    freed = None
    if ddp.main:
        freed = any(_looks_freed(o.folder) for o in held.values())
    return ddp.decide(freed)


def _looks_freed(folder: Path) -> bool:
    return (folder / RECORD).is_file() or not RunLock(folder / LOCK).in_use()


def run_all(requests: list[RunRequest], on_outcome=None) -> list[list[RepeatOutcome]]:
    """run_repeats of each request in turn, then of those another process held, every
    BUSY_POLL_SECONDS until none is held (a holder on this host that died leaves a stale
    lock, which the next try takes over and trains; a lock of another host is waited for
    until it is removed, and a live holder as long as it trains); each request's final
    outcomes, in order. `on_outcome` hears of each repeat's first outcome, and of a held
    repeat again once it is no longer held."""
    outcomes = [run_repeats(request, on_outcome) for request in requests]
    held = [_held(found) for found in outcomes]
    while any(held):
        time.sleep(BUSY_POLL_SECONDS)
        for i, repeats in enumerate(held):
            if repeats and _any_freed(repeats):
                outcomes[i] = run_repeats(requests[i], _freed(on_outcome, repeats))
                held[i] = _held(outcomes[i])
    return outcomes


def _freed(on_outcome, repeats: Container[int]):
    """`on_outcome` for the outcomes of `repeats` that are no longer held (the others were
    reported before), None where there is none."""
    if on_outcome is None:
        return None

    def report(outcome: RepeatOutcome) -> None:
        if outcome.repeat in repeats and outcome.status != "busy":
            if outcome.status == "skipped" and not outcome.note:  # the holder finished it
                outcome = dataclasses.replace(outcome, note="finished by another process")
            on_outcome(outcome)

    return report
