"""Named variants (harness/variants.yaml): a short name for a list of `--set` overrides, or
a family: one name for several methods' own variants (each method its member) and, where
given, the one budget they all train for (harness/budget.py)."""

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
    family: tuple[tuple[str, str], ...] = ()  # (method, its member variant) of a family
    budget: str | None = None  # a family's budget, steps=N[,batch=B]

    def applies_to(self, method: str) -> bool:
        if self.family:
            return method in dict(self.family)
        return not self.methods or method in self.methods


@lru_cache(maxsize=1)
def known_variants() -> dict[str, Variant]:
    """The named variants shipped as harness/variants.yaml."""
    text = resources.files("harness").joinpath("variants.yaml").read_text()
    data = load_strict(text, "harness/variants.yaml") or {}
    variants = {}
    for name, entry in data.items():
        where = f"harness/variants.yaml: {name}"
        family = entry.get("family") if isinstance(entry, dict) else None
        if family is not None:
            variants[name] = _family(name, entry, where)
            continue
        if not isinstance(entry, dict) or not isinstance(entry.get("overrides"), list):
            raise ConfigError(f"{where}: expected description and overrides (or a family)")
        check_name(name, "harness/variants.yaml")  # names run folders
        methods = entry.get("methods", [])
        if not isinstance(methods, list) or not all(isinstance(m, str) for m in methods):
            raise ConfigError(f"{where}: methods: expected a list of names")
        variants[name] = Variant(
            name, str(entry.get("description", "")), tuple(entry["overrides"]), tuple(methods)
        )
    for variant in variants.values():  # a family's members are plain variants of the file
        for method, member in variant.family:
            plain = variants.get(member)
            if plain is None or plain.family or not plain.applies_to(method):
                raise ConfigError(
                    f"harness/variants.yaml: {variant.name}: family: {method}: {member!r} is "
                    f"not a variant of the file written for {method}"
                )
    return variants


def _family(name: str, entry: dict, where: str) -> Variant:
    check_name(name, "harness/variants.yaml")
    family, budget = entry["family"], entry.get("budget")
    if not isinstance(family, dict) or not all(
        isinstance(k, str) and isinstance(v, str) for k, v in family.items()
    ):
        raise ConfigError(f"{where}: family: expected method: variant entries")
    if budget is not None and not isinstance(budget, str):
        raise ConfigError(f"{where}: budget: expected steps=N or steps=N,batch=B")
    description = str(entry.get("description", ""))
    return Variant(name, description, (), tuple(family), tuple(family.items()), budget)


def family_budget(name: str | None) -> str | None:
    """The budget a family names (None for a plain variant or none)."""
    variant = known_variants().get(name or "")
    return variant.budget if variant is not None else None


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
    if variant.family:
        if method is None:
            raise ConfigError(f"--variant {name}: a family; its overrides depend on the method")
        return variant_overrides(dict(variant.family)[method], method)
    return list(variant.overrides)
