"""The experiment plans as data (harness/report/experiments/*.yaml): which runs fill which table row.

A plan table lists rows, each a (method, split, variant) run set spec plus the paper row it
reproduces. `harness tables` reads the paper plan to know which runs sit under which
reported row; `harness reproduce TABLE` runs whatever the table is missing and renders it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from importlib import resources

import yaml

from harness.errors import ConfigError
from harness.report.selection import RowSpec
from harness.variants import DEFAULT_VARIANT, variant_overrides

PLANS = ("paper", "toy")
KINDS = ("per_class", "ablation", "augmentation", "bench", "runs")


@dataclass(frozen=True)
class PlanRow:
    spec: RowSpec
    reported: str | None = None  # the paper's row name
    column: str | None = None  # Tab. 6: baseline, cutmix or geometry_aware
    full_pc: bool | None = None  # Tab. 6


@dataclass(frozen=True)
class PlanTable:
    label: str
    plan: str
    title: str
    kind: str
    split: str
    repeats: int
    rows: tuple[PlanRow, ...]

    def specs(self) -> list[RowSpec]:
        """The distinct run sets the table needs, in row order."""
        return list(dict.fromkeys(r.spec for r in self.rows))

    def row_for(self, reported: str, **keys) -> PlanRow | None:
        for row in self.rows:
            if row.reported == reported and all(getattr(row, k) == v for k, v in keys.items()):
                return row
        return None


@cache
def load_plan(name: str) -> dict[str, PlanTable]:
    source = f"harness/report/experiments/{name}.yaml"
    text = resources.files("harness.report").joinpath("experiments", f"{name}.yaml").read_text()
    data = yaml.safe_load(text)
    repeats = int(data.get("repeats", 1))
    tables = {}
    for label, spec in data["tables"].items():
        if spec.get("kind") not in KINDS:
            raise ConfigError(f"{source}: {label}: kind must be one of {list(KINDS)}")
        rows = []
        for raw in spec["rows"]:
            variant = raw.get("variant", DEFAULT_VARIANT)
            variant_overrides(variant)  # an unknown name fails here, naming the known ones
            rows.append(
                PlanRow(
                    RowSpec(raw["method"], spec["split"], variant),
                    raw.get("reported"),
                    raw.get("column"),
                    raw.get("full_pc"),
                )  # fmt: skip
            )
        tables[label] = PlanTable(
            label, name, spec.get("title", label), spec["kind"], spec["split"], repeats, tuple(rows)
        )
    return tables


def all_tables() -> dict[str, PlanTable]:
    tables: dict[str, PlanTable] = {}
    for name in PLANS:
        tables.update(load_plan(name))
    return tables


def plan_table(label: str) -> PlanTable:
    tables = all_tables()
    if label not in tables:
        raise ConfigError(
            f"reproduce {label}: no such table in the plans; known: {', '.join(tables)}"
        )
    return tables[label]


def paper_row(label: str, reported: str, **keys) -> PlanRow | None:
    """The plan row that reruns a reported row of a paper table, if the harness can."""
    table = load_plan("paper").get(label)
    return table.row_for(reported, **keys) if table else None
