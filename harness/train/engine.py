"""Train and evaluate one run: the same loop for every method (SPEC sections 5-6).

The engine owns the optimiser, schedule, loss, mixed precision, checkpoints, resume
and the metric; a method only provides the model. Under torchrun each rank trains on
its share of every batch (DistributedDataParallel, SyncBatchNorm), confusion matrices
are summed over ranks and only rank 0 writes.
"""

from __future__ import annotations

import io
import math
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
    RunConfig,
    config_digest,
)
from harness.data.batch import collate
from harness.data.dataset import (
    EvaluationSet,
    TrainingSet,
    keep_items,
    part_frames,
    training_bank,
)
from harness.data.splits import Split
from harness.errors import ConfigError, DataError, HarnessError
from harness.seeding import derive_seed, seed_everything, worker_init
from harness.train.distributed import Distributed
from harness.train.losses import segmentation_loss
from harness.train.method import Method
from harness.train.metrics import confusion_matrix, iou_per_class, miou_all_from_ious

LAST = "last.pt"
BEST = "best.pt"


def lr_factor(
    step: int, warmup_steps: int, total_steps: int, base_lr: float, final_lr: float
) -> float:
    """Multiplier of the base learning rate at optimiser step `step` (0-based): linear
    warm-up from 0 over `warmup_steps`, then cosine from base_lr down to final_lr."""
    if warmup_steps > 0 and step < warmup_steps:
        return step / warmup_steps
    span = max(total_steps - warmup_steps, 1)
    progress = min((step - warmup_steps) / span, 1.0)
    floor = final_lr / base_lr
    return floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * progress))


def epoch_order(size: int, seed: int, epoch: int, rank: int = 0, world: int = 1) -> list[int]:
    """This rank's shuffled item indices for one epoch (equal shares, the tail dropped)."""
    order = np.random.default_rng([seed, epoch, 2**31 - 1]).permutation(size)
    share = size // world
    return order[rank * share : (rank + 1) * share].tolist()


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


def scored_parts(split: Split) -> tuple[str, ...]:
    """Every labelled part but train, in the split's order: each is scored with the same weights."""
    return tuple(name for name, part in split.parts.items() if name != "train" and part.labelled)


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
    ddp = Distributed.current()
    if config.train.batch_size % ddp.world:
        raise ConfigError(
            f"train.batch_size={config.train.batch_size} does not split over {ddp.world} processes"
        )
    seed_everything(seed)  # identical initial weights on every rank
    frames = part_frames(split, root, config.train.parts)
    preprocessing = method.preprocess_config(config, split)
    bank = training_bank(split, root, frames, cache_dir) if config.augment.instance_cutmix else None
    train_set = TrainingSet(
        split, root, frames, preprocessing, config.augment, seed, bank, config.data.laser_root
    )
    model = method.build_model(config, split).to(device)
    torch.manual_seed(derive_seed(seed, "rank", ddp.rank))  # DropPath draws differ per rank
    if ddp.world > 1:
        if device.type == "cuda":  # torch's SyncBatchNorm exists for GPUs only
            model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
        model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None
        )
    optimizer = torch.optim.AdamW(
        model.parameters(), lr=config.optim.lr, weight_decay=config.optim.weight_decay
    )
    per_rank_batch = config.train.batch_size // ddp.world
    steps_per_epoch = max(len(frames) // ddp.world // per_rank_batch, 1)
    total_steps = steps_per_epoch * config.train.epochs
    warmup_steps = int(round(config.optim.warmup_epochs * steps_per_epoch))
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer,
        lambda step: lr_factor(
            step, warmup_steps, total_steps, config.optim.lr, config.optim.final_lr
        ),
    )
    use_amp = config.train.amp and device.type == "cuda"
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp)

    state = {"epoch": 0, "history": [], "best_miou": -1.0, "best_epoch": None, "train_seconds": 0.0}
    resumed_from = None
    last_path, best_path = run_dir / LAST, run_dir / BEST
    digest = config_digest(config)  # bookkeeping fields (num_workers) may change on resume
    if last_path.is_file():
        checkpoint = load_checkpoint(last_path, device)
        if checkpoint["config_hash"] != digest:
            raise HarnessError(
                f"{last_path}: checkpoint of another configuration; move it away to start afresh"
            )
        _unwrap(model).load_state_dict(checkpoint["model"])
        optimizer.load_state_dict(checkpoint["optimizer"])
        scheduler.load_state_dict(checkpoint["scheduler"])
        scaler.load_state_dict(checkpoint["scaler"])
        torch.set_rng_state(checkpoint["torch_rng"])
        if device.type == "cuda" and checkpoint.get("cuda_rng") is not None:
            torch.cuda.set_rng_state(checkpoint["cuda_rng"], device)
        state = checkpoint["state"]
        resumed_from = state["epoch"]

    parts = scored_parts(split)
    policy = config.train.checkpoint_policy
    if policy == "best" and SELECTION_PART not in parts:
        raise ConfigError(
            f"train.checkpoint_policy=best: split {split.name} has no labelled {SELECTION_PART} part to select on"
        )
    eval_sets = {
        part: EvaluationSet(
            split,
            root,
            part_frames(split, root, (part,)),
            preprocessing,
            config.eval.tta_votes,
            seed,
            config.data.laser_root,
        )
        for part in parts
    }
    every = config.train.eval_every or (1 if policy == "best" else None)
    if SELECTION_PART not in eval_sets:
        every = None  # nothing to validate on during training
    for epoch in range(state["epoch"] + 1, config.train.epochs + 1):
        start = time.perf_counter()
        train_set.set_epoch(epoch)
        loader = DataLoader(
            train_set,
            batch_size=per_rank_batch,
            sampler=_ListSampler(epoch_order(len(train_set), seed, epoch, ddp.rank, ddp.world)),
            num_workers=config.train.num_workers,
            collate_fn=collate,
            worker_init_fn=worker_init,
            drop_last=len(train_set) // ddp.world >= per_rank_batch,
        )
        loss = _train_epoch(
            model,
            loader,
            optimizer,
            scheduler,
            scaler,
            config,
            device,
            epoch,
            progress and ddp.main,
        )
        seconds = time.perf_counter() - start
        state["train_seconds"] += seconds
        entry = {
            "epoch": epoch,
            "loss": loss,
            "lr": scheduler.get_last_lr()[0],
            "seconds": round(seconds, 3),
        }
        is_last = epoch == config.train.epochs
        # Policy last scores its final weights after the loop: validating them here too
        # would score the last epoch twice.
        due = every is not None and (epoch % every == 0 or (is_last and policy == "best"))
        if due and not (is_last and policy == "last"):
            evaluation = evaluate(
                model, eval_sets[SELECTION_PART], config, device, progress=False, ddp=ddp
            )
            entry["val_miou_all"] = round(evaluation.miou_all, 4)
            if policy == "best" and evaluation.miou_all > state["best_miou"]:
                state["best_miou"], state["best_epoch"] = evaluation.miou_all, epoch
                if ddp.main:
                    _save(
                        best_path,
                        model,
                        optimizer,
                        scheduler,
                        scaler,
                        state,
                        config,
                        device,
                        evaluation,
                    )
        state["epoch"] = epoch
        state["history"].append(entry)
        if ddp.main:
            _save(last_path, model, optimizer, scheduler, scaler, state, config, device)
            if progress:
                tqdm.write(_epoch_line(entry, config.train.epochs))
        ddp.barrier()
        if stop_after_epoch is not None and epoch >= stop_after_epoch and not is_last:
            raise TrainingInterrupted(epoch)

    known: dict[str, Evaluation] = {}
    if policy == "best" and best_path.is_file():
        best = load_checkpoint(best_path, device)
        _unwrap(model).load_state_dict(best["model"])
        chosen = best_path
        if best.get("per_sequence") is not None:
            known[SELECTION_PART] = Evaluation(
                np.asarray(best["confusion"], dtype=np.int64),
                {k: np.asarray(v, dtype=np.int64) for k, v in best["per_sequence"].items()},
                best.get("eval_seconds", 0.0),
            )
    else:
        chosen = last_path
    evaluations = {
        part: known.get(part)
        or evaluate(model, eval_sets[part], config, device, progress=progress and ddp.main, ddp=ddp)
        for part in parts
    }
    if policy == "last" and SELECTION_PART in evaluations and state["history"]:
        state["history"][-1]["val_miou_all"] = round(evaluations[SELECTION_PART].miou_all, 4)
    return TrainingOutcome(
        evaluations=evaluations,
        checkpoint=str(chosen),
        checkpoint_policy=policy,
        epochs=state["epoch"],
        resumed_from_epoch=resumed_from,
        best_epoch=state["best_epoch"],
        history=state["history"],
        train_seconds=state["train_seconds"],
    )


class TrainingInterrupted(Exception):
    """Raised by `stop_after_epoch` to simulate a run killed after an epoch."""

    def __init__(self, epoch: int):
        super().__init__(f"stopped after epoch {epoch}")
        self.epoch = epoch


def _epoch_line(entry: dict, epochs: int) -> str:
    val = f", val mIoU {entry['val_miou_all']:.1f}" if "val_miou_all" in entry else ""
    return f"epoch {entry['epoch']}/{epochs}: loss {entry['loss']:.4f}, lr {entry['lr']:.2e}, {entry['seconds']:.1f} s{val}"


def _train_epoch(
    model, loader, optimizer, scheduler, scaler, config, device, epoch, progress
) -> float:
    model.train()
    total, count = 0.0, 0
    bar = tqdm(
        loader,
        desc=f"epoch {epoch}/{config.train.epochs}",
        unit="batch",
        disable=not progress,
        leave=False,
    )
    for batch in bar:
        batch = batch.to(device, non_blocking=True)
        with torch.autocast(
            device_type=device.type, dtype=torch.float16, enabled=scaler.is_enabled()
        ):
            logits = model(batch.features, batch.cells, batch.occupied, batch.neighbors)
        loss = segmentation_loss(logits, batch.labels, config.optim.lovasz_weight)
        optimizer.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.step(optimizer)
        scaler.update()
        scheduler.step()
        total += float(loss.detach())
        count += 1
        bar.set_postfix(loss=f"{total / count:.4f}", lr=f"{scheduler.get_last_lr()[0]:.2e}")
    return round(total / max(count, 1), 6)


@torch.no_grad()
def iter_predictions(
    model: torch.nn.Module,
    dataset: EvaluationSet,
    config: RunConfig,
    device: torch.device,
    indices: list[int] | None = None,
    progress: bool = True,
):
    """(item, training-id prediction of every original point) for each scan of `dataset`."""
    model.eval()  # DropPath off, BatchNorm on running statistics, for every vote
    loader = DataLoader(
        dataset,
        batch_size=max(config.train.batch_size, 1),
        sampler=_ListSampler(list(range(len(dataset))) if indices is None else indices),
        num_workers=config.train.num_workers,
        collate_fn=keep_items,
        # Its own generator: scoring never draws from the training's random state, so
        # how often a run is validated cannot change its weights.
        generator=torch.Generator().manual_seed(0),
    )
    use_amp = config.train.amp and device.type == "cuda"
    for items in tqdm(loader, desc="predicting", unit="batch", disable=not progress, leave=False):
        samples = [v for item in items for v in item.votes]
        batch = collate(samples).to(device)
        with torch.autocast(device_type=device.type, dtype=torch.float16, enabled=use_amp):
            logits = model(batch.features, batch.cells, batch.occupied, batch.neighbors)
        probabilities = torch.softmax(logits.float(), dim=1).cpu().numpy()
        position = 0
        for item in items:
            votes = vote(probabilities[position : position + len(item.votes)], item.votes)
            position += len(item.votes)
            yield item, votes.argmax(axis=1)


def evaluate(
    model: torch.nn.Module,
    dataset: EvaluationSet,
    config: RunConfig,
    device: torch.device,
    progress: bool = True,
    ddp: Distributed | None = None,
) -> Evaluation:
    """Score every original point of every scan (nearest kept point's prediction)."""
    ddp = ddp or Distributed()
    start = time.perf_counter()
    num_classes = len(dataset.split.classes)
    per_sequence: dict[str, np.ndarray] = {}
    indices = list(range(ddp.rank, len(dataset), ddp.world))
    for item, predicted in iter_predictions(model, dataset, config, device, indices, progress):
        if item.labels is None:
            raise DataError(
                f"{dataset.root}/{item.ref.sequence}",
                f"scan {item.ref.frame} of a labelled part has no label file",
            )
        cm = confusion_matrix(item.labels, predicted, num_classes)
        per_sequence[item.ref.sequence] = per_sequence.get(item.ref.sequence, 0) + cm
    sequences = sorted({ref.sequence for ref in dataset.frames})
    stacked = np.stack(
        [per_sequence.get(s, np.zeros((num_classes, num_classes), np.int64)) for s in sequences]
    )
    stacked = ddp.sum(stacked)
    return Evaluation(
        confusion=stacked.sum(axis=0),
        per_sequence={s: stacked[i] for i, s in enumerate(sequences)},
        seconds=time.perf_counter() - start,
    )


def vote(probabilities: np.ndarray, votes: list) -> np.ndarray:
    """Sum over test-time votes of each original point's class probabilities, (M, K).

    probabilities: (V, K, N) for the V votes of one scan; each vote's upsampling index
    gives every original point its nearest kept point in that vote."""
    total = np.zeros((len(votes[0].upsample), probabilities.shape[1]), dtype=np.float64)
    for p, sample in zip(probabilities, votes):
        total += p[:, : len(sample)].T[sample.upsample]
    return total


def _unwrap(model: torch.nn.Module) -> torch.nn.Module:
    return model.module if hasattr(model, "module") else model


def _save(
    path, model, optimizer, scheduler, scaler, state, config, device, evaluation=None
) -> None:
    payload = {
        "model": _unwrap(model).state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "scaler": scaler.state_dict(),
        "state": state,
        "config": config.to_dict(),
        "config_hash": config_digest(config),
        "torch_rng": torch.get_rng_state(),
        "cuda_rng": torch.cuda.get_rng_state(device) if device.type == "cuda" else None,
    }
    if evaluation is not None:
        payload["confusion"] = torch.from_numpy(evaluation.confusion)
        payload["per_sequence"] = {
            k: torch.from_numpy(v) for k, v in evaluation.per_sequence.items()
        }
        payload["eval_seconds"] = evaluation.seconds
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
