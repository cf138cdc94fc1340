"""The paper's own numbers checked against themselves (results/reported/paper_tables.yaml).

Two checks, both on printed values only:
- a row's printed mIoU against the mean of its printed cells (✗ = 0). Each cell is rounded to
  one decimal, so the mean of the true IoUs is the mean of the cells ± 0.05, and the printed
  mIoU is the true mIoU ± 0.05: a difference above 0.1 cannot be rounding.
- one method in one setup printed in two tables: the numbers must be equal. Which rows are the
  same setup is `SAME_SETUP` below, read from the paper's text (the tables do not say it).
"""

from __future__ import annotations

from dataclasses import dataclass

ROUNDING = 0.05 + 0.05  # the cells' mean ± 0.05, the printed mIoU ± 0.05
WHAT = (
    "printed mIoU against the mean of its printed cells (✗ = 0, ±0.1 for rounding); "
    "one method and setup printed with two numbers in two tables"
)  # what the check looks for, in the lines that report it
TOLERANCE = 1e-9  # float error on sums of one-decimal numbers, never a rounding allowance

# A row reference: (table, key) with key the per-class row's method (and part for Tab. 2), the
# ablation row's index or the augmentation row's (method, full_pc, column). Each group is one
# method in one setup. Tab. 1 is the small-data baseline of every method, as it comes: Tab. 6's
# "Baseline" column is the same runs (full point cloud for RangeFormer, 2DPASS, Cylinder3D and
# 3PNet, cropped for WaffleIron and WaffleAndRange, which crop by default, sec. 4.4). Tab. 5's
# fifth row is 3PNet with every module and no CutMix, its sixth plain Instance CutMix and its
# last the geometry-aware one, Tab. 1's "3PNet + CutMix".
SAME_SETUP: tuple[tuple[tuple[str, object], ...], ...] = (
    (("val-semantickitti-sdata", "RangeFormer"), ("augmentation_comparison", ("RangeFormer", True, "baseline"))),
    (("val-semantickitti-sdata", "2DPASS*"), ("augmentation_comparison", ("2DPASS", True, "baseline"))),
    (("val-semantickitti-sdata", "Cylinder3D"), ("augmentation_comparison", ("Cylinder3D", True, "baseline"))),
    (("val-semantickitti-sdata", "WaffleIron"), ("augmentation_comparison", ("WaffleIron", False, "baseline"))),
    (("val-semantickitti-sdata", "WaffleAndRange"), ("augmentation_comparison", ("WaffleAndRange", False, "baseline"))),
    (("val-semantickitti-sdata", "3PNet (Our)"), ("ablation-study", 4), ("augmentation_comparison", ("3PNet (Our)", True, "baseline"))),
    (("ablation-study", 5), ("augmentation_comparison", ("3PNet (Our)", True, "cutmix"))),
    (("val-semantickitti-sdata", "3PNet + CutMix (Our)"), ("ablation-study", 6), ("augmentation_comparison", ("3PNet (Our)", True, "geometry_aware"))),
)  # fmt: skip


@dataclass(frozen=True)
class Finding:
    table: str
    row: str
    printed: float  # the printed mIoU
    expected: float  # the mean of the printed cells, or the other table's printed mIoU
    problem: str

    def line(self) -> str:
        return f"✗ {self.table}, {self.row}: {self.problem}"


def row_name(row: dict) -> str:
    return row["method"] + (f" [{row['part']}]" if row.get("part") else "")


def miou_mismatches(reported: dict) -> list[Finding]:
    """Every per-class row whose printed mIoU is more than rounding away from its cells' mean."""
    found = []
    for label, spec in reported.get("per_class", {}).items():
        for row in spec["rows"]:
            cells = [0.0 if v is None else float(v) for v in row["iou"]]
            mean = sum(cells) / len(cells)
            if abs(float(row["miou"]) - mean) > ROUNDING + TOLERANCE:
                found.append(Finding(label, row_name(row), float(row["miou"]), mean,
                    f"printed mIoU {row['miou']:.1f}, mean of its cells {mean:.2f} "
                    f"(✗ = 0; rounding allows ±{ROUNDING:.2f})"))  # fmt: skip
    return found


def _printed_miou(reported: dict, table: str, key) -> tuple[str, float] | None:
    """(row name, printed mIoU) of one row reference, None where the table has no such row."""
    if table == "ablation-study":
        rows = reported.get(table, {}).get("rows", [])
        return (f"row {key + 1}", float(rows[key]["miou"])) if key < len(rows) else None
    if table == "augmentation_comparison":
        method, full_pc, column = key
        for row in reported.get(table, {}).get("rows", []):
            if row["method"] == method and row["full_pc"] == full_pc:
                crop = "full PC" if full_pc else "cropped"
                return f"{method} ({crop}, {column})", float(row[column])
        return None
    for row in reported.get("per_class", {}).get(table, {}).get("rows", []):
        if row["method"] == key:
            return row_name(row), float(row["miou"])
    return None


def cross_table_mismatches(reported: dict, groups=SAME_SETUP) -> list[Finding]:
    """Each row of a same-setup group printed with a different mIoU than the group's first row."""
    found = []
    for group in groups:
        rows = [(t, _printed_miou(reported, t, k)) for t, k in group]
        rows = [(t, r) for t, r in rows if r is not None]
        for table, (name, value) in rows[1:]:
            first_table, (first_name, first) = rows[0]
            if abs(value - first) > TOLERANCE:
                found.append(Finding(table, name, value, first,
                    f"mIoU {value:.1f}, but {first:.1f} for the same setup in "
                    f"{first_table}, {first_name}"))  # fmt: skip
    return found


def check(reported: dict) -> list[Finding]:
    return miou_mismatches(reported) + cross_table_mismatches(reported)
