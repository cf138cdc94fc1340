"""CI regression: 3PNet, WaffleIron, FRNet and CENet on the toy split, end to end through the CLI.

Fails when a run misses a check of results/ci_floors.yaml (its mIoU floor, the classes absent
from training, per-class floors, the first epoch's loss), when one of the breakages of
tests/broken_harness.py passes those checks, when the same seed does not reproduce the same
confusion matrix, or when the tables do not render.
"""

import json
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from harness.cli.main import main
from harness.report.convention import scores_miou
from tests.broken_harness import BREAKAGES

FLOORS = yaml.safe_load(
    (Path(__file__).resolve().parents[1] / "results" / "ci_floors.yaml").read_text()
)


@pytest.fixture(scope="session")
def toy_split_data(tmp_path_factory) -> Path:
    """The toy split's own dataset, generated once per worker: each run of this module
    trains in a cache of its own (its Instance CutMix bank made there, never a breakage's),
    and links this dataset into it instead of generating it again (1.3 s a run)."""
    from harness.data.cache import toy_root
    from harness.data.splits import load_split

    return toy_root(load_split("toy"), tmp_path_factory.mktemp("toy-split"), progress=False)


def own_cache(env: pytest.MonkeyPatch, folder: Path, data: Path) -> None:
    """HARNESS_CACHE=folder, holding only a link to the generated toy dataset `data`."""
    (folder / "toy").mkdir(parents=True)
    (folder / "toy" / data.name).symlink_to(data, target_is_directory=True)
    env.setenv("HARNESS_CACHE", str(folder))


@pytest.fixture(scope="module")
def regression(tmp_path_factory, toy_split_data):
    base = tmp_path_factory.mktemp("regression")
    env = pytest.MonkeyPatch()
    own_cache(env, base / "cache", toy_split_data)
    sets = _sets(FLOORS["overrides"])
    for method, floors in FLOORS["methods"].items():
        argv = ["run", "--method", method, "--split", "toy", "--repeats", str(FLOORS["repeats"]),
                "--results", str(base / "results"), "--quiet"] + _sets(floors.get("overrides", FLOORS["overrides"]))  # fmt: skip
        assert main(argv) == 0
    yield base, sets
    env.undo()


def _sets(overrides: list[str]) -> list[str]:
    return [arg for o in overrides for arg in ("--set", o)]


def _records(results: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(results.glob("runs/*/toy/*/*/record.json"))]


def regression_failures(record: dict, floors: dict = FLOORS) -> list[str]:
    """What is wrong with one run against the regression's checks (empty: it passes), each
    failure with its margin; `floors` is the section of ci_floors.yaml the run's method is
    in (the voxel methods have their own)."""
    method = floors["methods"][record["method"]]
    failures = []
    miou = scores_miou(record, record["classes"])
    if miou < method["floor"]:
        failures.append(
            f"mIoU {miou:.2f} < floor {method['floor']} (by {method['floor'] - miou:.2f})"
        )
    ceiling = max(method["measured"]) + FLOORS["ceiling_margin"]
    if miou > ceiling:  # a scoring that flatters (kept points only, say) is a regression too
        failures.append(f"mIoU {miou:.2f} > ceiling {ceiling:.1f}")
    for name in FLOORS["absent_from_train"]:
        # A model cannot learn a class it never saw: a hit rate above this means the scored
        # part leaked into training.
        if (record["iou"][name] or 0.0) > FLOORS["absent_class_iou_limit"]:
            failures.append(f"{name} (absent from training) IoU {record['iou'][name]:.1f}")
    absent = sorted(c for c, f in record["class_flags"].items() if not f["in_train"])
    if absent != sorted(FLOORS["absent_from_train"]):
        failures.append(
            f"classes absent from training {absent}, expected {FLOORS['absent_from_train']}"
        )
    for name, floor in method.get("class_floors", floors["class_floors"]).items():
        iou = record["iou"][name] or 0.0
        if iou < floor:
            failures.append(f"{name} IoU {iou:.1f} < floor {floor} (by {floor - iou:.1f})")
    loss = record["history"][0]["loss"]
    low = min(method["first_epoch_loss"]) - floors["first_epoch_loss_tolerance"]
    high = max(method["first_epoch_loss"]) + floors["first_epoch_loss_tolerance"]
    if not low <= loss <= high:
        failures.append(f"first-epoch loss {loss:.3f} outside [{low:.3f}, {high:.3f}]")
    return failures


def test_every_run_passes_the_regression(regression):
    base, _ = regression
    records = _records(base / "results")
    assert sorted(r["method"] for r in records) == (
        ["3pnet"] * 2 + ["cenet"] * 2 + ["frnet"] * 2 + ["waffleiron"] * 2
    )
    for r in records:
        print(f"{r['method']} seed {r['seed']}: mIoU {scores_miou(r, r['classes']):.2f}")
        assert regression_failures(r) == [], f"{r['method']} seed {r['seed']}"
        # Truck and bicycle never appear in the toy training sequence.
        assert (
            not r["class_flags"]["truck"]["in_train"] and r["class_flags"]["truck"]["in_eval_truth"]
        )


@pytest.mark.parametrize("breakage", list(BREAKAGES))
def test_each_breakage_fails_the_regression(breakage, tmp_path, monkeypatch, toy_split_data):
    """3PNet's repeat 0 trained with the harness broken: the checks that pass the real runs
    must fail it (the failures and their margins are printed). It trains in a folder of its
    own, without the intact runs, so the breakages run beside them on other cores."""
    own_cache(monkeypatch, tmp_path / "cache", toy_split_data)
    sets = _sets(FLOORS["overrides"])
    patch = pytest.MonkeyPatch()
    BREAKAGES[breakage](patch)
    try:
        argv = ["run", "--method", "3pnet", "--split", "toy", "--repeats", "1",
                "--results", str(tmp_path), "--quiet"] + sets  # fmt: skip
        assert main(argv) == 0
    finally:
        patch.undo()
    [record] = _records(tmp_path)
    failures = regression_failures(record)
    print(f"{breakage}: " + "; ".join(failures))
    assert failures, f"{breakage}: the regression passes a broken harness"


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


VOXEL = FLOORS["voxel_methods"]


@pytest.mark.parametrize("method", sorted(VOXEL["methods"]))
def test_voxel_method_passes_its_floors(method, tmp_path, monkeypatch, toy_split_data):
    """The sparse-voxel methods at their recipes' toy setup on the harness's own backend."""
    own_cache(monkeypatch, tmp_path / "cache", toy_split_data)
    argv = ["run", "--method", method, "--split", "toy", "--repeats", str(VOXEL["repeats"]),
            "--results", str(tmp_path / "results"), "--quiet"]  # fmt: skip
    assert main(argv) == 0
    records = _records(tmp_path / "results")
    assert len(records) == VOXEL["repeats"]
    for r in records:
        print(f"{method} seed {r['seed']}: mIoU {scores_miou(r, r['classes']):.2f}")
        assert r["method_provenance"]["sparse_backend"] == "harness"
        assert regression_failures(r, VOXEL) == [], f"{method} seed {r['seed']}"
