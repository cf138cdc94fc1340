"""A stored record checked when read: its schema, the keys readers rely on, its content
digest, and its numbers against what they were computed from. Reading is not computing a run,
so this module is outside the run-set code digest (harness/run/code_digest.py), while the
record's builder (harness/run/schema.py) is inside it.

The confusion matrices, with the misses per class beside them where a method counts misses
(schema 5; none where absent), are the truth of a record: every derived number (per-class IoU,
both mIoUs, the class flags, of the headline and of every part; the per-sequence and the
distance bins' matrices' and misses' sums; the bins' IoUs) is recomputed from them and the
training points when the record is read, and a record whose stored numbers disagree, hold NaN, a negative or > 100 IoU,
a wrong type or a missing class, or whose matrices score no labelled point, is refused with
one line naming the file. A hand
edit of any number, or a record copied into another seed's folder, cannot reach a table.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from harness.errors import HarnessError
from harness.names import stable_hash
from harness.run.schema import READABLE_SCHEMAS
from harness.seeding import derive_seed
from harness.train.distance import BINS as DISTANCE_BINS
from harness.train.distance import summarise_bins
from harness.train.metrics import summarise

# The keys every reader of records relies on, with the JSON types they must have.
REQUIRED_KEYS: dict[str, tuple[type, ...]] = {
    "method": (str,),
    "split": (str,),
    "seed": (int,),
    "config_hash": (str,),
    "config": (dict,),
    "miou_all": (int, float),
    "miou_present": (int, float, type(None)),
    "classes": (list,),
    "iou": (dict,),
    "class_flags": (dict,),
    "confusion": (list,),
    "train_class_points": (dict,),
}

# Written by every run since run sets; older records may lack them.
RUN_SET_KEYS: dict[str, tuple[type, ...]] = {
    "variant": (str,),
    "run_set": (dict,),
    "parts": (dict,),
}
PART_KEYS = ("miou_all", "iou", "class_flags")

# Stored IoUs are rounded to 4 decimals; a recomputed value farther than this was edited.
TOLERANCE = 1e-3
HEADLINE = "headline"


def refuse(path: Path, why: str) -> HarnessError:
    return HarnessError(f"{path}: refused run record ({why})")


def content_digest(record: dict) -> str:
    """The digest a record carries of everything else it holds (its JSON values)."""
    return stable_hash({k: v for k, v in record.items() if k != "content_digest"})


def verify_content(path: Path, record: dict) -> None:
    if record.get("content_digest") != content_digest(record):
        raise refuse(path, "its content digest does not match what it holds: edited by hand?")


def verify_numbers(path: Path, record: dict) -> None:
    """Every derived number of `record` against its confusion matrices."""
    classes = record["classes"]
    if not classes or not all(isinstance(c, str) and c for c in classes):
        raise refuse(path, "classes must be a non-empty list of names")
    if len(set(classes)) != len(classes):
        raise refuse(path, "a class is listed twice")
    train_points = _train_points(path, record.get("train_class_points"), classes)
    parts = record.get("parts") or {record.get("eval_part", "val"): record}
    for part, scores in [(HEADLINE, record), *parts.items()]:
        _verify_part(path, part, scores, classes, train_points)
    selected = parts.get(record.get("eval_part"))
    if selected is not None and any(
        selected.get(k) != record.get(k)
        for k in ("confusion", "misses", "iou", "miou_all", "by_distance")
    ):
        raise refuse(path, f"its headline numbers are not those of part {record['eval_part']}")


def _train_points(path: Path, counts: object, classes: list[str]) -> np.ndarray:
    if not isinstance(counts, dict) or set(counts) != set(classes):
        raise refuse(path, "train_class_points must give every class of the record")
    values = [counts[c] for c in classes]
    if any(not _count(v) for v in values):
        raise refuse(path, "train_class_points must be counts (integers >= 0)")
    return np.asarray(values, dtype=np.int64)


# A count above this cannot come from a scan (and would overflow int64 sums).
MAX_COUNT = 2**53


def _count(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value < MAX_COUNT


def _matrix(path: Path, what: str, value: object, k: int) -> np.ndarray:
    if (
        not isinstance(value, list)
        or len(value) != k
        or any(not isinstance(row, list) or len(row) != k for row in value)
        or any(not _count(v) for row in value for v in row)
    ):
        raise refuse(path, f"{what} must be a {k} x {k} matrix of counts")
    return np.asarray(value, dtype=np.int64)


def _misses(path: Path, what: str, value: object, k: int) -> np.ndarray:
    """A list of K miss counts; absent (None) reads as none."""
    if value is None:
        return np.zeros(k, np.int64)
    if not isinstance(value, list) or len(value) != k or any(not _count(v) for v in value):
        raise refuse(path, f"{what} must be a list of {k} counts")
    return np.asarray(value, dtype=np.int64)


def _verify_part(
    path: Path, part: str, scores: object, classes: list[str], train_points: np.ndarray
) -> None:
    if not isinstance(scores, dict):
        raise refuse(path, f"scores of part {part} are not a mapping")
    cm = _matrix(
        path, f"the confusion matrix of part {part}", scores.get("confusion"), len(classes)
    )
    misses = _misses(path, f"the misses of part {part}", scores.get("misses"), len(classes))
    if cm.sum() + misses.sum() == 0:
        raise refuse(path, f"part {part} scores no labelled point")
    _verify_sequences(path, part, scores, classes, cm, misses)
    expected = summarise(cm, tuple(classes), train_points, misses)
    iou = scores.get("iou")
    if not isinstance(iou, dict) or set(iou) != set(classes):
        missing = sorted(set(classes) - set(iou or {})) if isinstance(iou, dict) else classes
        raise refuse(path, f"iou of part {part} must give every class (missing: {missing})")
    for name in classes:
        _same(path, f"IoU of {name} ({part})", iou[name], expected["iou"][name], percent=True)
    for key in ("miou_all", "miou_present"):
        _same(path, f"{key} ({part})", scores.get(key), expected[key], percent=True)
    if scores.get("class_flags") != expected["class_flags"]:
        raise refuse(path, f"class_flags of part {part} disagree with its confusion matrix")
    _verify_distance_bins(path, part, scores.get("by_distance"), classes, cm, misses)


def _verify_sequences(
    path: Path, part: str, scores: dict, classes: list[str], cm: np.ndarray, misses: np.ndarray
) -> None:
    """The sequences' matrices and misses, where stored, sum to the part's own."""
    per_sequence = scores.get("confusion_per_sequence", {})
    missed = scores.get("misses_per_sequence", {})
    if not isinstance(per_sequence, dict) or not isinstance(missed, dict):
        raise refuse(
            path, f"confusion_per_sequence or misses_per_sequence of part {part} is not a mapping"
        )
    if not per_sequence:
        return
    if set(missed) - set(per_sequence):
        raise refuse(path, f"misses_per_sequence of part {part} names a sequence it does not score")
    total = sum(
        _matrix(path, f"the confusion matrix of sequence {s} ({part})", m, len(classes))
        for s, m in per_sequence.items()
    )
    if not np.array_equal(total, cm):
        raise refuse(
            path, f"the sequences' confusion matrices of part {part} do not sum to its own"
        )
    missed_total = sum(
        _misses(path, f"the misses of sequence {s} ({part})", missed.get(s), len(classes))
        for s in per_sequence
    )
    if not np.array_equal(missed_total, misses):
        raise refuse(path, f"the sequences' misses of part {part} do not sum to its own")


def _verify_distance_bins(
    path: Path, part: str, bins: object, classes: list[str], cm: np.ndarray, misses: np.ndarray
) -> None:
    """The bins by distance are harness/train/distance.py's, their matrices and misses sum to
    the part's own (every scored point is in one bin) and their IoUs are those they give."""
    names = [b.name for b in DISTANCE_BINS]
    if not isinstance(bins, list) or any(not isinstance(b, dict) for b in bins):
        raise refuse(path, f"by_distance of part {part} must be a list of bins {names}")
    found = [(b.get("bin"), b.get("lower_m"), b.get("upper_m")) for b in bins]
    if found != [(b.name, b.lower_m, b.upper_m) for b in DISTANCE_BINS]:
        raise refuse(path, f"by_distance of part {part} has bins {found}, not {names}")
    matrices = np.stack([
        _matrix(path, f"the confusion matrix of distance bin {b['bin']} ({part})", b.get("confusion"), len(classes))
        for b in bins
    ])  # fmt: skip
    if not np.array_equal(matrices.sum(axis=0), cm):
        raise refuse(
            path, f"the distance bins' confusion matrices of part {part} do not sum to its own"
        )
    missed = np.stack([
        _misses(path, f"the misses of distance bin {b['bin']} ({part})", b.get("misses"), len(classes))
        for b in bins
    ])  # fmt: skip
    if not np.array_equal(missed.sum(axis=0), misses):
        raise refuse(path, f"the distance bins' misses of part {part} do not sum to its own")
    for stored, expected in zip(bins, summarise_bins(matrices, tuple(classes), missed)):
        where = f"distance bin {stored['bin']} ({part})"
        iou = stored.get("iou")
        if not isinstance(iou, dict) or set(iou) != set(classes):
            raise refuse(path, f"iou of {where} must give every class")
        for name in classes:
            _same(path, f"IoU of {name} in {where}", iou[name], expected["iou"][name], percent=True)
        _same(path, f"miou_present of {where}", stored.get("miou_present"),
              expected["miou_present"], percent=True)  # fmt: skip


def _same(path: Path, what: str, stored: object, computed: float | None, percent: bool) -> None:
    """A stored number against the one recomputed (None: undefined, as 0/0 or NaN)."""
    if computed is not None and math.isnan(computed):
        computed = None
    if stored is None or computed is None:
        if stored is not computed:
            raise refuse(path, f"{what} is {stored} but its confusion matrix gives {computed}")
        return
    if not isinstance(stored, int | float) or isinstance(stored, bool) or not math.isfinite(stored):
        raise refuse(path, f"{what} is {stored!r}, not a finite number")
    if percent and not 0.0 <= stored <= 100.0:
        raise refuse(path, f"{what} is {stored}, outside 0-100")
    if abs(stored - computed) > TOLERANCE:
        raise refuse(path, f"{what} is {stored} but its confusion matrix gives {computed:.4f}")


# What the records of the schemas it cannot read lack (a refusal says it).
SCHEMA_CHANGE = (
    "records before schema 4 lack the scores by distance, before 3 the content and code digests"
    " (schema 4 reads as 5 without misses)"
)


def check_record(path: Path, data: dict) -> None:
    """Refuse a record read back from `path` of another schema, that lacks what readers rely
    on, whose content digest does not match or whose numbers disagree with its confusion
    matrices (harness/run/verify.py). Records before schema 3 carry no content digest and
    name no code or data content, so nothing would say they are what they claim; records before
    schema 4 hold no scores by distance, which every report shows: rerun them."""
    if data.get("schema") not in READABLE_SCHEMAS:
        raise HarnessError(
            f"{path}: refused run record (schema {data.get('schema')}, this harness reads "
            f"schemas {', '.join(map(str, READABLE_SCHEMAS))}: {SCHEMA_CHANGE}; rerun it)"
        )
    for key, types in REQUIRED_KEYS.items():
        value = data.get(key)
        if key not in data or not isinstance(value, types) or isinstance(value, bool):
            raise HarnessError(
                f"{path}: corrupt run record (key {key!r} missing or of the wrong type)"
            )
    for key, types in RUN_SET_KEYS.items():  # what selection and tables read
        if key in data and not isinstance(data[key], types):
            raise HarnessError(f"{path}: corrupt run record (key {key!r} of the wrong type)")
    for part, scores in data.get("parts", {}).items():
        if not isinstance(scores, dict) or any(
            not isinstance(scores.get(k), REQUIRED_KEYS[k]) for k in PART_KEYS
        ):
            raise HarnessError(f"{path}: corrupt run record (scores of part {part!r})")
    verify_content(path, data)
    verify_seed(path, data)
    verify_numbers(path, data)


def verify_seed(path: Path, record: dict) -> None:
    """A record's seed is the one `harness run` derives for its repeat (harness/run/runner.py),
    so a copy renamed to another repeat's seed is refused. Every record `harness run` writes
    names both; one without them (written by hand) has nothing to check."""
    base, repeat = record.get("base_seed"), record.get("repeat")
    if base is None and repeat is None:
        return
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in (base, repeat)):
        raise refuse(path, "base_seed and repeat must be integers")
    if record["seed"] != derive_seed(base, record["method"], record["split"], repeat):
        raise refuse(
            path, f"seed {record['seed']} is not the seed of repeat {repeat} (base seed {base})"
        )
