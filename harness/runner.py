"""`harness run`: N repeats of one method on one split, each stored as a run record.

The seed of repeat r is derived from (base seed, method, split, r), so adding a method
or a repeat never changes another run's seed. Finished runs are skipped on rerun; a
run whose folder another process holds is left to it.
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
from harness.dataset import part_frames
from harness.engine import Distributed, resolve_device, train_and_evaluate
from harness.errors import HarnessError
from harness.inventory import labelled_points, scan_problems
from harness.method import Method, get_method, resolve_config
from harness.metrics import summarise
from harness.records import (
    LOCK,
    RECORD,
    RunLock,
    ensure_writable,
    remove_orphaned_temporaries,
    run_dir,
    write_record,
)
from harness.seeding import derive_seed
from harness.splits import Split, load_split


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
    eval_part: str = "val"
    track: str | None = None  # optional tracking sink: mlflow or tensorboard
    track_uri: str | None = None
    only_repeat: int | None = None  # one repeat of the N (a task of a job array)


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
    root = cache_dir / "toy" / f"{split.name}-{key}"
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
    config = resolve_config(method, split, request.overrides)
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
    for part in ("train", request.eval_part) + (("val",) if config.train.trainval else ()):
        check_scan_count(split, part, part_frames(split, root, (part,)))
    ensure_writable(request.results)
    ensure_writable(request.results / "runs", "runs folder of the results")  # where records go
    # The evaluation part is first read after training: check its files now.
    problems = scan_problems(
        split, root, request.eval_part, config.data.laser_root, request.progress
    )
    if problems:
        more = (
            f" (and {len(problems) - 1} more, see `harness splits check`)"
            if len(problems) > 1
            else ""
        )
        raise HarnessError(f"part {request.eval_part}: {problems[0]}{more}")
    return method, split, config, root, device


def check_laser_root(config: RunConfig, split: Split) -> None:
    """A laser root is used by PandaSet alone, and must exist."""
    laser_root = config.data.laser_root
    if laser_root is None:
        return
    if split.dataset != "pandaset":
        raise HarnessError(
            f"data.laser_root={laser_root}: laser rows are read for PandaSet only, "
            f"split {split.name} is {split.dataset}"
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
    from harness.tracking import make_sink

    method, split, config, root, device = prepare(request)
    sink = (
        make_sink(request.track, request.results, request.track_uri)
        if Distributed.current().main
        else None
    )
    cache = request.cache_dir or default_cache_dir()
    train_parts = ("train", "val") if config.train.trainval else ("train",)
    frames = part_frames(split, root, train_parts)
    # Read once for every repeat: which classes the training part has (the \xmark columns).
    train_points = labelled_points(split, root, [(f.sequence, f.frame) for f in frames])
    outcomes = []

    def report(outcome: RepeatOutcome) -> None:
        outcomes.append(outcome)
        if on_outcome:
            on_outcome(outcome)

    repeats = range(request.repeats) if request.only_repeat is None else [request.only_repeat]
    for repeat in repeats:
        seed = repeat_seed(request.base_seed, method.name, split.name, repeat)
        folder = run_dir(
            request.results, method.name, split.name, config.digest(), seed, request.eval_part
        )
        if (folder / RECORD).is_file():
            report(RepeatOutcome(repeat, seed, "skipped", folder))
            continue
        with RunLock(folder / LOCK) as lock:
            if Distributed.current().main and not lock.acquire():
                report(RepeatOutcome(repeat, seed, "busy", folder, note=lock.holder))
                continue
            if (folder / RECORD).is_file():  # finished between the first look and the lock
                report(
                    RepeatOutcome(
                        repeat, seed, "skipped", folder, note="finished by another process"
                    )
                )
                continue
            if Distributed.current().main:
                remove_orphaned_temporaries(folder)
            record = run_one(
                method,
                split,
                config,
                root,
                seed,
                repeat,
                folder,
                device,
                cache,
                request,
                train_points,
            )
        if sink is not None and record is not None:
            sink.log_run(record, folder)
        report(RepeatOutcome(repeat, seed, "finished", folder, record))
    return outcomes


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
) -> dict | None:
    ddp = Distributed.current()
    started = time.time()
    if method.runs_itself:
        from harness.external import run_external

        outcome = run_external(config, split, root, seed, folder, request.eval_part)
    else:
        outcome = train_and_evaluate(
            method, split, root, config, seed, folder, device, cache,
            progress=request.progress, eval_part=request.eval_part,
        )  # fmt: skip
    if not ddp.main:
        return None
    summary = summarise(outcome.evaluation.confusion, split.classes, train_points)
    record = {
        "method": method.name,
        "method_provenance": method.provenance(),
        "split": split.name,
        "dataset": split.dataset,
        "dataset_root": str(root),
        "eval_part": request.eval_part,
        "repeat": repeat,
        "seed": seed,
        "base_seed": request.base_seed,
        "config": config.to_dict(),
        "config_hash": config.digest(),
        "overrides": list(request.overrides),
        "classes": list(split.classes),
        **summary,
        "train_class_points": {n: int(v) for n, v in zip(split.classes, train_points)},
        "confusion": outcome.evaluation.confusion.tolist(),
        "confusion_per_sequence": {
            s: cm.tolist() for s, cm in outcome.evaluation.per_sequence.items()
        },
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
            "eval_seconds": round(outcome.evaluation.seconds, 3),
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
