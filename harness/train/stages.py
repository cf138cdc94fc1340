"""Stage-wise training: a run's optimiser steps split into stages, each on its own input.

A method whose authors train in stages (CENet: 64 x 512, then 64 x 1024, then 64 x 2048
columns, each stage from the last one's weights) declares them on its pipeline
(`InputPipeline.stages`). The stages share the run's one length (train.steps, or every
epoch's steps): each gets the share of it its authors' epochs give it. What carries over
from one stage to the next is what the authors' launcher carries: the weights and the
BatchNorm statistics (the model is the same object); the optimiser's state (momenta,
AdamW's moments) starts afresh and the schedule restarts, warm-up included. A stage of
several cycles restarts the schedule within it and keeps the optimiser's state, as the
authors' warm restarts do.

A stage after the first starts from the last weights of the one before (`Stage.start`,
"last", the only hand-over): the authors start it from the previous stage's best-validation
weights, but validation is the part a record reports, and choosing weights on it is a
test-time choice; a run scores no other labelled part it could select on.

Pure arithmetic: the engine and the optimiser read the plan; a resumed run derives its
stage from the optimiser steps its checkpoint has taken.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

from harness.errors import ConfigError


@dataclass(frozen=True)
class Stage:
    """One stage as its authors ran it."""

    name: str  # what it trains on, as the record says it (CENet: "64 x 512")
    epochs: float  # its length in the authors' epochs: the shares of the run's steps
    cycles: int = 1  # warm-up + cosine cycles within it, the optimiser's state kept
    start: str = "last"  # after the first: the weights it starts from (the previous stage's last)


@dataclass(frozen=True)
class StagePlan:
    """The stages resolved to a run's `total` optimiser steps."""

    stages: tuple[Stage, ...]
    starts: tuple[int, ...]  # each stage's first step (0-based); the first is 0
    total: int

    def stage_at(self, step: int) -> int:
        """The stage optimiser step `step` (0-based) belongs to."""
        return bisect.bisect_right(self.starts, step) - 1

    def steps(self, index: int) -> int:
        end = self.starts[index + 1] if index + 1 < len(self.starts) else self.total
        return end - self.starts[index]

    def cycle_at(self, step: int) -> tuple[int, int]:
        """(first step, length) of the schedule cycle `step` belongs to."""
        index = self.stage_at(step)
        start, length, cycles = self.starts[index], self.steps(index), self.stages[index].cycles
        bounds = [start + _half_up(j * length / cycles) for j in range(cycles + 1)]
        j = min(bisect.bisect_right(bounds, step) - 1, cycles - 1)  # past the end: the last
        return bounds[j], bounds[j + 1] - bounds[j]

    def restarts(self, step: int) -> bool:
        """Whether `step` opens a stage after the first (the optimiser's state is reset)."""
        return step > 0 and step in self.starts

    def to_dict(self) -> list[dict]:
        """As the run record says it: each stage's input, first step, steps, cycles and the
        weights it starts from."""
        return [
            {"stage": s.name, "first_step": self.starts[i], "steps": self.steps(i),
             "cycles": s.cycles, "authors_epochs": s.epochs,
             "starts_from": "the initial weights" if i == 0
             else f"the {s.start} weights of stage {self.stages[i - 1].name}"}
            for i, s in enumerate(self.stages)
        ]  # fmt: skip


def plan_stages(stages: tuple[Stage, ...], total: int) -> StagePlan:
    """Split `total` steps in the proportions of the stages' epochs: stage k starts at
    ⌊total x the epochs before it / all epochs + 1/2⌋. Refused where a cycle would get no
    step (a budget too small for the stages)."""
    if not stages:
        raise ConfigError("a staged training needs at least one stage")
    weights = [s.epochs for s in stages]
    if any(w <= 0 for w in weights) or any(s.cycles < 1 for s in stages):
        raise ConfigError(f"stages {[s.name for s in stages]}: epochs > 0 and cycles >= 1 each")
    whole, before, starts = sum(weights), 0.0, []
    for w in weights:
        starts.append(_half_up(total * before / whole))
        before += w
    plan = StagePlan(tuple(stages), tuple(starts), total)
    short = [s.name for i, s in enumerate(stages) if plan.steps(i) < s.cycles]
    if short:
        raise ConfigError(
            f"train.steps={total}: too few optimiser steps for the stages "
            f"({', '.join(short)} would get fewer steps than cycles); give more steps or "
            "train in one stage"
        )
    return plan


def _half_up(x: float) -> int:
    """x rounded, halves up (Python's round takes them to the even neighbour)."""
    return math.floor(x + 0.5)
