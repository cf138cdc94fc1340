"""`harness rerun RECORD`: train one record again from its own configuration, seed and data,
into another results folder, and say how the two agree: the way to check a committed or a
published result on one's own machine (docs/concepts.md).

The comparison is pure (compare): the cells of every part's confusion matrix (and its miss
counts, where a method counts misses) that differ, the
mIoU change, the environment keys that differ (what explains a difference: the CPU, its
instruction set, the numerics mode, the thread counts, the libraries' builds), and the first
epoch whose training loss parts.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness.data.splits import Subset
from harness.errors import HarnessError
from harness.report.environment import flat_environment
from harness.run.records import read_record, verify_location

# Environment entries that change on every run without touching the numbers.
_VOLATILE = ("allow_dirty",)
CODE_COMMIT = "git_commit"  # the code, shown apart: not a numerics difference


@dataclass(frozen=True)
class Comparison:
    cells: dict[str, int]  # per part: confusion cells and miss counts that differ
    miou_change: float  # headline mIoU (absent classes counting 0), rerun minus record
    environment: dict[str, tuple[Any, Any]]  # key: (record's, rerun's), the commit apart
    loss_parts_at: int | None  # the first epoch whose training loss differs
    same_run_set: bool
    code_commit: tuple[Any, Any] | None = None  # (record's, rerun's) where they differ

    @property
    def identical(self) -> bool:
        return not any(self.cells.values())

    def lines(self) -> list[str]:
        if self.identical:
            head = ["identical: every confusion cell of every part is the same"]
        else:
            head = [
                f"differs in {sum(self.cells.values())} confusion cells ("
                + ", ".join(f"{p} {n}" for p, n in self.cells.items() if n)
                + f"); mIoU {self.miou_change:+.4f}"
            ]
        if not self.same_run_set:
            head.append("the run-set digest differs (another code, data or configuration)")
        if self.loss_parts_at is not None:
            head.append(f"the training losses part at epoch {self.loss_parts_at}")
        if self.code_commit is not None:
            head.append("code commit (record -> rerun): {!r} -> {!r}".format(*self.code_commit))
        if self.environment:
            head.append("environment that differs (record -> rerun):")
            head += [f"  {k}: {a!r} -> {b!r}" for k, (a, b) in self.environment.items()]
        elif not self.identical:
            head.append("the environment is the same in every recorded respect")
        return head


def environment_difference(old: dict, new: dict) -> dict[str, tuple[Any, Any]]:
    """Every leaf of the two environments that differs (a key one lacks: None there)."""
    a, b = flat_environment(old), flat_environment(new)
    keys = sorted((set(a) | set(b)) - set(_VOLATILE))
    return {k: (a.get(k), b.get(k)) for k in keys if a.get(k) != b.get(k)}


def _cells(old: dict, new: dict) -> int:
    """The confusion cells and the miss counts (none stored: zeros) of two parts that differ."""
    a, b = old["confusion"], new["confusion"]
    if len(a) != len(b) or any(len(r) != len(s) for r, s in zip(a, b)):
        raise HarnessError("the rerun scores other classes than the record")
    none = [0] * len(a)
    misses = zip(old.get("misses") or none, new.get("misses") or none)
    return sum(x != y for r, s in zip(a, b) for x, y in zip(r, s)) + sum(x != y for x, y in misses)


def first_parting_epoch(old: list[dict], new: list[dict]) -> int | None:
    for a, b in zip(old or [], new or []):
        if a.get("loss") != b.get("loss"):
            return a.get("epoch")
    return None


def compare(record: dict, rerun: dict) -> Comparison:
    parts = record.get("parts") or {record.get("eval_part", "val"): record}
    again = rerun.get("parts") or {rerun.get("eval_part", "val"): rerun}
    cells = {p: _cells(s, again[p]) for p, s in parts.items() if p in again}
    environment = environment_difference(record.get("environment"), rerun.get("environment"))
    commit = environment.pop(CODE_COMMIT, None)
    return Comparison(
        cells=cells,
        miou_change=round(float(rerun["miou_all"]) - float(record["miou_all"]), 4),
        environment=environment,
        code_commit=commit,
        loss_parts_at=first_parting_epoch(record.get("history"), rerun.get("history")),
        same_run_set=(record.get("run_set") or {}).get("digest")
        == (rerun.get("run_set") or {}).get("digest"),
    )


def _root(record: dict) -> Path:
    if not record.get("dataset_root"):
        raise HarnessError("the record names no dataset folder: give --root")
    return Path(record["dataset_root"])


def rerun_request(record: dict, results: Path, root: Path | None, device: str | None):
    from harness.run.runner import RunRequest

    if record.get("protocol", {}).get("processes", 1) != 1:
        raise HarnessError("rerun trains in one process; this record ran in several")
    subset = record.get("subset")
    return RunRequest(
        method=record["method"], split=record["split"],
        root=root if root is not None else _root(record),
        results=results, repeats=record["repeat"] + 1, base_seed=record["base_seed"],
        overrides=list(record.get("overrides", [])), device=device or record["environment"]["device"],
        progress=False, only_repeat=record["repeat"],
        subset=Subset(**{**subset, "frames": tuple(subset["frames"])}) if subset else None,
    )  # fmt: skip


def rerun(path: Path, results: Path | None, root: Path | None = None, device: str | None = None):
    """(the rerun's record, the comparison, the rerun's folder); the record is only read."""
    from harness.run.runner import run_repeats

    record = read_record(path)
    verify_location(path, record)
    own = Path(path).resolve().parents[5]  # RESULTS/runs/method/split/run set/seed/
    results = Path(results or tempfile.mkdtemp(prefix="harness-rerun-"))
    if results.resolve() == own:
        raise HarnessError(f"--results {results}: the record's own results folder; name another")
    outcome = run_repeats(rerun_request(record, results, root, device))[0]
    if outcome.record is None:
        raise HarnessError(
            f"{outcome.folder}: holds a finished run already; name an empty --results"
        )
    return outcome.record, compare(record, outcome.record), outcome.folder
