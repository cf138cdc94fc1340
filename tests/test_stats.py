import numpy as np
import pandas as pd
import pytest
from scipy import stats

from harness.report.stats import compare, group_summary, pairwise, runs_table, summarise_values


def test_summary_by_hand():
    s = summarise_values([24.0, 26.0, 25.0, 27.0, 23.0])
    assert (s.n, s.best, s.mean, s.median) == (5, 27.0, 25.0, 25.0)
    assert s.std == pytest.approx(np.sqrt(10 / 4))
    half = 2.7764451 * np.sqrt(2.5) / np.sqrt(5)  # t(0.975, 4)
    assert s.ci95 == pytest.approx((25 - half, 25 + half), rel=1e-6)


def test_single_run_has_no_spread():
    s = summarise_values([30.0])
    assert s.best == 30.0 and np.isnan(s.std) and np.isnan(s.ci95[0])


def test_separated_samples_are_a_clear_win():
    a, b = [30, 31, 32, 33, 34], [20, 21, 22, 23, 24]
    c = compare("A", a, "B", b)
    assert c.mann_whitney_p == pytest.approx(2 / 252)  # exact: 2 of C(10, 5) orderings as extreme
    assert c.p_improvement == 1.0 and c.mean_difference == 10.0
    # Welch by hand: se = sqrt(2.5/5 + 2.5/5) = 1, t = 10, equal variances give df = 8.
    assert c.welch_p == pytest.approx(2 * stats.t.sf(10.0, 8))
    assert c.verdict == "A better"
    assert compare("B", b, "A", a).verdict == "A better"


def test_overlapping_samples_are_inconclusive():
    c = compare("A", [25.1, 24.2, 26.0, 25.5, 24.9], "B", [25.0, 24.8, 25.9, 24.1, 25.3])
    assert c.verdict == "inconclusive"
    # P(A > B) by counting the 25 pairs
    a, b = [25.1, 24.2, 26.0, 25.5, 24.9], [25.0, 24.8, 25.9, 24.1, 25.3]
    wins = sum((x > y) + 0.5 * (x == y) for x in a for y in b)
    assert c.p_improvement == pytest.approx(wins / 25)


def _records():
    """Car at twice the wanted mIoU, bicycle absent from training (a \\xmark counting 0): the
    tables' mIoU of each run is base + seed."""
    out = []
    flags = {"car": {"in_train": True}, "bicycle": {"in_train": False}}
    for method, base in (("a", 30.0), ("b", 20.0)):
        for seed in range(3):
            out.append({"method": method, "split": "toy", "config_hash": "h", "seed": seed, "repeat": seed,
                        "miou_all": base + seed, "miou_present": 2 * (base + seed), "classes": ["car", "bicycle"],
                        "iou": {"car": 2 * (base + seed), "bicycle": None}, "class_flags": flags})  # fmt: skip
    return out


def test_long_table_and_groups():
    table = runs_table(_records())
    assert len(table) == 6 and np.isnan(table["iou.bicycle"]).all()
    groups = group_summary(table)
    assert groups.set_index("method").loc["a", "mean"] == 31.0
    assert groups.set_index("method").loc["b", "runs"] == [20.0, 21.0, 22.0]
    pairs = pairwise(table)
    assert len(pairs) == 1 and pairs.iloc[0]["mean_difference"] == 10.0
    assert isinstance(pairs, pd.DataFrame)


def test_runs_trained_on_validation_are_never_compared_with_runs_that_were_not():
    records = _records()
    for r in records[3:]:  # method b trained on train + val
        r["config"] = {"train": {"trainval": True}}
    table = runs_table(records)
    assert sorted(set(table["eval_part"])) == ["val", "val (trained on)"]
    assert len(pairwise(table)) == 0
