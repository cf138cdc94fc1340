"""YAML as the harness reads every file a person writes (splits, plans, recipes, variants,
`--set` values): safe (no objects built), a key given twice in one mapping refused (PyYAML
keeps the last one silently), numbers as YAML 1.2 reads them, keys strings only, nesting at most MAX_DEPTH deep (deeper
input would end in a RecursionError), and any problem a one-line ConfigError naming the
file and the line."""

from __future__ import annotations

import math
import re
from typing import Any

import yaml

from harness.errors import ConfigError

MAX_DEPTH = 40  # far beyond any file of the harness; PyYAML recurses about 3 frames a level


class _StrictLoader(yaml.SafeLoader):
    depth = 0

    def compose_node(self, parent, index):
        self.depth += 1
        try:
            if self.depth > MAX_DEPTH:
                raise yaml.MarkedYAMLError(
                    problem=f"nested more than {MAX_DEPTH} levels deep",
                    problem_mark=self.peek_event().start_mark,
                )
            return super().compose_node(parent, index)
        finally:
            self.depth -= 1


def _no_duplicates(loader: _StrictLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
    seen = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=True)
        if not isinstance(key, str):  # a list key would be a TypeError, a number a typo
            raise yaml.MarkedYAMLError(
                problem=f"key {key!r} is not a string (quote it)", problem_mark=key_node.start_mark
            )
        if key in seen:
            raise yaml.MarkedYAMLError(
                problem=f"key {key!r} is given twice", problem_mark=key_node.start_mark
            )
        seen.add(key)
    return loader.construct_mapping(node, deep)


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _no_duplicates)

# Numbers as YAML 1.2 (its core schema) reads them, not PyYAML's YAML 1.1: 1e-6 is a number
# (1.1: text), 010 is ten (1.1: eight), 0o10 is eight (1.1: text), 1_000, 0b11 and 1:30 are
# text (1.1: 1000, 3 and 90), so `--set` and a file mean what a reader of either expects.
_INT, _FLOAT = "tag:yaml.org,2002:int", "tag:yaml.org,2002:float"
_INT_12 = re.compile(r"^(?:[-+]?[0-9]+|0o[0-7]+|0x[0-9a-fA-F]+)$")
_FLOAT_12 = re.compile(
    r"^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?"
    r"|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$"
)
_StrictLoader.yaml_implicit_resolvers = {
    first: [(tag, regexp) for tag, regexp in resolvers if tag not in (_INT, _FLOAT)]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_StrictLoader.add_implicit_resolver(_INT, _INT_12, list("-+0123456789"))
_StrictLoader.add_implicit_resolver(_FLOAT, _FLOAT_12, list("-+.0123456789"))


def _int_12(loader: _StrictLoader, node: yaml.ScalarNode) -> int:
    text = loader.construct_scalar(node)
    if text[:2] in ("0o", "0x"):
        return int(text[2:], 8 if text[1] == "o" else 16)
    return int(text)


def _float_12(loader: _StrictLoader, node: yaml.ScalarNode) -> float:
    text = loader.construct_scalar(node).lower()
    if text.lstrip("+-") == ".inf":
        return -math.inf if text.startswith("-") else math.inf
    return math.nan if text == ".nan" else float(text)


_StrictLoader.add_constructor(_INT, _int_12)
_StrictLoader.add_constructor(_FLOAT, _float_12)


def load_strict(text: str, source: str) -> Any:
    try:
        return yaml.load(text, Loader=_StrictLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}: " if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{source}: not valid YAML ({where}{problem})") from exc
