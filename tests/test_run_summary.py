"""`harness run`'s own lines: one per repeat with the time left, and the closing summary
over every seed of the run set (numbers worked out here from the records' confusion
matrices, not read back from the summary's code)."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np

from harness.cli import run as run_cli


def test_progress_line_per_repeat_with_the_mean_trained_time_times_the_repeats_left(
    monkeypatch, capsys
):
    clock = iter([0.0, 20.0, 21.0, 61.0])  # start; repeat 1 takes 20 s, 2 is skipped, 3: 40 s
    monkeypatch.setattr(run_cli.time, "monotonic", lambda: next(clock))
    monkeypatch.setattr(run_cli, "print_outcome", lambda o: None)
    progress = run_cli.Progress(4)
    # in the order `--jobs` may end them: repeat 2 first; each line is numbered as its repeat
    for repeat, status, seed in ((1, "finished", 11), (0, "skipped", 12), (3, "finished", 13)):
        progress(SimpleNamespace(repeat=repeat, status=status, seed=seed))
    lines = capsys.readouterr().out.splitlines()
    # left after 1: 3 x 20 s; after 2 (skipped, no time of its own): 2 x 20 s;
    # after 3: 1 x mean(20, 40) = 30 s
    assert lines == [
        "repeat 2/4, seed 11, ~60 s left",
        "repeat 1/4, seed 12, ~40 s left",
        "repeat 4/4, seed 13, ~30 s left",
    ]


def table_miou(record: dict) -> float:
    """IoU = TP / (TP + FP + FN) in % from the validation confusion matrix; a class without
    a training point counts 0; the mean over the classes."""
    cm = np.asarray(record["parts"]["val"]["confusion"], dtype=float)
    tp = np.diag(cm)
    union = cm.sum(0) + cm.sum(1) - tp
    iou = np.where(union > 0, 100 * tp / np.maximum(union, 1), 0.0)
    trained = np.array([record["train_class_points"][c] > 0 for c in record["classes"]])
    return float(np.where(trained, iou, 0.0).mean())


def test_summary_over_the_seeds_mean_std_best_median(tmp_path):
    from tests.test_faults import _stored
    from tests.test_html_report import stored_records
    from tests.test_tables import _record

    for seed, car in ((0, 95.0), (1, 91.0), (2, 60.0)):
        _stored(tmp_path, _record("3pnet", 40.0, car, seed=seed))
    records = stored_records(tmp_path)
    values = [table_miou(r) for r in records]
    line = run_cli.run_set_summary(records)
    best = int(np.argmax(values))
    assert "3 seeds" in line
    assert f"mean ± std {np.mean(values):.1f} ± {np.std(values, ddof=1):.1f}" in line
    assert f"best {max(values):.1f} (seed {records[best]['seed']})" in line
    assert f"median {np.median(values):.1f}" in line


def test_methods_show_without_split_uses_and_names_the_default_setup(capsys):
    from harness.cli.main import main

    assert main(["methods", "show", "3pnet", "--json", "--split", "kitti_standard"]) == 0
    named = json.loads(capsys.readouterr().out)
    assert main(["methods", "show", "3pnet", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["config_hash"] == named["config_hash"]
    assert main(["methods", "show", "3pnet"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("(no --split: the default setup, kitti_standard:")
    assert f"3pnet on kitti_standard: {named['parameters']:,} parameters" in out


def test_the_record_line_numbers_repeats_from_1_as_the_progress_line_does(capsys):
    """The first repeat (record field `repeat` 0) reads "repeat 1", as "repeat 1/N" after it."""
    for status in ("skipped", "busy"):
        run_cli.print_outcome(
            SimpleNamespace(status=status, repeat=0, seed=7, note=None, folder="f", record=None)
        )
    run_cli.print_waited_outcome(  # tune's and curve's, which wait for a held run
        SimpleNamespace(status="busy", repeat=2, seed=9, note="held by u@h pid 5", folder="g")
    )
    assert capsys.readouterr().out.splitlines() == [
        "repeat 1 (seed 7): already finished, kept as it is -> f",
        "repeat 1 (seed 7): another process is running it, left alone -> f",
        "repeat 3 (seed 9): another process is running it, waited for (every 10 s; Ctrl-C stops"
        " the wait, finished runs stay) -> g (held by u@h pid 5)",
    ]


def test_reading_records_and_writing_reports_never_imports_torch():
    # tables and report only read records: torch's import (about 1.6 s) is start-up they
    # do not need (docs/performance.md, the toy main job).
    import subprocess
    import sys

    code = (
        "import sys, harness.run.records, harness.report.summary, harness.cli.report, harness.run.bench; "
        "sys.exit(int('torch' in sys.modules))"
    )
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def test_the_tables_report_and_run_summary_modules_never_import_scipy_stats():
    # scipy.stats takes 0.6-0.8 s to import and none of them call it for a run set without
    # pairs or several sequences (docs/performance.md, the toy main job): it loads where used.
    import subprocess
    import sys

    code = (
        "import sys, harness.report.stats, harness.report.summary, harness.report.table_files, "
        "harness.cli.report, harness.cli.run; sys.exit(int('scipy.stats' in sys.modules))"
    )
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0
