"""Named variants (harness/variants.yaml): a short name for a list of `--set` overrides."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

from harness.errors import ConfigError
from harness.names import check_name
from harness.yamltext import load_strict

DEFAULT_VARIANT = "default"


@dataclass(frozen=True)
class Variant:
    name: str
    description: str
    overrides: tuple[str, ...]


@lru_cache(maxsize=1)
def known_variants() -> dict[str, Variant]:
    """The named variants shipped as harness/variants.yaml."""
    text = resources.files("harness").joinpath("variants.yaml").read_text()
    data = load_strict(text, "harness/variants.yaml") or {}
    variants = {}
    for name, entry in data.items():
        if not isinstance(entry, dict) or not isinstance(entry.get("overrides"), list):
            raise ConfigError(f"harness/variants.yaml: {name}: expected description and overrides")
        check_name(name, "harness/variants.yaml")  # names run folders
        variants[name] = Variant(name, str(entry.get("description", "")), tuple(entry["overrides"]))
    return variants


def variant_overrides(name: str | None) -> list[str]:
    """The --set assignments of a named variant (none for the default)."""
    if name is None or name == DEFAULT_VARIANT:
        return []
    variants = known_variants()
    if name not in variants:
        raise ConfigError(
            f"--variant {name}: unknown variant; known: {DEFAULT_VARIANT}, {', '.join(sorted(variants))}"
        )
    return list(variants[name].overrides)
