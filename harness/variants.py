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
    # The methods it is written for (its sizes and schedule fit them); empty: every method.
    methods: tuple[str, ...] = ()

    def applies_to(self, method: str) -> bool:
        return not self.methods or method in self.methods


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
        methods = entry.get("methods", [])
        if not isinstance(methods, list) or not all(isinstance(m, str) for m in methods):
            raise ConfigError(f"harness/variants.yaml: {name}: methods: expected a list of names")
        variants[name] = Variant(
            name, str(entry.get("description", "")), tuple(entry["overrides"]), tuple(methods)
        )
    return variants


def variant_overrides(name: str | None, method: str | None = None) -> list[str]:
    """The --set assignments of a named variant (none for the default), refused for a
    `method` it is not written for."""
    if name is None or name == DEFAULT_VARIANT:
        return []
    variants = known_variants()
    if name not in variants:
        raise ConfigError(
            f"--variant {name}: unknown variant; known: {DEFAULT_VARIANT}, {', '.join(sorted(variants))}"
        )
    variant = variants[name]
    if method is not None and not variant.applies_to(method):
        raise ConfigError(
            f"--variant {name}: written for {', '.join(variant.methods)}, not {method} "
            f"(harness/variants.yaml)"
        )
    return list(variant.overrides)
