"""`harness run`: N repeats of one method on one split, each stored as a run record.

The seed of repeat r is derived from (base seed, method, split, r), so adding a method
or a repeat never changes another run's seed. Runs belong to a run set (method, split,
variant, digest of config + split content + data fingerprint; harness/run/identity.py), one
folder per run set. Finished runs are skipped on rerun; a run whose folder another
process holds is left to it. Under several processes rank 0 decides and tells the others.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

from harness import __version__
from harness.config import RunConfig
from harness.data.dataset import part_frames
from harness.data.inventory import labelled_points, scan_problems
from harness.data.readers import laser_row_datasets, reader_for
from harness.data.splits import Split, load_split
from harness.errors import ConfigError, DataError, HarnessError
from harness.names import sanitise
from harness.run.identity import RunIdentity, data_fingerprint, derive_variant, identify
from harness.run.records import (
    LOCK,
    RECORD,
    RunLock,
    ensure_writable,
    remove_orphaned_temporaries,
    run_dir,
    write_record,
)
from harness.seeding import derive_seed
from harness.train.engine import (
    SELECTION_PART,
    Distributed,
    resolve_device,
    scored_parts,
    train_and_evaluate,
)
from harness.train.method import Method, get_method, resolve_config
from harness.train.metrics import summarise
from harness.variants import variant_overrides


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


def default_cache_dir() -> Path:
    if os.environ.get("HARNESS_CACHE"):
        return Path(os.environ["HARNESS_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "harness"


def toy_root(split: Split, cache_dir: Path, progress: bool = True) -> Path:
    """The simulated dataset of a toy split, generated on first use into the cache."""
    import hashlib
    import json
    import shutil

    from harness.data.toy import make_toy, toy_config

    config = toy_config(split.toy)
    key = hashlib.sha256(json.dumps(split.toy, sort_keys=True).encode()).hexdigest()[:10]
    root = cache_dir / "toy" / f"{sanitise(split.name)}-{key}"
    if (root / "toy.json").is_file():
        print(f"using the {split.name} dataset in {root}", file=sys.stderr)
        return root
    staging = root.with_name(root.name + f".partial-{os.getpid()}")
    shutil.rmtree(staging, ignore_errors=True)
    print(f"generating the {split.name} dataset into {root}", file=sys.stderr)
    try:
        make_toy(staging, config, progress=progress)
    except BaseException:  # never leave a half-generated dataset behind
        shutil.rmtree(staging, ignore_errors=True)
        raise
    try:
        staging.rename(root)
    except OSError:  # another process finished first: use its copy
        shutil.rmtree(staging, ignore_errors=True)
    return root


def prepare(request: RunRequest) -> tuple[Method, Split, RunConfig, Path, torch.device]:
    """Resolve everything and check the inputs before any work starts."""
    method = get_method(request.method)
    split = load_split(request.split)
    config = resolve_config(
        method, split, variant_overrides(request.variant) + list(request.overrides)
    )
    device = resolve_device(request.device)
    if device.type == "cuda" and Distributed.current().world > 1:
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    cache = request.cache_dir or default_cache_dir()
    if request.root is None:
        if split.toy is None:
            raise HarnessError(
                f"split {split.name} needs --root (the {split.dataset} dataset folder)"
            )
        root = toy_root(split, cache, request.progress)
    else:
        root = Path(request.root)
    check_laser_root(config, split)
    check_parts(split, root, config, request.eval_part)
    ensure_writable(request.results)
    ensure_writable(request.results / "runs", "runs folder of the results")  # where records go
    # The evaluation parts are first read after training: check their files now.
    for part in scored_parts(split):
        problems = scan_problems(split, root, part, config.data.laser_root, request.progress)
        if problems:
            more = (
                f" (and {len(problems) - 1} more, see `harness splits check`)"
                if len(problems) > 1
                else ""
            )
            raise HarnessError(f"part {part}: {problems[0]}{more}")
    return method, split, config, root, device


def check_parts(split: Split, root: Path, config: RunConfig, eval_part: str) -> None:
    """Refuse, before any training, what would give a silent zero or select on test."""
    requested = split.part(eval_part)
    if eval_part == "train" or not requested.labelled:
        what = "is the training part" if eval_part == "train" else "has no labels"
        raise HarnessError(
            f"--eval-part {eval_part}: part {eval_part} of split {split.name} {what}, so a run "
            f"cannot score it; predict it with `harness export --part {eval_part}` (and the "
            "official evaluation server)"
        )
    if config.train.trainval and config.train.checkpoint_policy == "best":
        raise ConfigError(
            "train.checkpoint_policy=best selects on val, which train.trainval=true trains on"
        )
    for part in config.train.parts:
        check_scan_count(split, part, part_frames(split, root, (part,)))
    if not scored_parts(split):
        raise ConfigError(f"split {split.name}: no labelled part besides train to score")
    reader = reader_for(split.dataset)
    for part in scored_parts(split):
        frames = part_frames(split, root, (part,))
        check_scan_count(split, part, frames)
        for sequence in sorted({f.sequence for f in frames}):
            labelled = set(reader.list_label_frames(root, sequence))
            missing = [
                f.frame for f in frames if f.sequence == sequence and f.frame not in labelled
            ]
            if missing:
                raise DataError(
                    Path(root) / sequence,
                    f"{len(missing)} scans of the labelled {part} part of split {split.name} have "
                    f"no label file (first: {missing[0]}); restore them, or mark the part "
                    "`labelled: false` in the split file",
                )


def run_identity(
    request: RunRequest, method: Method, split: Split, config: RunConfig, root: Path
) -> RunIdentity:
    """The run set of the request: its variant and the digest of config, split and data."""
    variant = derive_variant(method.default_config(split), config, request.variant)
    parts = config.train.parts
    parts += tuple(p for p in scored_parts(split) if p not in parts)
    return identify(method.name, split, config, variant, data_fingerprint(split, root, parts))


def check_laser_root(config: RunConfig, split: Split) -> None:
    """A laser root is used by a dataset with laser rows (PandaSet) alone, and must exist."""
    laser_root = config.data.laser_root
    if laser_root is None:
        return
    if not reader_for(split.dataset).laser_rows:
        raise HarnessError(
            f"data.laser_root={laser_root}: laser rows are read for "
            f"{' and '.join(laser_row_datasets())} only, split {split.name} is {split.dataset}"
        )
    if not Path(laser_root).is_dir():
        raise HarnessError(f"data.laser_root={laser_root}: no such folder")


def check_scan_count(split: Split, part: str, frames: list) -> None:
    expected = split.part(part).scans
    if expected is not None and len(frames) != expected:
        raise HarnessError(
            f"split {split.name}, part {part}: {len(frames)} scans on disk, the split expects "
            f"{expected} (see `harness splits check`)"
        )


def run_repeats(request: RunRequest, on_outcome=None) -> list[RepeatOutcome]:
    """Run every repeat not finished yet; `on_outcome` hears of each repeat as it ends."""
    from harness.run.tracking import make_sink

    method, split, config, root, device = prepare(request)
    sink = (
        make_sink(request.track, request.results, request.track_uri)
        if Distributed.current().main
        else None
    )
    cache = request.cache_dir or default_cache_dir()
    frames = part_frames(split, root, config.train.parts)
    # Read once for every repeat: which classes the training part has (the \xmark columns).
    train_points = labelled_points(split, root, [(f.sequence, f.frame) for f in frames])
    ddp = Distributed.current()
    # Computed once per run set (not per repeat), on rank 0, and shared.
    identity = ddp.decide(run_identity(request, method, split, config, root) if ddp.main else None)
    outcomes = []

    def report(outcome: RepeatOutcome) -> None:
        outcomes.append(outcome)
        if on_outcome:
            on_outcome(outcome)

    repeats = range(request.repeats) if request.only_repeat is None else [request.only_repeat]
    for repeat in repeats:
        seed = repeat_seed(request.base_seed, method.name, split.name, repeat)
        folder = run_dir(request.results, method.name, split.name, identity.folder, seed)
        with RunLock(folder / LOCK) as lock:
            # Rank 0 alone looks at the folder and takes the lock; every rank follows its
            # decision, so no rank trains a run the others skip.
            decision, note = ddp.decide(_decide(folder, lock) if ddp.main else None)
            record = None
            if decision == "run":
                if ddp.main:
                    remove_orphaned_temporaries(folder)
                record = run_one(
                    method, split, config, root, seed, repeat, folder, device, cache,
                    request, train_points, identity,
                )  # fmt: skip
        if sink is not None and record is not None:
            sink.log_run(record, folder)
        status = "finished" if decision == "run" else decision
        report(RepeatOutcome(repeat, seed, status, folder, record, note=note))
    return outcomes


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
    method: Method,
    split: Split,
    config: RunConfig,
    root: Path,
    seed: int,
    repeat: int,
    folder: Path,
    device: torch.device,
    cache: Path,
    request: RunRequest,
    train_points: np.ndarray,
    identity: RunIdentity,
) -> dict | None:
    ddp = Distributed.current()
    started = time.time()
    if method.runs_itself:
        from harness.run.external import run_external

        outcome = run_external(config, split, root, seed, folder, scored_parts(split))
    else:
        outcome = train_and_evaluate(
            method, split, root, config, seed, folder, device, cache, progress=request.progress
        )
    if not ddp.main:
        return None
    parts = {
        part: {
            **summarise(evaluation.confusion, split.classes, train_points),
            "confusion": evaluation.confusion.tolist(),
            "confusion_per_sequence": {s: cm.tolist() for s, cm in evaluation.per_sequence.items()},
            "eval_seconds": round(evaluation.seconds, 3),
        }
        for part, evaluation in outcome.evaluations.items()
    }
    selection = SELECTION_PART if SELECTION_PART in parts else next(iter(parts))
    headline = {k: v for k, v in parts[selection].items() if k != "eval_seconds"}
    record = {
        "method": method.name,
        "method_provenance": method.provenance(),
        "split": split.name,
        "dataset": split.dataset,
        "dataset_root": str(root),
        "variant": identity.variant,
        "run_set": identity.to_dict(),
        # The headline numbers (iou, miou_all, confusion, ...) are those of the part runs are
        # selected on; `parts` holds every labelled part, scored with the same weights.
        "eval_part": selection,
        "parts": parts,
        "repeat": repeat,
        "seed": seed,
        "base_seed": request.base_seed,
        "config": config.to_dict(),
        "config_hash": config.digest(),
        "overrides": variant_overrides(request.variant) + list(request.overrides),
        "classes": list(split.classes),
        **headline,
        "train_class_points": {n: int(v) for n, v in zip(split.classes, train_points)},
        "protocol": {
            "checkpoint_policy": outcome.checkpoint_policy,
            "best_epoch": outcome.best_epoch,
            "tta_votes": config.eval.tta_votes,
            "trainval": config.train.trainval,
            "total_batch_size": config.train.batch_size,
            "processes": ddp.world,
            "sync_batchnorm": ddp.world > 1 and device.type == "cuda",
            "mixed_precision": bool(config.train.amp and device.type == "cuda"),
            # True to what ran: prepare refuses a laser root that is missing or not PandaSet's.
            "range_image_rows": "laser_id" if config.data.laser_root else "elevation",
            "evaluated_points": "every original point (nearest kept point)",
        },
        # Relative to the run folder, so the results folder can move.
        "checkpoint": os.path.relpath(outcome.checkpoint, folder),
        "epochs": outcome.epochs,
        "resumed_from_epoch": outcome.resumed_from_epoch,
        "history": outcome.history,
        "timings": {
            "train_seconds": round(outcome.train_seconds, 3),
            "eval_seconds": round(sum(e.seconds for e in outcome.evaluations.values()), 3),
            "wall_seconds": round(time.time() - started, 3),
        },
        "environment": environment(device),
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "split_notes": list(split.notes),
    }
    write_record(folder, record)
    return record


def environment(device: torch.device) -> dict:
    import scipy

    env = {
        "harness_version": __version__,
        "git_commit": _git_commit(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "platform": platform.platform(),
        "device": str(device),
    }
    if device.type == "cuda":
        env["cuda_device"] = torch.cuda.get_device_name(device)
        env["cuda"] = torch.version.cuda
    return env


def _git_commit() -> str | None:
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=5,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("-dirty" if dirty else "")


def init_distributed_from_env(device_name: str) -> None:
    """Join the process group torchrun describes in the environment (no-op otherwise)."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1 or dist.is_initialized():
        return
    backend = "nccl" if device_name.startswith("cuda") else "gloo"
    if backend == "nccl":
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
    dist.init_process_group(backend=backend)
