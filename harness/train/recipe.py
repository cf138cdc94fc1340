"""Recipes as data: a method's defaults per setup, read from a YAML file beside it.

A recipe file holds `recipe:` (section -> key -> value, the values every setup shares)
`datasets:` (dataset name -> the sections a split of that dataset changes: per-dataset
values such as volumes or sensor statistics, measured by `harness splits measure`) and
`setups:` (setup name -> the sections that setup changes); `extends: NAME` starts
from NAME.yaml in the same folder. A split names its setup (`setup:` in its YAML,
default small-data), so no split name appears in code. The values resolve, lowest
first: the config's dataclass defaults, each file's `recipe` from the base up, each
file's entry for the split's dataset, then each file's entry for the setup from the base
up; `--variant` and `--set` apply afterwards.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Any

from harness.config import METHOD_SETTINGS, RunConfig, checked_sections, config_from_sections
from harness.data.splits import Split
from harness.errors import ConfigError
from harness.yamltext import load_strict

RECIPE_KEYS = ("extends", "recipe", "datasets", "setups")


@dataclass(frozen=True)
class RecipeFile:
    source: str  # e.g. methods/recipes/3pnet.yaml, for error messages
    recipe: dict[str, dict[str, Any]]
    setups: dict[str, dict[str, dict[str, Any]]] | None  # None: the same for every setup
    datasets: dict[str, dict[str, dict[str, Any]]] | None = None  # dataset -> sections


@cache
def load_recipe(
    address: str, extending: tuple[str, ...] = (), options: type | None = None
) -> tuple[RecipeFile, ...]:
    """The chain of files of `package:path/file.yaml`, base first (`extending`: the
    names of the files on the way here, to refuse a loop; `options`: the method's options
    dataclass, which its `options:` sections are checked against)."""
    package, sep, path = address.partition(":")
    if not sep or not path.endswith(".yaml"):
        raise ConfigError(f"recipe {address!r}: expected package:path/file.yaml")
    source = f"{package.replace('.', '/')}/{path}"
    try:
        text = resources.files(package).joinpath(path).read_text()
    except (ModuleNotFoundError, FileNotFoundError) as exc:
        raise ConfigError(f"recipe {source}: not found ({exc})") from None
    except (OSError, UnicodeDecodeError) as exc:  # a folder, unreadable, not UTF-8 text
        raise ConfigError(f"recipe {source}: cannot be read ({exc})") from None
    data = load_strict(text, source) or {}
    if not isinstance(data, dict) or set(data) - set(RECIPE_KEYS):
        raise ConfigError(f"{source}: expected a mapping with keys among {list(RECIPE_KEYS)}")
    chain: tuple[RecipeFile, ...] = ()
    if "extends" in data:
        base, here = data["extends"], extending + (path[:-5].rpartition("/")[2],)
        if not isinstance(base, str) or not base or "/" in base:
            raise ConfigError(
                f"{source}: extends: expected the name of a recipe file beside it, got {base!r}"
            )
        if base in here:
            raise ConfigError(f"{source}: extends: a loop ({' -> '.join(here + (base,))})")
        folder = path.rpartition("/")[0]
        chain = load_recipe(f"{package}:{folder + '/' if folder else ''}{base}.yaml", here, options)
    # Every layer is checked on its own: a bad value must not hide behind a setup's.
    recipe = checked_sections(
        _mapping(data.get("recipe"), f"{source}: key 'recipe'"), source, options
    )
    setups = data.get("setups")
    if setups is not None:
        setups = {
            name: checked_sections(
                _mapping(s, f"{source}: key 'setups.{name}'"), f"{source} (setups.{name})", options
            )
            for name, s in _mapping(setups, f"{source}: key 'setups'").items()
        }
    datasets = {
        name: checked_sections(
            _mapping(d, f"{source}: key 'datasets.{name}'"), f"{source} (datasets.{name})", options
        )
        for name, d in _mapping(data.get("datasets"), f"{source}: key 'datasets'").items()
    }
    inherited = {name for f in chain for name in (f.setups or {})}
    unknown = sorted(set(setups or {}) - inherited) if inherited else []
    if unknown:  # a misspelt setup would never apply, without a word
        raise ConfigError(
            f"{source}: setups: {', '.join(unknown)} not among the setups of the recipe it "
            f"extends ({', '.join(sorted(inherited))})"
        )
    return chain + (RecipeFile(source, recipe, setups, datasets or None),)


def _mapping(value: Any, where: str) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict) or not all(
        isinstance(v, dict) or v is None for v in value.values()
    ):
        raise ConfigError(f"{where}: expected a mapping of mappings")
    return value


def recipe_sections(
    chain: tuple[RecipeFile, ...], setup: str, dataset: str | None = None
) -> dict[str, dict[str, Any]]:
    """The merged sections of the chain for a split of `dataset` in `setup` (a later
    layer's key replaces an earlier's)."""
    with_setups = [f for f in chain if f.setups is not None]
    known = sorted({name for f in with_setups for name in f.setups})
    if with_setups and setup not in known:
        raise ConfigError(
            f"setup {setup!r}: the recipe ({', '.join(f.source for f in with_setups)}) has "
            f"none; its setups are {', '.join(known)}"
        )
    merged: dict[str, dict[str, Any]] = {}
    layers = (
        [f.recipe for f in chain]
        + [(f.datasets or {}).get(dataset) or {} for f in chain]
        + [(f.setups or {}).get(setup) or {} for f in chain]
    )
    for layer in layers:
        for section, values in layer.items():
            merged.setdefault(section, {}).update(values or {})
    return copy.deepcopy(merged)  # the files are cached: a config never shares their lists


def recipe_config(
    address: str, method: str, split: Split, options: type | None = None,
    reads: tuple[str, ...] = METHOD_SETTINGS,
) -> RunConfig:  # fmt: skip
    """The method's defaults on `split`: its recipe for the split's setup (`options`: the
    method's options dataclass; `reads`: the shared settings it reads, harness/config.py)."""
    chain = load_recipe(address, options=options)
    sections = recipe_sections(chain, split.setup, split.dataset)
    return config_from_sections(method, split.name, sections, chain[-1].source, options, reads)
