"""Statistics over seeds: the long results table, per-group summaries, pairwise tests.

What the numbers mean:
- mIoU: the tables' (harness/report/convention.py): printed cells averaged, a class absent
  from training counting 0.
- best: the highest mIoU of the N runs — the paper's convention, optimistic by design.
- mean ± std: the sample mean and the sample standard deviation (ddof = 1) over seeds.
- median, min, max, n: of the runs.
- ci95: a 95 % confidence interval of the mean, Student's t with n - 1 degrees of freedom.
- Welch's t-test with Hsu's degrees of freedom (min(n_A, n_B) − 1): are the two means
  different, without assuming equal variances; valid at every level whatever the spreads
  (harness/report/distributions.py).
- Mann-Whitney U (exact, ties included): are runs of one method stochastically larger,
  without assuming normality; shown beside, never the verdict (below).
- P(improvement): the probability that a random run of A beats a random run of B
  (U / (n_A n_B), ties counting one half).
- verdict: "A better" / "B better" when Welch's p (Hsu's df), Holm-adjusted over every pair
  printed, is below 0.05; else "inconclusive": the difference is within seed noise. Not
  Mann-Whitney: with equal means and unequal spreads it rejects more often than its level
  (4× at 10 + 10 seeds, α/21, a 10× spread ratio), and a spread is no "better".
- per class: the same test on each class's printed cell, Holm-adjusted over one family of
  every (pair, class) row (family-wise error 5 %), ✗ classes left out.
Against a reported best of N (the paper: N = 5):
- E[best of N] under a normal fit (x̄ + s E[max of N standard normals]); the 95 % normal
  predictive interval of the best of N and P(best of N ≥ reported) under it (the pivot
  (best of N − x̄) / s of harness/report/distributions.py, which carries the uncertainty of x̄
  and s); the verdict by rank (distribution-free) on a side where k runs can reach α / 2, else
  by the normal predictive.
- TOST: reproduced within ±δ when the 90 % interval of the shift reported − harness (the same
  pivot) lies inside ±δ (two one-sided tests at 5 %).
- power: of the test that decides, at the observed spreads taken as the true ones: Welch with
  Hsu's df (pairs, exact by quadrature), the rank test or the normal predictive (best of N,
  whichever decides that side).
- one run: a 95 % bootstrap interval over its evaluation sequences (whole sequences resampled).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pandas as pd
from scipy import special

from harness.report.convention import TABLE_MIOU, scores_miou, table_values
from harness.report.convergence import unconverged
from harness.report.distributions import (
    POWER,
    expected_max_normal,
    mann_whitney,
    predictive_cdf,
    predictive_detectable,
    predictive_quantile,
    rank_at_least,
    rank_detectable,
    welch_detectable,
    welch_p,
    welch_power,
)
from harness.report.selection import run_set_key, trained_on_validation

ALPHA = 0.05


def _path_text(path: str | None) -> str | None:
    """A path as text any table can hold: a name's bytes that are not UTF-8 (kept by Python
    as lone surrogates, which pandas' string columns refuse) written as \\xNN escapes."""
    if path is None:
        return None
    return os.fsencode(path).decode("utf-8", "backslashreplace")


def runs_table(records: list[dict]) -> pd.DataFrame:
    """One row per run: run set (harness/report/selection.py), validation numbers (`miou`, the
    tables' convention of harness/report/convention.py, beside the stored `miou_all`; not the
    stored `miou_present`, a mean over whichever classes a run defined, a different class set
    per run, so never compared between runs), per-class IoU (columns iou.<class>) and the table's mIoU of every other
    scored part (columns <part>.miou)."""
    rows = []
    for r in records:
        row = {
            **_run_keys(r),
            "config_hash": r["config_hash"],
            "repeat": r.get("repeat"),
            "seed": r["seed"],
            TABLE_MIOU: scores_miou(r, r["classes"]),
            "miou_all": r["miou_all"],
            "epochs": r.get("epochs"),
            "checkpoint_policy": r.get("protocol", {}).get("checkpoint_policy"),
            "tta_votes": r.get("protocol", {}).get("tta_votes"),
            "trainval": r.get("protocol", {}).get("trainval"),
            "device": r.get("environment", {}).get("device"),
            "train_seconds": r.get("timings", {}).get("train_seconds"),
            "unconverged": unconverged(r),  # harness/report/convergence.py
            "record": _path_text(r.get("record_path")),
        }
        for part, scores in r.get("parts", {}).items():
            if part != row["eval_part"]:
                row[f"{part}.{TABLE_MIOU}"] = scores_miou(scores, r["classes"])
        iou = r.get("iou", {})
        for name in r.get("classes", iou):  # the split's class order, not the JSON's
            value = iou.get(name)
            row[f"iou.{name}"] = np.nan if value is None else value
        rows.append(row)
    return pd.DataFrame(rows)


def _run_keys(r: dict) -> dict:
    """What groups a run: method, split, variant, run set and evaluation part."""
    _, _, variant, digest = run_set_key(r)
    return {
        "method": r["method"],
        "split": r["split"],
        "variant": variant,
        "run_set": digest,
        # A run trained on train + val scores val on its own training scans: its own
        # part name, so it is never compared with runs that did not train on it.
        "eval_part": r.get("eval_part", "val")
        + (" (trained on)" if trained_on_validation(r) else ""),
    }


def class_table(records: list[dict]) -> pd.DataFrame:
    """One row per run: its keys and per class the cell a table prints (columns cell.<class>,
    IoU %, NaN for ✗), the values the per-class comparisons test."""
    rows = []
    for r in records:
        cells = table_values(r, r["classes"])
        rows.append({**_run_keys(r), **{
            f"cell.{c}": np.nan if v is None else round(v, 1) for c, v in zip(r["classes"], cells)
        }})  # fmt: skip
    return pd.DataFrame(rows)


@dataclass(frozen=True)
class Summary:
    n: int
    best: float
    mean: float
    std: float
    median: float
    minimum: float
    maximum: float
    ci95: tuple[float, float]


def summarise_values(values) -> Summary:
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        raise ValueError("no values to summarise")
    mean = float(v.mean())
    std = float(v.std(ddof=1)) if v.size > 1 else float("nan")
    if v.size > 1:
        # Student's t quantile from scipy.special (what scipy.stats.t.ppf computes, without
        # importing scipy.stats: harness/report/distributions.py)
        half = float(special.stdtrit(v.size - 1, 0.975) * std / np.sqrt(v.size))
        ci = (mean - half, mean + half)
    else:
        ci = (float("nan"), float("nan"))
    return Summary(
        int(v.size),
        float(v.max()),
        mean,
        std,
        float(np.median(v)),
        float(v.min()),
        float(v.max()),
        ci,
    )


def group_summary(table: pd.DataFrame, value: str = TABLE_MIOU) -> pd.DataFrame:
    """Per run set (method, split, variant, digest): n, best, mean, std, median, min, max, ci95.
    Runs of two run sets are never pooled."""
    rows = []
    keys = ["method", "split", "variant", "run_set"]
    for key, group in table.groupby(keys, sort=True):
        s = summarise_values(group[value])
        rows.append(
            dict(
                zip(keys, key),
                n=s.n,
                best=s.best,
                mean=s.mean,
                std=s.std,
                median=s.median,
                min=s.minimum,
                max=s.maximum,
                ci95_low=s.ci95[0],
                ci95_high=s.ci95[1],
                runs=sorted(group[value].round(4).tolist()),
            )  # fmt: skip
        )
    return pd.DataFrame(rows)


@dataclass(frozen=True)
class Comparison:
    a: str
    b: str
    mean_difference: float
    welch_p: float  # Hsu's degrees of freedom (harness/report/distributions.py)
    mann_whitney_p: float  # exact with ties, shown beside: not the verdict's test
    p_improvement: float
    test: str  # the test that gives the verdict (TEST_WELCH), or "" where none can
    p: float  # that test's p-value (NaN when none)
    verdict: str


# The verdict's test: Welch's t with Hsu's degrees of freedom, a normal model (stated as
# such), which needs two runs a side and a spread, and reaches any level. Not the exact
# Mann–Whitney: it tests "one distribution", and with equal means and unequal spreads it says
# "better" more often than its level (docs/concepts.md).
TEST_WELCH = "Welch, Hsu df (normal model)"


def compare(a_name: str, a_values, b_name: str, b_values, family: int = 1) -> Comparison:
    """Two run sets: Welch's p (Hsu's df), the exact Mann–Whitney p, P(improvement) and the
    verdict of TEST_WELCH at α / `family` (its p unadjusted: `pairwise` adjusts);
    no test where every run of both is equal (no spread to judge a difference by)."""
    a = np.asarray(a_values, dtype=np.float64)
    b = np.asarray(b_values, dtype=np.float64)
    welch = float(welch_p(a, b))
    u, mann_whitney_p = (float(x) for x in mann_whitney(a, b))
    test = "" if np.isnan(welch) else TEST_WELCH
    difference = float(a.mean() - b.mean())
    return Comparison(
        a_name, b_name, difference, welch, mann_whitney_p, u / (a.size * b.size), test, welch,
        pair_verdict(a_name, b_name, difference, welch * family, (a.size, b.size)),
    )  # fmt: skip


def pair_verdict(a: str, b: str, difference: float, p: float, runs) -> str:
    """ "A better" / "B better" when p < α; where there is no p, "not testable": "with n_A + n_B
    seeds" (one run on a side) or "no spread" (every run of both equal: zero spread is no
    evidence); else "inconclusive"."""
    if np.isnan(p):
        if min(runs) < 2:
            return f"not testable with {runs[0]} + {runs[1]} seeds"
        return "not testable: no spread"
    if p < ALPHA:
        return f"{a} better" if difference > 0 else f"{b} better"
    return "inconclusive"


def run_set_groups(table: pd.DataFrame) -> list[tuple[str, pd.DataFrame]]:
    """The runs of `table` per run set, each with its label: the method's name, or
    `method variant [digest]` where the method has several run sets in `table`."""
    groups = []
    for (method, variant, digest), group in table.groupby(
        ["method", "variant", "run_set"], sort=True
    ):
        several = table.loc[table.method == method, "run_set"].nunique() > 1
        groups.append((f"{method} {variant} [{digest[:8]}]" if several else method, group))
    return groups


def _pairs(table: pd.DataFrame):
    """(split, part, name A, runs A, name B, runs B) for every pair of run sets on the same
    split and evaluation part, in a fixed order."""
    for (split, part), group in table.groupby(["split", "eval_part"], sort=True):
        by_method = dict(run_set_groups(group))
        names = sorted(by_method)
        for i, a in enumerate(names):
            for b in names[i + 1 :]:
                yield split, part, a, by_method[a], b, by_method[b]


def _family(comparisons: list[tuple[dict, Comparison]]) -> list[dict]:
    """Rows of a family of comparisons, Holm-adjusted over all of them (family-wise error
    ≤ α over every row the table prints), each verdict from its adjusted p."""
    adjusted = holm([c.p for _, c in comparisons])
    rows = []
    for (keys, c), p in zip(comparisons, adjusted):
        runs = keys.pop("runs")
        rows.append({
            **keys, **{k: v for k, v in c.__dict__.items() if k != "verdict"}, "p_holm": p,
            "verdict": pair_verdict(c.a, c.b, c.mean_difference, p, runs),
        })  # fmt: skip
    return rows


def pairwise(table: pd.DataFrame, value: str = TABLE_MIOU) -> pd.DataFrame:
    """Every pair of run sets on the same split and evaluation part, one family: Welch's p
    (Hsu's df) Holm-adjusted over the m pairs, so all pairs together say "better"
    wrongly with probability ≤ α. Beside each: the power columns of `detectable`."""
    pairs = list(_pairs(table))
    comparisons = []
    for split, part, a, ga, b, gb in pairs:
        va, vb = ga[value].to_numpy(), gb[value].to_numpy()
        keys = {"split": split, "eval_part": part, "runs": (va.size, vb.size)}
        comparisons.append((keys, compare(a, va, b, vb, family=len(pairs))))
    rows = _family(comparisons)
    for row, (_, _, _, ga, _, gb) in zip(rows, pairs):
        row.update(detectable(ga[value].to_numpy(), gb[value].to_numpy(), len(pairs)))
    return pd.DataFrame(rows)


# --- Power: what the seeds at hand can detect ---------------------------------------------

MAX_SEEDS = 200  # the largest number of seeds the power columns search


def detectable(a, b, family: int = 1, difference: float = 1.0) -> dict:
    """At the pair's level α / `family`, with each side's sample spread taken as its true σ:
    the smallest difference of means the verdict's test (Welch, Hsu's df) finds with 80 %
    power with these runs (`detectable_difference`), and the seeds per method that would find
    `difference` mIoU (`seeds_for_1`; MAX_SEEDS + 1 when more than MAX_SEEDS). NaN with one run
    on a side or no spread in either: no test."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    nothing = {"detectable_difference": float("nan"), "seeds_for_1": float("nan")}
    if min(a.size, b.size) < 2:
        return nothing
    var_a, var_b = float(a.var(ddof=1)), float(b.var(ddof=1))
    if not var_a + var_b > 0:  # every run of both equal: no spread to scale a difference by
        return nothing
    level = ALPHA / family
    error = np.sqrt(var_a / a.size + var_b / b.size)  # σ_D of the means' difference
    share, even = var_a / a.size / error**2, var_a / (var_a + var_b)  # n_A = n_B: σ_A²'s share

    def enough(n: int) -> bool:
        return welch_power(difference / np.sqrt((var_a + var_b) / n), even, n, n, level) >= POWER

    return {
        "detectable_difference": welch_detectable(share, a.size, b.size, level) * error,
        "seeds_for_1": _fewest_seeds(enough),
    }


def seeds_text(seeds: float) -> str:
    """A seeds-needed number as a cell: "–" without a spread, "> MAX_SEEDS" past the search."""
    if np.isnan(seeds):
        return "–"
    return f"> {MAX_SEEDS}" if seeds > MAX_SEEDS else str(int(seeds))


def _fewest_seeds(enough) -> float:
    """The smallest n in [2, MAX_SEEDS] with enough(n) (monotone in n), else MAX_SEEDS + 1."""
    if not enough(MAX_SEEDS):
        return MAX_SEEDS + 1
    low, high = 1, MAX_SEEDS  # enough(high), not enough(low) (one seed: no spread, no test)
    while high - low > 1:
        middle = (low + high) // 2
        low, high = (low, middle) if enough(middle) else (middle, high)
    return high


# --- A harness row against a reported "best of N" -----------------------------------------
# The paper reports the best of N runs, one draw of a best of N, with its own noise. Two tests,
# each side (reported too high: the harness's best of N is below it; too low: above it) at
# α / 2 (harness/report/distributions.py for both laws):
# - by rank, distribution-free: the k harness runs and the paper's N runs exchangeable, J
#   harness runs above the reported best has P(J ≥ j) = C(k, j) / C(k + N, j). It can flag a
#   reported value too low once 1 / C(k + N, k) < α / 2 (k = 3 at N = 5), too high only once
#   N / (N + k) < α / 2 (k > 39 N): below that it cannot, and a side it cannot test goes to
# - the normal predictive: the runs normal, (best of N − x̄) / s is a pivot T whose law carries
#   the uncertainty of x̄ and s (not the plug-in normal): flagged outside x̄ + s [T_{α/2},
#   T_{1−α/2}], the 95 % predictive interval of the best of N. It needs k ≥ 2 and s > 0.
# Which test decides a side depends on k and N only, so each side keeps its level.

BEST_OF_N = 5  # the paper's runs per row
DELTA = 1.0  # mIoU points within which a row counts as reproduced (TOST)
MIN_EQUIVALENCE_SEEDS = 3  # below: the pivot's interval is too wide to show anything (k = 2: ~40 s)
TEST_BEST_RANK = "rank"
TEST_BEST_NORMAL = "normal predictive"


@dataclass(frozen=True)
class BestOfN:
    n: int  # N, the reported row's number of runs
    k: int  # the harness's runs
    expected: float  # x̄ + s E[max of N standard normals]: E[best of N] under a normal fit
    interval: tuple[float, float]  # the normal predictive 95 % interval of the best of N
    p_at_least: float  # normal predictive P(best of N ≥ reported)
    p_rank: float  # by rank: P(J ≤ j), j harness runs at or above the reported value
    flags: tuple[float, float]  # reported values below / above these are flagged (±inf: never)
    tests: tuple[str, str]  # the test deciding each side (low, high), "" where none can
    detectable: tuple[float, float]  # shifts (down, up) each side's test finds with 80 % power
    seeds_for_1: float  # harness seeds that would find a shift of 1 mIoU both ways, at this s
    verdict: str

    def test_text(self) -> str:
        """Which test decided which side, for a table cell."""
        low, high = (t or "none" for t in self.tests)
        return low if low == high else f"low: {low}; high: {high}"


def rank_cut(k: int, n: int, low: bool) -> int | None:
    """The rank test's cut on one side, None where it cannot reach α / 2 with k runs: too low,
    the smallest j with P(J ≥ j runs above it) < α/2; too high, the largest j with
    P(J ≤ j runs at or above it) < α/2."""
    if low:
        return next((j for j in range(1, k + 1) if rank_at_least(j, k, n) < ALPHA / 2), None)
    return max((j for j in range(k) if 1 - rank_at_least(j + 1, k, n) < ALPHA / 2), default=None)


def side_detectable(k: int, n: int, low: bool) -> float:
    """The shift in σ of the paper's runs (down for the low side, up for the high one) that
    the test deciding that side at k runs finds with 80 % power: the rank test where it
    decides (`rank_cut`), else the normal predictive."""
    j = rank_cut(k, n, low)
    if j is not None:
        return rank_detectable(k, n, j, not low)
    return predictive_detectable(k, n, ALPHA, not low)


def _best_of_n_seeds(n: int, std: float) -> float:
    """The fewest seeds whose verdict finds a shift of 1 mIoU both ways at spread `std`, else
    MAX_SEEDS + 1. Not one bisection: more seeds can need a larger shift (the rank test's cuts
    are discrete, and past k = 39 N the high side turns to the rank test). Each side is the
    normal predictive's on a prefix of k (its shift falls with k: a bisection finds its first
    k there), the rank test's after it (cheap: tried seed by seed)."""
    found = {low: _predictive_seeds(n, std, low) for low in (True, False)}

    def finds(m: int, low: bool) -> bool:
        if rank_cut(m, n, low) is None:
            return m >= found[low]
        return side_detectable(m, n, low) * std <= 1.0

    seeds = range(2, MAX_SEEDS + 1)
    return next((m for m in seeds if finds(m, True) and finds(m, False)), MAX_SEEDS + 1)


def _predictive_seeds(n: int, std: float, low: bool) -> float:
    """The fewest seeds of the side's normal-predictive prefix finding 1 mIoU at `std`, else
    MAX_SEEDS + 1."""
    last = _predictive_prefix_end(n, low)
    if last < 2 or predictive_detectable(last, n, ALPHA, not low) * std > 1.0:
        return MAX_SEEDS + 1
    return _fewest_seeds(
        lambda m: predictive_detectable(min(m, last), n, ALPHA, not low) * std <= 1.0
    )


@lru_cache(maxsize=64)
def _predictive_prefix_end(n: int, low: bool) -> int:
    """The largest seed count (up to MAX_SEEDS) at which the side is still the normal
    predictive's, 1 where it never is: one scan of rank_cut per (N, side), not one per row."""
    return max((m for m in range(2, MAX_SEEDS + 1) if rank_cut(m, n, low) is None), default=1)


def best_of_n_edges(values, n: int) -> tuple[np.ndarray, np.ndarray, tuple[str, str]]:
    """(low, high, (low test, high test)) over the last axis (k runs; leading axes: independent
    rows): a reported best of `n` below `low` or above `high` is flagged at α / 2 a side, by
    rank where the rank test can reach α / 2 with k runs, else by the normal predictive
    (±inf in rows without spread, and "" as its test where no row has one)."""
    v = np.asarray(values, dtype=np.float64)
    k = v.shape[-1]
    desc = -np.sort(-v, axis=-1)
    std = v.std(axis=-1, ddof=1) if k > 1 else np.zeros(v.shape[:-1])
    spread = std > 0
    edges, tests = [], []
    for side in ("low", "high"):
        q = ALPHA / 2 if side == "low" else 1 - ALPHA / 2
        j = rank_cut(k, n, side == "low")
        if j is not None:  # low: j runs above it; high: at most j at or above it (desc[j])
            edges.append(desc[..., j - 1] if side == "low" else desc[..., j])
            tests.append(TEST_BEST_RANK)
            continue
        normal = v.mean(axis=-1) + std * predictive_quantile(q, k, n) if k > 1 else std
        edges.append(np.where(spread, normal, -np.inf if side == "low" else np.inf))
        tests.append(TEST_BEST_NORMAL if spread.any() else "")
    return edges[0], edges[1], (tests[0], tests[1])


def best_of_n(values, reported: float, n: int = BEST_OF_N) -> BestOfN:
    """The harness's k runs against a reported best of `n`: "best of N below" (the reported
    value is above what the harness's best of N gives, at α / 2), "best of N above" (below
    it), "k seeds cannot tell" where neither side can be tested, else "consistent with best
    of N" (N as a number). Also the normal predictive interval and the power columns."""
    if n < 1:
        raise ValueError(f"best of N needs N ≥ 1, not {n}")
    v = np.asarray(values, dtype=np.float64)
    k = v.size
    if k < 1:
        raise ValueError("best of N needs at least one run")
    low, high, (low_test, high_test) = best_of_n_edges(v, n)
    low, high = float(low), float(high)
    at_or_above = int(np.count_nonzero(v >= reported))
    p_rank = 1 - rank_at_least(at_or_above + 1, k, n)
    std = float(v.std(ddof=1)) if k > 1 else 0.0
    if std > 0:
        mean = float(v.mean())
        interval = tuple(
            mean + std * predictive_quantile(q, k, n) for q in (ALPHA / 2, 1 - ALPHA / 2)
        )
        p_at_least = 1 - float(predictive_cdf((reported - mean) / std, k, n))
        shifts = (side_detectable(k, n, True) * std, side_detectable(k, n, False) * std)
        seeds = _best_of_n_seeds(n, std)
        expected = mean + std * expected_max_normal(n)
    else:
        interval = shifts = (float("nan"), float("nan"))
        p_at_least = expected = seeds = float("nan")
    if reported > high:
        verdict = f"best of {n} below"
    elif reported < low:
        verdict = f"best of {n} above"
    elif not (low_test and high_test):  # a side no test can reach: no claim of consistency
        verdict = f"{k} seed{'s' if k > 1 else ''} cannot tell"
    else:
        verdict = f"consistent with best of {n}"
    return BestOfN(n, k, float(expected), interval, p_at_least, p_rank, (low, high),
                   (low_test, high_test), shifts, seeds, verdict)  # fmt: skip


@dataclass(frozen=True)
class Equivalence:
    delta: float
    interval: tuple[float, float]  # 90 % interval of the shift reported − harness (mIoU)
    verdict: str


def equivalence_interval(values, reported, n: int = BEST_OF_N) -> tuple[np.ndarray, np.ndarray]:
    """The 90 % interval of θ = reported − harness under the normal model, over the last axis
    (k runs; leading axes: rows, with `reported` one per row)."""
    v = np.asarray(values, dtype=np.float64)
    k = v.shape[-1]
    gap, std = np.asarray(reported) - v.mean(axis=-1), v.std(axis=-1, ddof=1)
    return (
        gap - std * predictive_quantile(0.95, k, n),
        gap - std * predictive_quantile(0.05, k, n),
    )


def equivalence(values, reported: float, delta: float = DELTA, n: int = BEST_OF_N):
    """TOST in its interval form, like with like, under the normal model of `best_of_n`: the
    paper's runs are the harness's shifted by θ, so (reported − θ − x̄) / s is the pivot T and
    [reported − x̄ − s T_0.95, reported − x̄ − s T_0.05] is a 90 % interval of θ that carries
    the harness's spread (x̄ and s) and the reported value's own (one best of N of the same
    spread). "within ±δ" when it lies inside [−δ, δ] (two one-sided tests at 5 %); "too few
    seeds" below MIN_EQUIVALENCE_SEEDS; zero spread is no evidence; else "not shown"."""
    if not delta > 0:
        raise ValueError(f"the equivalence margin must be > 0, not {delta}")
    v = np.asarray(values, dtype=np.float64)
    nothing = (float("nan"), float("nan"))
    if v.size < MIN_EQUIVALENCE_SEEDS:
        return Equivalence(delta, nothing, f"too few seeds ({v.size} < {MIN_EQUIVALENCE_SEEDS})")
    std = float(v.std(ddof=1))
    if std == 0:
        return Equivalence(delta, nothing, "no spread across seeds: no evidence")
    low, high = equivalence_interval(v, reported, n)
    inside = -delta <= low and high <= delta
    return Equivalence(
        delta,
        (float(low), float(high)),
        f"within ±{delta:g}" if inside else f"not shown within ±{delta:g}",
    )


# --- Per-class comparisons between methods ------------------------------------------------


def holm(p_values) -> np.ndarray:
    """Holm's step-down adjusted p-values over the last axis (family-wise error ≤ α): the
    i-th smallest p times (m - i + 1), made monotone and capped at 1; NaN stays NaN and does
    not count in m."""
    p = np.asarray(p_values, dtype=np.float64)
    order = np.argsort(p, axis=-1, kind="stable")  # NaN last
    ranked = np.take_along_axis(p, order, axis=-1)
    m = np.count_nonzero(~np.isnan(p), axis=-1)[..., None]
    scaled = np.minimum(1.0, (m - np.arange(p.shape[-1])) * ranked)
    adjusted = np.maximum.accumulate(np.where(np.isnan(scaled), -np.inf, scaled), axis=-1)
    out = np.empty_like(p)
    np.put_along_axis(out, order, np.where(np.isnan(ranked), np.nan, adjusted), axis=-1)
    return out


def per_class_pairwise(table: pd.DataFrame) -> pd.DataFrame:
    """Every pair of run sets of `class_table` on the same split and part, class by class (the
    per-class IoU as the tables print it), as one family: every (pair, class) row's Welch p
    (Hsu's df) Holm-adjusted over all m rows. Classes absent from training (✗) are left out, and so are
    classes every run of both prints the same (often 0.0): nothing to test. Records hold no
    per-scan matrices (one confusion matrix per sequence), so there is no scan-level test."""
    classes = [c for c in table.columns if c.startswith("cell.")]
    cells = []
    for split, part, a, ga, b, gb in _pairs(table):
        for column in classes:
            va, vb = ga[column].to_numpy(), gb[column].to_numpy()
            if np.isnan(va).any() or np.isnan(vb).any():
                continue  # ✗: no cell to compare
            if np.unique(np.concatenate([va, vb])).size == 1:
                continue
            keys = {"split": split, "eval_part": part, "class": column[len("cell.") :]}
            cells.append((keys, a, va, b, vb))
    comparisons = [
        ({**keys, "runs": (va.size, vb.size)}, compare(a, va, b, vb, family=len(cells)))
        for keys, a, va, b, vb in cells
    ]
    return pd.DataFrame(_family(comparisons))


# --- One run: an interval over evaluation sequences -----------------------------------------


@dataclass(frozen=True)
class SequenceInterval:
    sequences: int
    interval: tuple[float, float] | None  # None: one sequence, nothing to resample
    note: str

    def text(self) -> str:
        """As a table cell: the interval and how many sequences, or why there is none."""
        if self.interval is None:
            return self.note
        return f"[{self.interval[0]:.1f}, {self.interval[1]:.1f}] ({self.note})"


def _confusion_miou(cm: np.ndarray, in_train: np.ndarray, misses: np.ndarray | int = 0) -> float:
    """The tables' mIoU of one confusion matrix (rows = truth) and its misses per class: IoU in
    % rounded as printed, a class absent from training or with no truth and no prediction
    counting 0. (The training package's metric is below this layer; this is its formula,
    tp / (truth + predicted - tp + misses).)"""
    tp = np.diagonal(cm, axis1=-2, axis2=-1).astype(np.float64)
    union = cm.sum(axis=-1) + cm.sum(axis=-2) - tp + misses
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, 100 * tp / union, 0.0)
    return float(np.mean(np.where(in_train, np.round(iou, 1), 0.0)))


def sequence_interval(scores: dict, classes: list[str], seed: int = 0) -> SequenceInterval:
    """A 95 % percentile-bootstrap interval of one run's table mIoU over its evaluation
    sequences: sequences are drawn with replacement and their confusion matrices summed (whole
    sequences, not points: scans of one sequence are correlated). Records store no per-scan
    matrices, so a part of one sequence gets no interval, and says so."""
    per_sequence = scores.get("confusion_per_sequence", {})
    matrices = np.array([per_sequence[s] for s in sorted(per_sequence)], dtype=np.int64)
    missed = scores.get("misses_per_sequence") or {}
    misses = np.array(
        [missed.get(s, [0] * len(classes)) for s in sorted(per_sequence)], dtype=np.int64
    ).reshape(len(matrices), len(classes))
    in_train = np.array([scores["class_flags"][c]["in_train"] for c in classes])
    if len(matrices) < 2:
        why = "one sequence" if len(matrices) else "no per-sequence matrices in the record"
        return SequenceInterval(len(matrices), None, f"{why}: no interval (scans are not stored)")
    from scipy import stats

    result = stats.bootstrap(
        (np.arange(len(matrices)),), lambda idx: _confusion_miou(matrices[idx].sum(axis=0), in_train, misses[idx].sum(axis=0)),
        vectorized=False, confidence_level=0.95, method="percentile", n_resamples=2999,
        rng=np.random.default_rng(seed),
    ).confidence_interval  # fmt: skip
    note = f"{len(matrices)} sequences resampled"
    return SequenceInterval(len(matrices), (float(result.low), float(result.high)), note)
