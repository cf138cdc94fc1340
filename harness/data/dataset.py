"""torch Datasets over a split's parts: read, mix (training), then the method's input pipeline.

Every random draw of a training item comes from a Generator seeded by (run seed,
epoch, item index), so a run is reproducible whatever the number of workers, and a
resumed run sees the same data as an uninterrupted one.
"""

from __future__ import annotations

import inspect
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from torch.utils.data import Dataset

from harness.config import AugmentConfig
from harness.data import augment, labels
from harness.data.augment import (
    CUTMIX_CLASSES,
    CUTMIX_SURFACES,
    InstanceBank,
    bank_cache_path,
    instance_cutmix,
    load_or_build_bank,
    polarmix,
)
from harness.data.content import DigestCache, files_digest
from harness.data.readers import reader_for
from harness.data.scan import Scan
from harness.data.splits import Split
from harness.errors import DataError
from harness.seeding import item_rng, vote_rng


class SampleMaker(Protocol):
    """A method's input pipeline as the datasets use it (harness/train/pipeline.py)."""

    def training_sample(
        self, scan: Scan, augment: AugmentConfig, rng: np.random.Generator
    ) -> Any: ...

    def evaluation_sample(self, scan: Scan, rng: np.random.Generator | None) -> Any: ...


@dataclass(frozen=True)
class FrameRef:
    sequence: str
    frame: str


def part_frames(split: Split, root: str | Path, parts: tuple[str, ...]) -> list[FrameRef]:
    """The scans of `parts` on disk, in order; a part that states its scan count must have it
    (another count is another dataset: every user of a part's frames is refused alike)."""
    reader = reader_for(split.dataset)
    frames = []
    for part in parts:
        selection = split.part(part)
        found = [
            FrameRef(sequence, f)
            for sequence in selection.sequences
            for f in selection.select(reader.list_frames(root, sequence))
        ]
        if selection.scans is not None and len(found) != selection.scans:
            raise DataError(
                root, f"part {part} of split {split.name}: {len(found)} scans on disk, "
                f"the split expects {selection.scans} (see `harness splits check`)",
            )  # fmt: skip
        if split.subset is not None and split.subset.part == part:
            found = _subset_frames(split, root, found)
        frames += found
    if not frames:
        raise DataError(
            root, f"no scans found for the {'+'.join(parts)} part of split {split.name}"
        )
    return frames


def _subset_frames(split: Split, root: str | Path, found: list[FrameRef]) -> list[FrameRef]:
    """The frames of a part that its subset keeps; a subset naming a frame the part does
    not have on disk is another dataset's, refused."""
    subset = split.subset
    wanted = set(subset.frames)
    kept = [ref for ref in found if f"{ref.sequence}/{ref.frame}" in wanted]
    if len(kept) != len(wanted):
        have = {f"{ref.sequence}/{ref.frame}" for ref in found}
        missing = sorted(wanted - have)
        raise DataError(
            root, f"subset {subset.label} of split {split.name}: frames {missing[:5]} are not "
            f"in its part {subset.part} on disk",
        )  # fmt: skip
    return kept


def read_frame(
    split: Split, root: str | Path, ref: FrameRef, laser_root: str | None = None
) -> Scan:
    return reader_for(split.dataset).read(root, ref.sequence, ref.frame, laser_root)


def class_ids(split: Split, names: tuple[str, ...]) -> tuple[int, ...]:
    return tuple(split.classes.index(n) for n in names if n in split.classes)


def frames_digest(
    split: Split,
    root: str | Path,
    frames: list[FrameRef],
    cache: DigestCache,
    laser_root: str | None = None,
) -> dict:
    """Bytes and one digest of every file `frames` are read from (harness/data/content.py),
    each file once; closes `cache`."""
    reader = reader_for(split.dataset)
    extra = {"laser_root": laser_root} if reader.laser_rows and laser_root else {}
    try:
        files = [
            (ref.sequence, path)
            for ref in frames
            for path in reader.frame_files(root, ref.sequence, ref.frame, **extra)
        ]
        return files_digest(files, cache)
    finally:
        cache.close()


def training_bank(
    split: Split, root: str | Path, frames: list[FrameRef], cache_dir: Path
) -> InstanceBank:
    """The Instance CutMix bank of exactly these training frames, cached by their content
    and the code that extracts it."""
    reader = reader_for(split.dataset)
    data = frames_digest(split, root, frames, DigestCache(cache_dir))["content"]
    scans = (read_frame(split, root, ref) for ref in frames)
    ids = class_ids(split, CUTMIX_CLASSES)
    refs = [(f.sequence, f.frame) for f in frames]
    code = tuple(
        Path(inspect.getsourcefile(m))
        for m in (augment, labels, sys.modules[__name__], inspect.getmodule(reader.read_scan))
    )
    path = bank_cache_path(cache_dir, split.name, data, refs, ids, code)
    return load_or_build_bank(scans, ids, path)


class TrainingSet(Dataset):
    def __init__(
        self,
        split: Split,
        root: str | Path,
        frames: list[FrameRef],
        pipeline: SampleMaker,
        augment: AugmentConfig,
        seed: int,
        bank: InstanceBank | None = None,
        laser_root: str | None = None,
    ):
        self.split, self.root, self.frames = split, root, frames
        self.pipeline, self.augment, self.seed = pipeline, augment, seed
        self.bank, self.laser_root = bank, laser_root

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, key: tuple[int, ...]) -> Any:
        """Frame `index` as drawn in `epoch` (and, in a staged training, made into its
        `stage`'s input): the key carries both so that workers kept across epochs need no
        word from the main process."""
        epoch, index, *stage = key
        pipeline = self.pipeline.stage(stage[0]) if stage else self.pipeline
        rng = item_rng(self.seed, epoch, index)
        scan = read_frame(self.split, self.root, self.frames[index], self.laser_root)
        if self.augment.polarmix:
            other = read_frame(
                self.split, self.root, self.frames[int(rng.integers(len(self)))], self.laser_root
            )
            scan = polarmix(scan, other, class_ids(self.split, CUTMIX_CLASSES), rng)
        if self.augment.instance_cutmix and self.bank is not None:
            scan = instance_cutmix(
                scan, self.bank, class_ids(self.split, CUTMIX_SURFACES), self.augment, rng
            )
        # FRNet's FrustumMix and InstanceCopy: each mixes in a scan of its own draw
        partners = getattr(pipeline, "partner_scans", 0)
        if partners:
            others = [
                read_frame(self.split, self.root, self.frames[int(rng.integers(len(self)))],
                           self.laser_root)
                for _ in range(partners)
            ]  # fmt: skip
            return pipeline.training_sample(scan, self.augment, rng, others)
        return pipeline.training_sample(scan, self.augment, rng)


@dataclass
class EvaluationItem:
    votes: list  # one sample per test-time vote, each with its upsampling index
    labels: np.ndarray | None  # training ids of every original point
    ref: FrameRef
    distances: np.ndarray  # (M,) of every original point from the sensor, m (scores by distance)


class EvaluationSet(Dataset):
    """Scans for scoring: the first vote is the scan as it is; later votes (test-time
    augmentation) are rotated, flipped and scaled copies."""

    def __init__(
        self,
        split: Split,
        root: str | Path,
        frames: list[FrameRef],
        pipeline: SampleMaker,
        votes: int = 1,
        seed: int = 0,
        laser_root: str | None = None,
    ):
        self.split, self.root, self.frames = split, root, frames
        self.pipeline, self.votes, self.seed, self.laser_root = pipeline, votes, seed, laser_root

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, index: int) -> EvaluationItem:
        scan = read_frame(self.split, self.root, self.frames[index], self.laser_root)
        votes = [self.pipeline.evaluation_sample(scan, None)]
        votes += [
            self.pipeline.evaluation_sample(scan, vote_rng(self.seed, vote, index))
            for vote in range(1, self.votes)
        ]
        return EvaluationItem(votes, scan.labels, self.frames[index], scan.distances())


def keep_items(items: list) -> list:
    """collate_fn that leaves a list of items as it is."""
    return items
