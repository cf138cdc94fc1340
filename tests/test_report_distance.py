"""IoU by distance in `harness report`: the table (Markdown, LaTeX, HTML) and the figure per
run set, from stored records whose bins' matrices were worked out by hand."""

from __future__ import annotations

import pytest

from harness.report.distance import distance_table, distance_views
from harness.run.records import load_records
from tests.conftest import fake_record, scores_of

# Two seeds of one run set, classes car and road, rows truth. The bins 20-30, 30-40 and 40-50
# m are empty; the truth of each bin is the same in both seeds (one set of scans).
EMPTY = [[0, 0], [0, 0]]
SEED_1 = [[[3, 1], [0, 0]], [[1, 0], [0, 5]], EMPTY, EMPTY, EMPTY, [[0, 0], [0, 3]]]
SEED_2 = [[[2, 2], [0, 0]], [[1, 0], [1, 4]], EMPTY, EMPTY, EMPTY, [[0, 0], [1, 2]]]
# Per seed, IoU car / road / bins' mIoU (% ; None: undefined, 0 in the mIoU of both classes):
#   seed 1: 0-10 m 75 / 0 / 37.5; 10-20 m 100 / 100 / 100; >= 50 m None / 100 / 50
#   seed 2: 0-10 m 50 / 0 / 25;   10-20 m 50 / 80 / 65;    >= 50 m 0 (a prediction, no truth)
#           / 66.7 (printed) / 33.35
# The empty bins have no mIoU (n/a).
# Mean ± std (n - 1) over the seeds that define the cell: e.g. car 0-10 m 62.5 ± 25 / sqrt 2.
EXPECTED = [
    ["car", "62.5 ± 17.7", "75.0 ± 35.4", "n/a", "n/a", "n/a", "0.0"],
    ["road", "0.0 ± 0.0", "90.0 ± 14.1", "n/a", "n/a", "n/a", "83.3 ± 23.6"],
    [
        "mIoU (every class, n/a and ✗ = 0)",
        "31.2 ± 8.8",
        "82.5 ± 24.7",
        "n/a",
        "n/a",
        "n/a",
        "41.7 ± 11.8",
    ],
    ["labelled points", "4", "6", "0", "0", "0", "3"],
]


def _sum(bins):
    return [[sum(b[r][c] for b in bins) for c in range(2)] for r in range(2)]


@pytest.fixture
def results(tmp_path):
    for seed, bins in ((1, SEED_1), (2, SEED_2)):
        scores = scores_of(_sum(bins), by_distance=bins)
        fake_record(tmp_path / f"runs/waffleiron/toy/h/seed-{seed}", scores, seed=seed)
    return tmp_path


def test_the_table_holds_the_hand_computed_means_and_undefined_bins(results):
    [view] = distance_views(load_records(results))
    table = distance_table(view)
    assert table.header == ["class", "0-10 m", "10-20 m", "20-30 m", "30-40 m", "40-50 m", ">=50 m"]
    assert table.rows == EXPECTED


def test_report_writes_the_table_and_figure_of_each_run_set(results, tmp_path):
    from harness.report.html import write_html
    from harness.report.summary import write_report
    from harness.report.tables import load_reported

    records = load_records(results)
    out = tmp_path / "report"
    summary = write_report(out, records).read_text()
    [view] = distance_views(records)
    assert "## IoU by distance from the sensor (validation)" in summary
    assert "| mIoU (every class, n/a and ✗ = 0) | 31.2 ± 8.8 | 82.5 ± 24.7 | n/a |" in summary
    figure = out / "figures" / f"{view.name}.png"
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"(figures/{figure.name})" in summary
    markdown = (out / "tables" / f"{view.name}.md").read_text()
    assert "| car | 62.5 ± 17.7 | 75.0 ± 35.4 | n/a | n/a | n/a | 0.0 |" in markdown
    latex = (out / "tables" / f"{view.name}.tex").read_text()
    assert "car & 62.5 $\\pm$ 17.7 & 75.0 $\\pm$ 35.4 & n/a & n/a & n/a & 0.0 \\\\" in latex
    assert ">=50 m" not in latex and "\\textgreater{}=50 m" in latex  # escaped
    assert f"\\input{{{view.name}}}" in (out / "tables" / "tables.tex").read_text()
    write_html(out / "html", records, load_reported())
    page = (out / "html" / "run-set-0.html").read_text()
    assert '<table id="by-distance">' in page and "<td>83.3 ± 23.6</td>" in page
    assert (out / "html" / "figures" / "run-set-0-distance.png").is_file()
