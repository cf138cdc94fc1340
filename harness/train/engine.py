"""Train and evaluate one run: the same loop for every method (SPEC sections 5-6).

The engine owns the training loop: it builds a run's data, model and optimisation, resumes,
trains epoch by epoch, validates when due and scores every labelled part. Its parts have a
module each: the optimiser and schedules (harness/train/optimisation.py), evaluation and
voting (harness/train/evaluation.py), checkpoints (harness/train/checkpoints.py) and the
loader processes (harness/train/loaders.py). A method provides the model and its input pipeline (harness/train/pipeline.py:
its samples, batches, forward and loss). Under torchrun each rank trains on
its share of every batch (DistributedDataParallel, SyncBatchNorm), confusion matrices
are summed over ranks and only rank 0 writes.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from harness.config import SELECTION_PART, RunConfig, config_digest
from harness.data.dataset import EvaluationSet, TrainingSet, part_frames, training_bank
from harness.data.splits import Split
from harness.errors import ConfigError, HarnessError
from harness.seeding import derive_seed, seed_everything
from harness.train.checkpoints import (
    BEST,
    LAST,
    load_checkpoint,
    safe_torch_load,
    save_checkpoint,
    stored_evaluation,
    unwrap,
)
from harness.train.distributed import Distributed
from harness.train.evaluation import Evaluation, evaluate, iter_predictions, scored_parts, vote
from harness.train.loaders import loader_options, loader_workers
from harness.train.method import Method, check_logits, check_model_size
from harness.train.optimisation import Optimisation, TrainingDiverged, lr_factor, planned_steps
from harness.train.outputs import Boundary, method_origin

# Callers import these from here, where they lived before the engine's parts had modules.
__all__ = [
    "BEST", "LAST", "Evaluation", "Optimisation", "Training", "TrainingDiverged",
    "TrainingInterrupted", "TrainingOutcome", "epoch_batches", "epoch_order", "epoch_seed",
    "evaluate", "iter_predictions", "load_checkpoint", "loader_workers", "lr_factor",
    "planned_steps", "resolve_device", "safe_torch_load", "scored_parts", "train_and_evaluate",
    "vote",
]  # fmt: skip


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
    stages: list[dict] | None = None  # a staged training's plan (StagePlan.to_dict); None: one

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
            Optimisation.create(model, config, steps_per_epoch, device, pipeline.stages),
            train_set, eval_sets,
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
        unwrap(self.model).load_state_dict(checkpoint["model"])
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
            plan = self.optimisation.plan
            if plan is not None:  # the stage the epoch ended in
                entry["stage"] = plan.stages[plan.stage_at(self.optimisation.steps_done - 1)].name
            if self._validation_due(epoch):
                self._validate(epoch, entry, run_dir / BEST)
            self.state["epoch"] = epoch
            self.state["history"].append(entry)
            if self.ddp.main:
                save_checkpoint(
                    run_dir / LAST, self.model, self.optimisation, self.state, self.config
                )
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
                [(epoch, i, *stage) for i in batch]
                for epoch in epochs
                for stage, batch in zip(self._batch_stages(epoch, len(plan[epoch])), plan[epoch])
            ],
            collate_fn=self.train_set.pipeline.collate,
            generator=torch.Generator().manual_seed(self.seed),
            **loader_options(self.config, self.device, training=True),
        )
        stream = iter(loader)
        for epoch in epochs:
            yield epoch, len(plan[epoch]), itertools.islice(stream, len(plan[epoch]))

    def _batch_stages(self, epoch: int, batches: int) -> list[tuple[int, ...]]:
        """For each of an epoch's batches, () or, in a staged training, (its stage,): every
        epoch but a budget's cut last one has the same steps, so step numbers follow."""
        plan = self.optimisation.plan
        if plan is None:
            return [()] * batches
        per_rank_batch = self.config.train.batch_size // self.ddp.world
        per_epoch = len(epoch_batches(len(self.train_set), self.seed, epoch, per_rank_batch,
                                      self.ddp.rank, self.ddp.world))  # fmt: skip
        first = (epoch - 1) * per_epoch
        return [(plan.stage_at(first + j),) for j in range(batches)]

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
                save_checkpoint(best_path, self.model, self.optimisation, self.state, self.config,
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
            unwrap(self.model).load_state_dict(best["model"])
            # That validation is reused, not redone (one saved before the bins by distance is redone).
            if best.get("per_distance") is not None:
                known[SELECTION_PART] = stored_evaluation(best)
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
            stages=self.optimisation.plan.to_dict() if self.optimisation.plan else None,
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
    check_model_size(method, config, split, device)
    model = method.build_model(config, split, device).to(device)
    if ddp.world == 1:
        return model
    if device.type in SYNC_BATCHNORM_DEVICES:
        model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
    return torch.nn.parallel.DistributedDataParallel(
        model, device_ids=[device.index] if device.type == "cuda" else None
    )


class TrainingInterrupted(Exception):
    """Raised by `stop_after_epoch` to simulate a run killed after an epoch."""

    def __init__(self, epoch: int):
        super().__init__(f"stopped after epoch {epoch}")
        self.epoch = epoch


def _epoch_line(entry: dict, epochs: int) -> str:
    val = f", val mIoU {entry['val_miou_all']:.1f}" if "val_miou_all" in entry else ""
    return f"epoch {entry['epoch']}/{epochs}: loss {entry['loss']:.4f}, lr {entry['lr']:.2e}, {entry['seconds']:.1f} s{val}"
