"""The paper's comparison tables, regenerated from stored runs and the reported numbers.

Conventions (SPEC section 6): a class absent from the training set is shown as
\\xmark; in each column (within each block of rows) the best value is bold and the
second best underlined, ties all marked, zeros and crosses never; the paper's own
method rows are shaded; class headers are rotated; the table is resized to the text
width. Rows of methods this harness has rerun replace the reported ones; the others
keep the paper's numbers and are labelled "(rep.)".
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path

import jinja2
import yaml

from harness.stats import summarise_values

REPORTED_FILE = Path(__file__).resolve().parents[1] / "results" / "reported" / "paper_tables.yaml"

# Reported row -> (harness method, Instance CutMix on): the rows a rerun replaces.
RERUN = {
    "WaffleIron": ("waffleiron", False),
    "WaffleAndRange": ("waffleandrange", False),
    "3PNet (Our)": ("3pnet", False),
    "3PNet + CutMix (Our)": ("3pnet", True),
}
DISPLAY_NAMES = {"3pnet": "3PNet", "waffleiron": "WaffleIron", "waffleandrange": "WaffleAndRange"}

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
    name: str  # LaTeX of the method cell
    values: list[float | None]  # per-class IoU (%), None = absent from training (\xmark)
    miou: float
    own: bool = False
    rule_before: bool = False
    block: str = ""  # rows of one block are marked together (Tab. 2 parts, Tab. 4 modalities)
    modalities: str | None = None
    spread: list[float | None] | None = None  # std over seeds per class, for the mean ± std variant
    miou_spread: float | None = None
    reported: bool = True


@dataclass
class PerClassTable:
    label: str
    classes: list[str]
    dataset: str
    rows: list[Row]
    block_titles: dict[str, str] = field(default_factory=dict)  # Tab. 2's rotated part names
    note: str = ""


def load_reported(path: Path = REPORTED_FILE) -> dict:
    return yaml.safe_load(Path(path).read_text())


def reported_table(label: str, reported: dict) -> PerClassTable:
    spec = reported["per_class"][label]
    rows = []
    for r in spec["rows"]:
        name = r["method"]
        if r.get("reproduced_with_public_code"):
            name += "$^{\\dag}$"
        if r.get("citation"):
            name += f" \\citep{{{r['citation']}}}"
        if r.get("own"):
            name = f"\\textbf{{{name}}}"
        rows.append(
            Row(
                name,
                list(r["iou"]),
                float(r["miou"]),
                own=bool(r.get("own")),
                rule_before=bool(r.get("rule_before")),
                block=_block_of(label, r),
                modalities=r.get("modalities"),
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
    """'best', 'second' or '' per value: ties all marked, zeros and crosses never."""
    numbers = sorted({v for v in values if v is not None and v > 0}, reverse=True)
    best = numbers[0] if numbers else None
    second = numbers[1] if len(numbers) > 1 else None
    return [
        "best" if v is not None and v == best else "second" if v is not None and v == second else ""
        for v in values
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


def render_cells(table: PerClassTable) -> list[list[str]]:
    """The formatted cells of each row: mIoU then one per class, marks applied per block."""
    cells = [[""] * (len(table.classes) + 1) for _ in table.rows]
    for block in dict.fromkeys(r.block for r in table.rows):
        members = [i for i, r in enumerate(table.rows) if r.block == block]
        columns = [[table.rows[i].miou for i in members]]
        columns += [[table.rows[i].values[c] for i in members] for c in range(len(table.classes))]
        for c, column in enumerate(columns):
            for i, mark in zip(members, column_marks(column)):
                row = table.rows[i]
                spread = row.miou_spread if c == 0 else (row.spread[c - 1] if row.spread else None)
                cells[i][c] = _format(column[members.index(i)], mark, spread)
    return cells


def template_environment() -> jinja2.Environment:
    loader = jinja2.FunctionLoader(
        lambda name: resources.files("harness").joinpath("templates", name).read_text()
    )
    # LaTeX is full of { and %: the templates use << >>, <% %> and <# #> instead.
    return jinja2.Environment(
        loader=loader, keep_trailing_newline=True, trim_blocks=True, lstrip_blocks=True,
        block_start_string="<%", block_end_string="%>", variable_start_string="<<",
        variable_end_string=">>", comment_start_string="<#", comment_end_string="#>",
        undefined=jinja2.StrictUndefined,
    )  # fmt: skip


def render_latex(table: PerClassTable) -> str:
    headers = [HEADER_NAMES.get(f"{c}@{table.dataset}", c) for c in table.classes]
    template = template_environment().get_template("per_class.tex.j2")
    return template.render(
        table=table, cells=render_cells(table), headers=headers,
        caption=" ".join(part for part in (CAPTIONS.get(table.label, ""), table.note) if part),
        block_sizes={b: sum(r.block == b for r in table.rows) for b in table.block_titles},
    )  # fmt: skip


def render_markdown(table: PerClassTable) -> str:
    cells = render_cells(table)
    header = ["Method", "mIoU %"] + table.classes
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row, row_cells in zip(table.rows, cells):
        name = _plain(row.name) + (f" [{row.block}]" if row.block else "")
        lines.append("| " + " | ".join([name] + [_plain_cell(c) for c in row_cells]) + " |")
    return "\n".join(lines) + "\n"


def _plain(latex: str) -> str:
    import re

    text = re.sub(r"\s*\\citep\{[^}]*\}", "", latex)
    text = re.sub(r"\\textbf\{(.*)\}", r"\1", text)
    return text.replace("$^{\\dag}$", "†").replace("$^2$", "²").replace("~", " ")


def _plain_cell(cell: str) -> str:
    import re

    if cell == "\\xmark":
        return "✗"
    cell = cell.replace("$\\pm$", " ± ")
    cell = re.sub(r"\\textbf\{(.*)\}", r"**\1**", cell)
    return re.sub(r"\\underline\{(.*)\}", r"_\1_", cell)


def table_from_runs(
    label: str, reported: dict, records: list[dict], statistic: str = "best"
) -> PerClassTable:
    """The reported table with every rerun method's row replaced by its stored runs.

    statistic: "best" (the best of N, the paper's convention) or "mean" (mean ± std)."""
    base = reported_table(label, reported)
    spec = reported["per_class"][label]
    default_part = spec.get("part", "val")
    rows = []
    for row, raw in zip(base.rows, spec["rows"]):
        part = {"validation": "val", "test": "test"}.get(row.block, default_part)
        runs = matching_runs(raw["method"], spec["split"], part, records)
        if runs:
            rows.append(_row_from_runs(row, runs, spec["classes"], statistic))
        else:
            rows.append(replace(row, name=row.name + "~(rep.)"))
    note = (
        "Rows marked (rep.) are the numbers reported in the paper; the others are runs of this harness, "
        + (
            "best of N seeds."
            if statistic == "best"
            else "mean $\\pm$ standard deviation over seeds."
        )
    )
    return PerClassTable(label, base.classes, base.dataset, rows, base.block_titles, note)


def matching_runs(reported_method: str, split: str, part: str, records: list[dict]) -> list[dict]:
    """The stored runs that replace a reported row: same method, split, evaluation part and
    CutMix setting; where several configurations qualify, the one with the most runs."""
    if reported_method not in RERUN:
        return []
    method, cutmix = RERUN[reported_method]
    runs = [
        r for r in records
        if r["method"] == method and r["split"] == split and r.get("eval_part", "val") == part
        and bool(r["config"]["augment"]["instance_cutmix"]) == cutmix
    ]  # fmt: skip
    by_config: dict[str, list[dict]] = {}
    for r in runs:
        by_config.setdefault(r["config_hash"], []).append(r)
    return max(by_config.values(), key=len) if by_config else []


def _row_from_runs(template: Row, runs: list[dict], classes: list[str], statistic: str) -> Row:
    absent = {c for c in classes if not any(r["class_flags"][c]["in_train"] for r in runs)}
    method = runs[0]["method"]
    cutmix = " + CutMix" if runs[0]["config"]["augment"]["instance_cutmix"] else ""
    name = f"{DISPLAY_NAMES.get(method, method)}{cutmix} (harness, {statistic} of {len(runs)})"
    if template.own:
        name = f"\\textbf{{{name}}}"
    if statistic == "best":
        run = max(runs, key=lambda r: r["miou_all"])
        values = [None if c in absent else float(run["iou"][c] or 0.0) for c in classes]
        return replace(
            template, name=name, values=values, miou=float(run["miou_all"]), reported=False
        )
    per_class = [[float(r["iou"][c] or 0.0) for r in runs] for c in classes]
    summaries = [summarise_values(v) for v in per_class]
    headline = summarise_values([r["miou_all"] for r in runs])
    return replace(
        template, name=name, reported=False,
        values=[None if c in absent else s.mean for c, s in zip(classes, summaries)],
        spread=[None if c in absent else _zero_if_nan(s.std) for c, s in zip(classes, summaries)],
        miou=headline.mean, miou_spread=_zero_if_nan(headline.std),
    )  # fmt: skip


def _zero_if_nan(value: float) -> float:
    return 0.0 if value != value else value


PAPER_LABELS = (
    "val-semantickitti-sdata",
    "pandaset-smalldata",
    "test-semantickitti",
    "test-pandaset",
)


def runs_only_table(split: str, part: str, records: list[dict], statistic: str) -> PerClassTable:
    """Every method x configuration with runs on a split (toy splits included), no reported rows."""
    runs = [r for r in records if r["split"] == split and r.get("eval_part", "val") == part]
    classes = list(runs[0]["classes"])
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in runs:
        groups.setdefault((r["method"], r["config_hash"]), []).append(r)
    template = Row("", [], 0.0)
    rows = []
    for (method, config), group in sorted(groups.items()):
        row = _row_from_runs(replace(template, own=method == "3pnet"), group, classes, statistic)
        several = sum(m == method for m, _ in groups) > 1
        rows.append(replace(row, name=row.name + (f" [{config}]" if several else "")))
    dataset = runs[0].get("dataset", "semantickitti")
    note = f"Runs of this harness on split {split.replace('_', chr(92) + '_')} ({part}), " + (
        "best of N seeds." if statistic == "best" else "mean $\\pm$ standard deviation over seeds."
    )
    return PerClassTable(f"runs-{split}-{part}", classes, dataset, rows, {}, note)


def write_tables(
    out: Path,
    records: list[dict],
    reported: dict,
    reported_only: bool = False,
    bench_records: list[dict] | None = None,
) -> list[Path]:
    """Render every table into `out` (.tex and .md) plus tables.tex that compiles them all."""
    from harness import atomic, small_tables

    out = Path(out)
    rendered: dict[str, tuple[str, str]] = {}
    for label in PAPER_LABELS:
        if reported_only:
            table = reported_table(label, reported)
            rendered[label] = (render_latex(table), render_markdown(table))
            continue
        for suffix, statistic in (("", "best"), ("-mean-std", "mean")):
            table = table_from_runs(label, reported, records, statistic)
            rendered[label + suffix] = (render_latex(table), render_markdown(table))
    if not reported_only:
        for split, part in sorted({(r["split"], r.get("eval_part", "val")) for r in records}):
            for suffix, statistic in (("", "best"), ("-mean-std", "mean")):
                table = runs_only_table(split, part, records, statistic)
                rendered[table.label + suffix] = (render_latex(table), render_markdown(table))
        for label, caption, (header, rows) in (
            (
                "ablation-study",
                small_tables.ABLATION_CAPTION,
                small_tables.ablation_rows(reported, records),
            ),
            (
                "augmentation_comparison",
                small_tables.AUGMENTATION_CAPTION,
                small_tables.augmentation_rows(reported, records),
            ),
            (
                "inference-time",
                small_tables.INFERENCE_CAPTION,
                small_tables.inference_rows(reported, bench_records or []),
            ),
        ):
            rendered[label] = (
                small_tables.render(label, caption, header, rows),
                small_tables.render_markdown(header, rows),
            )
    written = []
    for name, (tex, markdown) in rendered.items():
        for ext, text in ((".tex", tex), (".md", markdown)):
            atomic.write_text(out / f"{name}{ext}", text)
            written.append(out / f"{name}{ext}")
    wrapper = template_environment().get_template("tables.tex.j2").render(files=sorted(rendered))
    atomic.write_text(out / "tables.tex", wrapper)
    return written + [out / "tables.tex"]
