"""The optimiser and the learning-rate schedules of a run (SPEC section 5): AdamW or SGD,
warm-up + cosine, OneCycle or 2DPASS's cosine, and the mixed-precision loss scaler.

Pure arithmetic (lr_factor, planned_steps) beside the one object that holds the optimiser's
state; harness/train/engine.py drives it one step per batch and checkpoints its state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from harness.config import RunConfig
from harness.errors import ConfigError, HarnessError
from harness.train.stages import Stage, StagePlan, plan_stages

# OneCycle's start: the peak / 25 (FRNet's div_factor); its end is optim.final_lr.
ONECYCLE_START_DIV = 25.0


def _cosine(start: float, end: float, progress: float) -> float:
    """From `start` (progress 0) to `end` (progress 1) along half a cosine."""
    return end + (start - end) * 0.5 * (1.0 + math.cos(math.pi * min(max(progress, 0.0), 1.0)))


def lr_factor(
    step: int, warmup_steps: int, total_steps: int, base_lr: float, final_lr: float,
    schedule: str = "warmup-cosine", warmup_start: float = 0.0,
) -> float:  # fmt: skip
    """Multiplier of the base learning rate at optimiser step `step` (0-based).

    warmup-cosine: linear warm-up from `warmup_start` (a learning rate; CENet's authors rise
    from their min_lr) to base_lr over `warmup_steps`, then cosine from base_lr down
    to final_lr. onecycle (FRNet's): cosine up from base_lr / 25 over the warm-up, then
    cosine down to final_lr. 2dpass: the linear warm-up, but the cosine from base_lr to
    final_lr spans every step from the end of the warm-up over `total_steps`, as its authors'
    (with one GPU they warm up none)."""
    floor = final_lr / base_lr
    if schedule == "onecycle":  # the peak at step warmup_steps - 1, the end at the last step
        peak, last = warmup_steps - 1, total_steps - 1
        if step <= peak:
            return _cosine(1.0 / ONECYCLE_START_DIV, 1.0, step / peak if peak > 0 else 1.0)
        return _cosine(1.0, floor, (step - peak) / max(last - peak, 1))
    if warmup_steps > 0 and step < warmup_steps:
        start = warmup_start / base_lr
        return start + (1.0 - start) * step / warmup_steps
    span = total_steps if schedule == "2dpass" else max(total_steps - warmup_steps, 1)
    return _cosine(1.0, floor, (step - warmup_steps) / span)


def planned_steps(config: RunConfig, steps_per_epoch: int) -> int:
    """The optimiser steps the run takes: a budget's train.steps, else every epoch's."""
    every = steps_per_epoch * config.train.epochs
    steps = config.train.steps
    if steps is None:
        return every
    if steps > every:
        raise ConfigError(
            f"train.steps={steps}: more than the {every} steps of train.epochs="
            f"{config.train.epochs} at {steps_per_epoch} a pass; raise train.epochs"
        )
    if steps <= every - steps_per_epoch:  # a last pass of no step would score a loss of 0
        raise ConfigError(
            f"train.steps={steps}: train.epochs={config.train.epochs} passes of "
            f"{steps_per_epoch} steps are more than it needs; set train.epochs="
            f"{math.ceil(steps / steps_per_epoch)}"
        )
    return steps


def check_cycles(plan: StagePlan, warmup_steps: int, warmup_epochs: float) -> None:
    """Refuse a warm-up that would fill a whole cycle: that stage would never decay."""
    for i, stage in enumerate(plan.stages):
        shortest = plan.steps(i) // stage.cycles
        if warmup_steps >= shortest:
            raise ConfigError(
                f"optim.warmup_epochs={warmup_epochs}: a warm-up of {warmup_steps} steps "
                f"fills stage {stage.name}'s cycles of {shortest} steps; each stage's cycle "
                "warms up for optim.warmup_epochs: lower it, or train in one stage"
            )


@dataclass
class Optimisation:
    """AdamW or SGD, the warm-up + cosine schedule and the mixed-precision loss scaler."""

    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LambdaLR
    scaler: torch.amp.GradScaler
    plan: StagePlan | None = None  # stage-wise training (harness/train/stages.py); None: one

    @classmethod
    def create(
        cls, model, config: RunConfig, steps_per_epoch: int, device, stages: tuple[Stage, ...] = ()
    ) -> Optimisation:
        """With `stages` (harness/train/stages.py) the run's steps are split among them and
        the schedule restarts with every stage and cycle: each cycle warms up for
        optim.warmup_epochs, then decays over the rest of its steps."""
        o = config.optim
        if o.optimizer == "sgd":
            optimizer = torch.optim.SGD(model.parameters(), lr=o.lr, momentum=o.momentum,
                                        nesterov=o.nesterov, weight_decay=o.weight_decay)  # fmt: skip
        else:
            # foreach: torch's default on a GPU, and on a CPU the same operations in the same
            # order on each parameter (equal weights and state, bit for bit), without a
            # Python loop of ten tensor calls per parameter (toy 3PNet: 110 parameters). A
            # checkpoint saved before this resumes on that loop (its groups hold foreach=None),
            # to the same numbers (tests/test_engine.py).
            optimizer = torch.optim.AdamW(
                model.parameters(), lr=o.lr, weight_decay=o.weight_decay, eps=o.eps, foreach=True
            )
        total_steps = planned_steps(config, steps_per_epoch)
        warmup_steps = int(round(config.optim.warmup_epochs * steps_per_epoch))
        plan = plan_stages(stages, total_steps) if stages else None
        if plan is not None:
            check_cycles(plan, warmup_steps, config.optim.warmup_epochs)

        def factor(step: int) -> float:
            start, length = plan.cycle_at(step) if plan else (0, total_steps)
            return lr_factor(step - start, warmup_steps, length, o.lr, o.final_lr, o.schedule,
                             o.warmup_start)  # fmt: skip

        scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
        scaler = torch.amp.GradScaler("cuda", enabled=config.train.amp and device.type == "cuda")
        return cls(optimizer, scheduler, scaler, plan)

    def step(self, loss: torch.Tensor) -> None:
        """One optimiser step on `loss` (scaled under mixed precision), then the schedule's.
        Non-finite gradients stop the run; under mixed precision they are the scaler's
        overflow signal (it skips the step and lowers the scale), so there only the loss is
        checked."""
        if self.plan is not None and self.plan.restarts(self.steps_done):
            self.optimizer.state.clear()  # a new stage: a fresh optimiser, as the authors'
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(loss).backward()
        if not self.scaler.is_enabled():
            grads = [p.grad for g in self.optimizer.param_groups for p in g["params"]
                     if p.grad is not None]  # fmt: skip
            # One fused norm over the gradients, a small fraction of AdamW's own passes.
            norm = float(torch.nn.utils.get_total_norm(grads)) if grads else 0.0
            if not math.isfinite(norm):
                raise TrainingDiverged(self.steps_done + 1, f"gradient norm is {norm}")
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.scheduler.step()

    @property
    def steps_done(self) -> int:
        return self.scheduler.last_epoch

    @property
    def lr(self) -> float:
        return self.scheduler.get_last_lr()[0]

    def state_dict(self) -> dict:
        return {
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "scaler": self.scaler.state_dict(),
        }

    def load_state_dict(self, checkpoint: dict) -> None:
        self.optimizer.load_state_dict(checkpoint["optimizer"])
        self.scheduler.load_state_dict(checkpoint["scheduler"])
        self.scaler.load_state_dict(checkpoint["scaler"])


class TrainingDiverged(HarnessError):
    """A non-finite loss, gradient or logit: the run is not a result (no record is written;
    last.pt of the epochs before stays, and other settings are another run set)."""

    def __init__(self, step: int, problem: str):
        super().__init__(f"training diverged at step {step}: {problem}; no record was written")
        self.step = step
