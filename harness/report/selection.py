"""Which stored runs fill which row: the one selection rule of tables, export, results and report.

A row spec names (method, split, variant). The runs that fit it are grouped by run set
(the digest of configuration, split content and data; harness/run/identity.py); exactly one
run set must fit, else the caller gets an error listing the candidates and how to choose
(--choose DIGEST). No cell ever pools two run sets. Within a run set, best-of-N and
checkpoints are chosen on validation; the scores of other parts (test) are those of the
runs chosen there, from the same weights.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from harness.config import SELECTION_PART
from harness.errors import HarnessError
from harness.report.convention import scores_miou


class SelectionError(HarnessError):
    """No run set, or more than one, fits a row."""


@dataclass(frozen=True)
class RowSpec:
    method: str
    split: str
    variant: str | None = "default"  # None: any variant (export without --variant)

    def __str__(self) -> str:
        return f"{self.method} on {self.split}, " + (
            f"variant {self.variant}" if self.variant is not None else "any variant"
        )

    def fits(self, run_set: RunSet) -> bool:
        return (run_set.method, run_set.split) == (self.method, self.split) and (
            self.variant is None or run_set.variant == self.variant
        )


@dataclass
class RunSet:
    method: str
    split: str
    variant: str
    digest: str
    runs: list[dict] = field(default_factory=list)

    @property
    def n(self) -> int:
        return len(self.runs)

    @property
    def data_digest(self) -> str:
        return self.runs[0].get("run_set", {}).get("data_digest", "?") if self.runs else "?"

    def describe(self) -> str:
        """variant, digest prefix, seeds and data fingerprint: what a table note prints."""
        return (
            f"{self.method}/{self.variant} [{self.digest[:8]}], {self.n} seed"
            f"{'s' if self.n != 1 else ''}, data {self.data_digest[:8]}"
        )

    @property
    def trained_on_validation(self) -> bool:
        return any(trained_on_validation(r) for r in self.runs)

    def best_run(self) -> dict:
        """The best of N on validation (the paper's convention), never on test, by the mIoU
        the table prints (harness/report/convention.py); the first of equal runs."""
        scores = self.scores(SELECTION_PART)
        return max(
            zip(self.runs, scores), key=lambda pair: scores_miou(pair[1], pair[0]["classes"])
        )[0]

    def scored_on(self, part: str) -> bool:
        """Whether every run of the set has scores of `part` (a row shows them all or none)."""
        return all(part_scores(r, part) for r in self.runs)

    def scores(self, part: str) -> list[dict]:
        """Every run's scores on `part` (the same weights as its validation scores)."""
        if part == SELECTION_PART and self.trained_on_validation:
            raise SelectionError(
                f"run set {self.describe()} trained on train + val (train.trainval=true): its "
                f"{part} scores are training scores, so nothing is chosen or reported on them; "
                "export one of its runs with --seed, and keep such runs in their own --results folder"
            )
        found = [part_scores(r, part) for r in self.runs]
        if any(f is None for f in found):
            raise SelectionError(
                f"run set {self.describe()}: some runs have no {part} scores (rerun them)"
            )
        return found


def trained_on_validation(record: dict) -> bool:
    """Whether the run trained on train + val (its val scores are then training scores)."""
    return bool(record.get("config", {}).get("train", {}).get("trainval"))


def run_set_key(record: dict) -> tuple[str, str, str, str]:
    """(method, split, variant, digest); records before run sets fall back to the config hash."""
    run_set = record.get("run_set") or {}
    return (
        record["method"],
        record["split"],
        record.get("variant", "unnamed"),
        run_set.get("digest", record.get("config_hash", "?")),
    )


def part_scores(record: dict, part: str) -> dict | None:
    """The summary (iou, miou_all, class_flags, confusion) of one part of a run, if scored."""
    if "parts" in record:
        return record["parts"].get(part)
    return record if record.get("eval_part", SELECTION_PART) == part else None


def run_sets(records: Iterable[dict]) -> list[RunSet]:
    """Every run set among `records`, sorted by (method, split, variant, digest)."""
    groups: dict[tuple[str, str, str, str], RunSet] = {}
    for r in records:
        key = run_set_key(r)
        groups.setdefault(key, RunSet(*key)).runs.append(r)
    for group in groups.values():
        group.runs.sort(
            key=lambda r: (r.get("repeat", -1), r.get("seed", 0), r.get("finished_at", ""))
        )
    return [groups[k] for k in sorted(groups)]


def find(records: Iterable[dict], spec: RowSpec, choose: Iterable[str] = ()) -> RunSet | None:
    """The one run set that fits `spec`, None when none does; SelectionError when several do.

    `choose`: digest prefixes; where one of them matches candidates, only those are kept."""
    candidates = [s for s in run_sets(records) if spec.fits(s)]
    for prefix in choose:
        chosen = [s for s in candidates if s.digest.startswith(prefix)]
        if chosen:
            candidates = chosen
    if len(candidates) > 1:
        listed = "; ".join(_candidate(s) for s in candidates)
        raise SelectionError(
            f"{spec}: {len(candidates)} run sets fit ({listed}); pick one with --choose DIGEST "
            "(a digest prefix) or --variant, or move the others' folders out of the results folder"
        )
    return candidates[0] if candidates else None


def select(records: Iterable[dict], spec: RowSpec, choose: Iterable[str] = ()) -> RunSet:
    """Like `find`, but no fitting run set is an error too (naming what exists)."""
    records = list(records)
    found = find(records, spec, choose)
    if found is None:
        others = [s for s in run_sets(records) if (s.method, s.split) == (spec.method, spec.split)]
        listed = "; ".join(_candidate(s) for s in others) or "none"
        raise SelectionError(
            f"{spec}: no finished run set; run sets of {spec.method} on {spec.split}: {listed}"
        )
    return found


def _candidate(s: RunSet) -> str:
    finished = max((r.get("finished_at", "") for r in s.runs), default="")
    # Records written before run sets carried a protocol version are of protocol 1.
    protocol = s.runs[0].get("run_set", {}).get("protocol_version", 1) if s.runs else "?"
    return (
        f"{s.variant} {s.digest} ({s.n} seeds, data {s.data_digest[:8]}, protocol {protocol}, "
        f"last {finished or '?'})"
    )


def check_choices(choose: list[str], records: list[dict], results: Path) -> None:
    """Every --choose DIGEST picks some run set among `records`; one that picks nothing
    would be ignored silently, so it is an error listing the run sets there are."""
    sets = run_sets(records)
    for prefix in choose:
        if not prefix or not any(s.digest.startswith(prefix) for s in sets):
            listed = "; ".join(f"{s.method}/{s.split}/{s.variant} {s.digest[:12]}" for s in sets)
            raise HarnessError(
                f"--choose {prefix!r}: no run set under {results} has a digest starting with "
                f"it; run sets: {listed or 'none'}"
            )
