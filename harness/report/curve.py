"""Label-efficiency curves from stored runs: mIoU against the number of training scans.

Each point of a curve is one method at one subset size, pooling every run of every draw of
that size (harness/data/subsets.py): each (size, draw) is its own run set, chosen as every
table chooses one (harness/report/selection.py) among the records whose `subset` is that
draw. mIoU is the tables' (harness/report/convention.py): a class absent from a subset's
training labels is ✗ and counts 0, so a class a small draw lacks pulls its mIoU down as it
does in the paper's tables. Written out: the curve's figure, its table (Markdown and LaTeX)
and the per-class view of the classes that appear or vanish with the size.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display needed

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from harness import atomic  # noqa: E402
from harness.data.splits import Subset  # noqa: E402
from harness.report import small_tables  # noqa: E402
from harness.report.convention import scores_miou, table_values  # noqa: E402
from harness.report.plots import plain_text  # noqa: E402
from harness.report.selection import RowSpec, RunSet, find  # noqa: E402
from harness.report.stats import summarise_values  # noqa: E402
from harness.report.tables import DISPLAY_NAMES  # noqa: E402

ABSENT = "✗"
NONE = small_tables.NONE
CURVE_CAPTION = (
    "Label efficiency: validation mIoU (mean $\\pm$ std over every run of every draw of a size, "
    "the note says over what; "
    "\\xmark{} counting 0) against the number of training scans, nested random subsets."
)
CLASSES_CAPTION = (
    "Classes that appear or vanish with the subset size: in how many draws each class has "
    "training points, and each method's IoU (mean over runs, \\xmark{} counting 0; \\xmark{} "
    "where no draw of the size has the class)."
)


@dataclass(frozen=True)
class CurveSpec:
    """What a curve shows: methods (one variant) on one split, at the sizes and draws given."""

    split: str
    methods: tuple[str, ...]
    variant: str
    subsets: tuple[Subset, ...]  # every (size, draw)
    # (method, size, draw) -> the variant its runs record, where it is not `variant` (the
    # steps schedule adds train.epochs)
    variants: dict[tuple[str, int, int], str] = dataclasses.field(default_factory=dict)

    def variant_of(self, method: str, subset: Subset) -> str:
        return self.variants.get((method, subset.size, subset.draw), self.variant)

    @property
    def sizes(self) -> tuple[int, ...]:
        return tuple(sorted({s.size for s in self.subsets}))

    def draws_of(self, size: int) -> list[Subset]:
        return sorted((s for s in self.subsets if s.size == size), key=lambda s: s.draw)


@dataclass(frozen=True)
class CurvePoint:
    """One method at one size: the run set of each draw found (None where none is)."""

    method: str
    size: int
    subsets: tuple[Subset, ...]
    run_sets: tuple[RunSet | None, ...]

    @property
    def runs(self) -> list[dict]:
        return [r for s in self.run_sets if s is not None for r in s.runs]

    @property
    def values(self) -> list[float]:
        """The table mIoU of every run of every draw found."""
        return [scores_miou(r, r["classes"]) for r in self.runs]

    @property
    def scans(self) -> float:
        """Training scans, averaged over the draws (by sequences they differ)."""
        return float(np.mean([len(s.frames) for s in self.subsets]))

    @property
    def draws_found(self) -> int:
        return sum(s is not None for s in self.run_sets)

    @property
    def seeds_per_draw(self) -> int:
        """The most runs (training seeds) any draw found has."""
        return max((len(s.runs) for s in self.run_sets if s is not None), default=0)


def spread_name(points: list[CurvePoint]) -> str:
    """What a point's spread is over: draws (one seed each), seeds (one draw), or both."""
    several = [p for p in points if len(p.values) > 1]
    draws = any(p.draws_found > 1 for p in several)
    seeds = any(p.seeds_per_draw > 1 for p in several)
    if draws and seeds:
        return "seeds and draws"
    if draws:
        return "draws, one training seed each"
    return "seeds of one draw" if seeds else "nothing: single runs"


def subset_of(record: dict) -> Subset | None:
    raw = record.get("subset")
    if not isinstance(raw, dict):
        return None
    try:
        subset = Subset(**{**raw, "frames": tuple(raw["frames"])})
        hash(subset)  # a list or mapping where a name or number belongs: unhashable
    except (TypeError, KeyError):
        return None  # another layout: not a draw this harness can place on a curve
    return subset


def curve_points(records: list[dict], spec: CurveSpec, choose=()) -> list[CurvePoint]:
    """Per method and size, the run set of each draw (several fitting one draw: the
    selection's error, naming them)."""
    by_subset: dict[Subset, list[dict]] = {}
    for record in records:
        subset = subset_of(record)
        if subset is not None:
            by_subset.setdefault(subset, []).append(record)
    points = []
    for method in spec.methods:
        for size in spec.sizes:
            draws = spec.draws_of(size)
            found = tuple(
                find(
                    by_subset.get(d, []),
                    RowSpec(method, spec.split, spec.variant_of(method, d)),
                    choose,
                )
                for d in draws
            )
            points.append(CurvePoint(method, size, tuple(draws), found))
    return points


def _name(method: str) -> str:
    return DISPLAY_NAMES.get(method, method)


def _size_header(spec: CurveSpec, points: list[CurvePoint]) -> list[str]:
    scans = {p.size: p.scans for p in points}
    by = spec.subsets[0].by
    if by == "frames":
        return [f"{size} scans" for size in spec.sizes]
    return [f"{size} sequences ({scans[size]:.0f} scans)" for size in spec.sizes]


def _cell(values: list[float]) -> str:
    if not values:
        return NONE
    s = summarise_values(values)
    spread = f"{s.mean:.1f} ± {s.std:.1f}" if s.n > 1 else f"{s.mean:.1f}"
    return f"{spread} (n={s.n})"


def curve_table(spec: CurveSpec, points: list[CurvePoint]) -> small_tables.SmallTable:
    """One row per method, one column per size: mean ± std over every run of every draw."""
    rows = []
    for method in spec.methods:
        mine = {p.size: p for p in points if p.method == method}
        rows.append([_name(method)] + [_cell(mine[size].values) for size in spec.sizes])
    missing = [
        f"{_name(p.method)} at {p.size}: {p.draws_found} of {len(p.subsets)} draws"
        for p in points
        if p.draws_found < len(p.subsets)
    ]
    note = (
        f" Split {spec.split}, variant {spec.variant}, subsets of part "
        f"{spec.subsets[0].part} by {spec.subsets[0].by}; n = runs; the std is over "
        f"{spread_name(points)}." + (f" Missing: {'; '.join(missing)}." if missing else "")
    )
    return small_tables.SmallTable(["method", *_size_header(spec, points)], rows, note)


def varying_classes(points: list[CurvePoint]) -> list[str]:
    """Classes in the training labels of some draws and not of others, in class order."""
    presence = _presence(points)
    return [c for c, seen in presence.items() if len(set(seen.values())) > 1]


def _presence(points: list[CurvePoint]) -> dict[str, dict[tuple[int, int], bool]]:
    """Class -> (size, draw) -> whether the draw's training labels have it (from any run)."""
    out: dict[str, dict[tuple[int, int], bool]] = {}
    for point in points:
        for subset, run_set in zip(point.subsets, point.run_sets):
            if run_set is None:
                continue
            run = run_set.runs[0]
            for c in run["classes"]:
                out.setdefault(c, {})[subset.size, subset.draw] = run["class_flags"][c]["in_train"]
    return out


def classes_table(spec: CurveSpec, points: list[CurvePoint]) -> small_tables.SmallTable:
    """For each class that appears or vanishes: draws with it per size, then each method's IoU."""
    presence = _presence(points)
    rows = []
    for c in varying_classes(points):
        counts = []
        for size in spec.sizes:
            seen = [v for (s, _), v in presence[c].items() if s == size]
            counts.append(f"{sum(seen)}/{len(seen)} draws" if seen else NONE)
        rows.append([c, "in training", *counts])
        for method in spec.methods:
            mine = {p.size: p for p in points if p.method == method}
            rows.append([c, _name(method), *(_class_cell(mine[s], c) for s in spec.sizes)])
    note = " No class appears or vanishes with the size." if not rows else ""
    return small_tables.SmallTable(["class", "row", *_size_header(spec, points)], rows, note)


def _class_cell(point: CurvePoint, name: str) -> str:
    runs = point.runs
    if not runs:
        return NONE
    cells = [table_values(r, r["classes"])[r["classes"].index(name)] for r in runs]
    if all(v is None for v in cells):
        return ABSENT
    return f"{np.mean([0.0 if v is None else round(v, 1) for v in cells]):.1f}"


@plain_text
def curve_axes(spec: CurveSpec, points: list[CurvePoint]) -> plt.Axes:
    """mIoU against training scans (log x axis): per method the mean over runs and draws,
    a band of ± one std where a point has two runs or more (none for a single run: it has no
    spread), a dot per run; the title says what the spread is over."""
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for method in spec.methods:
        mine = [p for p in points if p.method == method and p.values]
        if not mine:
            continue
        x = np.array([p.scans for p in mine])
        means = np.array([np.mean(p.values) for p in mine])
        stds = np.array([np.std(p.values, ddof=1) if len(p.values) > 1 else np.nan for p in mine])
        (line,) = ax.plot(x, means, "-", label=_name(method))
        several = ~np.isnan(stds)
        ax.plot(x[several], means[several], "o", color=line.get_color())
        band = np.where(several, stds, np.nan)  # NaN: a gap in the band, not a zero width
        ax.fill_between(x, means - band, means + band, color=line.get_color(), alpha=0.2)
        for p in mine:
            ax.plot([p.scans] * len(p.values), p.values, ".", color=line.get_color(), alpha=0.6)
    ax.set_xscale("log")
    sizes = sorted({p.scans for p in points})
    ax.set_xticks(sizes, [f"{s:g}" for s in sizes])
    ax.minorticks_off()
    ax.set_xlabel("training scans (log scale)")
    ax.set_ylabel("val mIoU (%), absent classes counting 0")
    ax.set_title(
        f"Label efficiency on {spec.split} (band: ± std over {spread_name(points)}; "
        "dots: runs)", fontsize=9,
    )  # fmt: skip
    ax.legend(fontsize=8)
    fig.tight_layout()
    return ax


@plain_text
def curve_figure(spec: CurveSpec, points: list[CurvePoint], path: Path) -> Path:
    fig = curve_axes(spec, points).figure
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def draws_text(spec: CurveSpec) -> str:
    """Every draw as data: size, draw, seed and its frames (Markdown)."""
    lines = [f"# The draws of the curve on {spec.split}", ""]
    for subset in sorted(spec.subsets, key=lambda s: (s.draw, s.size)):
        lines.append(
            f"- size {subset.size} {subset.by}, draw {subset.draw}, seed {subset.seed}: "
            + ", ".join(subset.frames)
        )
    return "\n".join(lines) + "\n"


def write_curve(out: Path, records: list[dict], spec: CurveSpec, choose=()) -> list[Path]:
    """The figure, both tables (.md and .tex) and the list of draws, into `out`."""
    points = curve_points(records, spec, choose)
    out = Path(out)
    written = [curve_figure(spec, points, out / "curve.png")]
    for name, caption, table in (
        ("curve", CURVE_CAPTION, curve_table(spec, points)),
        ("curve-classes", CLASSES_CAPTION, classes_table(spec, points)),
    ):
        for ext, text in (
            (".md", small_tables.render_markdown(table)),
            (".tex", small_tables.render(name, caption, table)),
        ):
            atomic.write_text(out / f"{name}{ext}", text)
            written.append(out / f"{name}{ext}")
    atomic.write_text(out / "draws.md", draws_text(spec))
    return [*written, out / "draws.md"]


def spec_from_records(records: list[dict]) -> list[CurveSpec]:
    """The curve each split's subset-draw records describe (for the HTML report, which has
    the records but not the `harness curve` command's request): its methods, every draw
    they ran on, and the variant each (method, size, draw) recorded."""
    by_split: dict[str, list[tuple[dict, Subset]]] = {}
    for record in records:
        subset = subset_of(record)
        if subset is not None:
            by_split.setdefault(record["split"], []).append((record, subset))
    specs = []
    for split, runs in sorted(by_split.items()):
        variants = {(r["method"], s.size, s.draw): r["variant"] for r, s in runs}
        methods = tuple(sorted({r["method"] for r, _ in runs}))
        subsets = tuple(sorted({s for _, s in runs}, key=lambda s: (s.size, s.draw)))
        specs.append(CurveSpec(split, methods, runs[0][0]["variant"], subsets, variants))
    return specs
