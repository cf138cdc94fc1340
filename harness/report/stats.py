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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import stats

from harness.report.convention import TABLE_MIOU, scores_miou
from harness.report.selection import run_set_key, trained_on_validation

ALPHA = 0.05


def runs_table(records: list[dict]) -> pd.DataFrame:
    """One row per run: run set (harness/report/selection.py), validation numbers (`miou`, the
    tables' convention of harness/report/convention.py, beside the stored `miou_all` and
    `miou_present`), per-class IoU (columns iou.<class>) and the table's mIoU of every other
    scored part (columns <part>.miou)."""
    rows = []
    for r in records:
        _, _, variant, digest = run_set_key(r)
        row = {
            "method": r["method"],
            "split": r["split"],
            "variant": variant,
            "run_set": digest,
            # A run trained on train + val scores val on its own training scans: its own
            # part name, so it is never compared with runs that did not train on it.
            "eval_part": r.get("eval_part", "val")
            + (" (trained on)" if trained_on_validation(r) else ""),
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
