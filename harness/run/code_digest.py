"""The code half of a run set's identity: a digest of the source of every module that computes
a run, so that code which computes other numbers never inherits the old code's finished runs.

What counts: the harness's data path and training (harness/data, harness/train), the built-in
methods (methods/), the modules they lean on for values (config, seeding, geometry, compiled
loops, variants), the runner and record builder, and the modules of the method and dataset a
run uses when they are plug-ins living elsewhere. Python files count by their syntax tree with
docstrings removed and YAML files by their parsed value, so a comment, a docstring or a
reformatting keeps the digest (and the finished runs) while any change of a statement, a
constant or a recipe value makes a new one. The README and tests are not part of it.
"""

from __future__ import annotations

import ast
import hashlib
import inspect
import json
import sys
from functools import lru_cache
from pathlib import Path

import yaml

CODE_ROOT = Path(__file__).resolve().parents[2]  # the folder holding harness/ and methods/

# Folders read whole, and single files, relative to the harness package's parent.
CODE_FOLDERS = ("harness/data", "harness/train", "methods")
CODE_FILES = (
    "harness/config.py",
    "harness/seeding.py",
    "harness/geometry.py",
    "harness/compiled.py",
    "harness/numerics.py",  # the pins of the portable mode
    "harness/variants.py",
    "harness/variants.yaml",
    "harness/yamltext.py",
    "harness/run/runner.py",
    "harness/run/schema.py",
    "harness/report/convergence.py",  # the record's converged flag, computed when it is built
    "harness/run/external.py",
    "harness/run/identity.py",
    "harness/run/code_digest.py",
)


def _strip_docstrings(tree: ast.AST) -> ast.AST:
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                if isinstance(body[0].value.value, str):
                    node.body = body[1:] or [ast.Pass()]
    return tree


def normalised_source(path: Path) -> str:
    """What of a file can change the numbers: a .py file's syntax tree without docstrings and
    positions, a YAML file's value as canonical JSON, any other file's bytes."""
    text = path.read_text(encoding="utf-8")
    if path.suffix == ".py":
        return ast.dump(_strip_docstrings(ast.parse(text, filename=str(path))))
    if path.suffix in (".yaml", ".yml"):
        return json.dumps(yaml.safe_load(text), sort_keys=True, default=str)
    return text


def _code_paths(root: Path, extra_modules: tuple[str, ...]) -> list[Path]:
    paths = {root / f for f in CODE_FILES}
    for folder in CODE_FOLDERS:
        for pattern in ("*.py", "*.yaml"):
            paths.update((root / folder).rglob(pattern))
    own = [CODE_ROOT / folder for folder in CODE_FOLDERS]
    # A plug-in's code may span its package: every module of it loaded by now counts (the
    # harness's own packages are read by the lists above).
    packages = {n.split(".")[0] for n in extra_modules} - {"harness", "methods"}
    loaded = [
        m for n, m in list(sys.modules.items()) if n in extra_modules or n.split(".")[0] in packages
    ]
    for module in loaded:
        try:
            source = inspect.getsourcefile(module)
        except TypeError:  # a built-in or namespace module: no source
            continue
        # A built-in method or dataset is already read with its folder.
        if source and not any(Path(source).resolve().is_relative_to(f) for f in own):
            paths.add(Path(source).resolve())
    return sorted(p for p in paths if p.is_file())


@lru_cache(maxsize=16)
def code_digest(extra_modules: tuple[str, ...] = (), root: Path = CODE_ROOT) -> str:
    """SHA-256 (16 hex digits) over the normalised source of the run's code, each file named
    relative to the code root (so a checkout may move), a plug-in's modules (every loaded
    module of the package its method or dataset comes from) by their file names."""
    digest = hashlib.sha256()
    for path in _code_paths(root, extra_modules):
        name = str(path.relative_to(root)) if path.is_relative_to(root) else path.name
        digest.update(name.encode() + b"\0" + normalised_source(path).encode() + b"\0")
    return digest.hexdigest()[:16]


def modules_of(*objects: object) -> tuple[str, ...]:
    """The modules that define `objects` (a method's class, a dataset's reader function)."""
    return tuple(sorted({getattr(o, "__module__", None) or "" for o in objects} - {""}))
