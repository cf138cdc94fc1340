"""Runs that processes share: each trains the repeats no one holds, then waits for the
ones another process holds, so two commands asking for the same runs (two curves, two
tunes) split the work through the run locks and both end with every record."""

from __future__ import annotations

import time

from harness.run.runner import RepeatOutcome, RunRequest, run_repeats

BUSY_POLL_SECONDS = 10.0  # between looks at runs another process trains


def _busy(outcomes: list[RepeatOutcome]) -> bool:
    return any(o.status == "busy" for o in outcomes)


def run_all(requests: list[RunRequest], on_outcome=None) -> list[list[RepeatOutcome]]:
    """run_repeats of each request in turn, then of those another process held, every
    BUSY_POLL_SECONDS until none is held (a holder that died leaves a stale lock, which the
    next try takes over and trains); each request's final outcomes, in order. `on_outcome`
    hears of each outcome, but of a held one only the first time."""
    outcomes = [run_repeats(request, on_outcome) for request in requests]
    quiet = None if on_outcome is None else (lambda o: o.status != "busy" and on_outcome(o))
    while waiting := [i for i, found in enumerate(outcomes) if _busy(found)]:
        time.sleep(BUSY_POLL_SECONDS)
        for i in waiting:
            outcomes[i] = run_repeats(requests[i], quiet)
    return outcomes
