"""The package layout's one rule: imports point down (cli → run → report, train → data →
primitives), methods are plug-ins the harness never imports by name, and no module comes back
to itself through others. Read from the source with `ast`, so a function-level import counts."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("primitives", "data", "train", "report", "run", "cli", "methods")
# What each layer may import besides itself.
ALLOWED = {
    "primitives": set(),
    "data": {"primitives"},
    "train": {"primitives", "data"},
    "report": {"primitives", "data"},
    "run": {"primitives", "data", "train", "report"},
    "cli": {"primitives", "data", "train", "report", "run"},
    "methods": {"primitives", "data", "train"},
}


def layer_of(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] == "methods":
        return "methods"
    if parts[0] != "harness":
        return None
    return parts[1] if len(parts) > 1 and parts[1] in LAYERS else "primitives"


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports(source: str, module: str, is_package: bool, known: set[str]) -> set[str]:
    """The harness/methods modules `module` imports anywhere in its text; `from a import b`
    counts as a.b when that is a module, else as a."""
    package = module if is_package else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            for alias in node.names:
                candidate = f"{base}.{alias.name}"
                found.add(candidate if candidate in known else base)
        elif isinstance(node, ast.Call) and _dynamic_import(node):
            found.add(node.args[0].value)
    return {name for name in found if layer_of(name) is not None}


def _dynamic_import(call: ast.Call) -> bool:
    """importlib.import_module("...") or __import__("...") with a literal name."""
    name = getattr(call.func, "attr", None) or getattr(call.func, "id", None)
    return (
        name in ("import_module", "__import__")
        and bool(call.args)
        and isinstance(call.args[0], ast.Constant)
        and isinstance(call.args[0].value, str)
    )


def upward(graph: dict[str, set[str]]) -> list[str]:
    return [
        f"{module} ({layer_of(module)}) imports {target} ({layer_of(target)})"
        for module, targets in sorted(graph.items())
        for target in sorted(targets)
        if layer_of(target) != layer_of(module)
        and layer_of(target) not in ALLOWED[layer_of(module)]
    ]


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan). A module's import of
    its own package (__init__) is no edge: Python runs that first anyway."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target in sorted(graph.get(node, ())):
            if target not in graph or node.startswith(target + "."):
                continue
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in on_stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while not component or component[-1] != node:
                component.append(stack.pop())
                on_stack.discard(component[-1])
            if len(component) > 1:
                found.append(sorted(component))

    for module in sorted(graph):
        if module not in index:
            visit(module)
    return found


def source_graph() -> dict[str, set[str]]:
    sources = sorted(p for top in ("harness", "methods") for p in (ROOT / top).rglob("*.py"))
    known = {module_name(p) for p in sources}
    return {
        module_name(p): imports(p.read_text(), module_name(p), p.name == "__init__.py", known)
        for p in sources
    }


def test_every_layer_has_modules():
    assert {layer_of(m) for m in source_graph()} == set(LAYERS)


def test_imports_point_down():
    problems = upward(source_graph())
    assert not problems, "\n".join(problems)


def test_no_import_cycles():
    assert cycles(source_graph()) == []


def test_the_checker_reads_function_level_and_relative_imports():
    source = (
        "def f():\n    from harness.run import runner\nfrom . import scan\nimport methods.x\n"
        "importlib.import_module('harness.cli.main')\n"
    )
    known = {"harness.run.runner", "harness.data.scan"}
    found = imports(source, "harness.data.probe", is_package=False, known=known)
    assert found == {"harness.run.runner", "harness.data.scan", "methods.x", "harness.cli.main"}
    assert upward({"harness.data.probe": found}) == [
        "harness.data.probe (data) imports harness.cli.main (cli)",
        "harness.data.probe (data) imports harness.run.runner (run)",
        "harness.data.probe (data) imports methods.x (methods)",
    ]


def test_the_checker_finds_a_cycle_through_three_modules():
    graph = {"a.x": {"a.y"}, "a.y": {"a.z"}, "a.z": {"a.x"}, "a.w": {"a.x"}, "a": set()}
    assert cycles(graph) == [["a.x", "a.y", "a.z"]]
    assert cycles({"a": set(), "a.x": {"a"}}) == []  # a module importing its own package


# methods/: one package per family of methods, and one the families share; a family reaches
# another's code only through the shared package (docs/layout.md).
FAMILIES = ("waffleiron", "rangeview", "voxel")
SHARED = "shared"


def family_of(module: str) -> str | None:
    """The family (or "shared") a methods module belongs to; None outside methods/."""
    parts = module.split(".")
    if parts[0] != "methods":
        return None
    return parts[1] if len(parts) > 1 and parts[1] in (*FAMILIES, SHARED) else "methods"


def across_families(graph: dict[str, set[str]]) -> list[str]:
    """Each import of a methods module into another family, or of shared code into a family."""
    problems = []
    for module, targets in sorted(graph.items()):
        own = family_of(module)
        if own is None:
            continue
        for target in sorted(targets):
            theirs = family_of(target)
            if theirs in (None, own, SHARED) or (own, theirs) == ("methods", "methods"):
                continue
            problems.append(f"{module} ({own}) imports {target} ({theirs})")
    return problems


def test_every_method_module_lives_in_a_family_or_the_shared_package():
    loose = [m for m in source_graph() if family_of(m) == "methods" and m != "methods"]
    assert loose == []
    assert {family_of(m) for m in source_graph()} >= {*FAMILIES, SHARED}


def test_families_import_each_other_only_through_the_shared_package():
    problems = across_families(source_graph())
    assert not problems, "\n".join(problems)


def test_the_family_checker_flags_a_crossing_and_shared_code_leaning_on_a_family():
    graph = {
        "methods.voxel.a": {"methods.voxel.b", "methods.shared.c", "harness.train.method"},
        "methods.voxel.b": {"methods.rangeview.d"},
        "methods.shared.c": {"methods.waffleiron.e"},
        "methods.rangeview.d": {"methods.shared.c"},
    }
    assert across_families(graph) == [
        "methods.shared.c (shared) imports methods.waffleiron.e (waffleiron)",
        "methods.voxel.b (voxel) imports methods.rangeview.d (rangeview)",
    ]


def test_every_built_in_method_is_declared_in_a_family_or_the_shared_package():
    """The pyproject's entry points name modules of the families (the installed metadata
    follows them after `pip install -e .`) and the classes they hold."""
    import importlib

    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    declared = project["entry-points"]["harness.methods"]
    for name, target in declared.items():
        module, _, attribute = target.partition(":")
        assert family_of(module) in (*FAMILIES, SHARED), f"{name}: {module}"
        assert getattr(importlib.import_module(module), attribute).name == name


def test_no_function_in_methods_is_over_80_lines():
    """The house rule, measured with ast from `def` to the last line of the body."""
    long = [
        f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({node.end_lineno - node.lineno + 1})"
        for path in sorted((ROOT / "methods").rglob("*.py"))
        for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        and node.end_lineno - node.lineno + 1 > 80
    ]
    assert long == []
