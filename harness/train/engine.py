"""Train and evaluate one run: the same loop for every method (SPEC sections 5-6).

The engine owns the optimiser, schedule, mixed precision, checkpoints, resume and the
metric; a method provides the model and its input pipeline (harness/train/pipeline.py:
its samples, batches, forward and loss). Under torchrun each rank trains on
its share of every batch (DistributedDataParallel, SyncBatchNorm), confusion matrices
are summed over ranks and only rank 0 writes.
"""

from __future__ import annotations

import functools
import io
import itertools
import math
import os
import pickle
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Sampler
from tqdm import tqdm

from harness import atomic
from harness.config import (  # checkpoints are chosen on SELECTION_PART, never on test
    SELECTION_PART,
    TUNING_PART,
    RunConfig,
    config_digest,
)
from harness.data.dataset import (
    EvaluationSet,
    TrainingSet,
    keep_items,
    part_frames,
    training_bank,
)
from harness.data.preprocess import warm_up
from harness.data.splits import Split
from harness.errors import ConfigError, DataError, HarnessError
from harness.seeding import derive_seed, seed_everything, worker_init
from harness.train.distance import BINS as DISTANCE_BINS
from harness.train.distance import distance_confusions
from harness.train.distributed import Distributed
from harness.train.method import Method, check_logits, check_model_size
from harness.train.metrics import confusion_matrix, iou_per_class, miou_all_from_ious
from harness.train.outputs import Boundary, method_origin

LAST = "last.pt"
BEST = "best.pt"


# OneCycle's start: the peak / 25 (FRNet's div_factor); its end is optim.final_lr.
ONECYCLE_START_DIV = 25.0


def _cosine(start: float, end: float, progress: float) -> float:
    """From `start` (progress 0) to `end` (progress 1) along half a cosine."""
    return end + (start - end) * 0.5 * (1.0 + math.cos(math.pi * min(max(progress, 0.0), 1.0)))


def lr_factor(
    step: int, warmup_steps: int, total_steps: int, base_lr: float, final_lr: float,
    schedule: str = "warmup-cosine",
) -> float:  # fmt: skip
    """Multiplier of the base learning rate at optimiser step `step` (0-based).

    warmup-cosine: linear warm-up from 0 over `warmup_steps`, then cosine from base_lr down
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
        return step / warmup_steps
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


def epoch_seed(seed: int, rank: int, epoch: int) -> int:
    """The torch seed of one rank's epoch (its DropPath masks). Derived, not carried in
    the checkpoint: a resumed run draws what the uninterrupted one drew on every rank,
    whereas a saved state is one rank's (the rank that writes)."""
    return derive_seed(seed, "rank", rank, "epoch", epoch)


def epoch_order(size: int, seed: int, epoch: int, rank: int = 0, world: int = 1) -> list[int]:
    """This rank's shuffled item indices for one epoch (equal shares, the tail dropped)."""
    order = np.random.default_rng([seed, epoch, 2**31 - 1]).permutation(size)
    share = size // world
    return order[rank * share : (rank + 1) * share].tolist()


def epoch_batches(
    size: int, seed: int, epoch: int, batch: int, rank: int = 0, world: int = 1
) -> list[list[int]]:
    """This rank's batches of one epoch: full batches of its share, the tail dropped, or
    one short batch when the share is smaller than a batch."""
    order = epoch_order(size, seed, epoch, rank, world)
    if len(order) < batch:
        return [order] if order else []
    return [order[i : i + batch] for i in range(0, len(order) - batch + 1, batch)]


class _ListSampler(Sampler):
    def __init__(self, indices: list[int]):
        self.indices = indices

    def __iter__(self):
        return iter(self.indices)

    def __len__(self) -> int:
        return len(self.indices)


@dataclass
class Evaluation:
    confusion: np.ndarray  # (K, K) int64 over the whole part
    per_sequence: dict[str, np.ndarray]
    seconds: float
    per_distance: np.ndarray  # (bins, K, K) int64, harness/train/distance.py's bins

    @property
    def miou_all(self) -> float:
        return 100 * miou_all_from_ious(iou_per_class(self.confusion))


@dataclass
class TrainingOutcome:
    evaluations: dict[str, Evaluation]  # every labelled part, the checkpoint the policy names
    checkpoint: str
    checkpoint_policy: str
    epochs: int
    resumed_from_epoch: int | None
    best_epoch: int | None
    history: list[dict] = field(default_factory=list)
    train_seconds: float = 0.0
    train_points: np.ndarray | None = None  # labelled training points per class

    @property
    def evaluation(self) -> Evaluation:
        """The selection part's (validation) evaluation."""
        return self.evaluations.get(SELECTION_PART) or next(iter(self.evaluations.values()))


def resolve_device(name: str) -> torch.device:
    if name == "cpu":
        return torch.device("cpu")
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise HarnessError(f"--device {name}: no CUDA device is available on this machine")
        device = torch.device(name)
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise HarnessError(
                f"--device {name}: only {torch.cuda.device_count()} CUDA devices are visible"
            )
        return device
    raise HarnessError(f"--device {name}: expected cpu, cuda or cuda:N")


def loader_workers(config: RunConfig, device: torch.device, training: bool = True) -> int:
    """Loader processes: train.num_workers, or when it is unset one beside a CPU model in
    training and up to four beside a GPU. On a CPU the model's threads take every core, so
    its worker runs at the lowest priority on the cycles they leave idle (2 cores, toy 3PNet
    run: 1 worker at normal priority cost 7-13 s a run, at the lowest priority it saved
    2-10 s); scoring, with no augmentation to hide, stays in-process there (starting and
    stopping a worker took 0.5-0.8 s, more than the 8 toy validation scans it overlapped)."""
    if config.train.num_workers is not None:
        return config.train.num_workers
    cores = os.cpu_count() or 1
    if device.type == "cpu":
        return 1 if training and cores > 1 else 0
    return max(1, min(4, cores - 1))


def _worker_init(worker_id: int, lowest_priority: bool) -> None:
    worker_init(worker_id)
    if lowest_priority:
        os.nice(19)


def _loader_options(config: RunConfig, device: torch.device, training: bool) -> dict:
    """DataLoader settings shared by training and scoring."""
    workers = loader_workers(config, device, training)
    if workers:
        warm_up()  # the workers fork with the compiled preprocessing loops in them
    return {
        "num_workers": workers,
        "worker_init_fn": functools.partial(_worker_init, lowest_priority=device.type == "cpu"),
    }


def scored_parts(split: Split) -> tuple[str, ...]:
    """Every labelled part but train and the tuning part, in the split's order: each is
    scored with the same weights."""
    skipped = ("train", TUNING_PART)
    return tuple(n for n, part in split.parts.items() if n not in skipped and part.labelled)


def train_and_evaluate(
    method: Method,
    split: Split,
    root: str | Path,
    config: RunConfig,
    seed: int,
    run_dir: Path,
    device: torch.device,
    cache_dir: Path,
    progress: bool = True,
    stop_after_epoch: int | None = None,
) -> TrainingOutcome:
    """Train (resuming from run_dir/last.pt when present), then score every labelled part.

    Policy `best` validates every `eval_every` epochs (every epoch by default) and keeps the
    best weights on validation; policy `last` validates only every `eval_every` epochs when
    it is set. Either way the final weights are scored once per part, and a validation
    score already computed for those weights is reused, never recomputed.
    `stop_after_epoch` ends training early without evaluating (tests of resume)."""
    training = Training.build(method, split, root, config, seed, device, cache_dir)
    training.check_scoring()
    training.resume(run_dir / LAST)
    training.fit(run_dir, progress, stop_after_epoch)
    return training.score(run_dir, progress)


@dataclass
class Optimisation:
    """AdamW or SGD, the warm-up + cosine schedule and the mixed-precision loss scaler."""

    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LambdaLR
    scaler: torch.amp.GradScaler

    @classmethod
    def create(cls, model, config: RunConfig, steps_per_epoch: int, device) -> Optimisation:
        o = config.optim
        if o.optimizer == "sgd":
            optimizer = torch.optim.SGD(model.parameters(), lr=o.lr, momentum=o.momentum,
                                        nesterov=o.nesterov, weight_decay=o.weight_decay)  # fmt: skip
        else:
            optimizer = torch.optim.AdamW(
                model.parameters(), lr=o.lr, weight_decay=o.weight_decay, eps=o.eps
            )
        total_steps = planned_steps(config, steps_per_epoch)
        warmup_steps = int(round(config.optim.warmup_epochs * steps_per_epoch))
        scheduler = torch.optim.lr_scheduler.LambdaLR(
            optimizer,
            lambda step: lr_factor(step, warmup_steps, total_steps, o.lr, o.final_lr, o.schedule),
        )
        scaler = torch.amp.GradScaler("cuda", enabled=config.train.amp and device.type == "cuda")
        return cls(optimizer, scheduler, scaler)

    def step(self, loss: torch.Tensor) -> None:
        """One optimiser step on `loss` (scaled under mixed precision), then the schedule's.
        Non-finite gradients stop the run; under mixed precision they are the scaler's
        overflow signal (it skips the step and lowers the scale), so there only the loss is
        checked."""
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


def _fresh_state() -> dict:
    """What a checkpoint carries besides weights and optimiser: where training stands."""
    return {"epoch": 0, "history": [], "best_miou": -1.0, "best_epoch": None, "train_seconds": 0.0}


@dataclass
class Training:
    """One run's training, in the steps train_and_evaluate takes: build, resume, fit, score."""

    config: RunConfig
    seed: int
    device: torch.device
    ddp: Distributed
    model: torch.nn.Module
    optimisation: Optimisation
    train_set: TrainingSet
    eval_sets: dict[str, EvaluationSet]  # every scored part, in the split's order
    validate_every: int | None  # validation cadence during training (None: never)
    state: dict = field(default_factory=_fresh_state)
    resumed_from: int | None = None
    method: str = "?"  # as method_origin gives it
    logits_checked: bool = False  # the method boundary's check, once per run

    @classmethod
    def build(cls, method, split, root, config, seed, device, cache_dir) -> Training:
        """Data, model and optimiser, every input checked before any training."""
        ddp = Distributed.current()
        if config.train.batch_size % ddp.world:
            raise ConfigError(
                f"train.batch_size={config.train.batch_size} does not split over {ddp.world} processes"
            )
        parts = scored_parts(split)
        policy = config.train.checkpoint_policy
        if policy == "best" and SELECTION_PART not in parts:
            raise ConfigError(
                f"train.checkpoint_policy=best: split {split.name} has no labelled {SELECTION_PART} part to select on"
            )
        seed_everything(seed)  # identical initial weights on every rank
        pipeline = method.pipeline(config, split)
        train_set = _training_set(split, root, config, seed, pipeline, cache_dir)
        model = _model(method, split, config, device, ddp)
        per_rank_batch = config.train.batch_size // ddp.world
        steps_per_epoch = max(len(train_set) // ddp.world // per_rank_batch, 1)
        eval_sets = {
            part: EvaluationSet(split, root, part_frames(split, root, (part,)), pipeline,
                                config.eval.tta_votes, seed, config.data.laser_root)
            for part in parts
        }  # fmt: skip
        every = config.train.eval_every or (1 if policy == "best" else None)
        return cls(
            config, seed, device, ddp, model,
            Optimisation.create(model, config, steps_per_epoch, device), train_set, eval_sets,
            every if SELECTION_PART in eval_sets else None,  # nothing to validate on otherwise
            method=method_origin(method.name),
        )  # fmt: skip

    @property
    def policy(self) -> str:
        return self.config.train.checkpoint_policy

    def resume(self, last_path: Path) -> None:
        """Continue from `last_path` when it exists (weights, optimiser, epoch). No random
        state is restored: each epoch seeds its own (`epoch_seed`)."""
        if not last_path.is_file():
            return
        checkpoint = load_checkpoint(last_path, self.device)
        # The digest leaves out bookkeeping fields (num_workers), which may change on resume.
        if checkpoint["config_hash"] != config_digest(self.config):
            raise HarnessError(
                f"{last_path}: checkpoint of another configuration; move it away to start afresh"
            )
        _unwrap(self.model).load_state_dict(checkpoint["model"])
        self.optimisation.load_state_dict(checkpoint)
        self.state = checkpoint["state"]
        self.resumed_from = self.state["epoch"]

    def fit(self, run_dir: Path, progress: bool, stop_after_epoch: int | None = None) -> None:
        """Every epoch not trained yet: train, validate when due, checkpoint."""
        epochs = self.config.train.epochs
        for epoch, steps, batches in self._epochs():
            start = time.perf_counter()
            loss = self._train_epoch(epoch, steps, batches, progress and self.ddp.main)
            seconds = time.perf_counter() - start
            self.state["train_seconds"] += seconds
            entry = {
                "epoch": epoch,
                "loss": loss,
                "lr": self.optimisation.lr,
                "seconds": round(seconds, 3),
            }
            if self._validation_due(epoch):
                self._validate(epoch, entry, run_dir / BEST)
            self.state["epoch"] = epoch
            self.state["history"].append(entry)
            if self.ddp.main:
                _save(run_dir / LAST, self.model, self.optimisation, self.state, self.config)
                if progress:
                    tqdm.write(_epoch_line(entry, epochs))
            self.ddp.barrier()
            if stop_after_epoch is not None and stop_after_epoch <= epoch < epochs:
                raise TrainingInterrupted(epoch)

    def _train_epoch(self, epoch: int, steps: int, batches, progress: bool) -> float:
        """One pass over the `steps` batches of `batches`; the mean training loss."""
        self.model.train()
        torch.manual_seed(epoch_seed(self.seed, self.ddp.rank, epoch))
        amp = self.optimisation.scaler.is_enabled()
        total, count = 0.0, 0
        bar = tqdm(batches, total=steps, desc=f"epoch {epoch}/{self.config.train.epochs}",
                   unit="batch", disable=not progress, leave=False)  # fmt: skip
        pipeline = self.train_set.pipeline
        for batch in bar:
            batch = batch.to(self.device, non_blocking=True)
            with torch.autocast(device_type=self.device.type, dtype=torch.float16, enabled=amp):
                output = pipeline.forward(self.model, batch)
            logits = pipeline.logits(output)
            if not self.logits_checked:
                classes = len(self.train_set.split.classes)
                check_logits(logits, self.method, (*batch.labels.shape[:1], classes,
                                                   batch.labels.shape[1]))  # fmt: skip
                Boundary(self.method, classes).training_labels(batch.labels, logits.shape)
                self.logits_checked = True
            loss = pipeline.loss(output, batch)
            value = float(loss.detach())  # read for the progress bar anyway: the check is free
            if not math.isfinite(value):
                finite = bool(torch.isfinite(logits).all())
                raise TrainingDiverged(
                    self.optimisation.steps_done + 1,
                    f"loss is {value}" + ("" if finite else " (the logits hold non-finite values)"),
                )
            self.optimisation.step(loss)
            total += value
            count += 1
            bar.set_postfix(loss=f"{total / count:.4f}", lr=f"{self.optimisation.lr:.2e}")
        return round(total / max(count, 1), 6)

    def _epochs(self):
        """(epoch, number of batches, its batches) for every epoch after the one training
        stands at. One loader serves them all: its workers stay up and prepare the next
        epoch's first batches while this one is validated and checkpointed. Its own
        generator seeds the workers, so loading never draws from the model's random state."""
        epochs = range(self.state["epoch"] + 1, self.config.train.epochs + 1)
        per_rank_batch = self.config.train.batch_size // self.ddp.world
        plan = {
            epoch: epoch_batches(len(self.train_set), self.seed, epoch, per_rank_batch,
                                 self.ddp.rank, self.ddp.world)
            for epoch in epochs
        }  # fmt: skip
        if self.config.train.steps is not None:  # a budget ends inside its last epoch
            for epoch in epochs:
                left = self.config.train.steps - (epoch - 1) * len(plan[epoch])
                plan[epoch] = plan[epoch][: max(left, 0)]
        loader = DataLoader(
            self.train_set,
            batch_sampler=[
                [(epoch, i) for i in batch] for epoch in epochs for batch in plan[epoch]
            ],
            collate_fn=self.train_set.pipeline.collate,
            generator=torch.Generator().manual_seed(self.seed),
            **_loader_options(self.config, self.device, training=True),
        )
        stream = iter(loader)
        for epoch in epochs:
            yield epoch, len(plan[epoch]), itertools.islice(stream, len(plan[epoch]))

    def _validation_due(self, epoch: int) -> bool:
        # Policy last scores its final weights in `score`: validating them here too would
        # score the last epoch twice. Policy best always validates its final weights here.
        if self.validate_every is None:
            return False
        if epoch == self.config.train.epochs:
            return self.policy == "best"
        return epoch % self.validate_every == 0

    def _validate(self, epoch: int, entry: dict, best_path: Path) -> None:
        """Score the current weights on validation; policy best keeps them when they lead."""
        evaluation = self._evaluate(self.eval_sets[SELECTION_PART], progress=False)
        entry["val_miou_all"] = round(evaluation.miou_all, 4)
        if self.policy == "best" and evaluation.miou_all > self.state["best_miou"]:
            self.state["best_miou"], self.state["best_epoch"] = evaluation.miou_all, epoch
            if self.ddp.main:
                _save(best_path, self.model, self.optimisation, self.state, self.config,
                      evaluation)  # fmt: skip

    def _evaluate(self, data: EvaluationSet, progress: bool) -> Evaluation:
        return evaluate(self.model, data, self.config, self.device,
                        progress=progress and self.ddp.main, ddp=self.ddp, method=self.method)  # fmt: skip

    def check_scoring(self) -> None:
        """Score the first scan of the first scored part with the initial weights before any
        training: a pipeline whose samples or point scores are wrong fails now, not after
        the whole training. No random state is drawn from or changed."""
        if not self.eval_sets:
            return
        data = next(iter(self.eval_sets.values()))
        devices = [self.device] if self.device.type == "cuda" else []
        with torch.random.fork_rng(devices=devices):
            for _ in iter_predictions(self.model, data, self.config, self.device, [0],
                                      progress=False, method=self.method, workers=0):  # fmt: skip
                pass

    def score(self, run_dir: Path, progress: bool) -> TrainingOutcome:
        """Score every labelled part once with the weights the policy names."""
        known: dict[str, Evaluation] = {}
        chosen = run_dir / LAST
        if self.policy == "best" and (run_dir / BEST).is_file():
            chosen = run_dir / BEST
            best = load_checkpoint(chosen, self.device)
            _unwrap(self.model).load_state_dict(best["model"])
            # That validation is reused, not redone (one saved before the bins by distance is redone).
            if best.get("per_distance") is not None:
                known[SELECTION_PART] = Evaluation(
                    np.asarray(best["confusion"], dtype=np.int64),
                    {k: np.asarray(v, dtype=np.int64) for k, v in best["per_sequence"].items()},
                    best.get("eval_seconds", 0.0),
                    np.asarray(best["per_distance"], dtype=np.int64),
                )
        evaluations = {
            part: known.get(part) or self._evaluate(data, progress)
            for part, data in self.eval_sets.items()
        }
        history = self.state["history"]
        if self.policy == "last" and SELECTION_PART in evaluations and history:
            history[-1]["val_miou_all"] = round(evaluations[SELECTION_PART].miou_all, 4)
        return TrainingOutcome(
            evaluations=evaluations,
            checkpoint=str(chosen),
            checkpoint_policy=self.policy,
            epochs=self.state["epoch"],
            resumed_from_epoch=self.resumed_from,
            best_epoch=self.state["best_epoch"],
            history=history,
            train_seconds=self.state["train_seconds"],
        )


def _training_set(split, root, config, seed, pipeline, cache_dir) -> TrainingSet:
    frames = part_frames(split, root, config.train.parts)
    bank = training_bank(split, root, frames, cache_dir) if config.augment.instance_cutmix else None
    return TrainingSet(
        split, root, frames, pipeline, config.augment, seed, bank, config.data.laser_root
    )


# Where several processes synchronise BatchNorm: torch's SyncBatchNorm runs on GPUs only
# (tests add "cpu" with a gloo stand-in to run this branch).
SYNC_BATCHNORM_DEVICES = ("cuda",)


def _model(method, split, config, device, ddp: Distributed) -> torch.nn.Module:
    """The method's model on `device`, wrapped for DistributedDataParallel under torchrun."""
    check_model_size(config, device)
    model = method.build_model(config, split).to(device)
    if ddp.world == 1:
        return model
    if device.type in SYNC_BATCHNORM_DEVICES:
        model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
    return torch.nn.parallel.DistributedDataParallel(
        model, device_ids=[device.index] if device.type == "cuda" else None
    )


class TrainingDiverged(HarnessError):
    """A non-finite loss, gradient or logit: the run is not a result (no record is written;
    last.pt of the epochs before stays, and other settings are another run set)."""

    def __init__(self, step: int, problem: str):
        super().__init__(f"training diverged at step {step}: {problem}; no record was written")
        self.step = step


class TrainingInterrupted(Exception):
    """Raised by `stop_after_epoch` to simulate a run killed after an epoch."""

    def __init__(self, epoch: int):
        super().__init__(f"stopped after epoch {epoch}")
        self.epoch = epoch


def _epoch_line(entry: dict, epochs: int) -> str:
    val = f", val mIoU {entry['val_miou_all']:.1f}" if "val_miou_all" in entry else ""
    return f"epoch {entry['epoch']}/{epochs}: loss {entry['loss']:.4f}, lr {entry['lr']:.2e}, {entry['seconds']:.1f} s{val}"


@torch.no_grad()
def iter_predictions(
    model: torch.nn.Module,
    dataset: EvaluationSet,
    config: RunConfig,
    device: torch.device,
    indices: list[int] | None = None,
    progress: bool = True,
    method: str = "?",
    workers: int | None = None,
):
    """(item, training-id prediction of every original point) for each scan of `dataset`;
    `method` names it when what its pipeline gives is refused (harness/train/outputs.py)."""
    model.eval()  # DropPath off, BatchNorm on running statistics, for every vote
    options = _loader_options(config, device, training=False)
    if workers is not None:
        options["num_workers"] = workers
    loader = DataLoader(
        dataset,
        batch_size=max(config.train.batch_size, 1),
        sampler=_ListSampler(list(range(len(dataset))) if indices is None else indices),
        collate_fn=keep_items,
        **options,
        # Its own generator: scoring never draws from the training's random state, so
        # how often a run is validated cannot change its weights.
        generator=torch.Generator().manual_seed(0),
    )
    use_amp = config.train.amp and device.type == "cuda"
    pipeline = dataset.pipeline
    boundary = Boundary(method, len(dataset.split.classes))
    for items in tqdm(loader, desc="predicting", unit="batch", disable=not progress, leave=False):
        samples = [v for item in items for v in item.votes]
        batch = pipeline.collate(samples).to(device)
        with torch.autocast(device_type=device.type, dtype=torch.float16, enabled=use_amp):
            output = pipeline.forward(model, batch)
            # the class logits are checked; the post-processing may read more outputs
            # (CENet's unlabelled one), and the point scores it makes are checked below
            checked, logits = pipeline.logits(output), pipeline.prediction_logits(output)
        positions = checked.shape[-1] if isinstance(checked, torch.Tensor) and checked.dim() else -1
        check_logits(checked, method, (len(samples), boundary.classes, positions))
        if not bool(torch.isfinite(logits).all()):  # one pass; NaN would argmax to class 0
            raise HarnessError(
                f"method {method}: the model's logits hold non-finite values (NaN or inf) in evaluation"
            )
        probabilities = torch.softmax(logits.float(), dim=1).cpu().numpy()
        position = 0
        for item in items:
            scores = _checked_scores(pipeline.point_scores, boundary, len(item.distances))
            votes = vote(probabilities[position : position + len(item.votes)], item.votes, scores)
            position += len(item.votes)
            yield item, votes.argmax(axis=1)


def evaluate(
    model: torch.nn.Module,
    dataset: EvaluationSet,
    config: RunConfig,
    device: torch.device,
    progress: bool = True,
    ddp: Distributed | None = None,
    method: str = "?",
) -> Evaluation:
    """Score every original point of every scan (nearest kept point's prediction)."""
    ddp = ddp or Distributed()
    start = time.perf_counter()
    num_classes = len(dataset.split.classes)
    per_sequence: dict[str, np.ndarray] = {}
    per_distance = np.zeros((len(DISTANCE_BINS), num_classes, num_classes), np.int64)
    indices = list(range(ddp.rank, len(dataset), ddp.world))
    for item, predicted in iter_predictions(model, dataset, config, device, indices, progress,
                                            method):  # fmt: skip
        if item.labels is None:
            raise DataError(
                f"{dataset.root}/{item.ref.sequence}",
                f"scan {item.ref.frame} of a labelled part has no label file",
            )
        truth = dataset.pipeline.scored_labels(item.labels, item.votes[0])
        cm = confusion_matrix(truth, predicted, num_classes)
        per_sequence[item.ref.sequence] = per_sequence.get(item.ref.sequence, 0) + cm
        per_distance += distance_confusions(truth, predicted, item.distances, num_classes)
    sequences = sorted({ref.sequence for ref in dataset.frames})
    stacked = np.stack(
        [per_sequence.get(s, np.zeros((num_classes, num_classes), np.int64)) for s in sequences]
    )
    stacked = ddp.sum(stacked)
    if not stacked.sum():  # every label unlabelled (ignored): an mIoU of 0 would mean nothing
        raise DataError(
            dataset.root,
            f"sequences {', '.join(sequences)} of split {dataset.split.name}: no labelled "
            "point to score (every label is an ignored class)",
        )
    return Evaluation(
        confusion=stacked.sum(axis=0),
        per_sequence={s: stacked[i] for i, s in enumerate(sequences)},
        seconds=time.perf_counter() - start,
        per_distance=ddp.sum(per_distance),
    )


def vote(probabilities: np.ndarray, votes: list, point_scores) -> np.ndarray:
    """Sum over test-time votes of each original point's class probabilities, (M, K).

    probabilities: (V, K, N) for the V votes of one scan; `point_scores(p, sample)` gives
    every original point its scores in one vote (the pipeline's: its upsampling index)."""
    scores = [point_scores(p, sample) for p, sample in zip(probabilities, votes)]
    return np.sum(scores, axis=0, dtype=np.float64)


def _checked_scores(point_scores, boundary: Boundary, points: int):
    """The pipeline's `point_scores` for a scan of `points` points, its sample and its
    result checked at the boundary (a pass over the indices and the scores, small beside
    the forward that made them)."""

    def checked(probabilities: np.ndarray, sample) -> np.ndarray:
        boundary.evaluation_sample(sample, points, probabilities.shape[1])
        scores = point_scores(probabilities, sample)
        boundary.point_scores(scores, points)
        return scores

    return checked


def _unwrap(model: torch.nn.Module) -> torch.nn.Module:
    return model.module if hasattr(model, "module") else model


def _save(path, model, optimisation: Optimisation, state, config, evaluation=None) -> None:
    payload = {
        "model": _unwrap(model).state_dict(),
        **optimisation.state_dict(),
        "state": state,
        "config": config.to_dict(),
        "config_hash": config_digest(config),
    }
    if evaluation is not None:
        payload["confusion"] = torch.from_numpy(evaluation.confusion)
        payload["per_sequence"] = {
            k: torch.from_numpy(v) for k, v in evaluation.per_sequence.items()
        }
        payload["eval_seconds"] = evaluation.seconds
        payload["per_distance"] = torch.from_numpy(evaluation.per_distance)
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    atomic.write_bytes(path, buffer.getvalue())


def load_checkpoint(path: Path, device: torch.device) -> dict:
    """A checkpoint of tensors, dicts, lists and numbers; unpickling anything else (which
    could run code planted in the file) is refused."""
    return safe_torch_load(path, device, "a harness checkpoint")


def safe_torch_load(path: Path, device: torch.device | str, what: str, allowed: tuple = ()):
    """torch.load with weights_only=True; `allowed` adds plain classes (numpy scalars) a
    foreign checkpoint may hold."""
    try:
        with torch.serialization.safe_globals(list(allowed)):
            return torch.load(path, map_location=device, weights_only=True)
    except pickle.UnpicklingError as exc:
        raise HarnessError(
            f"{path}: refused: loading it would unpickle arbitrary objects, which can run code; "
            f"{what} holds only tensors, dicts, lists and numbers"
        ) from exc
    except Exception as exc:  # a truncated or foreign file: say which
        raise HarnessError(f"{path}: cannot be read as {what} ({exc})") from exc
