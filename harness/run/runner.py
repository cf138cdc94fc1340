"""`harness run`: N repeats of one method on one split, each stored as a run record.

Owns the repeat loop: resolve and check the request once (prepare, harness/run/preflight.py),
then per repeat derive its seed and folder, take the folder's lock, skip what is finished or
held, train, and store the record (built by harness/run/schema.py). The seed of repeat r is
derived from (base seed, method, split, r), so adding a method or a repeat never changes
another run's seed. Runs belong to a run set (method, split, variant, digest of config, split
content, data content, execution and code; harness/run/identity.py), one folder per run set. Finished runs
are skipped on rerun; a run whose folder another process holds is left to it. Under several
processes (harness/train/distributed.py) rank 0 decides and tells the others.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import torch

from harness.budget import Budget, budget_overrides, parse_budget
from harness.compiled import generic_kernels
from harness.config import RunConfig
from harness.data.cache import default_cache_dir, toy_root
from harness.data.dataset import part_frames
from harness.data.inventory import labelled_points
from harness.data.readers import reader_for
from harness.data.splits import Split, Subset, load_split
from harness.data.subsets import with_subset
from harness.errors import ConfigError, HarnessError
from harness.numerics import configure_torch, nondeterministic_alerts
from harness.run.code_digest import code_digest, modules_of
from harness.run.external import run_external
from harness.run.identity import (
    RunIdentity,
    data_fingerprint,
    derive_variant,
    execution,
    identify,
)
from harness.run.locks import RunLock
from harness.run.preflight import check_laser_root, check_parts, check_request, check_scans
from harness.run.provenance import environment
from harness.run.records import (
    LOCK,
    RECORD,
    ensure_writable,
    remove_orphaned_temporaries,
    run_dir,
    write_record,
)
from harness.run.schema import RunSetFacts, build_record
from harness.run.tracking import make_sink
from harness.run.tuning import tuned
from harness.seeding import derive_seed
from harness.train.distributed import Distributed, init_distributed_from_env, local_device
from harness.train.engine import (
    TrainingOutcome,
    resolve_device,
    scored_parts,
    train_and_evaluate,
)
from harness.train.method import Method, get_method, resolve_config
from harness.variants import family_budget, variant_overrides


@dataclass
class RunRequest:
    method: str
    split: str
    root: Path | None
    results: Path
    repeats: int = 1
    base_seed: int = 0
    overrides: list[str] = field(default_factory=list)
    device: str = "cpu"
    progress: bool = True
    cache_dir: Path | None = None
    eval_part: str = "val"  # the part whose score is printed (every labelled part is scored)
    track: str | None = None  # optional tracking sink: mlflow or tensorboard
    track_uri: str | None = None
    only_repeat: int | None = None  # one repeat of the N (a task of a job array)
    variant: str | None = None  # a named variant of harness/variants.yaml (--variant)
    allow_dirty: bool = False  # reproduce --allow-dirty: the checkout had uncommitted changes
    subset: Subset | None = None  # a label-efficiency curve's draw of the training part
    budget: Budget | None = None  # --budget: the same optimiser steps for every method
    budget_scans: int | None = None  # the training scans the budget was resolved on (budgeted)
    budget_assignments: tuple[str, ...] = ()  # what the budget sets (budgeted)
    tuning: Path | None = None  # --tuning: a folder of `harness tune` files (harness/run/tune.py)
    tuning_assignments: tuple[str, ...] = ()  # what the tuning chose (budgeted)
    tuning_reference: dict | None = None  # the tuning file the records name (budgeted)

    def applied_overrides(self) -> list[str]:
        """The variant's overrides, the user's (--set), the tuning's choice, then the
        budget's: later ones win."""
        named = variant_overrides(self.variant, self.method)
        chosen = list(self.tuning_assignments)
        return named + list(self.overrides) + chosen + list(self.budget_assignments)

    def rescale(self):
        """The budget as a function of a configuration (derive_variant's), or None."""
        if self.budget is None or self.budget_scans is None:
            return None
        budget, scans = self.budget, self.budget_scans
        return lambda config: budget_overrides(config, budget, scans)

    def cache(self) -> Path:
        return self.cache_dir or default_cache_dir()


@dataclass
class RepeatOutcome:
    repeat: int
    seed: int
    status: str  # finished | skipped (already finished) | busy (another process holds it)
    folder: Path
    record: dict | None = None
    note: str = ""  # who holds a busy run, or that another process finished it


def repeat_seed(base_seed: int, method: str, split: str, repeat: int) -> int:
    return derive_seed(base_seed, method, split, repeat)


def with_family_budget(request: RunRequest) -> RunRequest:
    """The request with its variant family's budget, where it names one and --budget none."""
    family = family_budget(request.variant)
    if request.budget is not None or family is None:
        return request
    return replace(request, budget=parse_budget(family, f"--variant {request.variant}:"))


def budgeted(request: RunRequest) -> RunRequest:
    """The request with its tuning's choice read and its budget resolved on the training
    part it trains on (the same request where it has neither, or where they are resolved)."""
    request = with_family_budget(request)
    if request.tuning is not None and request.tuning_reference is None:
        chosen, reference = tuned(request)
        keys = {a.partition("=")[0] for a in chosen}
        clash = [a for a in request.overrides if a.partition("=")[0].strip() in keys]
        if clash:
            raise ConfigError(f"--set {clash[0]} and --tuning {request.tuning}: one or the other")
        request = replace(request, tuning_assignments=tuple(chosen), tuning_reference=reference)
    if request.budget is None or request.budget_scans is not None:
        return request
    method, split = get_method(request.method), load_split(request.split)
    if request.subset is not None:
        split = with_subset(split, request.subset)
    config = resolve_config(method, split, request.applied_overrides(), request.variant)
    scans = len(part_frames(split, data_root(request, split), config.train.parts))
    assignments = tuple(budget_overrides(config, request.budget, scans))
    return replace(request, budget_scans=scans, budget_assignments=assignments)


def prepare(request: RunRequest) -> tuple[Method, Split, RunConfig, Path, torch.device]:
    """Resolve everything and check the inputs before any work starts."""
    # Read here, not first by a kernel: on a GPU no kernel reads it, and the record's
    # environment would refuse a bad value only after the whole training.
    generic_kernels()
    configure_torch(request.device.split(":")[0])
    method = get_method(request.method)
    split = load_split(request.split)
    if request.subset is not None:
        split = with_subset(split, request.subset)
    config = resolve_config(method, split, request.applied_overrides(), request.variant)
    device = local_device(resolve_device(request.device))
    root = data_root(request, split)
    check_laser_root(config, split)
    check_request(split, config, request.eval_part)
    check_parts(split, root, config, request.cache())
    ensure_writable(request.results)
    ensure_writable(request.results / "runs", "runs folder of the results")  # where records go
    check_scans(split, root, config, request.progress)
    return method, split, config, root, device


def data_root(request: RunRequest, split: Split) -> Path:
    """--root, or for a simulated split its dataset in the cache (generated on first use)."""
    if request.root is not None:
        return Path(request.root)
    if split.toy is None:
        raise HarnessError(f"split {split.name} needs --root (the {split.dataset} dataset folder)")
    return toy_root(split, request.cache(), request.progress)


def run_identity(
    request: RunRequest,
    method: Method,
    split: Split,
    config: RunConfig,
    root: Path,
    device: torch.device,
) -> RunIdentity:
    """The run set of the request: its variant and the digest of config, split, data content,
    execution (device, precision, processes) and code."""
    variant = derive_variant(
        method.default_config(split), config, request.variant, method.options, request.rescale()
    )
    parts = config.train.parts
    parts += tuple(p for p in scored_parts(split) if p not in parts)
    data = data_fingerprint(split, root, parts, request.cache(), config.data.laser_root)
    world = Distributed.current().world
    how = execution(device.type, config.train.amp, world, method.execution(config, device.type))
    code = code_digest(modules_of(type(method), reader_for(split.dataset).read_scan))
    return identify(method.name, split, config, variant, data, how, code)


def run_repeats(request: RunRequest, on_outcome=None) -> list[RepeatOutcome]:
    """Run every repeat not finished yet; `on_outcome` hears of each repeat as it ends.

    Joins the process group the environment describes (torchrun), if any, first."""
    init_distributed_from_env(request.device)
    request = budgeted(request)
    method, split, config, root, device = prepare(request)
    main = Distributed.current().main
    sink = make_sink(request.track, request.results, request.track_uri) if main else None
    facts = run_set_facts(request, method, split, config, root, device)
    repeats = range(request.repeats) if request.only_repeat is None else [request.only_repeat]
    outcomes = []
    for repeat in repeats:
        outcome = run_repeat(facts, request, repeat)
        if sink is not None and outcome.record is not None:
            sink.log_run(outcome.record, outcome.folder)
        outcomes.append(outcome)
        if on_outcome:
            on_outcome(outcome)
    return outcomes


def run_set_facts(
    request: RunRequest,
    method: Method,
    split: Split,
    config: RunConfig,
    root: Path,
    device: torch.device,
) -> RunSetFacts:
    """What every repeat shares, computed once: the training points per class (the \\xmark
    columns) and the run set, decided on rank 0 and shared."""
    frames = part_frames(split, root, config.train.parts)
    train_points = labelled_points(split, root, [(f.sequence, f.frame) for f in frames])
    ddp = Distributed.current()
    identity = ddp.decide(
        run_identity(request, method, split, config, root, device) if ddp.main else None
    )
    return RunSetFacts(
        method, split, root, config, identity, request.applied_overrides(), request.base_seed,
        train_points, device, request.tuning_reference,
    )  # fmt: skip


def run_repeat(facts: RunSetFacts, request: RunRequest, repeat: int) -> RepeatOutcome:
    """One repeat: skipped when finished, left alone when another process holds it, else run."""
    ddp = Distributed.current()
    method, split = facts.method.name, facts.split.name
    seed = repeat_seed(request.base_seed, method, split, repeat)
    folder = run_dir(request.results, method, split, facts.identity.folder, seed)
    record = None
    with RunLock(folder / LOCK) as lock:
        # Rank 0 alone looks at the folder and takes the lock; every rank follows its
        # decision, so no rank trains a run the others skip.
        decision, note = ddp.decide(_decide(folder, lock) if ddp.main else None)
        if decision == "run":
            if ddp.main:
                remove_orphaned_temporaries(folder)
            record = run_one(facts, request, repeat, seed, folder)
    status = "finished" if decision == "run" else decision
    return RepeatOutcome(repeat, seed, status, folder, record, note=note)


def _decide(folder: Path, lock: RunLock) -> tuple[str, str]:
    """(status, note): skipped (finished), busy (another process holds it) or run (this
    process holds it)."""
    if (folder / RECORD).is_file():
        return "skipped", ""
    if not lock.acquire():
        return "busy", lock.holder
    # Another process may have finished it between the look and the lock.
    if (folder / RECORD).is_file():
        return "skipped", "finished by another process"
    return "run", ""


def run_one(
    facts: RunSetFacts, request: RunRequest, repeat: int, seed: int, folder: Path
) -> dict | None:
    """Train and score one repeat; rank 0 writes its record (the other ranks return None)."""
    ddp = Distributed.current()
    started = time.time()
    with nondeterministic_alerts() as alerts:
        outcome = train(facts, request, seed, folder)
    if not ddp.main:
        return None
    ops = (*nondeterministic(facts), *alerts)
    env = {**environment(facts.device, ops), "allow_dirty": request.allow_dirty}
    record = build_record(
        facts, repeat, seed, folder, outcome, ddp.world, time.time() - started, env
    )
    write_record(folder, record)
    return record


def nondeterministic(facts: RunSetFacts) -> tuple[str, ...]:
    """What of the run has no deterministic form on its device, known before it runs: a
    sparse-convolution library's scatter on a GPU adds with atomics, in whatever order the
    threads arrive. torch's own such operations are those it warns about as they run."""
    backend = facts.identity.execution.get("sparse_backend")
    if facts.device.type == "cuda" and backend:
        return (f"{backend} sparse convolution (atomic adds)",)
    return ()


def train(facts: RunSetFacts, request: RunRequest, seed: int, folder: Path) -> TrainingOutcome:
    """The harness's engine, or for an external method the user's own commands."""
    if facts.method.runs_itself:
        return run_external(
            facts.config, facts.split, facts.root, seed, folder, scored_parts(facts.split)
        )
    return train_and_evaluate(
        facts.method, facts.split, facts.root, facts.config, seed, folder, facts.device,
        request.cache(), progress=request.progress,
    )  # fmt: skip
