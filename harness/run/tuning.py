"""Reading a `harness tune` choice (harness/run/tune.py writes it): where a method's tuning
file lies and what `--tuning FOLDER` applies. Apart from tune.py, which trains through the
runner, so that the runner reads a choice without importing what trains it."""

from __future__ import annotations

import json
from pathlib import Path

from harness.data.content import file_digest
from harness.data.splits import load_split
from harness.errors import HarnessError
from harness.names import sanitise
from harness.variants import DEFAULT_VARIANT

TUNING_FOLDER = "tuning"


def tuning_file(folder: Path, method: str, split: str, variant: str | None, budget) -> Path:
    name = sanitise(f"{variant or DEFAULT_VARIANT}-{budget or 'recipe'}")
    return folder / method / split / f"{name}.json"


def tuned(request) -> tuple[list[str], dict | None]:
    """The assignments `request.tuning` (a folder of tuning files) chose for its method,
    split, variant and budget, and the reference its records carry; none without it."""
    if request.tuning is None:
        return [], None
    split = load_split(request.split).name
    path = tuning_file(Path(request.tuning), request.method, split, request.variant, request.budget)
    if not path.is_file():
        raise HarnessError(
            f"--tuning {request.tuning}: no tuning of {request.method} on {split} (variant "
            f"{request.variant or DEFAULT_VARIANT}, budget {request.budget or 'none'}): "
            f"{path.name} is missing; run `harness tune` first"
        )
    choice = read_choice(path)
    reference = {"file": f"{request.method}/{split}/{path.name}", "sha256": file_digest(path),
                 "choice": choice}  # fmt: skip
    return [f"{key}={value}" for key, value in choice.items()], reference


def read_choice(path: Path) -> dict:
    """The "choice" of a tuning file: {setting: value}; a file that is not one (damaged, a
    merge's conflict markers, edited by hand) is a one-line error naming it."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise HarnessError(f"{path}: cannot be read ({exc.strerror or exc})") from exc
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise HarnessError(
            f"{path}: not a tuning file of `harness tune` (not JSON: {exc})"
        ) from exc
    choice = data.get("choice") if isinstance(data, dict) else None
    scalar = (str, int, float, bool)
    if not isinstance(choice, dict) or not all(
        isinstance(k, str) and "." in k and isinstance(v, scalar) for k, v in choice.items()
    ):
        raise HarnessError(
            f'{path}: not a tuning file of `harness tune` (its "choice" must map settings '
            "such as optim.lr to a value each); run `harness tune` again"
        )
    return choice
