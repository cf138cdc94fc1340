"""One training budget for every method of a comparison: optimiser steps at a batch size.

`--budget steps=N[,batch=B]` replaces each method's own length of training with N optimiser
steps of B scans (B: the method's own batch size where not given). Each method keeps its
input, loss, augmentations and the shape of its schedule, scaled to the budget: its warm-up
and validation rhythm are the same shares of training as in its recipe. The budget resolves
to `--set` assignments (recorded with the run's overrides): train.batch_size, train.steps
(where the schedule ends and training stops), train.epochs (the passes the steps need, the
last one cut short) and the scaled optim.warmup_epochs and train.eval_every.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from harness.config import RunConfig
from harness.errors import ConfigError

KEYS = ("steps", "batch")


@dataclass(frozen=True)
class Budget:
    steps: int
    batch: int | None = None  # None: each method's own train.batch_size

    def __str__(self) -> str:
        return f"steps={self.steps}" + (f",batch={self.batch}" if self.batch else "")

    def to_dict(self) -> dict[str, int | None]:
        return {"steps": self.steps, "batch": self.batch}


# Beyond this the epochs a budget implies lose their whole-step precision as floats.
MAX_STEPS = 10**9


def parse_budget(text: str, where: str = "--budget") -> Budget:
    """`steps=N` or `steps=N,batch=B`, each a whole number >= 1; errors start with `where`."""
    values: dict[str, int] = {}
    for item in str(text).split(","):
        key, sep, raw = item.strip().partition("=")
        if not sep or key not in KEYS or key in values:
            raise ConfigError(f"{where} {text!r}: expected steps=N or steps=N,batch=B")
        raw = raw.strip()
        # ASCII digits only: str.isdigit takes '²' (int() refuses it) and '５' (read as 5)
        if not (raw.isascii() and raw.isdigit()) or not 1 <= int(raw) <= MAX_STEPS:
            raise ConfigError(
                f"{where} {text!r}: {key} must be a whole number >= 1 (at most {MAX_STEPS:,}), "
                f"got {raw!r}"
            )
        values[key] = int(raw)
    if "steps" not in values:
        raise ConfigError(f"{where} {text!r}: expected steps=N or steps=N,batch=B")
    return Budget(values["steps"], values.get("batch"))


# What a budget assigns, in this order, and the validation rhythm after them where a recipe
# has one: a record's overrides end with them (harness/run/kept.py reads them back off).
ASSIGNED = ("train.batch_size", "train.steps", "train.epochs", "optim.warmup_epochs")
ASSIGNED_EVAL = "train.eval_every"


def budget_overrides(config: RunConfig, budget: Budget, scans: int) -> list[str]:
    """The assignments that give `config` (on `scans` training scans) the budget, its
    schedule's warm-up and validation rhythm scaled by budget / recipe length."""
    batch = budget.batch or config.train.batch_size
    if scans < 1:
        raise ConfigError(f"--budget {budget}: the training part has no scans")
    if batch > scans:  # not one full batch a pass: the budget's steps could not be taken
        raise ConfigError(
            f"--budget {budget}: batch={batch} is larger than the training part ({scans} scans)"
        )
    per_epoch = max(scans // batch, 1)  # the engine's steps a pass (full batches)
    passes = budget.steps / per_epoch  # the budget in epochs of this training part
    factor = passes / config.train.epochs
    values = (batch, budget.steps, math.ceil(passes), round(config.optim.warmup_epochs * factor, 6))
    out = dict(zip(ASSIGNED, values))
    if config.train.eval_every is not None:
        out[ASSIGNED_EVAL] = max(1, round(config.train.eval_every * factor))
    return [f"{key}={value}" for key, value in out.items()]
