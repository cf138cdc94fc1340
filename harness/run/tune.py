"""`harness tune`: choose one setting (a learning rate) per method on a split's tuning part.

Every method gets the same grid (one `--set` key, the same values), the same seeds at every
point (one by default, `--seeds K`), the same budget; each point trains on the split's
training parts and is scored on its tuning part (config.TUNING_PART), never on the
evaluation part. The tuning runs are ordinary runs of a derived split, SPLIT-tune (the split
with `val` replaced by its tuning part; its YAML is written beside the tuning files), so they
are stored, skipped and verified as any run. The choice, the grid and the runs are written
to RESULTS/tuning/METHOD/SPLIT/VARIANT-BUDGET.json;
`harness run --tuning RESULTS/tuning` applies the choice and names the file in the record.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, replace
from pathlib import Path

import yaml

from harness import atomic
from harness.config import SELECTION_PART, TUNING_PART
from harness.data.splits import load_split, split_files
from harness.errors import ConfigError
from harness.report.convention import scores_miou
from harness.run.runner import RunRequest, budgeted, with_family_budget
from harness.run.sharing import run_all
from harness.run.tuning import TUNING_FOLDER, tuning_file
from harness.train.method import get_method, resolve_config
from harness.train.optimisation import TrainingDiverged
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


def _point(base: RunRequest, key: str, value: str, flat: bool, path: Path):
    """(value, assignments, request) of one grid point on the tuning split at `path`, its
    configuration resolved (budget included), so that a value that cannot be trained is
    refused before it trains. The point trains base.repeats seeds, the same at every point."""
    assignments = [f"{key}={value}"]
    if flat and key == "optim.lr":  # a flat schedule stays flat at every point
        assignments.append(f"optim.final_lr={value}")
    request = replace(base, split=str(path), overrides=[*base.overrides, *assignments])
    point = budgeted(request)
    resolve_config(get_method(base.method), load_split(str(path)), point.applied_overrides(),
                   point.variant)  # fmt: skip
    return value, assignments, request


def _grid_requests(base: RunRequest, grid: Grid, path: Path):
    """Every grid point's `_point`, all resolved before the first trains
    (`optim.lr=0.01,abc`, a value out of range: refused at once)."""
    flat = _flat_schedule(base)
    return [_point(base, grid.key, value, flat, path) for value in grid.values]


def edge_of_best(points: list[dict]) -> tuple[float, float] | None:
    """(edge, its neighbour) where the best point (the first of equals) lies at the lowest
    or highest value tried; None where it lies inside, or the values are not numbers."""
    numbers = [_as_number(p["value"]) for p in points]
    if len(numbers) < 2 or any(isinstance(n, str) for n in numbers):
        return None
    best = numbers[max(range(len(points)), key=lambda i: (points[i]["miou"], -i))]
    ordered = sorted(numbers)
    for edge, neighbour in ((ordered[0], ordered[1]), (ordered[-1], ordered[-2])):
        if best == edge:
            return edge, neighbour
    return None


def beyond_edge(points: list[dict]) -> str | None:
    """The value one step past the edge the best point lies at (edge_of_best): times the
    ratio of the edge to its neighbour where every value is positive, as a learning-rate
    grid's, else plus their difference; a whole number where every value is one. None where
    the best lies inside, or the step, written out, is no new value past the edge."""
    found = edge_of_best(points)
    if found is None:
        return None
    edge, neighbour = found
    numbers = [float(p["value"]) for p in points]
    step = edge * edge / neighbour if min(numbers) > 0 else 2 * edge - neighbour
    whole = all(re.fullmatch(r"[+-]?\d+", p["value"]) for p in points)
    text = str(round(step)) if whole else f"{step:.6g}"
    past = float(text) < edge if edge < neighbour else float(text) > edge
    return text if past and float(text) not in numbers else None


def _scored(value: str, assignments: list[str], outcomes, results: Path) -> dict:
    """A point of the tuning file: its seeds' tuning mIoUs and their mean, which chooses."""
    records = [json.loads((o.folder / "record.json").read_text()) for o in outcomes]
    mious = [scores_miou(r["parts"][SELECTION_PART], r["classes"]) for r in records]
    return {"value": value, "assignments": assignments,
            "miou": round(sum(mious) / len(mious), 4),  # the mean over the seeds
            "mious": [round(m, 4) for m in mious], "seeds": [o.seed for o in outcomes],
            "records": [str(o.folder.relative_to(results)) for o in outcomes]}  # fmt: skip


def tune(base: RunRequest, grid: Grid, on_outcome=None, extend: int = 0, seeds: int = 1) -> dict:
    """Run every point of `grid` for `base` (`seeds` seeds, repeats 0 to seeds - 1 of each
    point's run set; its split replaced by SPLIT-tune), then while the best lies at an edge
    of the grid, up to `extend` points past it (the same rule for every method: a choice at
    the edge is a rate the grid did not bracket); write the tuning file and return it (the
    choice: the point of the highest mean tuning mIoU over its seeds, the first of equals)."""
    if seeds < 1:
        raise ConfigError(f"--seeds {seeds}: must be 1 or more")
    # the file is named by the budget the runs train for
    base = replace(with_family_budget(base), repeats=seeds)
    folder = base.results / TUNING_FOLDER
    split = load_split(base.split).name
    path = tuning_split_file(base.split, folder)
    requests, refused = _grid_requests(base, grid, path), None
    # The grid's points at once: those another process trains (a second tune of the same
    # grid) are waited for while this one trains the rest.
    found = run_all([request for _, _, request in requests], on_outcome)
    points = [_scored(value, assignments, outcomes, base.results)
              for (value, assignments, _), outcomes in zip(requests, found)]  # fmt: skip
    while len(points) < len(grid.values) + extend and (beyond := beyond_edge(points)):
        try:
            value, assignments, request = _point(base, grid.key, beyond, _flat_schedule(base), path)
        except ConfigError as error:  # e.g. a rate below the schedule's final one
            refused = f"{grid.key}={beyond}: {error}"
            break
        try:
            [outcomes] = run_all([request], on_outcome)
        except TrainingDiverged as error:  # past the edge: the extension ends
            refused = f"{grid.key}={value}: {error}"
            break
        points.append(_scored(value, assignments, outcomes, base.results))
    best = max(points, key=lambda p: p["miou"])  # max keeps the first of equals
    result = {
        "method": base.method, "split": split, "variant": base.variant or DEFAULT_VARIANT,
        "budget": str(base.budget) if base.budget else None, "tuned_on": f"{split}:{TUNING_PART}",
        "grid": {"key": grid.key, "values": list(grid.values)}, "seeds_per_point": seeds,
        "extend": extend, "extended": [p["value"] for p in points[len(grid.values):]],
        "extension_refused": refused, "at_edge": edge_of_best(points) is not None,
        "points": points, "choice": dict(a.split("=", 1) for a in best["assignments"]),
    }  # fmt: skip
    out = tuning_file(folder, base.method, split, base.variant, base.budget)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic.write_text(out, json.dumps(result, indent=1) + "\n")
    return result
