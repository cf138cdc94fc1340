from __future__ import annotations

import os
from pathlib import Path


def _worker_threads() -> int | None:
    """Threads for torch in a pytest-xdist worker (None outside one): the cores shared out
    among the workers, so two workers never book four threads on two cores. On the toy's
    small models one thread is also no slower than two (a toy 3PNet run: 12.5 s, 13 s CPU,
    against 12.9 s, 18 s CPU) and gives the same numbers."""
    if "PYTEST_XDIST_WORKER" not in os.environ:
        return None
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, (cores or 1) // int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))


# Before torch loads: OMP_NUM_THREADS also reaches what a test spawns (gloo ranks, CLIs).
if (_threads := _worker_threads()) is not None:
    os.environ["OMP_NUM_THREADS"] = str(_threads)
    # A `harness` subprocess runs torch's 2 portable threads beside the other worker: 3 threads
    # on 2 cores, where OpenMP's spinning at each barrier burns the core its peer waits for
    # (two 2-thread toy runs side by side: 24 s each, 13 s passive). Results do not change.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import pytest  # noqa: E402
import torch  # noqa: E402

from harness.allocator import retain_freed_memory  # noqa: E402

if _threads is not None:
    torch.set_num_threads(_threads)
from harness.data import toy  # noqa: E402

retain_freed_memory()  # as the `harness` command does: the tests train as users do

# ../shared beside the checkout; HARNESS_SHARED names it where the tests run from a copy
# (mutation testing runs them in mutants/, tests/mutation_score.py).
SHARED = Path(
    os.environ.get("HARNESS_SHARED") or Path(__file__).resolve().parents[1].parent / "shared"
)
SHARED_DATA = SHARED / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip("../shared/data is not present beside the checkout")
    return SHARED_DATA


def grow_first_scan(root: Path, sequence: str) -> None:
    """One more (unlabelled) point in the first scan of a SemanticKITTI-layout sequence: the
    same scan count, other data."""
    scan = min((root / "sequences" / sequence / "velodyne").glob("*.bin"))
    with scan.open("ab") as f:
        f.write(bytes(16))
    with (root / "sequences" / sequence / "labels" / (scan.stem + ".label")).open("ab") as f:
        f.write(bytes(4))


def small_toy_config(seed: int = 3) -> toy.ToyConfig:
    """A few coarse scans: enough to exercise every code path in a second."""
    return toy.ToyConfig(
        seed=seed,
        sensor=toy.Sensor(beams=16, azimuth_steps=256),
        sequences=(toy.ToySequence("00", 3, ("truck", "bicycle")), toy.ToySequence("01", 2)),
    )


def toy_split_config() -> toy.ToyConfig:
    """The toy split's own sequences and scan counts (what `harness run` checks), seen by
    a coarse sensor so that training on them takes a second."""
    from harness.data.splits import load_split

    return toy.toy_config(load_split("toy").toy, beams=8, azimuth_steps=128)


@pytest.fixture(scope="session")
def toy_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("toy")
    toy.make_toy(root, toy_split_config(), progress=False)
    return root


@pytest.fixture(scope="session")
def two_rank_runs(toy_root, tmp_path_factory) -> Path:
    """Two-process runs, whole and resumed, shared by the tests that read them (tests/two_ranks.py);
    those tests are one xdist group, so the runs are made once."""
    from tests.two_ranks import record_two_rank_runs

    return record_two_rank_runs(toy_root, tmp_path_factory.mktemp("two-ranks"))


def run_folder(request, repeat: int = 0, processes: int = 1) -> Path:
    """The folder `harness run` uses for one repeat of `request` (its run set and seed) when
    it runs in `processes` processes (part of the run set)."""
    from unittest import mock

    from harness.run.records import run_dir
    from harness.run.runner import prepare, repeat_seed, run_identity
    from harness.train.distributed import Distributed

    method, split, config, root, device = prepare(request)
    world = classmethod(lambda cls: cls(0, processes))
    with mock.patch.object(Distributed, "current", world):
        identity = run_identity(request, method, split, config, root, device)
    seed = repeat_seed(request.base_seed, method.name, split.name, repeat)
    return run_dir(request.results, method.name, split.name, identity.folder, seed)


def scores_of(confusion, classes=("car", "road"), train=(5, 5), by_distance=None) -> dict:
    """The scores a record stores for one part, from its confusion matrix (what a run writes
    and what a reader recomputes); by_distance: the bins' matrices (default: every point in
    the first bin)."""
    import numpy as np

    from harness.train.distance import BINS, summarise_bins
    from harness.train.metrics import summarise

    cm = np.asarray(confusion, dtype=np.int64)
    if by_distance is None:
        by_distance = np.zeros((len(BINS), *cm.shape), dtype=np.int64)
        by_distance[0] = cm
    return {
        **summarise(cm, tuple(classes), np.asarray(train)),
        "confusion": cm.tolist(),
        "by_distance": summarise_bins(np.asarray(by_distance, dtype=np.int64), tuple(classes)),
    }


def car_scores(percent: int) -> dict:
    """Scores whose car IoU is `percent` % and road's 0 (mIoU over all = percent / 2)."""
    return scores_of([[percent, 100 - percent], [0, 0]])


def fake_record(folder: Path, scores: dict | None = None, **fields) -> Path:
    """A finished record of the toy waffleiron whose numbers agree with its confusion matrix."""
    from harness.run.records import write_record

    scores = scores or car_scores(20)
    record = {"method": "waffleiron", "split": "toy", "seed": 1, "config_hash": "h", "config": {},
              "checkpoint": "last.pt", "classes": ["car", "road"], "eval_part": "val",
              "train_class_points": {"car": 5, "road": 5}, **scores,
              "parts": {"val": scores}, **fields}  # fmt: skip
    write_record(folder, record)
    return folder / "record.json"


# The comparisons with the authors' code need their checkouts (HARNESS_OFFICIAL_*; .ci/run
# points them at ../shared/official): the log says how many ran and how many were skipped,
# so nobody reads a green run as "equal to the authors'" when none of those tests ran. Where
# .ci/run found the checkouts (HARNESS_OFFICIAL_REQUIRED=1) a skip of one of them fails,
# but the opt-in full size (HARNESS_OFFICIAL_FULL).
OFFICIAL_TESTS = (
    "tests/test_official.py",
    "tests/test_official_cenet.py",
    "tests/test_frnet_official.py",
    "tests/test_voxel_models.py",
    "tests/test_official_voxel_training.py",
)
OPT_IN = "HARNESS_OFFICIAL_FULL"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    report = (yield).get_result()
    if (
        report.skipped
        and os.environ.get("HARNESS_OFFICIAL_REQUIRED") == "1"
        and report.nodeid.startswith(OFFICIAL_TESTS)
        and OPT_IN not in str(report.longrepr)
    ):
        report.outcome = "failed"
        report.longrepr = (
            f"skipped where the authors' code is required (HARNESS_OFFICIAL_REQUIRED=1): "
            f"{report.longrepr[-1] if isinstance(report.longrepr, tuple) else report.longrepr}"
        )


def pytest_terminal_summary(terminalreporter):
    counts = {}
    for outcome in ("passed", "failed", "skipped"):
        counts[outcome] = sum(
            1
            for report in terminalreporter.stats.get(outcome, [])
            if getattr(report, "nodeid", "").startswith(OFFICIAL_TESTS)
        )
    if any(counts.values()):
        terminalreporter.write_line(
            f"comparisons with the authors' code ({', '.join(OFFICIAL_TESTS)}): {counts['passed']} passed, "
            f"{counts['failed']} failed, {counts['skipped']} skipped (a checkout, the data or the opt-in missing)"
        )


# Tests that share a module- or class-scoped fixture (a trained set of runs, a built wheel)
# run on one xdist worker, so the fixture is built once; every other test is its own unit
# (pyproject's --dist loadgroup). The groups go first: the longest units start earliest.
SHARED_SCOPES = ("module", "class", "package")


def pytest_collection_modifyitems(config, items):
    if _threads is None:  # not an xdist worker
        return
    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        definitions = info.name2fixturedefs.values() if info else ()
        if any(d[-1].scope in SHARED_SCOPES for d in definitions if d):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))
    items.sort(key=lambda item: item.get_closest_marker("xdist_group") is None)
