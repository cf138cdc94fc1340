"""The experiment plans as data (harness/report/experiments/*.yaml): which runs fill which table row.

A plan table lists rows, each a (method, split, variant) run set spec plus the paper row it
reproduces. `harness tables` reads the paper plan to know which runs sit under which
reported row; `harness reproduce TABLE` runs whatever the table is missing and renders it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from importlib import resources

from harness import plugins
from harness.budget import Budget, parse_budget
from harness.data.splits import Fields, known_splits
from harness.errors import ConfigError
from harness.names import check_name
from harness.report.selection import RowSpec
from harness.report.stats import BEST_OF_N
from harness.variants import DEFAULT_VARIANT, known_variants
from harness.yamltext import load_strict

PLANS = ("paper", "toy")
KINDS = ("per_class", "ablation", "augmentation", "bench", "runs")
PLAN_KEYS = ("description", "repeats", "best_of", "budget", "tables")
TABLE_KEYS = ("title", "kind", "split", "budget", "rows")
ROW_KEYS = ("method", "variant", "reported", "column", "full_pc")
COLUMNS = ("baseline", "cutmix", "geometry_aware")  # Tab. 6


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
    best_of: int = BEST_OF_N  # N of the reported "best of N" its rows are compared with
    budget: Budget | None = None  # every row's optimiser steps (harness/budget.py)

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
    text = resources.files("harness.report").joinpath("experiments", f"{name}.yaml").read_text()
    return parse_plan(text, f"harness/report/experiments/{name}.yaml", name)


def parse_plan(text: str, source: str, name: str) -> dict[str, PlanTable]:
    """A plan file checked as strictly as a split file: types, ranges, unknown and duplicate
    keys, and splits, methods and variants that exist; errors name the file and key."""
    data = load_strict(text, source)
    get = Fields(data, source)
    get.known(PLAN_KEYS)
    repeats = get.whole("repeats", 1) if "repeats" in data else 1
    # The paper reports the best of 5 runs; a plan of another paper says its own N.
    best_of = get.whole("best_of", 1) if "best_of" in data else BEST_OF_N
    budget = _budget(get, data, source, "budget")
    tables = {}
    for label, spec in get.mapping("tables").items():
        check_name(label, f"{source}: key 'tables'")  # names the output folder
        tget = Fields(spec, source, f"tables.{label}.")
        tget.known(TABLE_KEYS)
        kind = tget.choice("kind", KINDS)
        split = tget.choice("split", tuple(known_splits()))
        rows = []
        for i, raw in enumerate(tget.list_of_mappings("rows")):
            rows.append(_plan_row(Fields(raw, source, f"tables.{label}.rows[{i}]."), split))
        title = tget.str("title") if "title" in spec else label
        own = _budget(tget, spec, source, f"tables.{label}.budget") or budget
        tables[label] = PlanTable(
            label, name, title, kind, split, repeats, tuple(rows), best_of, own
        )
    return tables


def _budget(get: Fields, data: dict, source: str, key: str) -> Budget | None:
    """The `budget:` of a plan or table (steps=N or steps=N,batch=B), or None."""
    if "budget" not in data:
        return None
    text, where = get.str("budget"), f"{source}: key '{key}':"
    if not text.isascii():  # `steps=²` passes str.isdigit, then int() raises ValueError
        raise ConfigError(f"{where} {text!r}: expected steps=N or steps=N,batch=B (ASCII digits)")
    return parse_budget(text, where)


def _plan_row(rget: Fields, split: str) -> PlanRow:
    rget.known(ROW_KEYS)
    method = rget.choice("method", tuple(plugins.names(plugins.METHODS)))
    variants = (DEFAULT_VARIANT, *known_variants())
    variant = rget.choice("variant", variants) if "variant" in rget.data else DEFAULT_VARIANT
    return PlanRow(
        RowSpec(method, split, variant),
        rget.str("reported") if "reported" in rget.data else None,
        rget.choice("column", COLUMNS) if "column" in rget.data else None,
        rget.optional_bool("full_pc", False) if "full_pc" in rget.data else None,
    )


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
