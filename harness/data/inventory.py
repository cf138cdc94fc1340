"""What is on disk for a split, and what one scan holds: the facts behind `splits check`
and `data inspect`."""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from harness.data.content import DigestCache
from harness.data.dataset import FrameRef, part_frames
from harness.data.fingerprint import QUANTUM, SKETCH, PointFingerprint, fingerprint, overlaps
from harness.data.labels import IGNORE
from harness.data.preprocess import crop_mask
from harness.data.readers import reader_for
from harness.data.scan import Scan
from harness.data.splits import Part, Split
from harness.errors import DataError


@dataclass
class SequenceReport:
    sequence: str
    scans: int = 0
    labels: int = 0
    missing_labels: list[str] = field(default_factory=list)  # scans without a label file
    unexpected_labels: list[str] = field(default_factory=list)  # label files without a scan
    problem: str | None = None  # the sequence itself is missing or unreadable
    bad_scans: list[str] = field(default_factory=list)  # what reading a scan refused, one per scan


@dataclass
class PartReport:
    part: str
    expected_scans: int | None
    sequences: list[SequenceReport]

    @property
    def scans(self) -> int:
        return sum(s.scans for s in self.sequences)

    @property
    def ok(self) -> bool:
        complete = all(
            s.problem is None and not s.missing_labels and not s.unexpected_labels
            and not s.bad_scans
            for s in self.sequences
        )  # fmt: skip
        return complete and (self.expected_scans is None or self.expected_scans == self.scans)


@dataclass
class SplitReport:
    split: str
    root: str
    parts: list[PartReport]
    train_class_points: dict[str, int]  # every class of the split, 0 where absent
    absent_from_train: list[str]
    shared_scans: list[str] = field(default_factory=list)  # scans two parts share
    near_scans: list[str] = field(default_factory=list)  # most points in common: a warning

    @property
    def ok(self) -> bool:
        return all(p.ok for p in self.parts) and not self.shared_scans

    def to_dict(self) -> dict:
        out = asdict(self)
        out["ok"] = self.ok
        for part, report in zip(out["parts"], self.parts):
            part["scans"], part["ok"] = report.scans, report.ok
        return out


def check_split(
    split: Split,
    root: str | Path,
    progress: bool = True,
    laser_root: str | None = None,
    cache_dir: Path | None = None,
) -> SplitReport:
    """Count scans and labels per part, read every scan as a run would (what it refuses
    is listed per sequence), count the training points of every class and list the scans
    two parts share (copies, which fail the check, and near-copies, which do not)."""
    parts = [
        PartReport(part.name, part.scans, sequence_reports(split, root, part, laser_root, progress))
        for part in split.parts.values()
    ]
    counts = class_counts_of_part(split, root, "train", progress)
    absent = [name for name, n in counts.items() if n == 0]
    try:
        shared = shared_scans(split, root, cache_dir)
    except DataError:  # a part missing on disk: reported above, sequence by sequence
        shared = SharedScans([], [])
    return SplitReport(split.name, str(root), parts, counts, absent, shared.copies, shared.near)


def scan_problems(
    split: Split, root: str | Path, part: str, laser_root: str | None = None, progress: bool = False
) -> list[str]:
    """What a run would trip over in a part, one line each: a missing sequence, the scans of
    a labelled part without a label file (one line per sequence), what reading a scan refuses."""
    problems = []
    for report in sequence_reports(split, root, split.part(part), laser_root, progress):
        if report.problem:
            problems.append(report.problem)
            continue
        if report.missing_labels:
            missing = report.missing_labels
            problems.append(
                str(
                    DataError(
                        Path(root) / report.sequence,
                        f"{len(missing)} scans of the labelled {part} part of split {split.name} "
                        f"have no label file (first: {missing[0]}); restore them, or mark the "
                        "part `labelled: false` in the split file",
                    )
                )
            )
        problems += report.bad_scans
    return problems


def sequence_reports(
    split: Split, root: str | Path, part: Part, laser_root: str | None, progress: bool
) -> list[SequenceReport]:
    """Per sequence of `part`: its scans and label files listed and every scan read once. A
    scan without its label file is listed among the missing labels alone (its points are
    still read), never again among the refused scans."""
    reader = reader_for(split.dataset)
    reports = []
    for sequence in part.sequences:
        report = SequenceReport(sequence)
        reports.append(report)
        try:
            scans = part.select(reader.list_frames(root, sequence))
            labels = part.select(reader.list_label_frames(root, sequence))
        except DataError as exc:
            report.problem = str(exc)
            continue
        report.scans, report.labels = len(scans), len(labels)
        if part.labelled:
            report.missing_labels = sorted(set(scans) - set(labels))
        report.unexpected_labels = sorted(set(labels) - set(scans))
        report.bad_scans = _read_problems(
            split,
            root,
            sequence,
            scans,
            set(report.missing_labels),
            laser_root,
            progress,
            part.name,
        )
    return reports


def _read_problems(
    split: Split, root, sequence: str, frames: list[str], unlabelled: set[str], laser_root,
    progress: bool, part: str,
) -> list[str]:  # fmt: skip
    reader = reader_for(split.dataset)
    problems = []
    for frame in tqdm(
        frames, desc=f"reading {part} scans", unit="scan", disable=not progress, leave=False
    ):
        try:
            scan = reader.read(
                root, sequence, frame, laser_root, with_labels=frame not in unlabelled
            )
        except DataError as exc:
            problems.append(str(exc))
            continue
        if not crop_mask(scan.points, split.crop_min, split.crop_max).any():
            problems.append(f"{scan.source}: no point strictly inside the split's crop box")
    return problems


def class_counts_of_part(
    split: Split, root: str | Path, part: str, progress: bool = True
) -> dict[str, int]:
    """Labelled points per class over every labelled scan of a part."""
    reader = reader_for(split.dataset)
    frames = []
    selection = split.part(part)
    for sequence in selection.sequences:
        try:
            names = selection.select(reader.list_label_frames(root, sequence))
            frames += [(sequence, f) for f in names]
        except DataError:
            continue  # reported as a missing sequence by the caller
    # An unreadable label file is left out here: the caller lists it among the bad scans.
    total = labelled_points(split, root, frames, progress, f"reading {part} labels", skip_bad=True)
    return {name: int(n) for name, n in zip(split.classes, total)}


def labelled_points(
    split: Split,
    root: str | Path,
    frames: list[tuple[str, str]],
    progress: bool = False,
    desc: str = "",
    skip_bad: bool = False,
) -> np.ndarray:
    """(K,) labelled points per class over the given (sequence, frame) scans; with
    `skip_bad`, label files the reader refuses are left out instead of raising."""
    reader = reader_for(split.dataset)
    total = np.zeros(len(split.classes), dtype=np.int64)
    for sequence, frame in tqdm(frames, desc=desc, unit="scan", disable=not progress):
        try:
            labels = reader.read_labels(root, sequence, frame)
        except DataError:
            if skip_bad:
                continue
            raise
        total += np.bincount(labels[labels != IGNORE], minlength=len(split.classes))
    return total


def describe_scan(scan: Scan, class_names: tuple[str, ...]) -> dict:
    """Point count, per-class counts, ignored points and coordinate bounds of one scan."""
    info = {
        "source": scan.source,
        "points": len(scan),
        "bounds": {
            axis: [float(scan.points[:, i].min()), float(scan.points[:, i].max())]
            if len(scan)
            else None
            for i, axis in enumerate("xyz")
        },
        "intensity": [float(scan.intensity.min()), float(scan.intensity.max())]
        if len(scan)
        else None,
    }
    if scan.labels is not None:
        labels = scan.labels
        counts = np.bincount(labels[labels != IGNORE], minlength=len(class_names))
        info["ignored_points"] = int((labels == IGNORE).sum())
        info["class_points"] = {name: int(n) for name, n in zip(class_names, counts) if n}
    if scan.instances is not None:
        info["instances"] = int(len(np.unique(scan.instances[scan.instances > 0])))
    return info


@dataclass(frozen=True)
class SharedScans:
    """Scans two parts of a split share, one line each."""

    copies: list[str]  # one file reached twice, equal bytes, or the same points reordered
    near: list[str]  # HIGH_OVERLAP or more of the smaller scan's points in both


def shared_scans(split: Split, root: str | Path, cache_dir: Path | None = None) -> SharedScans:
    """The scans two parts of `split` share: the same file reached twice (a sequence folder
    that is a symlink to another, a hard link), two files of equal content (a copy), two scans
    of the same points in another order, and pairs with most of their points in common (a copy
    with some points dropped; harness/data/fingerprint.py). Training on what is then scored is
    no result. Points are compared, never labels: two real scans never hold the same points,
    while two unlabelled scans may hold the same label file. File digests and fingerprints
    are cached (harness/data/content.py); a scan the reader refuses is left to the checks
    that report it."""
    reader = reader_for(split.dataset)
    cache = DigestCache(cache_dir)
    scans = [(name, ref) for name in split.parts for ref in part_frames(split, root, (name,))]
    try:
        paths = [reader.scan_path(root, ref.sequence, ref.frame) for _, ref in scans]
        copies, copied = _equal_keys(scans, paths, [cache.digest(p)[1] for p in paths], "")
        prints = [_fingerprint(reader, root, ref, cache) for _, ref in scans]
    finally:
        cache.close()
    digests = [None if p is None or i in copied else p.digest for i, p in enumerate(prints)]
    reordered, permuted = _equal_keys(scans, paths, digests, " in another order")
    kept = [i for i, p in enumerate(prints) if p is not None and i not in copied | permuted]
    near = []
    for i, j, share in overlaps([prints[i] for i in kept], [scans[i][0] for i in kept]):
        (first, a), (second, b) = scans[kept[i]], scans[kept[j]]
        near.append(
            str(
                DataError(
                    paths[kept[j]],
                    f"scan {b.frame} of sequence {b.sequence} ({second}) and scan {a.frame} "
                    f"of sequence {a.sequence} ({first}) have about {int(share * 100)} % of "
                    f"the smaller one's points in common (at {QUANTUM * 1000:g} mm): a copy "
                    "with points dropped, unless one scene was really scanned twice",
                )
            )
        )
    return SharedScans(copies + reordered, near)


def _equal_keys(
    scans: list[tuple[str, FrameRef]], paths: list[Path], keys: list[str | None], how: str
) -> tuple[list[str], set[int]]:
    """One line per scan whose key (None: not compared) a scan of another part had first,
    and the indices of every scan so paired."""
    seen: dict[str, int] = {}
    problems, paired = [], set()
    for index, ((name, ref), key) in enumerate(zip(scans, keys)):
        if key is None:
            continue
        first = seen.setdefault(key, index)
        (first_name, first_ref) = scans[first]
        if first_name == name:
            continue
        paired |= {first, index}
        problems.append(
            str(
                DataError(
                    paths[index],
                    f"scan {ref.frame} of sequence {ref.sequence} ({name}) holds the points of "
                    f"scan {first_ref.frame} of sequence {first_ref.sequence} ({first_name})"
                    f"{how}: two parts share data",
                )
            )
        )
    return problems, paired


def _fingerprint(reader, root: str | Path, ref: FrameRef, cache: DigestCache):
    """The point fingerprint of one scan (None where the reader refuses it), cached under the
    digests of the files it is read from (for PandaSet the poses too, which move its points)."""
    files = [Path(p) for p in reader.frame_files(root, ref.sequence, ref.frame)]
    key = hashlib.sha256(
        "\n".join(
            [f"v1 {QUANTUM} {SKETCH} {reader.name}"]
            + [cache.digest(p)[1] for p in files if p.exists()]
        ).encode()
    ).hexdigest()
    stored = cache.stored_fingerprint(key)
    if stored is not None and len(stored[2]) == 8 * min(stored[0], SKETCH):  # else damaged
        points, digest, sketch = stored
        return PointFingerprint(points, digest, np.frombuffer(sketch, dtype=np.uint64).copy())
    try:
        scan = reader.read(root, ref.sequence, ref.frame, with_labels=False)
    except DataError:
        return None
    found = fingerprint(scan.points)
    cache.store_fingerprint(key, found.points, found.digest, found.sketch.tobytes())
    return found
