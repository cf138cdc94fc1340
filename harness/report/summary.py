"""`harness report`: tables, figures and a short Markdown summary in one folder."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harness import atomic
from harness.names import sanitise
from harness.report.convergence import unconverged
from harness.report.distance import distance_table, distance_views
from harness.report.escape import markdown
from harness.report.plots import iou_by_distance, miou_strip, per_class_bars
from harness.report.selection import SELECTION_PART, RunSet, part_scores, run_sets
from harness.report.small_tables import render_markdown
from harness.report.stats import (
    DELTA,
    class_table,
    group_summary,
    pairwise,
    per_class_pairwise,
    runs_table,
    seeds_text,
    sequence_interval,
)
from harness.report.table_files import write_tables
from harness.report.tables import load_reported


def _over_sequences(run_set: RunSet) -> str:
    """The best run's interval over its validation sequences; "–" for a run set that has no
    best on validation (trained on it, or never scored on it)."""
    if run_set.trained_on_validation or not run_set.scored_on(SELECTION_PART):
        return "–"
    best = part_scores(run_set.best_run(), SELECTION_PART)
    # Numbers and a fixed note, no text from a record: nothing to escape.
    return sequence_interval(best, list(run_set.runs[0]["classes"])).text()


def _by_distance(out: Path, records: list[dict]) -> list[str]:
    """Per run set its IoU by distance: the table and the figure."""
    views = distance_views(records)
    if not views:
        return []
    lines = ["## IoU by distance from the sensor (validation)", "",
             "Mean over seeds ± std, in %; n/a: no point of the class in the bin (IoU undefined). "
             "Bins of the x, y, z norm, each with its lower edge and not its upper one.", ""]  # fmt: skip
    for view in views:
        figure = iou_by_distance(view, out / "figures" / f"{view.name}.png")
        lines += [f"### {markdown(view.run_set.describe())}", "", render_markdown(distance_table(view)),
                  f"![IoU by distance, {markdown(view.run_set.describe())}](figures/{figure.name})", ""]  # fmt: skip
    return lines


PAIRS_NOTE = (
    "One family: every pair below is tested by Welch's t-test with Hsu's degrees of freedom "
    "(min(n_A, n_B) − 1; a normal model that keeps its level whatever the two spreads) and the "
    'p-values are Holm-adjusted over the m pairs, so the table as a whole says "better" '
    "wrongly with probability ≤ 5 %. The exact Mann–Whitney p (ties included) is shown beside, "
    'not used: it is liberal when spreads differ. "not testable": no test, with one run on a '
    'side or every run of both equal; "inconclusive": the test could, and did not. Power, of '
    "that test at α / m with these seeds and each side's spread: the smallest difference of "
    "means found with 80 % power, and the seeds per method that would find 1 mIoU "
    "(docs/concepts.md)."
)


def _cell(value: float, spec: str) -> str:
    """A number as a table cell; "–" where there is none (NaN: no test, no spread)."""
    return "–" if np.isnan(value) else format(value, spec)


def _between_methods(table, records: list[dict]) -> list[str]:
    """The pairs of run sets, on mIoU and class by class, each table one Holm family."""
    lines = []
    pairs = pairwise(table)
    if len(pairs):
        lines += ["", "## Between methods", "", PAIRS_NOTE, "",
                  "| split | A | B | mean A − B | Welch p | Mann–Whitney p | P(A > B) | test | p (Holm) | verdict | detectable (80 %) | seeds for 1 mIoU |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
        for p in pairs.itertuples():
            names = " | ".join(markdown(v) for v in (p.split, p.a, p.b))
            lines.append(
                f"| {names} | {p.mean_difference:+.2f} | {_cell(p.welch_p, '.3g')} | "
                f"{p.mann_whitney_p:.3g} | {p.p_improvement:.2f} | {p.test or '–'} | "
                f"{_cell(p.p_holm, '.3g')} | {p.verdict} | "
                f"{_cell(p.detectable_difference, '.2f')} | {seeds_text(p.seeds_for_1)} |"
            )
    per_class = per_class_pairwise(class_table(records))
    if len(per_class):
        lines += ["", "## Between methods, class by class", "",
                  "One family of every (pair, class) row, tested and Holm-adjusted as above.", "",
                  "| split | class | A | B | mean A − B | Welch p | Mann–Whitney p | test | p (Holm) | verdict |",
                  "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
        for c in per_class.to_dict("records"):
            names = " | ".join(markdown(c[k]) for k in ("split", "class", "a", "b"))
            lines.append(
                f"| {names} | {c['mean_difference']:+.2f} | {_cell(c['welch_p'], '.3g')} | "
                f"{c['mann_whitney_p']:.3g} | {c['test'] or '–'} | {_cell(c['p_holm'], '.3g')} | "
                f"{c['verdict']} |"
            )
    return lines


def write_report(
    out: Path, records: list[dict], bench_records: list[dict] | None = None, choose=(),
    best_of: int | None = None, delta: float = DELTA,
) -> Path:  # fmt: skip
    out = Path(out)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    write_tables(
        out / "tables", records, load_reported(), bench_records=bench_records, choose=choose,
        best_of=best_of, delta=delta,
    )  # fmt: skip
    table = runs_table(records)
    lines = [
        "# Results",
        "",
        f"{len(table)} runs. mIoU is the tables' (%): the mean of the printed per-class IoUs, a "
        "class absent from training (✗) counting 0, the paper's convention.",
        "",
    ]
    groups = group_summary(table)
    sets = {(s.method, s.split, s.variant, s.digest): s for s in run_sets(records)}
    lines += ["## Per run set (method, split, variant, digest; validation)", "",
              "| method | split | variant | run set | n | best | mean ± std | median | 95 % CI | best run over sequences (95 %) | unconverged |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for g in groups.itertuples():
        spread = f"{g.mean:.1f} ± {g.std:.1f}" if g.n > 1 else f"{g.mean:.1f}"
        ci = f"[{g.ci95_low:.1f}, {g.ci95_high:.1f}]" if g.n > 1 else "–"
        names = " | ".join(markdown(v) for v in (g.method, g.split, g.variant, g.run_set[:8]))
        run_set = sets[(g.method, g.split, g.variant, g.run_set)]
        over = _over_sequences(run_set)
        late = sum(unconverged(r) for r in run_set.runs)
        lines.append(
            f"| {names} | {g.n} | {g.best:.1f} | {spread} | {g.median:.1f} | {ci} | {over} "
            f"| {late} of {g.n} |"
        )
    lines += _between_methods(table, records)
    lines += ["", "## Figures", ""]
    for split in sorted(table.split.unique()):
        # A file name from a record stays one plain name inside figures/ (never '/', '..').
        bars = per_class_bars(table, split, out / "figures" / f"per-class-{sanitise(split)}.png")
        strip = miou_strip(table, split, out / "figures" / f"miou-{sanitise(split)}.png")
        lines += [
            f"![per-class IoU on {markdown(split)}](figures/{bars.name})",
            "",
            f"![mIoU per seed on {markdown(split)}](figures/{strip.name})",
            "",
        ]
    lines += _by_distance(out, records)
    lines += [
        "Tables: `tables/` (LaTeX and Markdown; `pdflatex tables.tex` compiles them all).",
        "",
    ]
    summary = out / "summary.md"
    atomic.write_text(summary, "\n".join(lines))
    return summary
