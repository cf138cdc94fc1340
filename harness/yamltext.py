"""YAML as the harness reads every file a person writes (splits, plans, recipes, variants,
`--set` values): safe (no objects built), a key given twice in one mapping refused (PyYAML
keeps the last one silently), keys strings only, nesting at most MAX_DEPTH deep (deeper
input would end in a RecursionError), and any problem a one-line ConfigError naming the
file and the line."""

from __future__ import annotations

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


def load_strict(text: str, source: str) -> Any:
    try:
        return yaml.load(text, Loader=_StrictLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}: " if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{source}: not valid YAML ({where}{problem})") from exc
