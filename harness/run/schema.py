"""What a run record holds: built from a training outcome, checked when read back.

A record is one JSON object (stored by harness/run/records.py). It says who ran (method and
its provenance, variant, run set, repeat, seed), on what (split, dataset, data root, classes,
the resolved config, its hash and the overrides applied), the scores of every labelled part
(`parts`, each scored with the same weights, as a whole, per sequence and per distance bin
from the sensor), the headline numbers of the part runs are
selected on copied to the top level, the training points per class, the protocol that
produced the scores, the training history, the timings and the environment. SCHEMA numbers
this layout; what a reader checks of it is harness/run/verify.py's.
"""

from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from harness.config import SELECTION_PART, RunConfig
from harness.data.content import file_digest
from harness.data.splits import Split
from harness.report.convergence import convergence
from harness.run.identity import execution
from harness.train.distance import summarise_bins
from harness.train.metrics import summarise

if TYPE_CHECKING:  # for the annotations only: reading records (tables, results) needs no torch
    import torch

    from harness.run.identity import RunIdentity
    from harness.train.engine import TrainingOutcome
    from harness.train.method import Method

# 2: run sets (variant, run_set), scores of every labelled part; 3: a content digest, the
# run set's execution and code digest, records verified against their confusion matrices;
# 4: every part's confusion matrices by distance from the sensor (`by_distance`); 5: a part
# whose method counts misses (options.outside=miss) holds them per class beside each of its
# matrices (`misses`, `misses_per_sequence`, each bin's `misses`). A schema-4 record reads
# as one with no misses.
SCHEMA = 5
READABLE_SCHEMAS = (4, 5)


@dataclass(frozen=True)
class RunSetFacts:
    """What every repeat of one run set records alike, resolved once per `harness run`."""

    method: Method
    split: Split
    root: Path
    config: RunConfig
    identity: RunIdentity
    overrides: list[str]  # as applied: the variant's, then the user's
    base_seed: int
    train_points: np.ndarray  # (K,) labelled points per class of the training parts
    device: torch.device
    tuning: dict | None = None  # the `harness tune` file whose choice it applied


def build_record(
    facts: RunSetFacts,
    repeat: int,
    seed: int,
    folder: Path,
    outcome: TrainingOutcome,
    processes: int,
    wall_seconds: float,
    environment: dict,
) -> dict:
    """The record of one finished repeat (without the schema number, which storage adds);
    `environment`: harness/run/provenance.py's, taken when the repeat finished."""
    split, config = facts.split, facts.config
    parts = part_summaries(outcome, split.classes, facts.train_points)
    selection = SELECTION_PART if SELECTION_PART in parts else next(iter(parts))
    headline = {k: v for k, v in parts[selection].items() if k != "eval_seconds"}
    return {
        "method": facts.method.name,
        "method_provenance": facts.method.provenance(),
        "split": split.name,
        "dataset": split.dataset,
        "dataset_root": str(facts.root),
        "variant": facts.identity.variant,
        "run_set": facts.identity.to_dict(),
        # The headline numbers (iou, miou_all, confusion, ...) are those of the part runs are
        # selected on; `parts` holds every labelled part, scored with the same weights.
        "eval_part": selection,
        "parts": parts,
        "repeat": repeat,
        "seed": seed,
        "base_seed": facts.base_seed,
        "config": config.to_dict(),
        "config_hash": config.digest(),
        "overrides": list(facts.overrides),
        # --budget (harness/budget.py): the optimiser steps and batch every method of a
        # comparison trains for; None: the recipe's epochs.
        "budget": (
            {"steps": config.train.steps, "batch": config.train.batch_size}
            if config.train.steps is not None
            else None
        ),
        "classes": list(split.classes),
        **headline,
        "train_class_points": {n: int(v) for n, v in zip(split.classes, facts.train_points)},
        "protocol": protocol(outcome, config, processes, facts.device, split, facts.method),
        # Relative to the run folder, so the results folder can move.
        "checkpoint": os.path.relpath(outcome.checkpoint, folder),
        # What export and the report's renders check before they load the weights (an
        # external method's "checkpoint" is its folder of predictions: none).
        "checkpoint_sha256": (
            file_digest(Path(outcome.checkpoint)) if Path(outcome.checkpoint).is_file() else None
        ),
        "epochs": outcome.epochs,
        "resumed_from_epoch": outcome.resumed_from_epoch,
        "history": outcome.history,
        # --tuning (harness/run/tune.py): the tuning file (grid, choice, runs) it applied.
        "tuning": facts.tuning,
        # Whether it had stopped learning (harness/report/convergence.py): flagged in tables.
        "convergence": convergence(outcome.history),
        "timings": {
            "train_seconds": round(outcome.train_seconds, 3),
            "eval_seconds": round(sum(e.seconds for e in outcome.evaluations.values()), 3),
            "wall_seconds": round(wall_seconds, 3),
        },
        "environment": environment,
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "split_notes": list(split.notes),
        # A curve's draw (harness/data/subsets.py): its frames and seed, versioned as data.
        **({"subset": dataclasses.asdict(split.subset)} if split.subset else {}),
    }


def part_summaries(
    outcome: TrainingOutcome, classes: tuple[str, ...], train_points: np.ndarray
) -> dict[str, dict]:
    """Per scored part: the metric summary, its confusion matrices (and misses, where the
    method counts them) and evaluation time."""
    return {
        part: {
            **summarise(evaluation.confusion, classes, train_points, evaluation.misses),
            "confusion": evaluation.confusion.tolist(),
            "confusion_per_sequence": {s: cm.tolist() for s, cm in evaluation.per_sequence.items()},
            **_misses(evaluation),
            "by_distance": summarise_bins(
                evaluation.per_distance, classes, evaluation.misses_per_distance
            ),
            "eval_seconds": round(evaluation.seconds, 3),
        }
        for part, evaluation in outcome.evaluations.items()
    }


def _misses(evaluation) -> dict:
    """A part's misses per class, as a whole and per sequence; nothing where not counted."""
    if evaluation.misses is None:
        return {}
    return {
        "misses": evaluation.misses.tolist(),
        "misses_per_sequence": {s: m.tolist() for s, m in evaluation.misses_per_sequence.items()},
    }


def protocol(
    outcome: TrainingOutcome,
    config: RunConfig,
    processes: int,
    device: torch.device,
    split: Split,
    method: Method,
) -> dict:
    """How the scores were produced: what a reader needs to compare two runs fairly."""
    return {
        "checkpoint_policy": outcome.checkpoint_policy,
        "best_epoch": outcome.best_epoch,
        "tta_votes": config.eval.tta_votes,
        "trainval": config.train.trainval,
        "total_batch_size": config.train.batch_size,
        **execution(
            device.type, config.train.amp, processes, method.execution(config, device.type)
        ),
        # True to what ran: the run refuses a laser root that is missing or not PandaSet's.
        "range_image_rows": "laser_id"
        if config.data.laser_root
        else f"elevation from {split.range_origin_height(config.model.range_origin)} m"
        " above the scan frame's origin",
        "evaluated_points": "every original point ("
        + ("the method's own prediction" if method.runs_itself else method.scoring_for(config))
        + ")",
        # A staged training (harness/train/stages.py): each stage's input and steps.
        **({"training_stages": outcome.stages} if outcome.stages else {}),
    }
