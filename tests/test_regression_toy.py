"""CI regression: 3PNet and WaffleIron on the toy split, end to end through the CLI.

Fails when a run falls below its floor in results/ci_floors.yaml, when the same seed
does not reproduce the same confusion matrix, or when the tables do not render.
"""

import json
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from harness.cli.main import main

FLOORS = yaml.safe_load(
    (Path(__file__).resolve().parents[1] / "results" / "ci_floors.yaml").read_text()
)


@pytest.fixture(scope="module")
def regression(tmp_path_factory):
    base = tmp_path_factory.mktemp("regression")
    env = pytest.MonkeyPatch()
    env.setenv("HARNESS_CACHE", str(base / "cache"))  # the toy data is generated on first use
    sets = [arg for o in FLOORS["overrides"] for arg in ("--set", o)]
    for method in FLOORS["methods"]:
        argv = ["run", "--method", method, "--split", "toy", "--repeats", str(FLOORS["repeats"]),
                "--results", str(base / "results"), "--quiet"] + sets  # fmt: skip
        assert main(argv) == 0
    yield base, sets
    env.undo()


def _records(results: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(results.glob("runs/*/toy/*/*/record.json"))]


def test_every_run_stays_above_its_floor(regression, capsys):
    base, _ = regression
    records = _records(base / "results")
    assert sorted(r["method"] for r in records) == ["3pnet"] * 2 + ["waffleiron"] * 2
    for r in records:
        floor = FLOORS["methods"][r["method"]]["floor"]
        print(f"{r['method']} seed {r['seed']}: mIoU {r['miou_all']:.2f} (floor {floor})")
        assert r["miou_all"] >= floor, (
            f"{r['method']} seed {r['seed']}: {r['miou_all']:.2f} < floor {floor}"
        )
        # Truck and bicycle never appear in the toy training sequence.
        assert (
            not r["class_flags"]["truck"]["in_train"] and r["class_flags"]["truck"]["in_eval_truth"]
        )


def test_same_seed_reproduces_the_confusion_matrix(regression):
    base, sets = regression
    again = base / "again"
    argv = [
        "run",
        "--method",
        "3pnet",
        "--split",
        "toy",
        "--repeats",
        "1",
        "--results",
        str(again),
        "--quiet",
    ] + sets
    assert main(argv) == 0
    [first] = [r for r in _records(base / "results") if r["method"] == "3pnet" and r["repeat"] == 0]
    [second] = _records(again)
    assert second["seed"] == first["seed"]
    assert second["confusion"] == first["confusion"]


def test_rerun_skips_finished_runs(regression, capsys):
    base, sets = regression
    argv = [
        "run",
        "--method",
        "waffleiron",
        "--split",
        "toy",
        "--repeats",
        "2",
        "--results",
        str(base / "results"),
    ] + sets
    assert main(argv) == 0
    assert capsys.readouterr().out.count("already finished, kept as it is") == 2


def test_tables_and_report_render(regression, capsys):
    base, _ = regression
    out = base / "tables"
    assert main(["tables", "--results", str(base / "results"), "--out", str(out)]) == 0
    text = (out / "runs-toy-val.tex").read_text()
    assert "3PNet (harness, best of 2)" in text and "WaffleIron (harness, best of 2)" in text
    assert "\\xmark" in text  # classes absent from training
    assert main(["report", "--results", str(base / "results"), "--out", str(base / "report")]) == 0
    assert (base / "report" / "figures" / "miou-toy.png").stat().st_size > 0
    assert main(["results", "--results", str(base / "results")]) == 0
    assert "between methods" in capsys.readouterr().out
    if shutil.which("pdflatex"):
        done = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "tables.tex"],
                              cwd=out, capture_output=True, text=True, timeout=120)  # fmt: skip
        assert done.returncode == 0, done.stdout[-2000:]
