"""The public check of a method, for the tests of a package that adds one (docs/plugins.md).

`check_method` trains the method for one epoch on the toy split, simulated on the spot,
and checks that every labelled point of its validation scans was scored: counted from the
label files, not from anything the method returns. It needs nothing of the harness's own
test suite, so a separate package's test is three lines:

    from harness.run.testing import check_method

    def test_my_method(tmp_path):
        check_method("my-method", tmp_path)
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from harness.config import SELECTION_PART
from harness.data.dataset import part_frames, read_frame
from harness.data.labels import IGNORE
from harness.data.splits import load_split
from harness.data.toy import make_toy, toy_config
from harness.train.engine import train_and_evaluate
from harness.train.method import Method, get_method, resolve_config

# One training pass, from the first step at the peak rate (no warm-up of a pass that short).
ONE_EPOCH = ("train.epochs=1", "optim.warmup_epochs=0", "train.eval_every=null")
# A coarse toy sensor: the toy split's scans (its sequences and counts) in a second each.
TOY_SENSOR = {"beams": 8, "azimuth_steps": 128}


@dataclass(frozen=True)
class MethodCheck:
    """What one check found."""

    method: str
    labelled_points: int  # labelled points of the validation scans, from their label files
    scored_points: int  # points in the validation part's confusion matrix
    miou_all: float  # after one epoch: a number, not a measure of the method
    seconds: float


def toy_data(folder: Path) -> Path:
    """The toy split's scans under `folder`/toy, simulated once (a coarse sensor)."""
    root = folder / "toy"
    if not (root / "toy.json").is_file():
        make_toy(root, toy_config(load_split("toy").toy, **TOY_SENSOR), progress=False)
    return root


def check_method(
    method: str | Method, folder: str | Path, overrides: tuple[str, ...] = (), seed: int = 0
) -> MethodCheck:
    """Train `method` (a name of the harness.methods entry points, or a Method) one epoch on
    the toy split under `folder`, with its toy recipe and `overrides` (`--set` assignments),
    on the CPU; an AssertionError unless every labelled validation point was scored."""
    start = time.perf_counter()
    method = get_method(method) if isinstance(method, str) else method
    folder = Path(folder)
    split, root = load_split("toy"), toy_data(folder)
    config = resolve_config(method, split, [*ONE_EPOCH, *overrides])
    outcome = train_and_evaluate(
        method, split, root, config, seed, folder / "run", torch.device("cpu"),
        folder / "cache", progress=False,
    )  # fmt: skip
    labelled = sum(
        int(np.count_nonzero(read_frame(split, root, ref).labels != IGNORE))
        for ref in part_frames(split, root, (SELECTION_PART,))
    )
    evaluation = outcome.evaluations[SELECTION_PART]
    misses = 0 if evaluation.misses is None else int(evaluation.misses.sum())
    scored = int(evaluation.confusion.sum()) + misses  # a miss is scored: a false negative
    if scored != labelled:
        raise AssertionError(
            f"method {method.name}: {scored:,} points scored of the {labelled:,} labelled "
            f"points of the toy's {SELECTION_PART} scans; every labelled point must be scored"
        )
    seconds = round(time.perf_counter() - start, 1)
    return MethodCheck(method.name, labelled, scored, round(evaluation.miou_all, 2), seconds)
