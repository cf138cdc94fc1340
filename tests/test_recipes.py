"""Recipes are data (methods/recipes/*.yaml): what they resolve to must not move.

The fixture was generated ONCE from main before the recipes left the code; it is a
regression fixture, not a computation of the code under test. A difference here is a
changed recipe, which would change every run-set digest and orphan stored records.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from harness.config import config_digest, run_config_from_dict, science_config
from harness.data.splits import known_splits, load_split
from harness.train.method import get_method, known_methods, resolve_config

FIXTURE = json.loads((Path(__file__).parent / "fixtures" / "resolved_configs.json").read_text())
CONFIGS = FIXTURE["configs"]


def test_every_frozen_pair_still_exists():
    # A new method or split adds its pairs to the fixture in the commit that adds it.
    pairs = {f"{m} {s}" for m in known_methods() for s in known_splits()}
    assert set(CONFIGS) <= pairs and len(CONFIGS) == 90


@pytest.mark.parametrize("pair", sorted(CONFIGS))
def test_resolved_configs_are_byte_identical_to_main(pair):
    method, split = pair.split()
    config = resolve_config(get_method(method), load_split(split))
    frozen = run_config_from_dict(CONFIGS[pair])
    # What the run-set digest reads (bookkeeping fields such as train.num_workers, whose
    # default became automatic after the fixture was frozen, are not in it). JSON text, not
    # dict equality: 1 == 1.0 in Python, not in a digest.
    ours, theirs = (json.dumps(science_config(c), sort_keys=True) for c in (config, frozen))
    assert ours == theirs
    assert config_digest(config) == config_digest(frozen)


def _recipes(tmp_path, monkeypatch, package: str, files: dict[str, str]) -> str:
    folder = tmp_path / package
    folder.mkdir()
    (folder / "__init__.py").write_text("")
    for name, text in files.items():
        (folder / name).write_text(text)
    monkeypatch.syspath_prepend(str(tmp_path))
    return package


BASE = """\
recipe:
  model: {depth: 2, channels: 8, planes: [xy], grids: {xy: [4, 4]}, gate: false,
          layer_skip: false, head_skip: false}
  data: {max_points: 100, drop_unlabeled: false}
  optim: {lr: 0.5}
setups:
  small-data: {}
  toy: {model: {depth: 1}, optim: {lr: 0.25}}
"""


def test_the_merge_order_is_defaults_recipes_then_setups(tmp_path, monkeypatch):
    from harness.train.recipe import recipe_config

    child = "extends: base\nrecipe:\n  model: {depth: 7, channels: 16}\n  optim: {lr: 1}\n"
    package = _recipes(
        tmp_path, monkeypatch, "order_recipes", {"base.yaml": BASE, "child.yaml": child}
    )
    toy, small = load_split("toy"), load_split("kitti_small")
    on_toy = recipe_config(f"{package}:child.yaml", "m", toy)
    on_small = recipe_config(f"{package}:child.yaml", "m", small)
    # The child's recipe beats the base's recipe; the base's toy setup beats both.
    assert (on_small.model.depth, on_small.model.channels, on_small.optim.lr) == (7, 16, 1.0)
    assert (on_toy.model.depth, on_toy.model.channels, on_toy.optim.lr) == (1, 16, 0.25)
    assert type(on_small.optim.lr) is float  # `lr: 1` is stored as the float field it is
    assert on_small.optim.weight_decay == 0.003  # not in the files: the dataclass default


@pytest.mark.parametrize(
    "text, message",
    [
        (BASE.replace("depth: 2", "depht: 2"), "bad.yaml: key 'model.depht': unknown"),
        (BASE.replace("lr: 0.5", "lr: fast"), "bad.yaml: key 'optim.lr': expected a number"),
        (BASE.replace("  optim:", "  optimiser:"), "bad.yaml: unknown section 'optimiser'"),
        (BASE.replace(" channels: 8,", ""), "bad.yaml: key 'model.channels': missing"),
        ("recipes: {}\n", "bad.yaml: expected a mapping with keys among"),
        (BASE + "recipe: {}\n", "bad.yaml: not valid YAML (line 9: key 'recipe' is given twice)"),
        ("recipe: {model: [}\n", "bad.yaml: not valid YAML (line 1:"),
        ("extends: bad\n" + BASE, "bad.yaml: extends: a loop (bad -> bad)"),
        ("extends: [base]\n" + BASE, "bad.yaml: extends: expected the name of a recipe file"),
    ],
)
def test_a_bad_recipe_is_one_line_naming_file_and_key(tmp_path, monkeypatch, text, message):
    from harness.errors import ConfigError
    from harness.train.recipe import recipe_config

    package = _recipes(tmp_path, monkeypatch, f"bad_{abs(hash(text))}", {"bad.yaml": text})
    with pytest.raises(ConfigError, match=re.escape(message)):
        recipe_config(f"{package}:bad.yaml", "m", load_split("toy"))


def test_a_setup_the_base_recipe_lacks_is_refused_in_the_file_that_extends_it(
    tmp_path, monkeypatch
):
    from harness.errors import ConfigError
    from harness.train.recipe import recipe_config

    child = "extends: base\nsetups:\n  toyy: {train: {epochs: 99}}\n"
    package = _recipes(
        tmp_path, monkeypatch, "typo_recipes", {"base.yaml": BASE, "child.yaml": child}
    )
    with pytest.raises(ConfigError, match=r"child\.yaml: setups: toyy not among .*small-data, toy"):
        recipe_config(f"{package}:child.yaml", "m", load_split("toy"))


def test_a_setup_the_recipe_lacks_is_refused_with_the_known_ones(tmp_path):
    from harness.data.splits import split_files
    from harness.errors import ConfigError

    text = split_files()["toy"].read_text().replace("setup: toy", "setup: night")
    path = tmp_path / "night.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match="setup 'night'.*kitti-standard, small-data, toy"):
        resolve_config(get_method("3pnet"), load_split(path))
    # `external` has one recipe for every setup.
    assert resolve_config(get_method("external"), load_split(path)).split == "toy"


def _one_split_per_setup() -> list[str]:
    by_setup = {load_split(name).setup: name for name in sorted(known_splits())}
    return sorted(by_setup.values())


@pytest.mark.parametrize("method", sorted(known_methods()))
def test_every_recipe_variant_and_setup_passes_the_recipe_checks(method):
    from harness.config import RecipeError
    from harness.errors import ConfigError
    from harness.variants import known_variants, variant_overrides

    walked = 0
    for split_name in _one_split_per_setup():
        split = load_split(split_name)
        for variant in [None, *known_variants().values()]:
            if variant is not None and not variant.applies_to(method):
                continue
            name = variant.name if variant else None
            try:
                resolve_config(get_method(method), split, variant_overrides(name, method), name)
            except RecipeError as exc:
                pytest.fail(str(exc))
            except ConfigError:
                # A variant for every method that this one cannot take (planes it lacks):
                # refused, which is allowed only where the variant names no methods.
                assert variant is not None and not variant.methods
            walked += 1
    assert walked >= len(_one_split_per_setup())  # at least the recipe of every setup


def test_a_warm_up_as_long_as_training_is_refused_in_one_line():
    from harness.config import RecipeError

    overrides = ["train.epochs=3", "optim.warmup_epochs=9", "optim.lr=0.01"]
    with pytest.raises(RecipeError) as caught:
        resolve_config(get_method("frnet"), load_split("pandaset_002"), overrides, "mine")
    text = str(caught.value)
    assert text == (
        "recipe frnet variant mine on pandaset_002: warm-up 9 epochs >= training 3 epochs: "
        "the learning rate never reaches its peak 0.01"
    )
    assert "\n" not in text
    # One step of training left after the warm-up is a schedule that peaks: accepted.
    peaks = resolve_config(
        get_method("frnet"), load_split("pandaset_002"), overrides[:1] + ["optim.warmup_epochs=2.9"]
    )
    assert peaks.optim.warmup_epochs == 2.9


@pytest.mark.parametrize(
    "method, overrides, key",
    [
        ("waffleiron", ["optim.momentum=0.5"], "optim.momentum=0.5: optimizer adamw"),
        ("waffleiron", ["optim.nesterov=true"], "optim.nesterov=True: optimizer adamw"),
        ("cenet", ["optim.eps=1e-6"], "optim.eps=1e-06: optimizer sgd"),
    ],
)
def test_a_setting_the_optimiser_does_not_read_is_refused(method, overrides, key):
    from harness.config import RecipeError

    with pytest.raises(RecipeError, match=re.escape(key)):
        resolve_config(get_method(method), load_split("kitti_small"), overrides)
    # Where the optimiser reads it, the same value is taken.
    reader = "sgd" if "eps" not in key else "adamw"
    config = resolve_config(get_method(method), load_split("kitti_small"),
                            [f"optim.optimizer={reader}", *overrides])  # fmt: skip
    assert config.optim.optimizer == reader


def test_a_variant_is_refused_for_a_method_it_is_not_written_for():
    from harness.errors import ConfigError
    from harness.variants import variant_overrides

    with pytest.raises(ConfigError, match="--variant cpu-real-frnet: written for frnet"):
        variant_overrides("cpu-real-frnet", "cenet")
    assert "optim.warmup_epochs=0.6" in variant_overrides("cpu-real-frnet", "frnet")
