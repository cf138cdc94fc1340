"""Plug-ins through Python entry points: methods ("harness.methods") and datasets
("harness.datasets").

The built-ins are declared in the harness's own pyproject.toml exactly as a third-party
package declares its own, so installing a package is all it takes to add one. Entry
points are read from the installed metadata (after editing pyproject.toml, reinstall);
each is loaded only when used, so one broken plug-in spoils only its own name.
"""

from __future__ import annotations

import inspect
import sys
from importlib.metadata import EntryPoint, entry_points
from typing import TypeVar

from harness.errors import ConfigError
from harness.names import check_name

METHODS = "harness.methods"
DATASETS = "harness.datasets"

T = TypeVar("T")
_LOADED: dict[tuple[str, str, str], object] = {}  # (group, name, target) -> plug-in
_DECLARED: dict[tuple[str, tuple[str, ...]], tuple[dict, dict]] = {}


def _origin(entry: EntryPoint) -> str:
    dist = entry.dist
    return f"distribution {dist.name} {dist.version}" if dist is not None else "no distribution"


def _declarations(group: str) -> tuple[dict[str, EntryPoint], dict[str, str]]:
    """Plug-in name -> entry point, and name -> why it cannot be used when two
    distributions claim it (that name alone is spoilt, not the others). Read once per
    sys.path: reading the installed metadata takes milliseconds, and a dataset is looked
    up for every scan read."""
    key = (group, tuple(sys.path))
    if key not in _DECLARED:
        _DECLARED[key] = _read_declarations(group)
    return _DECLARED[key]


def _read_declarations(group: str) -> tuple[dict[str, EntryPoint], dict[str, str]]:
    found: dict[str, EntryPoint] = {}
    clashes: dict[str, str] = {}
    for entry in entry_points(group=group):
        # The same distribution seen twice on sys.path (an editable install and its
        # checkout) declares the same object: one plug-in, not a clash.
        if entry.name in found and found[entry.name].value != entry.value:
            clashes[entry.name] = (
                f"{group} plug-in {entry.name!r} is declared twice: {found[entry.name].value} "
                f"({_origin(found[entry.name])}) and {entry.value} ({_origin(entry)})"
            )
        found.setdefault(entry.name, entry)
    return found, clashes


def declared(group: str) -> dict[str, EntryPoint]:
    """Plug-in name -> entry point (a name two distributions claim included: using it fails)."""
    return _declarations(group)[0]


def load(group: str, name: str):
    """The object the entry point `name` of `group` names; a failure is one line naming
    the plug-in, its target and its distribution."""
    found, clashes = _declarations(group)
    if name in clashes:
        raise ConfigError(clashes[name])
    entry = found[name]
    try:
        return entry.load()
    except KeyboardInterrupt:
        raise
    # Anything someone else's package raises at import, SystemExit included: a plug-in that
    # calls sys.exit() would otherwise end the command (exit 0) having done nothing.
    except BaseException as exc:
        first = (str(exc).splitlines() or [""])[0]
        raise ConfigError(
            f"{group} plug-in {name!r} ({entry.value}, {_origin(entry)}) cannot be loaded: "
            f"{type(exc).__name__}: {first}"
        ) from exc


def names(group: str) -> list[str]:
    """The declared plug-ins of `group`, sorted, none of them loaded."""
    return sorted(declared(group))


def get(group: str, name: str, kind: type[T], what: str) -> T:
    """The plug-in `name` of `group`, loaded once: an instance of `kind` (a subclass named by
    the entry point is instantiated without arguments) whose `name` is the entry point's."""
    found = declared(group)
    if name not in found:
        raise ConfigError(
            f"unknown {what} {name!r}; known {what}s: {', '.join(sorted(found))} (plug-ins are "
            "read from the installed packages' metadata: reinstall a package whose entry "
            "points changed, e.g. pip install -e .)"
        )
    key = (group, name, found[name].value)
    if key not in _LOADED:
        where = f"{group} plug-in {name!r} ({found[name].value}, {_origin(found[name])})"
        check_name(name, where)  # a method's or dataset's name becomes a results folder
        target = load(group, name)
        try:
            plugin = target() if isinstance(target, type) and issubclass(target, kind) else target
        except KeyboardInterrupt:
            raise
        except BaseException as exc:  # someone else's constructor, SystemExit included
            raise ConfigError(f"{where}: {type(exc).__name__}: {exc}") from exc
        if not isinstance(plugin, kind):
            raise ConfigError(f"{where}: names {target!r}, not a {kind.__name__}")
        if plugin.name != name:
            raise ConfigError(f"{where}: the {what} calls itself {plugin.name!r}")
        older = _older_interface(type(plugin), kind)
        if older:
            raise ConfigError(f"{where}: {older} (docs/plugins.md)")
        _LOADED[key] = plugin
    return _LOADED[key]


def _older_interface(cls: type, kind: type) -> str:
    """Which of `kind`'s methods `cls` overrides with one that cannot take the positional
    arguments the harness passes (a plug-in written for an older interface, e.g. build_model
    before it took the device), else "": one line at loading, not a TypeError inside a run."""
    positional = (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    for attr, base in vars(kind).items():
        mine = getattr(cls, attr, None)
        if attr.startswith("_") or not inspect.isfunction(base) or not inspect.isfunction(mine):
            continue
        wanted = inspect.signature(base)
        arguments = [None for p in wanted.parameters.values() if p.kind in positional]
        try:
            inspect.signature(mine).bind(*arguments)
        except TypeError:
            return f"its {attr}{inspect.signature(mine)} cannot take {attr}{wanted}"
    return ""
