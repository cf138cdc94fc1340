"""External methods: the harness runs a user's commands and scores what they write.

For methods the harness cannot import (RangeFormer, 2DPASS, FRNet, Cylinder3D, ...), the
user gives two command templates. The harness writes the split's file lists, runs
`train_command` then `predict_command` with the seed and folders it chose, reads the
raw-id `.label` predictions (SemanticKITTI layout, `PREDICTIONS/sequences/SS/predictions/
FFFFFF.label`, one uint32 per point of the scan) and evaluates them like any other method.

Placeholders: {root} {split} {seed} {workdir} {train_list} {val_list} {eval_list}
{predictions}. Lists hold one line per scan: sequence, frame and the scan file's path.
The eval list holds every labelled part but train (each is scored, with the same model).
A template is split into words as a shell would, then the placeholders are filled in
word by word: a value is always one argument, never shell syntax.
"""

from __future__ import annotations

import shlex
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np

from harness import atomic
from harness.config import RunConfig
from harness.data.dataset import FrameRef, part_frames, read_frame
from harness.data.labels import IGNORE
from harness.data.readers import reader_for
from harness.data.semantickitti import read_uint32_per_point
from harness.data.splits import Split
from harness.errors import ConfigError, HarnessError
from harness.train.distance import BINS as DISTANCE_BINS
from harness.train.distance import distance_confusions
from harness.train.engine import Evaluation, TrainingOutcome
from harness.train.evaluation import from_matrices
from harness.train.metrics import confusion_matrix

PLACEHOLDERS = (
    "root",
    "split",
    "seed",
    "workdir",
    "train_list",
    "val_list",
    "eval_list",
    "predictions",
)


def prediction_path(predictions: Path, ref: FrameRef) -> Path:
    return (
        Path(predictions)
        / "sequences"
        / ref.sequence
        / "predictions"
        / f"{int(ref.frame):06d}.label"
    )


def write_list(path: Path, split: Split, root: Path, frames: list[FrameRef]) -> None:
    reader = reader_for(split.dataset)
    lines = [
        f"{ref.sequence} {ref.frame} {reader.scan_path(root, ref.sequence, ref.frame)}"
        for ref in frames
    ]
    atomic.write_text(path, "\n".join(lines) + "\n")


def command_argv(template: str, values: dict, what: str) -> list[str]:
    """The template split like a shell would, then each word filled in: a value with a
    space or a quote stays one argument and is never parsed as shell syntax."""
    key = f"external.{what}_command"
    try:
        words = shlex.split(template)
    except ValueError as exc:
        raise ConfigError(f"{key}: cannot be split into words ({exc})") from None
    if not words:
        raise ConfigError(f"{key}: empty command")
    try:
        argv = [word.format(**values) for word in words]
    except (KeyError, IndexError) as exc:
        raise ConfigError(
            f"{key}: unknown placeholder {exc}; known: {', '.join(PLACEHOLDERS)}"
        ) from None
    except ValueError as exc:  # a lone brace
        raise ConfigError(f"{key}: {exc} (write a literal brace as {{{{ or }}}})") from None
    if shutil.which(argv[0]) is None:
        raise ConfigError(f"{key}: program {argv[0]!r} not found")
    return argv


def run_command(argv: list[str], log: Path, what: str) -> float:
    command = shlex.join(argv)
    start = time.perf_counter()
    with open(log, "ab") as handle:
        handle.write(f"$ {command}\n".encode())
        handle.flush()
        done = subprocess.run(argv, stdout=handle, stderr=subprocess.STDOUT)
    if done.returncode != 0:
        tail = log.read_text(errors="replace").splitlines()[-5:]
        raise HarnessError(
            f"external {what} command failed with exit code {done.returncode}: {command}\n  "
            + "\n  ".join(tail)
            + f"\n  (full log: {log})"
        )
    return time.perf_counter() - start


def read_prediction(path: Path, num_points: int, split: Split) -> np.ndarray:
    """Training ids of a raw-id prediction file; IGNORE where the method predicted an ignored id."""
    raw = read_uint32_per_point(path, num_points, "predictions")
    return split.label_map.to_train((raw & 0xFFFF).astype(np.int64), str(path))


def evaluate_predictions(
    split: Split, root: Path, frames: list[FrameRef], predictions: Path
) -> Evaluation:
    reader = reader_for(split.dataset)
    k = len(split.classes)
    start = time.perf_counter()
    per_sequence: dict[str, np.ndarray] = {}
    per_distance = np.zeros((len(DISTANCE_BINS), k + 1, k + 1), np.int64)
    for ref in frames:
        truth = reader.read_labels(root, ref.sequence, ref.frame)
        predicted = read_prediction(prediction_path(predictions, ref), len(truth), split)
        # A prediction of an ignored id scores as a miss of the true class: an extra column,
        # the Evaluation's misses.
        predicted = np.where(predicted == IGNORE, k, predicted)
        cm = confusion_matrix(truth, predicted, k + 1)
        per_sequence[ref.sequence] = per_sequence.get(ref.sequence, 0) + cm
        distances = read_frame(split, root, ref).distances()
        per_distance += distance_confusions(truth, predicted, distances, k + 1)
    sequences = sorted(per_sequence)
    stacked = np.stack([per_sequence[s] for s in sequences]).astype(np.int64)
    return from_matrices(sequences, stacked, per_distance, time.perf_counter() - start, True)


def run_external(
    config: RunConfig, split: Split, root: Path, seed: int, folder: Path, parts: tuple[str, ...]
) -> TrainingOutcome:
    ext = config.external
    if not ext.train_command or not ext.predict_command:
        raise ConfigError(
            "method external needs --set external.train_command=... and --set external.predict_command=..."
        )
    folder.mkdir(parents=True, exist_ok=True)
    lists = {}
    for part in ("train", "val"):
        lists[part] = folder / f"{part}.txt"
        write_list(lists[part], split, root, part_frames(split, root, (part,)))
    lists["eval"] = folder / "eval.txt"
    write_list(lists["eval"], split, root, part_frames(split, root, parts))
    values = {
        "root": str(root), "split": split.name, "seed": str(seed), "workdir": str(folder),
        "train_list": str(lists["train"]), "val_list": str(lists["val"]), "eval_list": str(lists["eval"]),
        "predictions": str(folder / "predictions"),
    }  # fmt: skip
    # Both templates are checked before the (long) training command starts.
    train = command_argv(ext.train_command, values, "train")
    predict = command_argv(ext.predict_command, values, "predict")
    log = folder / "external.log"
    train_seconds = run_command(train, log, "train")
    run_command(predict, log, "predict")
    evaluations = {
        part: evaluate_predictions(
            split, root, part_frames(split, root, (part,)), folder / "predictions"
        )
        for part in parts
    }
    return TrainingOutcome(
        evaluations=evaluations, checkpoint=str(folder / "predictions"), checkpoint_policy="external",
        epochs=0, resumed_from_epoch=None, best_epoch=None, history=[], train_seconds=train_seconds,
    )  # fmt: skip
