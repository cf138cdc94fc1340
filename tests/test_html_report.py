"""`harness report --html` opened in a real browser (headless Chromium through playwright):
every page loads from file:// without a console error or a request off the machine, every
image is present and decoded, the tables hold the numbers the test computes from each
record's confusion matrix, and hostile names are text, never markup. Skipped where no
browser is installed (Debian: apt-get install chromium; .ci/run installs it)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from harness.cli.main import main

SCRIPT = "<script>alert(1)</script>"
MARKUP = '<img src="x" onerror="alert(2)"><b>bold</b>'
LAUNCH_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--no-first-run",
    "--enable-unsafe-swiftshader",  # WebGL in software, for the 3D viewer
]  # fmt: skip
# The report's own scripts (plotly.js and the viewer's, harness/report/viewer.py); no page
# holds any other, and none inline.
SCRIPTS = {"plotly.min.js", "viewer.js", "sort.js"}
# Notices of the software WebGL renderer itself, not of the page
RENDERER_NOTICES = ("[.WebGL-", "Canvas2D: Multiple readback")


def chromium_path() -> str | None:
    named = os.environ.get("HARNESS_CHROMIUM")
    if named:
        return named
    return next((p for p in map(shutil.which, ("chromium", "chromium-browser")) if p), None)


@pytest.fixture(scope="module")
def browser():
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    executable = chromium_path()
    if executable is None:
        pytest.skip("no Chromium installed (Debian: apt-get install chromium)")
    with sync_api.sync_playwright() as playwright:
        launched = playwright.chromium.launch(executable_path=executable, args=LAUNCH_ARGS)
        yield launched
        launched.close()


class Visit:
    """One page opened from file://, with everything the browser complained about."""

    def __init__(self, browser, path: Path):
        self.page, self.path = browser.new_page(), path
        self.problems: list[str] = []
        self.page.on("console", self._console)
        self.page.on("pageerror", lambda e: self.problems.append(f"page error {e}"))
        self.page.on("dialog", self._dialog)
        self.page.on("requestfailed", lambda r: self.problems.append(f"failed {r.url}"))
        self.requests: list[str] = []
        self.page.on("request", lambda r: self.requests.append(r.url))
        self.page.goto(path.resolve().as_uri(), wait_until="load", timeout=15000)

    def _dialog(self, dialog):
        self.problems.append(f"dialog {dialog.message}")  # a script from a record ran
        dialog.dismiss()  # an open dialog would stop the page loading

    def _console(self, message):
        if message.type == "error" or (
            message.type == "warning" and not message.text.startswith(RENDERER_NOTICES)
        ):
            self.problems.append(f"console {message.type}: {message.text}")

    def images(self) -> list[dict]:
        return self.page.evaluate(
            "Array.from(document.images).map(i => ({src: i.getAttribute('src'),"
            " complete: i.complete, width: i.naturalWidth}))"
        )

    def image_sources(self) -> list[str]:
        """The img sources in the page's HTML as written (not as the browser parsed it)."""
        import re

        return re.findall(r'<img src="([^"]+)"', self.path.read_text())

    def cells(self, selector: str) -> dict[str, str]:
        """data-column -> text of the cells under `selector` (one table row)."""
        return self.page.evaluate(
            "s => Object.fromEntries(Array.from(document.querySelectorAll(s + ' td[data-column]'))"
            ".map(td => [td.dataset.column, td.textContent]))",
            selector,
        )

    def close(self):
        self.page.close()


def visit_every_page(browser, folder: Path) -> dict[str, Visit]:
    """Open index.html and every page its links reach; each loads cleanly, offline, with
    every image decoded."""
    visits, queue = {}, ["index.html"]
    while queue:
        name = queue.pop()
        if name in visits:
            continue
        visit = visits[name] = Visit(browser, folder / name)
        links = visit.page.evaluate(
            "Array.from(document.querySelectorAll('a')).map(a => a.getAttribute('href'))"
        )
        assert all((folder / link).is_file() for link in links), (name, links)
        queue += [link for link in links if link.endswith(".html")]  # the rest: CSV numbers
        images = visit.images()
        assert all(i["complete"] and i["width"] > 0 for i in images), (name, images)
        # every figure file the page names is one it shows
        assert {i["src"] for i in images} == set(visit.image_sources()), name
        assert not visit.problems, (name, visit.problems)
        assert all(url.startswith(("file:", "data:")) for url in visit.requests), visit.requests
        # no markup from a record: the only scripts are the report's own files
        scripts = visit.page.evaluate(
            "Array.from(document.querySelectorAll('script')).map(s => s.getAttribute('src'))"
        )
        assert set(scripts) <= SCRIPTS, (name, scripts)
    assert {"index.html", "tables.html"} <= set(visits)
    assert visits["index.html"].images() and all(
        v.images()
        for name, v in visits.items()
        if name.startswith("run-set-") and "viewer" not in name
    )  # the mIoU strips; each run set's per-class and confusion figures
    return visits


def expected_cells(record: dict) -> dict[str, str]:
    """What a table prints for one run, from its confusion matrix alone: IoU = TP / (TP + FP +
    FN) in % to one decimal, ✗ for a class without a training point; mIoU the mean of the
    printed cells, ✗ counting 0."""
    cm = np.asarray(record["confusion"], dtype=float)
    tp = np.diag(cm)
    union = cm.sum(0) + cm.sum(1) - tp
    iou = np.where(union > 0, 100 * tp / np.maximum(union, 1), 0.0)
    trained = [record["train_class_points"][c] > 0 for c in record["classes"]]
    printed = [round(v, 1) if t else None for v, t in zip(iou, trained)]
    cells = {c: "✗" if p is None else f"{p:.1f}" for c, p in zip(record["classes"], printed)}
    cells["miou"] = f"{sum(p or 0.0 for p in printed) / len(printed):.1f}"
    return cells


def hostile_results(tmp_path: Path) -> Path:
    """Two seeds of 3PNet on kitti_small (they fill the paper's Tab. 1 row) and one
    WaffleIron run whose variant and class names are markup, stored as runs store them."""
    from tests.test_faults import _stored
    from tests.test_tables import _record

    results = tmp_path / "results"
    for seed, car in ((0, 95.0), (1, 91.0)):
        _stored(results, _record("3pnet", 40.0, car, seed=seed))
    hostile = _record("waffleiron", 30.0, 90.0, variant=SCRIPT)
    classes = [MARKUP + str(i) if i % 2 else c for i, c in enumerate(hostile["classes"])]
    for scores in (hostile, hostile["parts"]["val"]):
        scores["iou"] = dict(zip(classes, scores["iou"].values()))
        scores["class_flags"] = dict(zip(classes, scores["class_flags"].values()))
    hostile.update(classes=classes, split=SCRIPT)  # a split of its own: other classes
    _stored(results, hostile)
    return results


def stored_records(results: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(results.glob("runs/*/*/*/*/record.json"))]


def test_the_report_in_a_browser_holds_the_records_numbers_and_hostile_names_as_text(
    browser, tmp_path
):
    results = hostile_results(tmp_path)
    out = tmp_path / "report"
    assert main(["report", "--results", str(results), "--out", str(out), "--html"]) == 0
    visits = visit_every_page(browser, out / "html")
    records = stored_records(results)
    threepnet = [r for r in records if r["method"] == "3pnet"]
    (hostile,) = [r for r in records if r["method"] == "waffleiron"]
    # Each run set's page: every seed's row as computed from its confusion matrix.
    pages = [v for name, v in visits.items() if name.startswith("run-set-")]
    assert len(pages) == 2
    for record in records:
        (page,) = [v for v in pages if record["variant"] in v.page.inner_text("h1")]
        assert page.cells(f'tr[data-seed="{record["seed"]}"]') == expected_cells(record)
    # Tables: the runs-only table's mean ± std row of 3PNet, and Tab. 1's harness row (best
    # of 2: the seed with the higher table mIoU) after the paper's own 3PNet row.
    tables = visits["tables.html"]
    per_seed = [expected_cells(r) for r in threepnet]
    mean_row = tables.page.locator(
        'table[data-label="runs-kitti_small-val"] tr.harness', has_text="mean of 2"
    ).filter(has_text="3PNet")
    shown = dict(zip(
        mean_row.locator("td[data-column]").evaluate_all("l => l.map(td => td.dataset.column)"),
        mean_row.locator("td[data-column]").all_text_contents(),
    ))  # fmt: skip
    for column in ("car", "road", "miou"):
        values = [float(cells[column]) for cells in per_seed]
        assert shown[column] == f"{np.mean(values):.1f} ± {np.std(values, ddof=1):.1f}", column
    assert shown["bicycle"] == "✗"
    best = max(per_seed, key=lambda cells: float(cells["miou"]))
    tab1 = tables.page.locator('table[data-label="val-semantickitti-sdata"]').first
    rows = tab1.locator("tbody tr").all_inner_texts()
    harness = next(i for i, text in enumerate(rows) if "3PNet (harness, best of 2)" in text)
    assert rows[harness - 1].startswith("3PNet")  # the reported row it reruns comes first
    row = tab1.locator("tbody tr").nth(harness)
    assert row.locator('td[data-column="car"]').inner_text() == best["car"]
    assert row.locator('td[data-column="miou"]').inner_text() == best["miou"]
    # The index's run-set table sorts by a clicked column, as numbers, and back.
    index = visits["index.html"].page
    header = index.locator("#run-sets th", has_text="best")
    column = "l => l.map(td => parseFloat(td.textContent))"
    cells = index.locator("#run-sets tbody tr td:nth-child(6)")
    header.click()
    assert cells.evaluate_all(column) == sorted(cells.evaluate_all(column))
    header.click()
    assert cells.evaluate_all(column) == sorted(cells.evaluate_all(column), reverse=True)
    assert len(set(cells.evaluate_all(column))) > 1  # the order is not the same either way
    # Without --root no renders, and each run set's page says why.
    for page in pages:
        assert "No renders: renders need the data: rerun with --root" in page.page.inner_text(
            "body"
        )
    # Hostile names: shown in full as text wherever they appear, never parsed as markup.
    for name, visit in visits.items():
        assert visit.page.evaluate("document.querySelectorAll('b, img[onerror]').length") == 0
        text = visit.page.inner_text("body")
        assert SCRIPT in text, name  # the variant is in every page's navigation
    headers = visits["tables.html"].page.locator("th").all_text_contents()
    assert MARKUP + "1" in headers and hostile["classes"][1] == MARKUP + "1"


def test_scan_renders_from_the_checkpoint_load_and_pick_first_median_and_worst(
    browser, toy_root, tmp_path
):
    """A tiny trained run: its page shows 6 decoded render figures (3 scans x bird's-eye and
    range image, each with truth, prediction and errors), and the scans shown are the first,
    the median and the worst by the mIoU this test computes from the exported predictions
    and the label files. Each scan's 3D viewer draws every point the page says it draws,
    and switching its layer or a class in its legend changes what is drawn."""
    import re

    import matplotlib.image

    from harness.data.splits import load_split
    from harness.run.export import export_predictions

    results, out = tmp_path / "results", tmp_path / "report"
    tiny = ["model.depth=2", "model.channels=8", "train.epochs=1", "optim.warmup_epochs=0.5"]
    argv = ["run", "--method", "waffleiron", "--split", "toy", "--root", str(toy_root),
            "--results", str(results), "--quiet"] + [a for o in tiny for a in ("--set", o)]  # fmt: skip
    assert main(argv) == 0
    assert main(["report", "--results", str(results), "--out", str(out), "--html", "--root", str(toy_root)]) == 0  # fmt: skip
    visits = visit_every_page(browser, out / "html")
    page = visits["run-set-0.html"]
    scans = [i for i in page.images() if i["src"].startswith("scans/")]
    assert len(scans) == 6
    # The test's own scoring: raw ids of the export against the label files' lower 16 bits.
    split = load_split("toy")
    exported = tmp_path / "export"
    export_predictions(results, "waffleiron", "toy", "val", exported, root=toy_root, progress=False)
    scores = []
    for path in sorted((exported / "sequences").glob("*/predictions/*.label")):
        predicted = split.label_map.to_train(np.fromfile(path, "<u4"), str(path))
        truth_file = toy_root / "sequences" / path.parts[-3] / "labels" / path.name
        truth = split.label_map.to_train(np.fromfile(truth_file, "<u4") & 0xFFFF, str(truth_file))
        truth, predicted = truth[truth >= 0], predicted[truth >= 0]  # scored points only
        unions = [((truth == k) | (predicted == k)).sum() for k in range(len(split.classes))]
        ious = [((truth == k) & (predicted == k)).sum() / u for k, u in enumerate(unions) if u]
        scores.append((path.parts[-3], path.stem.lstrip("0") or "0", 100 * np.mean(ious)))
    ranked = sorted(range(len(scores)), key=lambda i: (scores[i][2], i))
    chosen = {"first": 0, "median": ranked[(len(ranked) - 1) // 2], "worst": ranked[0]}
    headings = page.page.locator("h3").all_inner_texts()
    assert len(headings) == 3
    for heading in headings:
        label, sequence, frame, miou = re.fullmatch(
            r"(\w+) scan: sequence (\w+), frame (\d+), mIoU ([\d.]+)", heading
        ).groups()
        expected = scores[chosen[label]]
        assert (sequence, str(int(frame)), miou) == (expected[0], expected[1], f"{expected[2]:.1f}")
    # The truth views are in SemanticKITTI's colours: road (raw 40) is BGR [255, 0, 255];
    # the errors' wrong points in spring green (0, 255, 120), a colour no class has.
    for kind in ("bev", "range"):
        figure = matplotlib.image.imread(out / "html" / "scans" / f"run-set-0-first-{kind}.png")
        pixels = {tuple(p) for p in (figure[..., :3] * 255).round().astype(int).reshape(-1, 3)}
        assert {(255, 0, 255), (0, 255, 120)} <= pixels, kind
    viewer_shows_the_scan(visits["run-set-0-viewer-first.html"], toy_root)


def viewer_shows_the_scan(visit: Visit, toy_root: Path) -> None:
    """The viewer of the first scan (sequence 01, frame 0): the count it states is the scan
    file's (16 bytes a point) kept every k-th point, k the smallest under the cap; that many
    points are drawn; a layer switch and a legend click each change the pixels."""
    import io
    import math

    from PIL import Image

    from harness.report.viewer import MAX_POINTS

    page = visit.page
    page.set_viewport_size({"width": 1000, "height": 700})
    page.wait_for_selector('#viewer[data-ready="truth"]', timeout=60000)
    total = (toy_root / "sequences" / "01" / "velodyne" / "000000.bin").stat().st_size // 16
    step = math.ceil(total / MAX_POINTS)
    drawn = math.ceil(total / step)
    count = page.locator("#count")
    assert (count.get_attribute("data-total"), count.get_attribute("data-drawn")) == (
        str(total), str(drawn),
    )  # fmt: skip
    assert count.inner_text().startswith(f"{drawn} of the scan's {total} points drawn")
    visible = "l => document.getElementById('viewer').data.filter(t => t.visible === true)"
    points = page.evaluate(f"({visible})().reduce((n, t) => n + t.x.length, 0)")
    assert points == drawn

    def shot():
        return np.asarray(Image.open(io.BytesIO(page.locator("#viewer").screenshot())))[..., :3]

    truth = shot()
    page.click('button[data-layer="errors"]')
    page.wait_for_selector('#viewer[data-ready="errors"]', timeout=60000)
    errors = shot()
    changed = np.any(truth != errors, axis=2).mean()
    assert changed > 0.01, changed  # more than 1 % of the pixels differ
    assert set(page.evaluate(f"({visible})().map(t => t.meta)")) == {"errors"}
    page.locator(".legend .traces").first.click()  # hides that error kind's points
    page.wait_for_timeout(500)
    assert np.any(shot() != errors, axis=2).mean() > 0.001
    assert visit.problems == []


def test_the_heat_maps_rows_are_shares_of_the_truth_points_misses_included():
    """Row 0: 6 points scored (3, 1, 2) and 4 missed, so 30 %, 10 %, 20 %; row 1 without
    misses sums to 100 %; row 2 has no truth points and stays empty."""
    from harness.report.plots import row_shares

    confusion = [[3, 1, 2], [0, 4, 4], [0, 0, 0]]
    shares = row_shares(confusion, [4, 0, 0])
    np.testing.assert_allclose(shares, [[30, 10, 20], [0, 50, 50], [0, 0, 0]])
    np.testing.assert_allclose(row_shares(confusion)[0], [50, 100 / 6, 100 / 3])
