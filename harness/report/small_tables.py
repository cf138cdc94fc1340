"""Tab. 5 (ablation), Tab. 6 (augmentation comparison) and Tab. 7 (inference time):
the harness's numbers next to the ones the paper reports.

A harness cell shows the best of N runs on validation (the paper's convention) and,
after it, the mean ± std over seeds and N; "–" where no run set fits the plan's row
(harness/report/experiments/paper.yaml). Each cell comes from one run set (harness/report/selection.py),
named in the note under the table. mIoU is the mean of the per-class cells, \\xmark = 0.
Also the `reproduction` table: per rerun row, the paper's mIoU next to the harness's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.report import escape, reported_check
from harness.report.convention import scores_miou
from harness.report.plan import PlanRow, load_plan, paper_row
from harness.report.selection import SELECTION_PART, RunSet, find, part_scores
from harness.report.stats import (
    DELTA,
    Summary,
    best_of_n,
    equivalence,
    seeds_text,
    sequence_interval,
    summarise_values,
)
from harness.report.tables import run_set_note, template_environment

ABLATION_CAPTION = (
    "Ablation study on the proposed segmentation pipeline, SemanticKITTI validation set, small data "
    "setup: runs of this harness (best of N; mean $\\pm$ std) next to the mIoU the paper reports."
)
AUGMENTATION_CAPTION = (
    "Geometry-aware Instance CutMix, SemanticKITTI validation set, small data setup: runs of this "
    "harness (best of N) next to the values the paper reports (in parentheses)."
)
REPRODUCTION_CAPTION = (
    "The paper's mIoU next to this harness's runs of the same row (best of N on validation; "
    "mean $\\pm$ std over seeds): the difference, and whether the paper's best of N could come "
    "from the harness's runs (a test at 5 \\%, named), what it could detect, and equivalence."
)
INFERENCE_CAPTION = (
    "Inference time per scan (ms, median over scans after warm-up; preprocessing timed apart) "
    "measured by harness bench, next to the paper's figures on one NVIDIA A40."
)


NONE = "–"  # a cell no run set fills


@dataclass(frozen=True)
class CellStats:
    """A run set's numbers for one part: table mIoU (mean of printed cells, \\xmark = 0)."""

    run_set: RunSet
    best: float  # of the run best on validation
    summary: Summary  # over the runs
    values: tuple[float, ...]  # the runs' mIoU, for the best-of-N statistics


def cell_stats(run_set: RunSet, part: str = SELECTION_PART) -> CellStats:
    classes = list(run_set.runs[0]["classes"])
    best = scores_miou(part_scores(run_set.best_run(), part), classes)
    values = [scores_miou(s, classes) for s in run_set.scores(part)]
    return CellStats(run_set, best, summarise_values(values), tuple(values))


def cell(stats: CellStats | None) -> str:
    if stats is None:
        return NONE
    s = stats.summary
    spread = f" ({s.mean:.1f}±{s.std:.1f}, n={s.n})" if s.n > 1 else " (n=1)"
    return f"{stats.best:.1f}{spread}"


def _stats(records: list[dict], row: PlanRow | None, choose, part: str = SELECTION_PART):
    run_set = find(records, row.spec, choose) if row else None
    if run_set is None or not run_set.scored_on(part):
        return None
    return cell_stats(run_set, part)


def ablation_rows(reported: dict, records: list[dict], choose=()) -> SmallTable:
    spec = reported["ablation-study"]
    header = [
        "Swish-Gated",
        "Layer Skip",
        "Polar Grid",
        "Instance CutMix",
        "Geom. Aware",
        "mIoU (harness)",
        "mIoU (paper)",
    ]
    plan = load_plan("paper")["ablation-study"]
    rows, used = [], []
    for row, planned in zip(spec["rows"], plan.rows):
        stats = _stats(records, planned, choose)
        used += [(stats.run_set, SELECTION_PART)] if stats else []
        rows.append(
            ["✓" if on else "" for on in row["switches"]] + [cell(stats), f"{row['miou']:.1f}"]
        )
    return SmallTable(header, rows, run_set_note(used))


def augmentation_rows(reported: dict, records: list[dict], choose=()) -> SmallTable:
    spec = reported["augmentation_comparison"]
    plan = load_plan("paper")["augmentation_comparison"]
    header = ["Method", "Full PC", "Baseline", "CutMix", "Geom. Aware"]
    rows, used = [], []
    for row in spec["rows"]:
        cells = []
        for column in ("baseline", "cutmix", "geometry_aware"):
            planned = plan.row_for(row["method"], column=column, full_pc=row["full_pc"])
            stats = _stats(records, planned, choose)
            used += [(stats.run_set, SELECTION_PART)] if stats else []
            cells.append(f"{stats.best:.1f}" if stats else NONE)
            cells[-1] += f" ({row[column]:.1f})"
        rows.append([row["method"], "✓" if row["full_pc"] else "✗"] + cells)
    return SmallTable(header, rows, run_set_note(used))


def inference_rows(reported: dict, bench_records: list[dict], choose=()) -> SmallTable:
    """Tab. 7: per planned row, the bench records of exactly one run set, one line per device
    (its latest record), each labelled with its own device."""
    spec = reported["inference-time"]
    plan = load_plan("paper")["inference-time"]
    header = ["Method", "ms per scan (harness)", "device", f"ms per scan (paper, {spec['device']})"]
    rows, used = [], []
    for row in spec["rows"]:
        planned = plan.row_for(row["method"])
        run_set = find(bench_records, planned.spec, choose) if planned else None
        if run_set is None:
            rows.append([row["method"], NONE, NONE, str(row["ms"])])
            continue
        used.append((run_set, "bench"))
        latest: dict[str, dict] = {}
        for b in sorted(run_set.runs, key=lambda b: b.get("finished_at", "")):
            latest[bench_device(b)] = b
        for device, b in sorted(latest.items()):
            rows.append([row["method"], f"{b['model_ms_median']:.1f}", device, str(row["ms"])])
    return SmallTable(header, rows, run_set_note(used))


def bench_device(record: dict) -> str:
    env = record["environment"]
    return env.get("cuda_device", env["device"])


def reproduction_rows(
    reported: dict, records: list[dict], choose=(), best_of: int | None = None,
    delta: float = DELTA,
) -> SmallTable:  # fmt: skip
    """Per rerun row: the paper's mIoU, the harness's best of N and mean ± std, the
    difference (best − paper), and like with like, the paper's best of `best_of` (default:
    the paper plan's) against the harness's runs (harness/report/stats.py `best_of_n`: the
    normal predictive interval of a best of N, P(best of N ≥ paper), the verdict and the test
    that gave it, the paper values it flags, the shifts it finds with 80 % power and the seeds
    that would find 1 mIoU; `equivalence`: TOST within ±`delta`), plus the best run's interval
    over evaluation sequences. The note adds the
    check of the paper's own numbers (harness/report/reported_check.py)."""
    n = best_of or load_plan("paper")["val-semantickitti-sdata"].best_of  # plan-wide: any table
    header = [
        "Table", "Row", "paper", "harness best", "mean ± std (n)", "best − paper",
        f"best of {n} [95 % predictive]", f"P(best of {n} ≥ paper) (normal)",
        f"best of {n} (test)", "flags paper outside", "detectable at 80 % (−/+)",
        "seeds for 1 mIoU", f"TOST ±{delta:g}: paper − harness [90 %]",
        "best run over sequences [95 %]",
    ]  # fmt: skip
    rows, used = [], []

    def add(label: str, name: str, paper: float, stats: CellStats | None, part: str) -> None:
        if stats:
            used.append((stats.run_set, part))
            rows.append(_reproduction_row(label, name, paper, stats, part, n, delta))

    for label in ("val-semantickitti-sdata", "pandaset-smalldata"):
        spec = reported["per_class"][label]
        for raw in spec["rows"]:
            part = {"validation": "val", "test": "test"}.get(
                raw.get("part"), spec.get("part", "val")
            )
            stats = _stats(records, paper_row(label, raw["method"]), choose, part)
            add(label, f"{raw['method']} [{part}]", raw["miou"], stats, part)
    ablation = load_plan("paper")["ablation-study"]
    for i, (row, planned) in enumerate(zip(reported["ablation-study"]["rows"], ablation.rows)):
        stats = _stats(records, planned, choose)
        name = f"row {i + 1} ({planned.spec.variant})"
        add("ablation-study", name, row["miou"], stats, SELECTION_PART)
    augmentation = load_plan("paper")["augmentation_comparison"]
    for planned in augmentation.rows:
        stats = _stats(records, planned, choose)
        paper = next(
            r for r in reported["augmentation_comparison"]["rows"]
            if r["method"] == planned.reported and r["full_pc"] == planned.full_pc
        )  # fmt: skip
        name = f"{planned.reported} ({'full' if planned.full_pc else 'crop'}, {planned.column})"
        add("augmentation_comparison", name, paper[planned.column], stats, SELECTION_PART)
    findings = "; ".join(f.line() for f in reported_check.check(reported)) or "no mismatch"
    checked = f" The paper's own numbers checked ({reported_check.WHAT}): {findings}."
    return SmallTable(header, rows, run_set_note(used) + checked)


def _reproduction_row(
    label: str, name: str, paper: float, stats: CellStats, part: str, n: int, delta: float
) -> list[str]:
    s = stats.summary
    spread = f"{s.mean:.1f}±{s.std:.1f} ({s.n})" if s.n > 1 else f"{s.mean:.1f} (1)"
    cells = [label, name, f"{paper:.1f}", f"{stats.best:.1f}", spread,
             f"{stats.best - paper:+.1f}"]  # fmt: skip
    b = best_of_n(stats.values, paper, n)
    tost = equivalence(stats.values, paper, delta, n)
    cells += [
        _interval(b.interval), _number(b.p_at_least, ".2f"), f"{b.verdict} ({b.test_text()})",
        _interval(b.flags),
        NONE if np.isnan(b.detectable[0]) else f"−{b.detectable[0]:.1f} / +{b.detectable[1]:.1f}",
        seeds_text(b.seeds_for_1), f"{tost.verdict} {_interval(tost.interval, signed=True)}".strip(),
    ]  # fmt: skip
    classes = list(stats.run_set.runs[0]["classes"])
    over = sequence_interval(part_scores(stats.run_set.best_run(), part), classes)
    return cells + [over.text()]


def _number(value: float, form: str = ".1f") -> str:
    return NONE if np.isnan(value) else f"{value:{form}}"


def _interval(bounds: tuple[float, float], signed: bool = False) -> str:
    """[low, high] as a cell ("" for NaN: no interval; ±inf: "–", no edge on that side)."""
    if any(np.isnan(bounds)):
        return ""
    form = "+.1f" if signed else ".1f"
    low, high = (NONE if np.isinf(x) else f"{x:{form}}" for x in bounds)
    return f"[{low}, {high}]"


@dataclass
class SmallTable:
    """Header, cells and note as plain text (escaped per format when rendered)."""

    header: list[str]
    rows: list[list[str]]
    note: str = ""  # which run set filled which row


def render(label: str, caption: str, table: SmallTable) -> str:
    """LaTeX: `caption` is LaTeX already; the header, cells and note are escaped."""
    template = template_environment().get_template("summary.tex.j2")
    return template.render(
        label=label, caption=caption + escape.latex(table.note), header=table.header,
        rows=table.rows,
    )  # fmt: skip


def render_markdown(table: SmallTable) -> str:
    def line(cells: list[str]) -> str:
        return "| " + " | ".join(escape.markdown(c) for c in cells) + " |"

    lines = [line(table.header), "|" + "---|" * len(table.header)]
    lines += [line(row) for row in table.rows]
    if table.note:
        lines += ["", escape.markdown(table.note.strip())]
    return "\n".join(lines) + "\n"
