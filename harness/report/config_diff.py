"""A run's configuration against its method's defaults, key by key: what the report's
provenance shows and the trackers log (flattened to dotted keys)."""

from __future__ import annotations

import json

ABSENT = "—"  # a key one side does not have (a record of an older configuration)


def flatten(data: dict, prefix: str = "") -> dict[str, str]:
    """Nested config -> {'model.depth': '50', ...} as strings (grids stay one JSON value)."""
    out: dict[str, str] = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and key != "grids":
            out.update(flatten(value, name + "."))
        else:
            out[name] = value if isinstance(value, str) else json.dumps(value)
    return out


def config_diff(config: dict, defaults: dict) -> list[tuple[str, str, str]]:
    """(key, default, run's value) of every key whose values differ, sorted by key."""
    ran, default = flatten(config), flatten(defaults)
    return [
        (key, default.get(key, ABSENT), ran.get(key, ABSENT))
        for key in sorted(set(ran) | set(default))
        if ran.get(key, ABSENT) != default.get(key, ABSENT)
    ]
