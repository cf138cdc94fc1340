"""`harness tune`: choose one setting (a learning rate) per method on a split's tuning part.

Every method gets the same grid (one `--set` key, the same values), one seed a point, the
same budget; each point trains on the split's training parts and is scored on its tuning
part (config.TUNING_PART), never on the evaluation part. The tuning runs are ordinary runs
of a derived split, SPLIT-tune (the split with `val` replaced by its tuning part; its YAML is
written beside the tuning files), so they are stored, skipped and verified as any run. The
choice, the grid and the runs are written to RESULTS/tuning/METHOD/SPLIT/VARIANT-BUDGET.json;
`harness run --tuning RESULTS/tuning` applies the choice and names the file in the record.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import yaml

from harness import atomic
from harness.config import SELECTION_PART, TUNING_PART
from harness.data.splits import load_split, split_files
from harness.errors import ConfigError
from harness.report.convention import scores_miou
from harness.run.runner import RunRequest, budgeted, run_repeats, with_family_budget
from harness.run.tuning import TUNING_FOLDER, tuning_file
from harness.train.method import get_method, resolve_config
from harness.variants import DEFAULT_VARIANT


@dataclass(frozen=True)
class Grid:
    key: str  # a --set key, e.g. optim.lr
    values: tuple[str, ...]  # as given: each becomes `key=value`


def _as_number(value: str) -> float | str:
    """A grid value as the point it trains: 0.001 and 1e-3 are one point, not two."""
    try:
        return float(value)
    except ValueError:
        return value


def parse_grid(text: str) -> Grid:
    """`section.key=a,b,c` with at least two distinct values."""
    key, sep, raw = text.partition("=")
    values = tuple(v.strip() for v in raw.split(",") if v.strip())
    if (
        not sep
        or "." not in key
        or len(values) < 2
        or len(set(map(_as_number, values))) != len(values)
    ):
        raise ConfigError(
            f"--grid {text!r}: expected section.key=a,b,c with at least two distinct values"
        )
    return Grid(key.strip(), values)


def tuning_split_file(split_name: str, folder: Path) -> Path:
    """The YAML of SPLIT-tune in `folder`: the split's parts with `val` its tuning part."""
    source = Path(split_name) if Path(split_name).is_file() else split_files().get(split_name)
    split = load_split(split_name)
    if source is None or TUNING_PART not in split.parts:
        raise ConfigError(
            f"--split {split_name}: no '{TUNING_PART}' part to tune on (its parts: "
            f"{', '.join(split.parts)}); add one of frames neither train nor val uses"
        )
    data = yaml.safe_load(Path(source).read_text())
    parts = data["parts"]
    data["name"] = f"{split.name}-tune"
    data["parts"] = {"train": parts["train"], SELECTION_PART: parts[TUNING_PART]}
    data["description"] = f"{split.name} for tuning: {SELECTION_PART} is its {TUNING_PART} part."
    path = folder / f"{data['name']}.yaml"
    text = yaml.safe_dump(data, sort_keys=False)
    if not path.is_file() or path.read_text() != text:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic.write_text(path, text)
    return path


def _flat_schedule(base: RunRequest) -> bool:
    """Whether the method's schedule holds one learning rate throughout (final = peak, as
    Cylinder3D's authors train): tuning its rate then moves the final rate with it."""
    config = resolve_config(get_method(base.method), load_split(base.split),
                            base.applied_overrides(), base.variant)  # fmt: skip
    return config.optim.final_lr == config.optim.lr


def _grid_requests(base: RunRequest, grid: Grid, path: Path):
    """(value, assignments, request) of every grid point on the tuning split at `path`, each
    configuration resolved first (budget included): a value that cannot be trained
    (`optim.lr=0.01,abc`, out of range) is refused before any point trains."""
    flat, points = _flat_schedule(base), []
    method, split = get_method(base.method), load_split(str(path))
    for value in grid.values:
        assignments = [f"{grid.key}={value}"]
        if flat and grid.key == "optim.lr":  # a flat schedule stays flat at every point
            assignments.append(f"optim.final_lr={value}")
        request = replace(base, split=str(path), repeats=1,
                          overrides=[*base.overrides, *assignments])  # fmt: skip
        point = budgeted(request)
        resolve_config(method, split, point.applied_overrides(), point.variant)
        points.append((value, assignments, request))
    return points


def tune(base: RunRequest, grid: Grid, on_outcome=None) -> dict:
    """Run every point of `grid` for `base` (one seed; its split replaced by SPLIT-tune),
    write the tuning file and return it (the choice: the point of the highest tuning mIoU,
    the first of equals)."""
    base = with_family_budget(base)  # the file is named by the budget the runs train for
    folder = base.results / TUNING_FOLDER
    split = load_split(base.split).name
    path = tuning_split_file(base.split, folder)
    points = []
    for value, assignments, request in _grid_requests(base, grid, path):
        (outcome,) = run_repeats(request, on_outcome)
        record = json.loads((outcome.folder / "record.json").read_text())
        miou = scores_miou(record["parts"][SELECTION_PART], record["classes"])
        points.append({"value": value, "assignments": assignments, "miou": round(miou, 4),
                       "seed": outcome.seed,
                       "record": str(outcome.folder.relative_to(base.results))})  # fmt: skip
    best = max(points, key=lambda p: p["miou"])  # max keeps the first of equals
    result = {
        "method": base.method, "split": split, "variant": base.variant or DEFAULT_VARIANT,
        "budget": str(base.budget) if base.budget else None, "tuned_on": f"{split}:{TUNING_PART}",
        "grid": {"key": grid.key, "values": list(grid.values)}, "seeds_per_point": 1,
        "points": points, "choice": dict(a.split("=", 1) for a in best["assignments"]),
    }  # fmt: skip
    out = tuning_file(folder, base.method, split, base.variant, base.budget)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic.write_text(out, json.dumps(result, indent=1) + "\n")
    return result
