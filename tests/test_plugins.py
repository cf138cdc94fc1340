"""Methods and datasets are plug-ins: a package installed beside the harness (here a
module and its *.dist-info on sys.path, which is all an install leaves) appears in
`harness methods list` and runs through the normal path, without editing the harness."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import pytest

from harness.cli.main import main
from harness.run.records import load_records

TINY_RECIPE = """\
recipe:
  model: {depth: 1, channels: 8, planes: [xy], grids: {xy: [20, 20]}, gate: false,
          layer_skip: false, head_skip: false, drop_path: 0.0}
  data: {max_points: null, drop_unlabeled: false}
  optim: {lr: 0.01, warmup_epochs: 0.0}
  train: {epochs: 1, batch_size: 2}
"""


def install(site: Path, dist: str, entry_points: str, package: dict[str, str]) -> None:
    """What `pip install` of a package `dist` would leave in `site`."""
    info = site / f"{dist.replace('-', '_')}-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(textwrap.dedent(entry_points))
    for path, text in package.items():
        (site / path).parent.mkdir(parents=True, exist_ok=True)
        (site / path).write_text(textwrap.dedent(text))


@pytest.fixture
def site(tmp_path, monkeypatch) -> Path:
    site = tmp_path / "site"
    install(
        site, "tiny-plugin",
        """\
        [harness.methods]
        tiny = tiny_plugin:Tiny
        """,
        {
            "tiny_plugin/__init__.py": """\
                from methods.waffleiron.method import SegmenterMethod


                class Tiny(SegmenterMethod):
                    name = "tiny"
                    summary = "a one-layer Segmenter from a package of its own"
                    recipe = "tiny_plugin:tiny.yaml"
                """,
            "tiny_plugin/tiny.yaml": TINY_RECIPE,
        },
    )  # fmt: skip
    monkeypatch.syspath_prepend(str(site))
    return site


def test_an_installed_method_is_listed_and_resolved(site, capsys):
    assert main(["methods", "list"]) == 0
    listed = {line.split()[0]: line for line in capsys.readouterr().out.splitlines()}
    assert "a one-layer Segmenter from a package of its own" in listed["tiny"]
    assert {"3pnet", "waffleiron", "waffleandrange", "external"} <= set(listed)
    assert main(["methods", "show", "tiny", "--split", "toy", "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["config"]["model"]["planes"] == ["xy"] and shown["config"]["method"] == "tiny"
    # One layer of 8 channels over 20 x 20 cells: far below the smallest built-in model.
    assert 0 < shown["parameters"] < 10_000


def test_an_installed_method_trains_through_harness_run(site, toy_root, tmp_path, capsys):
    results = tmp_path / "results"
    argv = ["run", "--method", "tiny", "--split", "toy", "--root", str(toy_root),
            "--results", str(results), "--quiet"]  # fmt: skip
    assert main(argv) == 0
    (record,) = load_records(results)
    assert record["method"] == "tiny" and record["config"]["model"]["depth"] == 1
    assert 0.0 <= record["miou_all"] <= 100.0


def test_a_broken_plugin_is_one_line_naming_it_and_its_distribution(site, capsys):
    install(
        site, "broken-plugin",
        """\
        [harness.methods]
        broken = no_such_module_for_harness_tests:Thing
        """,
        {},
    )  # fmt: skip
    assert main(["methods", "show", "broken", "--split", "toy"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "'broken'" in err and "broken-plugin 0.1" in err and "ModuleNotFoundError" in err
    # The other methods stay usable; the listing names the broken one and fails.
    assert main(["methods", "show", "tiny", "--split", "toy"]) == 0
    capsys.readouterr()
    assert main(["methods", "list"]) == 2
    out, err = capsys.readouterr()
    assert "tiny" in out and "'broken'" in err and "broken-plugin 0.1" in err


def test_the_listing_names_a_method_whose_recipe_does_not_load(site, capsys):
    install(
        site, "badrecipe-plugin",
        "[harness.methods]\nbadrecipe = badrecipe_plugin:BadRecipe\n",
        {
            "badrecipe_plugin/__init__.py": """\
                from methods.waffleiron.method import SegmenterMethod


                class BadRecipe(SegmenterMethod):
                    name = "badrecipe"
                    summary = "a method whose recipe gives one key twice"
                    recipe = "badrecipe_plugin:bad.yaml"
                """,
            "badrecipe_plugin/bad.yaml": "recipe:\n  model: {depth: 1}\n  model: {}\n",
        },
    )  # fmt: skip
    assert main(["methods", "list"]) == 2
    out, err = capsys.readouterr()
    assert "tiny" in out.split() and "badrecipe" not in out.split()
    assert "method 'badrecipe'" in err and "badrecipe_plugin/bad.yaml" in err
    assert "line 3: key 'model' is given twice" in err
    (site / "badrecipe_plugin" / "bad.yaml").write_bytes(b"recipe: \xff\xfe\n")  # not UTF-8
    assert main(["methods", "list"]) == 2
    assert "badrecipe_plugin/bad.yaml: cannot be read" in capsys.readouterr().err


def test_an_unknown_method_hints_at_reinstalling(site, capsys):
    assert main(["methods", "show", "tinny", "--split", "toy"]) == 2
    err = capsys.readouterr().err
    assert "unknown method 'tinny'" in err and "tiny" in err and "pip install -e ." in err


def test_a_plugin_whose_method_has_another_name_is_refused(site, capsys):
    install(site, "mislabelled", "[harness.methods]\nother = tiny_plugin:Tiny\n", {})
    assert main(["methods", "show", "other", "--split", "toy"]) == 2
    assert "calls itself 'tiny'" in capsys.readouterr().err


def test_an_installed_dataset_reads_a_split_that_gives_only_its_parts(site, toy_root, capsys):
    install(
        site, "kittilike-plugin",
        """\
        [harness.datasets]
        kittilike = kittilike:DATASET
        """,
        {
            "kittilike.py": """\
                from dataclasses import replace

                from harness.data import semantickitti
                from harness.data.readers import SplitDefaults

                # SemanticKITTI files seen by another sensor: a box and field of view of its own.
                DATASET = replace(
                    semantickitti.DATASET, name="kittilike", title="KITTI-like",
                    defaults=SplitDefaults((-40.0, -40.0, -4.0), (40.0, 40.0, 3.0), 0.2, 2.0, -24.8),
                )
                """,
        },
    )  # fmt: skip
    split_file = site / "kittilike_toy.yaml"
    split_file.write_text(
        "name: kittilike_toy\ndataset: kittilike\ndescription: the toy scans as a KITTI-like set\n"
        'parts:\n  train: {sequences: ["00"], scans: 16}\n  val: {sequences: ["01"], scans: 8}\n'
    )
    from harness.data.splits import load_split

    split = load_split(split_file)
    assert (split.crop_min, split.crop_max, split.voxel_size) == (
        (-40.0, -40.0, -4.0), (40.0, 40.0, 3.0), 0.2,
    )  # fmt: skip
    assert (split.range_fov_up, split.range_fov_down) == (2.0, -24.8)
    assert split.classes[:3] == ("car", "bicycle", "motorcycle") and len(split.classes) == 19
    assert main(["splits", "check", str(split_file), "--root", str(toy_root), "--quiet"]) == 0
    assert "train  16 scans (expected 16) — ok" in capsys.readouterr().out
    assert main(["methods", "show", "tiny", "--split", str(split_file), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["config"]["split"] == "kittilike_toy"


def test_a_broken_dataset_plugin_is_one_line_naming_it(site, tmp_path, capsys):
    install(site, "bad-set", "[harness.datasets]\nbadset = bad_set_module_absent:DATASET\n", {})
    split_file = tmp_path / "bad.yaml"
    split_file.write_text(
        "name: bad\ndataset: badset\ndescription: d\nparts:\n  train: {sequences: ['00']}\n"
    )
    assert main(["splits", "show", str(split_file)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "'badset'" in err and "bad-set 0.1" in err


def test_a_name_two_distributions_claim_spoils_that_name_alone(site, capsys):
    install(site, "clash-plugin", "[harness.methods]\ntiny = clash_plugin:Other\n", {})
    assert main(["methods", "list"]) == 2  # tiny cannot be used ...
    captured = capsys.readouterr()
    assert "waffleiron" in captured.out  # ... the others still are
    assert "'tiny' is declared twice" in captured.err
    assert "clash-plugin 0.1" in captured.err and "tiny-plugin 0.1" in captured.err
    assert main(["methods", "show", "waffleiron", "--split", "toy"]) == 0


def test_a_plugin_of_the_older_interface_is_refused_in_one_line(site, capsys):
    # build_model before it was told the device: refused when loaded, not a TypeError inside
    # the run's model building
    install(
        site, "older-plugin",
        "[harness.methods]\nolder = older_plugin:Older\n",
        {
            "older_plugin/__init__.py": """\
                from methods.waffleiron.method import SegmenterMethod


                class Older(SegmenterMethod):
                    name = "older"
                    summary = "build_model(config, split), the interface before the device"
                    recipe = "tiny_plugin:tiny.yaml"

                    def build_model(self, config, split):
                        return super().build_model(config, split)
                """,
        },
    )  # fmt: skip
    assert main(["methods", "show", "older", "--split", "toy"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "'older'" in err and "build_model(self, config, split) cannot take" in err
    assert "device" in err and "docs/plugins.md" in err
    assert main(["methods", "show", "tiny", "--split", "toy"]) == 0  # the current interface
