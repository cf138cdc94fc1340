"""Runs that processes share: each trains the repeats no one holds, then waits for the
ones another process holds, so two commands asking for the same runs (two curves, two
tunes) split the work through the run locks and both end with every record."""

from __future__ import annotations

import dataclasses
import time

from harness.run.runner import RepeatOutcome, RunRequest, run_repeats

BUSY_POLL_SECONDS = 10.0  # between looks at runs another process trains


def _held(outcomes: list[RepeatOutcome]) -> set[int]:
    return {o.repeat for o in outcomes if o.status == "busy"}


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
            if repeats:
                outcomes[i] = run_repeats(requests[i], _freed(on_outcome, repeats))
                held[i] = _held(outcomes[i])
    return outcomes


def _freed(on_outcome, repeats: set[int]):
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
