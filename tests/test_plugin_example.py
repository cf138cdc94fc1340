"""The plug-in page's package (examples/pointmlp, docs/plugins.md) as a user has it: built and
installed from its own pyproject.toml without the network, found through its entry point,
and passing its own test, which runs the harness's public check (harness/run/testing.py)."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from harness.data.labels import IGNORE
from harness.train.method import get_method, known_methods
from tests.test_plugins import install

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "pointmlp"
PAGE = REPO / "docs" / "plugins.md"
ENTRY = "pointmlp = pointmlp:PointMLP"  # the example's entry point, as pyproject.toml has it


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The example installed into a folder of its own (pip, no index, no build isolation:
    the setuptools of this environment builds it; without one, its files and metadata
    copied as an install leaves them), put on sys.path."""
    base = tmp_path_factory.mktemp("pointmlp")
    site, source = base / "site", base / "source"
    # Built from a copy: the build writes build/ and *.egg-info into the tree it builds.
    shutil.copytree(
        EXAMPLE, source, ignore=shutil.ignore_patterns("__pycache__", "build", "*.egg-info")
    )
    built = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "--no-build-isolation",
         "-q", "--target", str(site), str(source)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    if built.returncode != 0:  # no build backend here: what an install leaves, written by hand
        install(site, "harness-pointmlp", f"[harness.methods]\n{ENTRY}\n", {})
        shutil.copytree(source / "pointmlp", site / "pointmlp", dirs_exist_ok=True)
    sys.path.insert(0, str(site))
    yield site
    sys.path.remove(str(site))
    for name in [m for m in sys.modules if m == "pointmlp" or m.startswith("pointmlp.")]:
        del sys.modules[name]


def test_the_example_depends_on_the_harness_distribution():
    tomllib = pytest.importorskip("tomllib")  # Python 3.11
    project = tomllib.loads((EXAMPLE / "pyproject.toml").read_text())["project"]
    ours = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["name"]
    assert project["dependencies"] == [ours] == ["lidar-harness"]
    name, _, target = ENTRY.partition(" = ")
    assert project["entry-points"]["harness.methods"] == {name: target}


def test_the_installed_example_is_found_and_passes_its_own_test(installed, tmp_path):
    assert (installed / "pointmlp" / "recipe.yaml").is_file()  # package data shipped
    assert "pointmlp" in known_methods()
    method = get_method("pointmlp")
    assert type(method).__module__ == "pointmlp"
    sys.path.insert(0, str(EXAMPLE / "tests"))
    try:
        from test_pointmlp import test_pointmlp_trains_and_scores_every_labelled_point as test
    finally:
        sys.path.remove(str(EXAMPLE / "tests"))
    test(tmp_path)


def test_the_public_check_fails_a_method_that_leaves_points_unscored(installed, tmp_path):
    # The check can fail: PointMLP with half of each scan's labels dropped from the score.
    from harness.run.testing import check_method

    class HalfScored(type(get_method("pointmlp"))):
        def pipeline(self, config, split):
            pipeline = super().pipeline(config, split)
            half = lambda labels: np.where(np.arange(len(labels)) % 2 == 0, IGNORE, labels)  # noqa: E731
            pipeline.scored_labels = lambda labels, sample: half(labels)
            return pipeline

    with pytest.raises(AssertionError, match=r"method pointmlp: [\d,]+ points scored of the"):
        check_method(HalfScored(), tmp_path)


def test_the_page_shows_the_example_files_as_they_are():
    # Each file of the package appears on the page whole, under its path.
    page = PAGE.read_text()
    blocks = dict(re.findall(r"`([\w/.]+)`:\n\n```\w+\n(.*?)```\n", page, flags=re.S))
    files = ["pyproject.toml", "pointmlp/__init__.py", "pointmlp/recipe.yaml",
             "tests/test_pointmlp.py"]  # fmt: skip
    for name in files:
        assert blocks.get(name) == (EXAMPLE / name).read_text(), name


def test_the_public_augmentation_moves_points_rigidly_and_keeps_everything_else():
    from harness.config import AugmentConfig
    from harness.data.augment import augmented
    from harness.data.scan import Scan

    rng = np.random.default_rng(5)
    points = rng.normal(0, 10, (200, 3)).astype(np.float32)
    scan = Scan(points, rng.random(200, dtype=np.float32), rng.integers(0, 5, 200), None, "s")
    off = AugmentConfig(rotation=False, flip=False, scale=False)
    np.testing.assert_array_equal(augmented(scan, off, rng).points, points)
    for switches in ({"rotation": True}, {"flip": True}, {"scale": True}):
        config = AugmentConfig(**{**vars(off), **switches, "official_variant": True})
        moved = augmented(scan, config, np.random.default_rng(1))
        np.testing.assert_array_equal(moved.labels, scan.labels)  # order and fields kept
        np.testing.assert_array_equal(moved.intensity, scan.intensity)
        # A rotation about z or a flip keeps every pairwise distance and each z; a scale
        # multiplies all of them by one factor in [0.9, 1.1].
        before = np.linalg.norm(points[:, None] - points[None], axis=2)
        after = np.linalg.norm(moved.points[:, None] - moved.points[None], axis=2)
        ratio = after[before > 1] / before[before > 1]
        if "scale" in switches:
            assert 0.9 <= ratio.mean() <= 1.1 and abs(ratio.mean() - 1) > 1e-4  # scaled
            assert np.ptp(ratio) < 1e-4  # by one factor
        else:
            np.testing.assert_allclose(ratio, 1.0, atol=1e-5)
            np.testing.assert_allclose(moved.points[:, 2], points[:, 2], atol=1e-5)
