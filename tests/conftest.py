from __future__ import annotations

import os
from pathlib import Path

import pytest

from harness.allocator import retain_freed_memory
from harness.data import toy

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


def run_folder(request, repeat: int = 0) -> Path:
    """The folder `harness run` uses for one repeat of `request` (its run set and seed)."""
    from harness.run.records import run_dir
    from harness.run.runner import prepare, repeat_seed, run_identity

    method, split, config, root, _ = prepare(request)
    identity = run_identity(request, method, split, config, root)
    seed = repeat_seed(request.base_seed, method.name, split.name, repeat)
    return run_dir(request.results, method.name, split.name, identity.folder, seed)
