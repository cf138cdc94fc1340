"""The paper's comparison tables, regenerated from stored runs and the reported numbers.

Conventions (SPEC section 6): a class absent from the training set is shown as
\\xmark; in each column (within each block of rows) the best value is bold and the
second best underlined, ties all marked, zeros and crosses never; the paper's own
method rows are shaded; class headers are rotated; the table is resized to the text
width. Every reported row stays; after each row this harness reruns (harness/report/experiments/
paper.yaml) comes the harness's row, unmarked, from exactly one run set (harness/report/selection.py).
"""

from __future__ import annotations

import re
import warnings
from collections import Counter
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path

import jinja2
import yaml

from harness.errors import SkippedRecord
from harness.names import sanitise
from harness.report import escape
from harness.report.convention import table_miou, table_values
from harness.report.convergence import mark, unconverged_note
from harness.report.plan import paper_row
from harness.report.selection import SELECTION_PART, RunSet, find, part_scores, run_sets
from harness.report.stats import summarise_values

DISPLAY_NAMES = {
    "3pnet": "3PNet",
    "waffleiron": "WaffleIron",
    "waffleandrange": "WaffleAndRange",
    "frnet": "FRNet",
    "cenet": "CENet",
    "cylinder3d": "Cylinder3D",
    "2dpass": "2DPASS*",
}

CAPTIONS = {
    "val-semantickitti-sdata": "Semantic segmentation performance on SemanticKITTI small data setup. Methods were trained only on Sequence 04 and tested on the validation set (Sequence 08). The \\xmark~symbol indicates classes not present in the training set. CutMix refers to our Geometry-Aware Instance CutMix augmentation. Regarding 2DPASS*, we report the results of the baseline of \\citep{yan20222dpass} trained with LiDAR data but no images. The best results are shown in bold, the second best are underlined.",
    "pandaset-smalldata": "Semantic segmentation performance on PandaSet small data setup. Methods trained only on sequences 30, 72 and 115. The \\xmark~symbol indicates classes not present in the training set. Regarding 2DPASS*, we report the results of the baseline of \\citep{yan20222dpass} trained with LiDAR data but no images. The best results are shown in bold, the second best are underlined.",
    "test-semantickitti": "Semantic segmentation performance on SemanticKITTI test set. This table contains methods that do not use external data or images for training. Regarding 2DPASS*, we report the results of the baseline of \\citep{yan20222dpass} trained with LiDAR data but no images. The best results are shown in bold, the second best are underlined.",
    "test-pandaset": 'Semantic segmentation performance on PandaSet test set. The "Modalities" column indicates the input type: L for point cloud, C for RGB images, and M for memory, where previous scans are used to improve the current predictions. $^{\\dag}$ indicates results reproduced with the publicly released code. The best results are shown in bold, the second best are underlined.',
}
# Column headers as the paper prints them (PandaSet says "traffic sign").
HEADER_NAMES = {"traffic-sign@pandaset": "traffic sign"}


@dataclass
class Row:
    text: str  # the method cell as plain text (escaped per format when rendered)
    values: list[float | None]  # per-class IoU (%), None = absent from training (\xmark)
    miou: float
    own: bool = False
    rule_before: bool = False
    block: str = ""  # rows of one block are marked together (Tab. 2 parts, Tab. 4 modalities)
    modalities: str | None = None
    spread: list[float | None] | None = None  # std over seeds per class, for the mean ± std variant
    miou_spread: float | None = None
    reported: bool = True
    citation: str | None = None  # a BibTeX key of the paper's bibliography

    @property
    def name(self) -> str:
        """The method cell as LaTeX: escaped text, citation, bold for the paper's own rows."""
        name = escape.latex(self.text)
        if self.citation:
            name += f" \\citep{{{self.citation}}}"
        return f"\\textbf{{{name}}}" if self.own else name


@dataclass
class PerClassTable:
    label: str
    classes: list[str]
    dataset: str
    rows: list[Row]
    block_titles: dict[str, str] = field(default_factory=dict)  # Tab. 2's rotated part names
    note: str = ""  # plain text, escaped per format


def load_reported(path: Path | None = None) -> dict:
    """The paper's numbers: results/reported/paper_tables.yaml, shipped as harness_reported."""
    if path is None:
        return yaml.safe_load(
            resources.files("harness_reported").joinpath("paper_tables.yaml").read_text()
        )
    return yaml.safe_load(Path(path).read_text())


def reported_table(label: str, reported: dict) -> PerClassTable:
    spec = reported["per_class"][label]
    rows = []
    for r in spec["rows"]:
        name = r["method"] + ("†" if r.get("reproduced_with_public_code") else "")
        rows.append(
            Row(
                name,
                list(r["iou"]),
                float(r["miou"]),
                own=bool(r.get("own")),
                rule_before=bool(r.get("rule_before")),
                block=_block_of(label, r),
                modalities=r.get("modalities"),
                citation=r.get("citation"),
            )  # fmt: skip
        )
    dataset = "pandaset" if "pandaset" in label else "semantickitti"
    titles = {"validation": "Validation", "test": "Test"} if label == "pandaset-smalldata" else {}
    return PerClassTable(label, list(spec["classes"]), dataset, rows, titles)


def _block_of(label: str, row: dict) -> str:
    if label == "pandaset-smalldata":
        return row.get("part", "")
    if label == "test-pandaset":
        return "L" if row.get("modalities") == "L" else "multimodal"
    return ""


def column_marks(values: list[float | None]) -> list[str]:
    """'best', 'second' or '' per value, ranked as printed (one decimal): ties all marked,
    crosses and a printed 0.0 never."""
    printed = [None if v is None else round(v, 1) for v in values]
    numbers = sorted({v for v in printed if v is not None and v > 0}, reverse=True)
    best = numbers[0] if numbers else None
    second = numbers[1] if len(numbers) > 1 else None
    return [
        "best" if v is not None and v == best else "second" if v is not None and v == second else ""
        for v in printed
    ]


def _format(value: float | None, mark: str, spread: float | None = None) -> str:
    if value is None:
        return "\\xmark"
    text = f"{value:.1f}"
    if spread is not None:
        text = f"{text}$\\pm${spread:.1f}"
    if mark == "best":
        return f"\\textbf{{{text}}}"
    if mark == "second":
        return f"\\underline{{{text}}}"
    return text


def render_cells(table: PerClassTable, fmt=_format) -> list:
    """The formatted cells of each row: mIoU then one per class, marks applied per block;
    `fmt(value, mark, spread)` formats one cell (LaTeX here, HTML in harness/report/html.py)."""
    cells = [[""] * (len(table.classes) + 1) for _ in table.rows]
    for block in dict.fromkeys(r.block for r in table.rows):
        members = [i for i, r in enumerate(table.rows) if r.block == block]
        # The paper's marks among the paper's rows; harness rows beside them stay unmarked
        # (a table of runs alone marks its own rows).
        ranked = [i for i in members if table.rows[i].reported] or members
        for c in range(len(table.classes) + 1):
            column = [table.rows[i].miou if c == 0 else table.rows[i].values[c - 1] for i in ranked]
            marks = dict(zip(ranked, column_marks(column)))
            for i in members:
                row = table.rows[i]
                value = row.miou if c == 0 else row.values[c - 1]
                spread = row.miou_spread if c == 0 else (row.spread[c - 1] if row.spread else None)
                cells[i][c] = fmt(value, marks.get(i, ""), spread)
    return cells


def template_environment() -> jinja2.Environment:
    loader = jinja2.FunctionLoader(
        lambda name: resources.files("harness.report").joinpath("templates", name).read_text()
    )
    # LaTeX is full of { and %: the templates use << >>, <% %> and <# #> instead.
    environment = jinja2.Environment(
        loader=loader, keep_trailing_newline=True, trim_blocks=True, lstrip_blocks=True,
        block_start_string="<%", block_end_string="%>", variable_start_string="<<",
        variable_end_string=">>", comment_start_string="<#", comment_end_string="#>",
        undefined=jinja2.StrictUndefined,
    )  # fmt: skip
    # Display text goes through `| latex`; cells and captions are LaTeX the code built.
    environment.filters["latex"] = escape.latex
    return environment


def render_latex(table: PerClassTable) -> str:
    headers = [HEADER_NAMES.get(f"{c}@{table.dataset}", c) for c in table.classes]
    template = template_environment().get_template("per_class.tex.j2")
    caption = " ".join(p for p in (CAPTIONS.get(table.label, ""), escape.latex(table.note)) if p)
    return template.render(
        table=table, cells=render_cells(table), headers=headers, caption=caption,
        label=sanitise(table.label),
        block_sizes={b: sum(r.block == b for r in table.rows) for b in table.block_titles},
    )  # fmt: skip


def render_markdown(table: PerClassTable) -> str:
    cells = render_cells(table)
    header = ["Method", "mIoU %"] + table.classes
    lines = ["| " + " | ".join(map(escape.markdown, header)) + " |", "|" + "---|" * len(header)]
    for row, row_cells in zip(table.rows, cells):
        name = row.text + (f" [{row.block}]" if row.block else "")
        cells_md = [escape.markdown(name)] + [_plain_cell(c) for c in row_cells]
        lines.append("| " + " | ".join(cells_md) + " |")
    if table.note:
        lines += ["", escape.markdown(table.note)]
    return "\n".join(lines) + "\n"


def _plain_cell(cell: str) -> str:
    if cell == "\\xmark":
        return "✗"
    cell = cell.replace("$\\pm$", " ± ")
    cell = re.sub(r"\\textbf\{(.*)\}", r"**\1**", cell)
    return re.sub(r"\\underline\{(.*)\}", r"_\1_", cell)


def table_from_runs(
    label: str, reported: dict, records: list[dict], statistic: str = "best", choose=()
) -> PerClassTable:
    """The reported table with, after each row the harness reruns, the harness's row.

    statistic: "best" (the best of N on validation, the paper's convention) or "mean"
    (mean ± std). Which runs fill a row is the paper plan's run set spec (harness/report/plan.py)
    resolved by harness/report/selection.py; the note under the table names each run set."""
    base = reported_table(label, reported)
    spec = reported["per_class"][label]
    default_part = spec.get("part", "val")
    rows, used = [], {}
    for row, raw in zip(base.rows, spec["rows"]):
        rows.append(row)
        planned = paper_row(label, raw["method"])
        split_records = [r for r in records if planned and r.get("split") == planned.spec.split]
        split_records = of_classes(split_records, list(spec["classes"]), f"table {label}")
        run_set = find(split_records, planned.spec, choose) if planned else None
        part = {"validation": "val", "test": "test"}.get(row.block, default_part)
        if run_set is None or not run_set.scored_on(part):
            continue  # not rerun, or runs that did not score this part
        rows.append(row_from_run_set(row, run_set, spec["classes"], statistic, part))
        used[(run_set.digest, part)] = (run_set, part)
    convention = (
        "best of N seeds on validation"
        if statistic == "best"
        else "mean ± standard deviation over seeds"
    )
    note = (
        "Rows marked (harness) are runs of this harness, each after the paper's row it reruns ("
        + convention
        + "; test scores are those of the runs chosen on validation; mIoU is the mean of the printed cells, ✗ counting 0)."
        + unconverged_note([s.runs for s, _ in used.values()])
        + run_set_note(list(used.values()))
    )
    return PerClassTable(label, base.classes, base.dataset, rows, base.block_titles, note)


def of_classes(records: list[dict], classes: list[str], where: str) -> list[dict]:
    """The records scored over `classes`; each other one is skipped with a line, like a
    record refused on reading (its cells would name classes the table does not have)."""
    kept = []
    for record in records:
        theirs = list(record.get("classes") or [])
        if theirs == classes:
            kept.append(record)
            continue
        differ = sorted(set(theirs) ^ set(classes)) or ["their order"]
        warnings.warn(
            f"skipped: {record.get('record_path', record.get('method'))}: its {len(theirs)} "
            f"classes are not the {len(classes)} of {where} (they differ in "
            f"{', '.join(map(str, differ[:3]))})",
            SkippedRecord,
            stacklevel=1,
        )
    return kept


def budget_note(sets: list[RunSet]) -> str:
    """The budget the rows trained for (--budget), one for all or each row's, or ''."""
    budgets = {str(r.get("budget")) for s in sets for r in s.runs}
    if budgets == {"None"}:
        return ""
    if len(budgets) == 1:
        budget = sets[0].runs[0]["budget"]
        return f" Every row trained {budget['steps']} optimiser steps of {budget['batch']} scans."
    return " The rows trained for different budgets (see each record's budget)."


def run_set_note(used: list[tuple[RunSet, str]]) -> str:
    """One sentence per row source: which run set (variant, digest, seeds, data) filled it
    (plain text)."""
    if not used:
        return ""
    listed = "; ".join(f"{s.describe()} ({part})" for s, part in used)
    return f" Run sets: {listed}."


def row_from_run_set(
    template: Row, run_set: RunSet, classes: list[str], statistic: str, part: str = SELECTION_PART
) -> Row:
    method = run_set.method
    variant = "" if run_set.variant == "default" else f" [{run_set.variant}]"
    name = (
        f"{DISPLAY_NAMES.get(method, method)} (harness, {statistic} of {run_set.n}"
        f"{mark(run_set.runs)}){variant}"
    )
    template = replace(template, text=name, citation=None, reported=False)
    if statistic == "best":
        values = table_values(part_scores(run_set.best_run(), part), classes)
        return replace(template, values=values, miou=table_miou(values))
    per_run = [table_values(s, classes) for s in run_set.scores(part)]
    columns = list(zip(*per_run))
    summaries = [None if None in col else summarise_values(col) for col in columns]
    headline = summarise_values([table_miou(v) for v in per_run])
    # One run has no spread: it prints its value alone, not "± 0.0".
    several = headline.n > 1
    return replace(
        template,
        values=[None if s is None else s.mean for s in summaries],
        spread=[None if s is None else s.std for s in summaries] if several else None,
        miou=headline.mean, miou_spread=headline.std if several else None,
    )  # fmt: skip


PAPER_LABELS = (
    "val-semantickitti-sdata",
    "pandaset-smalldata",
    "test-semantickitti",
    "test-pandaset",
)


def runs_only_table(
    split: str, part: str, records: list[dict], statistic: str
) -> PerClassTable | None:
    """Every run set with scores of `part` on a split (toy splits included), no reported rows;
    None when no run set has scores of `part` for every run."""
    records = [r for r in records if r.get("split") == split]
    lists = Counter(tuple(r.get("classes") or ()) for r in records)
    if not lists:
        return None
    classes = list(lists.most_common(1)[0][0])  # the split's; a record of another is skipped
    records = of_classes(records, classes, f"split {split}")
    sets = [s for s in run_sets(records) if s.scored_on(part)]
    if not sets:
        return None
    template = Row("", [], 0.0)
    rows = [
        row_from_run_set(replace(template, own=s.method == "3pnet"), s, classes, statistic, part)
        for s in sets
    ]
    for i, s in enumerate(sets):
        display = DISPLAY_NAMES.get(s.method, s.method)
        name = (
            f"{display} (harness, {statistic} of {s.n}{mark(s.runs)}) [{s.variant}, {s.digest[:8]}]"
        )
        rows[i] = replace(rows[i], text=name)
    dataset = sets[0].runs[0].get("dataset", "semantickitti")
    note = f"Runs of this harness on split {split} ({part}), " + (
        "best of N seeds on validation."
        if statistic == "best"
        else "mean ± standard deviation over seeds."
    )
    note += " mIoU is the mean of the printed cells, ✗ counting 0." + budget_note(sets)
    note += unconverged_note([s.runs for s in sets]) + run_set_note([(s, part) for s in sets])
    return PerClassTable(f"runs-{split}-{part}", classes, dataset, rows, {}, note)
