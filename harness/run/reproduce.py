"""`harness reproduce TABLE`: run whatever a plan table is missing, then render the tables.

Each planned row is a run set spec (method, split, variant); finished runs are skipped as
by `harness run`, so a second call only renders. Tab. 7 rows are `harness bench` records.
"""

from __future__ import annotations

from pathlib import Path

from harness.atomic import moved_into, replaced_folder
from harness.budget import Budget
from harness.errors import HarnessError
from harness.report.plan import PlanTable, all_tables, plan_table
from harness.report.selection import SelectionError, find
from harness.report.stats import DELTA
from harness.report.table_files import write_tables
from harness.report.tables import load_reported
from harness.run.bench import load_bench_records, run_bench
from harness.run.launch import submit_repeats
from harness.run.provenance import require_clean_tree
from harness.run.records import load_records
from harness.run.runner import RunRequest, run_repeats


def status_lines(results: Path, choose=()) -> list[str]:
    """The plans, table by table, and per row what is done under `results`."""
    records = load_records(results) if Path(results).is_dir() else []
    bench = load_bench_records(results) if Path(results).is_dir() else []
    lines = []
    for label, table in all_tables().items():
        lines.append(f"{label} ({table.plan} plan, split {table.split}): {table.title}")
        for spec in table.specs():
            try:
                found = find(bench if table.kind == "bench" else records, spec, choose)
            except SelectionError as exc:
                lines.append(f"  {spec.method:<16} {spec.variant:<20} ambiguous: {exc}")
                continue
            if found is None:
                done = "not run"
            elif table.kind == "bench":
                done = f"benched ({found.describe()})"
            else:
                done = f"{min(found.n, table.repeats)}/{table.repeats} seeds ({found.describe()})"
            lines.append(f"  {spec.method:<16} {spec.variant:<20} {done}")
    return lines


def run_missing(
    table: PlanTable, root: Path | None, results: Path, repeats: int | None, device: str,
    progress: bool = True, on_outcome=None, launcher: str = "local", slurm: dict | None = None,
    allow_dirty: bool = False, budget: Budget | None = None, tuning: Path | None = None,
) -> None:  # fmt: skip
    """Train (or bench) every run of the table not finished yet (`budget`: --budget, else
    the table's own)."""
    for spec in table.specs():
        request = RunRequest(
            method=spec.method, split=spec.split, root=root, results=results,
            repeats=table.repeats if repeats is None else repeats, device=device, progress=progress, variant=spec.variant,
            allow_dirty=allow_dirty, budget=budget or table.budget, tuning=tuning,
        )  # fmt: skip
        if table.kind == "bench":
            if find(load_bench_records(results), spec) is None:
                run_bench(request)
        elif launcher == "submitit":
            for job in submit_repeats(request, **(slurm or {})):
                job.result()
        else:
            run_repeats(request, on_outcome)


def reproduce(
    label: str, root: Path | None, results: Path, out: Path, repeats: int | None = None,
    device: str = "cpu", progress: bool = True, on_outcome=None, launcher: str = "local",
    slurm: dict | None = None, choose=(), allow_dirty: bool = False,
    best_of: int | None = None, delta: float = DELTA, budget: Budget | None = None,
    tuning: Path | None = None,
) -> list[Path]:  # fmt: skip
    table = plan_table(label)
    require_clean_tree(allow_dirty)
    run_missing(
        table, root, results, repeats, device, progress, on_outcome, launcher, slurm, allow_dirty,
        budget, tuning,
    )  # fmt: skip
    records = load_records(results)
    if not records and table.kind != "bench":
        raise HarnessError(f"{results}: no finished runs after reproducing {label}")
    with replaced_folder(out) as staging:  # the previous tables stay whole until the end
        written = write_tables(
            staging, records, load_reported(), bench_records=load_bench_records(results),
            choose=choose, best_of=best_of, delta=delta,
        )  # fmt: skip
        return moved_into(written, staging, out)
