"""Statistics over seeds: the long results table, per-group summaries, pairwise tests.

What the numbers mean:
- mIoU: the tables' (harness/report/convention.py): printed cells averaged, a class absent
  from training counting 0.
- best: the highest mIoU of the N runs — the paper's convention, optimistic by design.
- mean ± std: the sample mean and the sample standard deviation (ddof = 1) over seeds.
- median, min, max, n: of the runs.
- ci95: a 95 % confidence interval of the mean, Student's t with n - 1 degrees of freedom.
- Welch's t-test: are the two means different, without assuming equal variances.
- Mann-Whitney U (exact): are runs of one method stochastically larger, without
  assuming normality; exact p-values for small n.
- P(improvement): the probability that a random run of A beats a random run of B
  (U / (n_A n_B), ties counting one half).
- verdict: "A better" / "B better" when both tests give p < 0.05, else "inconclusive":
  the difference is within seed noise.
- per class: the same two tests on each class's printed cell, Holm-adjusted over a pair's
  classes (family-wise error 5 %), ✗ classes left out.
Against a reported best of N (the paper: N = 5):
- E[best of N], its 95 % interval, P(best of N ≥ reported): the best of N runs drawn from the
  harness's runs with replacement (a bootstrap over seeds), computed exactly from their order
  statistics; P under a normal fit beside it, since the empirical one is 0 above the runs' max.
- TOST: reproduced within ±δ when the 90 % bootstrap interval of E[best of N] lies inside
  reported ± δ (two one-sided tests at 5 %).
- one run: a 95 % bootstrap interval over its evaluation sequences (whole sequences resampled).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import stats

from harness.report.convention import TABLE_MIOU, scores_miou, table_values
from harness.report.convergence import unconverged
from harness.report.selection import run_set_key, trained_on_validation

ALPHA = 0.05


def runs_table(records: list[dict]) -> pd.DataFrame:
    """One row per run: run set (harness/report/selection.py), validation numbers (`miou`, the
    tables' convention of harness/report/convention.py, beside the stored `miou_all` and
    `miou_present`), per-class IoU (columns iou.<class>) and the table's mIoU of every other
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
            "miou_present": r["miou_present"],
            "epochs": r.get("epochs"),
            "checkpoint_policy": r.get("protocol", {}).get("checkpoint_policy"),
            "tta_votes": r.get("protocol", {}).get("tta_votes"),
            "trainval": r.get("protocol", {}).get("trainval"),
            "device": r.get("environment", {}).get("device"),
            "train_seconds": r.get("timings", {}).get("train_seconds"),
            "unconverged": unconverged(r),  # harness/report/convergence.py
            "record": r.get("record_path"),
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
        half = float(stats.t.ppf(0.975, v.size - 1) * std / np.sqrt(v.size))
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
    welch_p: float
    mann_whitney_p: float
    p_improvement: float
    verdict: str


def compare(a_name: str, a_values, b_name: str, b_values) -> Comparison:
    a = np.asarray(a_values, dtype=np.float64)
    b = np.asarray(b_values, dtype=np.float64)
    if a.size < 2 or b.size < 2:
        welch = float("nan")
    else:
        welch = float(stats.ttest_ind(a, b, equal_var=False).pvalue)
    u = stats.mannwhitneyu(
        a, b, alternative="two-sided", method="exact" if a.size * b.size <= 400 else "auto"
    )
    p_improvement = float(u.statistic) / (a.size * b.size)
    difference = float(a.mean() - b.mean())
    significant = welch < ALPHA and float(u.pvalue) < ALPHA
    verdict = "inconclusive"
    if significant:
        verdict = f"{a_name} better" if difference > 0 else f"{b_name} better"
    return Comparison(a_name, b_name, difference, welch, float(u.pvalue), p_improvement, verdict)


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


def pairwise(table: pd.DataFrame, value: str = TABLE_MIOU) -> pd.DataFrame:
    """Every pair of run sets on the same split and evaluation part."""
    rows = []
    for (split, part), group in table.groupby(["split", "eval_part"], sort=True):
        by_method = {name: g[value].to_numpy() for name, g in run_set_groups(group)}
        names = sorted(by_method)
        for i, a in enumerate(names):
            for b in names[i + 1 :]:
                c = compare(a, by_method[a], b, by_method[b])
                rows.append({"split": split, "eval_part": part, **c.__dict__})
    return pd.DataFrame(rows)


# --- A harness row against a reported "best of N" -----------------------------------------
# The paper reports the best of N runs; the harness's k runs give an empirical distribution of
# one run's mIoU, and under it the best of N draws (with replacement: a bootstrap over seeds) has
# an exact distribution, P(best ≤ x) = F(x)^N: E[best of N], its interval and P are that
# distribution's, with no random draws. The bootstrap intervals (TOST, sequences) draw with a
# fixed seed, so a table rendered twice prints the same numbers.

BEST_OF_N = 5  # the paper's runs per row
DELTA = 1.0  # mIoU points within which a row counts as reproduced (TOST)


@dataclass(frozen=True)
class BestOfN:
    n: int  # N, the reported row's number of runs
    expected: float  # E[best of N] under the runs' empirical distribution
    interval: tuple[float, float]  # 2.5 % and 97.5 % quantiles of the best of N
    p_at_least: float  # P(best of N ≥ reported), empirical: 0 above the runs' maximum
    p_at_least_normal: float  # the same under a normal fit (mean, std), which extrapolates
    verdict: str


def expected_best_of_n(values, n: int, axis: int = -1):
    """E[max of n draws with replacement from `values`] in closed form: the i-th smallest of k
    values is the maximum with probability (i/k)^n - ((i-1)/k)^n (ties add up correctly)."""
    v = np.sort(np.asarray(values, dtype=np.float64), axis=axis)
    k = v.shape[axis]
    i = np.arange(1, k + 1, dtype=np.float64)
    weights = (i / k) ** n - ((i - 1) / k) ** n
    return np.sum(np.moveaxis(v, axis, -1) * weights, axis=-1)


def _best_of_n_quantile(sorted_values: np.ndarray, n: int, q: float) -> float:
    """The smallest run value x with P(best of n ≤ x) = (rank(x)/k)^n ≥ q."""
    k = sorted_values.size
    cdf = (np.arange(1, k + 1) / k) ** n
    return float(sorted_values[np.searchsorted(cdf, q - 1e-12)])


def best_of_n(values, reported: float, n: int = BEST_OF_N) -> BestOfN:
    """The harness's runs as a distribution of the best of `n` next to a reported best of `n`.

    verdict: "best of N below" when P(best of N ≥ reported) < 2.5 %, "best of N above" when
    P(best of N ≤ reported) < 2.5 %, else "consistent with best of N" (N as a number)."""
    if n < 1:
        raise ValueError(f"best of N needs N ≥ 1, not {n}")
    v = np.sort(np.asarray(values, dtype=np.float64))
    k = v.size
    p_at_least = 1.0 - (np.count_nonzero(v < reported) / k) ** n
    p_at_most = (np.count_nonzero(v <= reported) / k) ** n
    std = float(v.std(ddof=1)) if k > 1 else float("nan")
    if k > 1 and std > 0:
        p_normal = 1.0 - float(stats.norm.cdf((reported - v.mean()) / std)) ** n
    else:
        p_normal = float("nan")
    verdict = f"consistent with best of {n}"
    if k < 2:
        verdict = "one seed: no noise estimate"
    elif p_at_least < ALPHA / 2:
        verdict = f"best of {n} below"
    elif p_at_most < ALPHA / 2:
        verdict = f"best of {n} above"
    interval = (_best_of_n_quantile(v, n, ALPHA / 2), _best_of_n_quantile(v, n, 1 - ALPHA / 2))
    return BestOfN(
        n, float(expected_best_of_n(v, n)), interval, float(p_at_least), p_normal, verdict
    )


@dataclass(frozen=True)
class Equivalence:
    delta: float
    interval: tuple[float, float]  # 90 % bootstrap interval of E[best of N]
    verdict: str


def equivalence(values, reported: float, delta: float = DELTA, n: int = BEST_OF_N, seed: int = 0):
    """TOST in its interval form, like with like: the row is "reproduced within δ" when the
    90 % interval of the harness's expected best of N (percentile bootstrap over seeds, two
    one-sided tests at 5 % each) lies inside [reported − δ, reported + δ]; "not shown" when it
    does not (too few seeds, or a real gap)."""
    if delta <= 0:
        raise ValueError(f"the equivalence margin must be > 0, not {delta}")
    v = np.asarray(values, dtype=np.float64)
    if v.size < 2:
        return Equivalence(delta, (float("nan"), float("nan")), "one seed: no noise estimate")
    if np.all(v == v[0]):  # no spread: every resample has the same best
        low = high = float(v[0])
    else:
        ci = stats.bootstrap(
            (v,), lambda x, axis: expected_best_of_n(x, n, axis), confidence_level=0.90,
            method="percentile", n_resamples=9999, rng=np.random.default_rng(seed),
        ).confidence_interval  # fmt: skip
        low, high = float(ci.low), float(ci.high)
    inside = reported - delta <= low and high <= reported + delta
    return Equivalence(
        delta, (low, high), f"within ±{delta:g}" if inside else f"not shown within ±{delta:g}"
    )


# --- Per-class comparisons between methods ------------------------------------------------


def holm(p_values) -> np.ndarray:
    """Holm's step-down adjusted p-values (family-wise error ≤ α): the i-th smallest p times
    (m - i + 1), made monotone and capped at 1; NaN stays NaN and does not count in m."""
    p = np.asarray(p_values, dtype=np.float64)
    adjusted = np.full(p.shape, np.nan)
    finite = np.flatnonzero(~np.isnan(p))
    order = finite[np.argsort(p[finite], kind="stable")]
    m = order.size
    running = 0.0
    for rank, index in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[index]))
        adjusted[index] = running
    return adjusted


def per_class_pairwise(table: pd.DataFrame) -> pd.DataFrame:
    """Every pair of run sets of `class_table` on the same split and part, class by class: the
    per-class IoU as the tables print it, Welch and Mann-Whitney as in `compare`, each family of
    p-values Holm-adjusted over the pair's classes; a class is a win only when both adjusted
    p-values are below α. Classes absent from training (✗) are left out."""
    rows = []
    classes = [c for c in table.columns if c.startswith("cell.")]
    for (split, part), group in table.groupby(["split", "eval_part"], sort=True):
        by_method = dict(run_set_groups(group))
        names = sorted(by_method)
        for i, a in enumerate(names):
            for b in names[i + 1 :]:
                pair = []
                for column in classes:
                    va, vb = by_method[a][column].to_numpy(), by_method[b][column].to_numpy()
                    if np.isnan(va).any() or np.isnan(vb).any():
                        continue  # ✗: no cell to compare
                    if np.unique(np.concatenate([va, vb])).size == 1:
                        continue  # every run prints the same (often 0.0): nothing to test
                    pair.append((column[len("cell.") :], compare(a, va, b, vb)))
                welch = holm([c.welch_p for _, c in pair])
                mann_whitney = holm([c.mann_whitney_p for _, c in pair])
                for (name, c), pw, pm in zip(pair, welch, mann_whitney):
                    win = pw < ALPHA and pm < ALPHA
                    rows.append({
                        "split": split, "eval_part": part, "class": name, "a": a, "b": b,
                        "mean_difference": c.mean_difference, "welch_p_holm": pw,
                        "mann_whitney_p_holm": pm,
                        "verdict": (f"{a} better" if c.mean_difference > 0 else f"{b} better")
                        if win else "inconclusive",
                    })  # fmt: skip
    return pd.DataFrame(rows)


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


def _confusion_miou(cm: np.ndarray, in_train: np.ndarray) -> float:
    """The tables' mIoU of one confusion matrix (rows = truth): IoU in % rounded as printed,
    a class absent from training or with no truth and no prediction counting 0. (The training
    package's metric is below this layer; this is its formula, tp / (truth + predicted - tp).)"""
    tp = np.diagonal(cm, axis1=-2, axis2=-1).astype(np.float64)
    union = cm.sum(axis=-1) + cm.sum(axis=-2) - tp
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
    in_train = np.array([scores["class_flags"][c]["in_train"] for c in classes])
    if len(matrices) < 2:
        why = "one sequence" if len(matrices) else "no per-sequence matrices in the record"
        return SequenceInterval(len(matrices), None, f"{why}: no interval (scans are not stored)")
    result = stats.bootstrap(
        (np.arange(len(matrices)),), lambda idx: _confusion_miou(matrices[idx].sum(axis=0), in_train),
        vectorized=False, confidence_level=0.95, method="percentile", n_resamples=2999,
        rng=np.random.default_rng(seed),
    ).confidence_interval  # fmt: skip
    note = f"{len(matrices)} sequences resampled"
    return SequenceInterval(len(matrices), (float(result.low), float(result.high)), note)
