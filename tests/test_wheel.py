"""Package data in the wheel (issue 10, finding 7): outside an editable install, the tables,
plans, variants and splits are found. Builds the wheel, installs it (no dependencies) into a
fresh virtual environment that borrows this environment's third-party packages, and runs
the commands that read package data from a folder outside the checkout."""

import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# Not copied: what is no source (the build writes build/ and *.egg-info into its tree).
NOT_SOURCE = {".git", ".venv", ".tox", "build", "dist", "mutants", "site", "reports", "__pycache__"}
NOT_SOURCE_RESULTS = {"runs", "bench", "submitit", "mlflow-artifacts"}


def _not_source(folder: str, names: list[str]) -> list[str]:
    skip = NOT_SOURCE_RESULTS if Path(folder) == REPO / "results" else set()
    return [n for n in names if n in NOT_SOURCE | skip or n.endswith(".egg-info")]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    base = tmp_path_factory.mktemp("wheel")
    # Built from a copy: building in the checkout rewrites its lidar_harness.egg-info, which
    # tests running beside this one on another xdist worker read their entry points from.
    source = base / "source"
    shutil.copytree(REPO, source, ignore=_not_source)
    built = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
         "-w", str(base / "dist"), str(source)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    if built.returncode != 0:
        pytest.skip(f"cannot build a wheel here: {built.stderr[-500:]}")
    [wheel] = (base / "dist").glob("lidar_harness-*.whl")
    venv = base / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    python = venv / "bin" / "python"
    subprocess.run([str(python), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)],
                   check=True, timeout=300)  # fmt: skip
    # torch, numpy, ... from this environment, after the wheel's own packages on sys.path.
    site = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    Path(site, "borrowed.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return base, venv


def _harness(installed, *args):
    base, venv = installed
    return subprocess.run([str(venv / "bin" / "harness"), *args], cwd=base, capture_output=True,
                          text=True, timeout=300)  # fmt: skip


def test_the_wheel_is_what_runs(installed):
    base, venv = installed
    where = subprocess.run([str(venv / "bin" / "python"), "-c", "import harness; print(harness.__file__)"],
                           cwd=base, capture_output=True, text=True, check=True).stdout  # fmt: skip
    assert str(venv) in where and str(REPO) not in where


def test_tables_from_the_reported_numbers(installed):
    base, _ = installed
    done = _harness(installed, "tables", "--reported", "--out", str(base / "tables"))
    assert done.returncode == 0, done.stderr
    assert "RangeFormer" in (base / "tables" / "val-semantickitti-sdata.md").read_text()
    assert (base / "tables" / "tables.tex").is_file()


def test_methods_splits_plans_and_variants(installed):
    done = _harness(installed, "methods", "list")
    assert done.returncode == 0 and "3pnet" in done.stdout, done.stderr
    # The recipe YAML is package data: resolving a config reads it from the wheel.
    done = _harness(installed, "methods", "show", "3pnet", "--split", "toy", "--json")
    assert done.returncode == 0 and '"epochs": 10' in done.stdout, done.stderr
    done = _harness(installed, "splits", "list")
    assert done.returncode == 0 and "kitti_small" in done.stdout, done.stderr
    done = _harness(installed, "reproduce", "--list", "--results", "nowhere")
    assert (
        done.returncode == 0 and "ablation-study" in done.stdout and "ga-cutmix" in done.stdout
    ), done.stderr
