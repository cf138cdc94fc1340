"""`harness report --html`: one self-contained folder of pages (no script, no network; the
figures are PNG files beside the pages, so it opens from file:// as well as from a server).

Pages:
- index.html: every run set with its mIoU over seeds, the tests between methods, the mIoU
  per seed of each split;
- tables.html: every paper table the harness reruns a row of (reported rows and the
  harness's beside them, best of N and mean ± std) and the runs-only table of each split
  and part;
- run-set-N.html: one run set: its provenance (digests, data, execution, commits), its
  configuration against the method's defaults, each seed's per-class IoU, the per-class
  IoU with the seeds as points, the confusion matrix as a heat map, the IoU by distance from
  the sensor (table and figure) and the scan renders.

Every text that comes from a record or a split passes harness/report/escape.py's `html`: the
templates print through a `finalize` hook that escapes every value, so no template can
forget it.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import jinja2
import numpy as np

from harness import atomic
from harness.errors import HarnessError
from harness.report import escape, viewer
from harness.report.config_diff import config_diff
from harness.report.convention import TABLE_MIOU, table_miou, table_values
from harness.report.distance import distance_table, distance_view
from harness.report.plots import confusion_heatmap, iou_by_distance, miou_strip, per_class_bars
from harness.report.selection import SELECTION_PART, RunSet, part_scores, run_sets
from harness.report.stats import group_summary, pairwise, runs_table
from harness.report.table_files import scored_split_parts
from harness.report.tables import (
    PAPER_LABELS,
    PerClassTable,
    render_cells,
    runs_only_table,
    table_from_runs,
)


@dataclass(frozen=True)
class Cell:
    text: str
    mark: str = ""  # "best", "second" or "" (the tables' bold and underline)


def html_cell(value: float | None, mark: str, spread: float | None = None) -> Cell:
    """One table cell: the value to one decimal, ± its spread, ✗ where absent from training."""
    if value is None:
        return Cell("✗")
    return Cell(f"{value:.1f}" + ("" if spread is None else f" ± {spread:.1f}"), mark)


def environment() -> jinja2.Environment:
    loader = jinja2.FunctionLoader(
        lambda name: resources.files("harness.report").joinpath("templates", name).read_text()
    )
    # Every printed value is escaped here, once: a template has no way to print raw text.
    return jinja2.Environment(
        loader=loader,
        finalize=escape.html,
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
    )


def table_view(table: PerClassTable) -> dict:
    """A per-class table as the template prints it."""
    rows = []
    for row, cells in zip(table.rows, render_cells(table, html_cell)):
        name = row.text + (f" [{row.block}]" if row.block else "")
        rows.append({"name": name, "harness": not row.reported, "cells": cells})
    return {"label": table.label, "classes": table.classes, "rows": rows, "note": table.note}


def paper_tables(records: list[dict], reported: dict, choose) -> tuple[list[dict], list[str]]:
    """The paper tables with a harness row (both statistics), and the labels of the others."""
    shown, not_rerun = [], []
    for label in PAPER_LABELS:
        tables = [table_from_runs(label, reported, records, s, choose) for s in ("best", "mean")]
        if all(row.reported for row in tables[0].rows):
            not_rerun.append(label)
            continue
        for statistic, table in zip(("best of N", "mean ± std"), tables):
            shown.append({**table_view(table), "statistic": statistic})
    return shown, not_rerun


def runs_tables(records: list[dict]) -> list[dict]:
    shown = []
    for split, part in scored_split_parts(records):
        for statistic, name in (("best", "best of N"), ("mean", "mean ± std")):
            table = runs_only_table(split, part, records, statistic)
            if table is not None:
                shown.append({**table_view(table), "statistic": name})
    return shown


def provenance(run_set: RunSet) -> list[tuple[str, str]]:
    """(what, value) of where a run set came from, as its records say (absent keys skipped:
    older records have fewer)."""
    first = run_set.runs[0]
    identity = first.get("run_set") or {}
    items = [
        ("method", run_set.method), ("split", run_set.split), ("variant", run_set.variant),
        ("run set digest", run_set.digest), ("config digest", identity.get("config_digest")),
        ("split digest", identity.get("split_digest")), ("data digest", identity.get("data_digest")),
        ("code digest", identity.get("code_digest")),
        ("protocol version", identity.get("protocol_version")),
        ("dataset", first.get("dataset")), ("dataset root", first.get("dataset_root")),
    ]  # fmt: skip
    for part, data in sorted((identity.get("data") or {}).items()):
        if isinstance(data, dict):
            described = ", ".join(f"{k} {v}" for k, v in sorted(data.items()))
            items.append((f"data of {part}", described))
    for key, value in sorted((identity.get("execution") or {}).items()):
        items.append((f"execution: {key}", value))
    commits = sorted({str(r.get("environment", {}).get("git_commit")) for r in run_set.runs})
    items.append(("commit" + ("s" if len(commits) > 1 else ""), ", ".join(commits)))
    devices = sorted({str(r.get("environment", {}).get("device")) for r in run_set.runs})
    items.append(("device", ", ".join(devices)))
    finished = sorted(str(r.get("finished_at", "?")) for r in run_set.runs)
    items.append(("finished", f"{finished[0]} to {finished[-1]}"))
    return [(k, str(v)) for k, v in items if v is not None]


def seed_rows(run_set: RunSet) -> list[dict]:
    """Each run's validation scores: the table's mIoU and per-class cells, the stored means."""
    rows = []
    for run in run_set.runs:
        scores = part_scores(run, SELECTION_PART) or run
        values = table_values(scores, run["classes"])
        rows.append(
            {
                "repeat": run.get("repeat", "?"),
                "seed": run["seed"],
                "miou": f"{table_miou(values):.1f}",
                "miou_all": f"{run['miou_all']:.2f}",
                "miou_present": f"{run['miou_present']:.2f}",
                "cells": [html_cell(v, "") for v in values],
            }  # fmt: skip
        )
    return rows


SCANS = "scans"  # the renders' folder inside the report (harness/run/scan_renders.py)
SORT = "sort.js"  # sorts the index's tables (templates/sort.js)


def split_figures(folder: Path, table) -> list[dict]:
    """Per split: the mIoU per seed and the per-class IoU figures, each with its numbers as
    a CSV beside it (every run's mIoU; each run set's per-class mean and std)."""
    shown = []
    for i, split in enumerate(sorted(table.split.unique())):
        runs = table[table.split == split]
        keys = ["method", "variant", "run_set"]
        runs[keys + ["seed", TABLE_MIOU]].to_csv(folder / f"miou-{i}.csv", index=False)
        columns = [c for c in runs.columns if c.startswith("iou.")]
        grouped = runs.groupby(keys)[columns]
        per_class = grouped.mean().add_suffix(".mean").join(grouped.std().add_suffix(".std"))
        per_class.reset_index().to_csv(folder / f"per-class-{i}.csv", index=False)
        shown.append({
            "split": split,
            "strip": f"figures/{miou_strip(table, split, folder / f'miou-{i}.png').name}",
            "strip_csv": f"figures/miou-{i}.csv",
            "bars": f"figures/{per_class_bars(table, split, folder / f'per-class-{i}.png').name}",
            "bars_csv": f"figures/per-class-{i}.csv",
        })  # fmt: skip
    return shown


def curve_figures(folder: Path, records: list[dict]) -> list[dict]:
    """The label-efficiency curve of each split whose records hold subset draws, with its
    table (harness/report/curve.py) as a CSV; a note where the records fit no one curve."""
    from harness.report.curve import curve_figure, curve_points, curve_table, spec_from_records

    shown = []
    for i, spec in enumerate(spec_from_records(records)):
        try:
            points = curve_points(records, spec)
        except HarnessError as exc:
            shown.append({"split": spec.split, "note": str(exc)})
            continue
        figure = curve_figure(spec, points, folder / f"curve-{i}.png")
        table = curve_table(spec, points)
        with open(folder / f"curve-{i}.csv", "w", newline="") as handle:
            csv.writer(handle).writerows([table.header, *table.rows])
        shown.append({"split": spec.split, "figure": f"figures/{figure.name}",
                      "csv": f"figures/curve-{i}.csv", "note": ""})  # fmt: skip
    return shown


def write_viewer_pages(env, out: Path, name: str, render, nav: list[dict]) -> dict[str, str]:
    """A 3D viewer page per rendered scan (harness/report/viewer.py); label -> page."""
    pages = {}
    for scan in render.renders:
        if scan.viewer is None:
            continue
        pages[scan.label] = f"{name}-viewer-{scan.label}.html"
        text = env.get_template("viewer.html.j2").render(
            title=f"3D viewer: {scan.label} scan", scan=scan, data=scan.viewer,
            json=viewer.embedded(scan.viewer), note=render.note, back=f"{name}.html",
            plotly=viewer.PLOTLY, script=viewer.SCRIPT, cap=viewer.MAX_POINTS, sets=nav,
        )  # fmt: skip
        atomic.write_text(out / pages[scan.label], text)
    return pages


def write_run_set_page(
    env, out: Path, page: dict, nav: list[dict], defaults, render, viewer_note=None
) -> None:
    """One run set's page, its figures and its viewer pages."""
    run_set, name = page["run_set"], page["page"].removesuffix(".html")
    rendered = render is not None and not isinstance(render, str)
    viewers = (
        write_viewer_pages(env, out, name, render, nav) if rendered and not viewer_note else {}
    )
    classes = list(run_set.runs[0]["classes"])
    table = runs_table(run_set.runs)
    bars = per_class_bars(table, run_set.split, out / "figures" / f"{name}-per-class.png")
    scores = [part_scores(r, SELECTION_PART) or r for r in run_set.runs]
    confusion = np.sum([np.asarray(s["confusion"], dtype=np.int64) for s in scores], axis=0)
    misses = np.sum([np.asarray(s.get("misses") or np.zeros(len(classes)), dtype=np.int64)
                     for s in scores], axis=0)  # fmt: skip
    title = f"{run_set.method} on {run_set.split} ({SELECTION_PART}), summed over {run_set.n} runs"
    heat = confusion_heatmap(confusion, classes, title, out / "figures" / f"{name}-confusion.png",
                             misses)  # fmt: skip
    diff = None if defaults is None else config_diff(run_set.runs[0]["config"], defaults)
    view = distance_view(run_set)
    distance = None
    if view is not None:
        figure = iou_by_distance(view, out / "figures" / f"{name}-distance.png")
        distance = {"table": distance_table(view), "figure": f"figures/{figure.name}"}
    text = env.get_template("run_set.html.j2").render(
        run_set=run_set, provenance=provenance(run_set), diff=diff, classes=classes,
        seeds=seed_rows(run_set), bars=f"figures/{bars.name}", heat=f"figures/{heat.name}",
        render=render, title=f"{run_set.method} / {run_set.split} / {run_set.variant}",
        sets=nav, scans=SCANS, distance=distance, viewers=viewers, viewer_note=viewer_note,
    )  # fmt: skip
    atomic.write_text(out / page["page"], text)


def write_html(
    out: Path,
    records: list[dict],
    reported: dict,
    choose=(),
    defaults: dict | None = None,
    renders: dict | None = None,
) -> Path:
    """Write every page into `out`; returns index.html.

    defaults: (method, split) -> the method's default configuration (None where unknown);
    renders: run set digest -> its scan renders (harness/run/scan_renders.py) or a note
    saying why there are none."""
    out = Path(out)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    env = environment()
    defaults, renders = defaults or {}, renders or {}
    # Pages are numbered, not named after a digest: a record's text never becomes a path.
    sets = [{"page": f"run-set-{i}.html", "run_set": s} for i, s in enumerate(run_sets(records))]
    drawn = any(not isinstance(r, str) for r in renders.values())
    viewer_note = viewer.write_assets(out) if drawn else None
    for page in sets:
        run_set = page["run_set"]
        write_run_set_page(
            env, out, page, sets, defaults.get((run_set.method, run_set.split)),
            renders.get(run_set.digest), viewer_note,
        )  # fmt: skip
    pages = {s["run_set"].digest: s["page"] for s in sets}
    table = runs_table(records)
    summary = group_summary(table).to_dict("records")
    for row in summary:
        row["page"] = pages.get(row["run_set"], "")
    atomic.write_text(
        out / SORT, resources.files("harness.report").joinpath("templates", SORT).read_text()
    )
    figures = split_figures(out / "figures", table)
    curves = curve_figures(out / "figures", records)
    shown, not_rerun = paper_tables(records, reported, choose)
    atomic.write_text(
        out / "tables.html",
        env.get_template("tables.html.j2").render(
            title="Tables",
            paper=shown,
            not_rerun=not_rerun,
            runs=runs_tables(records),
            sets=sets,
        ),  # fmt: skip
    )
    index = out / "index.html"
    atomic.write_text(
        index,
        env.get_template("index.html.j2").render(
            title="Results",
            runs=len(table),
            summary=summary,
            figures=figures,
            curves=curves,
            sort=SORT,
            sets=sets,
            pairs=pairwise(table).to_dict("records"),
            miou=TABLE_MIOU,
        ),  # fmt: skip
    )
    return index
