"""`harness curve`: train every method on nested random subsets of a split's training part,
then draw the label-efficiency curve.

The subsets are drawn once from the part on disk (harness/data/subsets.py), the same for
every method; each (size, draw) is a run set of its own (the subset is part of the split's
content and of its data fingerprint, harness/run/identity.py), trained as `harness run`
trains one, so finished runs are skipped and a second call only renders.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from harness.atomic import moved_into, replaced_folder
from harness.budget import Budget
from harness.config import RunConfig
from harness.data.splits import Split, Subset, load_split
from harness.data.subsets import (
    SubsetPlan,
    check_draws,
    draw_subsets,
    parse_sizes,
    part_units,
    with_subset,
)  # fmt: skip
from harness.errors import ConfigError, HarnessError
from harness.report.curve import CurveSpec, write_curve
from harness.report.selection import check_choices
from harness.run.identity import derive_variant
from harness.run.provenance import require_clean_tree
from harness.run.records import load_records
from harness.run.runner import RunRequest, budgeted, data_root
from harness.run.sharing import run_all
from harness.train.method import get_method, resolve_config
from harness.variants import DEFAULT_VARIANT, variant_overrides

# How long a subset trains: the recipe's epochs (fewer steps on fewer scans), or as many
# optimiser steps as the whole part gets (epochs scaled by part / subset, rounded up), as
# limited-annotation recipes do so that a small subset is not also an undertrained model.
SCHEDULES = ("epochs", "steps")


@dataclass(frozen=True)
class CurveRequest:
    split: str
    methods: tuple[str, ...]
    sizes: tuple[str, ...]  # as given: counts ("6") or fractions ("0.25")
    draws: int
    root: Path | None
    results: Path
    by: str = "frames"
    part: str = "train"
    variant: str = DEFAULT_VARIANT
    schedule: str = "epochs"
    repeats: int = 1
    base_seed: int = 0
    device: str = "cpu"
    progress: bool = True
    allow_dirty: bool = False
    budget: Budget | None = None  # --budget: the same steps on every subset, for every method
    tuning: Path | None = None  # --tuning: each method's tuned choice (harness/run/tune.py)

    def run_request(self, method: str, root: Path, subset=None, overrides=()) -> RunRequest:
        return RunRequest(
            method=method, split=self.split, root=root, results=self.results,
            repeats=self.repeats, base_seed=self.base_seed, device=self.device,
            progress=self.progress, variant=self.variant, allow_dirty=self.allow_dirty,
            subset=subset, overrides=list(overrides), budget=self.budget, tuning=self.tuning,
        )  # fmt: skip


@dataclass(frozen=True)
class CurveRun:
    """One method on one draw: the overrides its schedule adds and the variant it records."""

    method: str
    subset: Subset
    overrides: tuple[str, ...]
    variant: str
    batch: int  # its train.batch_size (a budget without batch= keeps each method's)


def plan_curve(request: CurveRequest) -> tuple[CurveSpec, list[CurveRun], Path]:
    """The curve's draws, its runs and the data root they were drawn from, checked before
    any training."""
    if request.schedule not in SCHEDULES:
        raise ConfigError(f"--schedule: {request.schedule!r} is not one of {list(SCHEDULES)}")
    if request.budget is not None and request.schedule == "steps":
        raise ConfigError("--schedule steps with --budget: the budget fixes the steps already")
    split = load_split(request.split)
    root = data_root(request.run_request(request.methods[0], request.root), split)
    frames, units = part_units(split, root, request.part, request.by)
    sizes = parse_sizes(list(request.sizes), len(units), request.by)
    check_draws(request.draws, len(units), sizes, request.by)
    plan = SubsetPlan(request.part, request.by, sizes, request.draws, request.base_seed)
    subsets = sorted(draw_subsets(split, root, plan).values(), key=lambda s: (s.size, s.draw))
    runs = [
        _curve_run(request, with_subset(split, subset), method, len(frames), root)
        for subset in subsets
        for method in request.methods
    ]
    batches = {r.method: r.batch for r in runs}
    if request.budget is not None and len(set(batches.values())) > 1:
        listed = ", ".join(f"{m} {b}" for m, b in batches.items())
        raise ConfigError(
            f"--budget {request.budget}: the methods' batch sizes differ ({listed}); name "
            "one for all with batch=B"
        )
    variants = {(r.method, r.subset.size, r.subset.draw): r.variant for r in runs}
    spec = CurveSpec(split.name, request.methods, request.variant, tuple(subsets), variants)
    return spec, runs, root


def steps_schedule(config: RunConfig, factor: float) -> tuple[str, ...]:
    """The overrides that give a run on a subset `factor` times smaller than the whole part
    the whole part's schedule in optimiser steps: its epochs, warm-up and validation rhythm
    (each counted in epochs) scaled by `factor`, the epochs rounded up."""
    train, optim = config.train, config.optim
    changed = {"train.epochs": math.ceil(train.epochs * factor)}
    changed["optim.warmup_epochs"] = round(optim.warmup_epochs * factor, 3)
    if train.eval_every is not None:
        changed["train.eval_every"] = math.ceil(train.eval_every * factor)
    was = {"train.epochs": train.epochs, "optim.warmup_epochs": optim.warmup_epochs,
           "train.eval_every": train.eval_every}  # fmt: skip
    return tuple(f"{key}={value}" for key, value in changed.items() if value != was[key])


def _curve_run(
    request: CurveRequest, split: Split, method_name: str, whole: int, root: Path
) -> CurveRun:
    """The run of `method_name` on the subset of `split`, named as `harness run` names it."""
    method = get_method(method_name)
    named = variant_overrides(request.variant, method_name)
    overrides: tuple[str, ...] = ()
    if request.schedule == "steps":
        overrides = steps_schedule(
            resolve_config(method, split, named), whole / len(split.subset.frames)
        )
    run_request = budgeted(request.run_request(method_name, root, split.subset, overrides))
    config = resolve_config(method, split, run_request.applied_overrides(), request.variant)
    if split.subset.part not in config.train.parts:
        raise ConfigError(
            f"--part {split.subset.part}: {method_name} trains on {', '.join(config.train.parts)}; "
            "a curve draws its subsets from a part the runs train on"
        )
    variant = derive_variant(method.default_config(split), config, request.variant,
                             method.options, run_request.rescale())  # fmt: skip
    return CurveRun(method_name, split.subset, overrides, variant, config.train.batch_size)


def run_curve(
    request: CurveRequest, spec: CurveSpec, runs: list[CurveRun], root: Path, out: Path,
    on_outcome=None, choose=(),
) -> list[Path]:  # fmt: skip
    """Train what the curve's `runs` (plan_curve's) are missing, smallest subsets first,
    then write the curve `spec` into `out`. Runs another process holds (a second curve
    sharing them) are waited for rather than drawn without."""
    require_clean_tree(request.allow_dirty)
    run_all([request.run_request(r.method, root, r.subset, r.overrides) for r in runs], on_outcome)
    records = load_records(request.results)
    if not records:
        raise HarnessError(f"{request.results}: no finished runs after the curve")
    check_choices(choose, records, request.results)  # a prefix that picks nothing was ignored
    with replaced_folder(out) as staging:  # the previous curve stays whole until the end
        return moved_into(write_curve(staging, records, spec, choose), staging, out)
