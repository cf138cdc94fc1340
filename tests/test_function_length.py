"""No function in harness/ is over 80 lines (CONTRIBUTING.md): counted with `ast` from its
`def` line to its last line, a docstring and comments included, decorators not."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LIMIT = 80


def long_functions(folder: Path, limit: int = LIMIT) -> list[str]:
    """'path:line name (N lines)' for every function or method of the .py files under
    `folder` longer than `limit` lines."""
    found = []
    for path in sorted(folder.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > limit:
                    name = path.relative_to(folder.parent)
                    found.append(f"{name}:{node.lineno} {node.name} ({lines} lines)")
    return found


def test_no_function_in_harness_is_over_80_lines():
    assert long_functions(ROOT / "harness") == []


def test_the_count_sees_a_long_function_and_a_method(tmp_path):
    # 80 lines from `def` to the end pass, 81 fail; a method inside a class counts alike.
    package = tmp_path / "pkg"
    package.mkdir()
    at_limit = ["def at_limit():"] + [f"    x{i} = {i}" for i in range(79)]
    over = ["class C:", "    def long(self):"] + [f"        x{i} = {i}" for i in range(80)]
    (package / "a.py").write_text("\n".join(at_limit) + "\n")
    (package / "b.py").write_text("\n".join(over) + "\n")
    assert long_functions(package) == ["pkg/b.py:2 long (81 lines)"]
