import warnings

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from harness.report.stats import (
    MAX_SEEDS,
    TEST_WELCH,
    _fewest_seeds,
    compare,
    detectable,
    group_summary,
    pairwise,
    rank_cut,
    run_set_groups,
    runs_table,
    seeds_text,
    summarise_values,
)


def test_summary_by_hand():
    s = summarise_values([24.0, 26.0, 25.0, 27.0, 23.0])
    assert (s.n, s.best, s.mean, s.median) == (5, 27.0, 25.0, 25.0)
    assert s.std == pytest.approx(np.sqrt(10 / 4))
    half = 2.7764451 * np.sqrt(2.5) / np.sqrt(5)  # t(0.975, 4)
    assert s.ci95 == pytest.approx((25 - half, 25 + half), rel=1e-6)


def test_single_run_has_no_spread():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # NaN by the rule, not numpy's std of one value
        s = summarise_values([30.0])
    assert s.best == 30.0 and np.isnan(s.std) and np.isnan(s.ci95[0])


def test_separated_samples_are_a_clear_win():
    a, b = [30, 31, 32, 33, 34], [20, 21, 22, 23, 24]
    c = compare("A", a, "B", b)
    assert c.mann_whitney_p == pytest.approx(2 / 252)  # exact: 2 of C(10, 5) orderings as extreme
    assert c.p_improvement == 1.0 and c.mean_difference == 10.0
    # Welch by hand: se = sqrt(2.5/5 + 2.5/5) = 1, t = 10, Hsu's df = min(5, 5) - 1 = 4.
    assert c.welch_p == pytest.approx(2 * stats.t.sf(10.0, 4))
    assert (c.test, c.p) == (TEST_WELCH, c.welch_p)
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


def test_summary_of_two_and_three_runs_by_closed_forms():
    # t(0.975, 1) is a Cauchy quantile, tan(0.475 pi); t(0.975, 2) = (2p - 1) / sqrt(2p(1 - p)).
    s = summarise_values([10.0, 14.0])
    assert (s.n, s.best, s.mean, s.median, s.minimum, s.maximum) == (
        2,
        14.0,
        12.0,
        12.0,
        10.0,
        14.0,
    )
    assert s.std == pytest.approx(np.sqrt(8.0))
    half = np.tan(0.475 * np.pi) * np.sqrt(8.0) / np.sqrt(2)
    assert s.ci95 == pytest.approx((12 - half, 12 + half), rel=1e-9)
    s = summarise_values([1.0, 10.0, 2.0])  # median, mean, min and max all differ
    assert (s.n, s.best, s.median, s.minimum, s.maximum) == (3, 10.0, 2.0, 1.0, 10.0)
    assert s.mean == pytest.approx(13 / 3)
    std = np.sqrt(((1 - 13 / 3) ** 2 + (10 - 13 / 3) ** 2 + (2 - 13 / 3) ** 2) / 2)
    assert s.std == pytest.approx(std)
    half = 0.95 / np.sqrt(2 * 0.975 * 0.025) * std / np.sqrt(3)
    assert s.ci95 == pytest.approx((13 / 3 - half, 13 / 3 + half), rel=1e-9)
    with pytest.raises(ValueError, match="^no values to summarise$"):
        summarise_values([])


def test_welch_of_two_runs_each_by_closed_form():
    # a = (0, 2), b = (10, 12): variances 2, se = sqrt(2/2 + 2/2), t = -10 / sqrt(2). Hsu's
    # df = 1: a Cauchy, two-sided p = 1 - 2 atan(|t|) / pi = 0.0903, not below 5 %.
    c = compare("A", [0.0, 2.0], "B", [10.0, 12.0])
    t = 10 / np.sqrt(2)
    assert c.welch_p == pytest.approx(1 - 2 * np.arctan(t) / np.pi, rel=1e-9)
    assert c.mann_whitney_p == pytest.approx(2 / 6)  # 2 of C(4, 2) orderings as extreme
    assert (c.mean_difference, c.p_improvement) == (-10.0, 0.0)
    assert (c.test, c.p, c.verdict) == (TEST_WELCH, c.welch_p, "inconclusive")
    # 0 and 2 against 100 and 102: t = -100/sqrt(2), p = 0.0090, "B better".
    far = compare("A", [0.0, 2.0], "B", [100.0, 102.0])
    assert far.p == pytest.approx(1 - 2 * np.arctan(100 / np.sqrt(2)) / np.pi, rel=1e-9)
    assert far.verdict == "B better"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no Welch test is tried on one run (no variance)
        one = compare("A", [30.0], "B", [20.0, 21.0, 22.0])
    assert np.isnan(one.welch_p) and one.mann_whitney_p == pytest.approx(2 / 4)
    assert one.p_improvement == 1.0 and one.verdict == "not testable with 1 + 3 seeds"
    assert np.isnan(one.p)  # no test, no p
    assert (one.a, one.b) == ("A", "B")


def test_welch_does_not_assume_equal_variances():
    # n 3 and 4, variances 4 and 80/3: Welch's t by hand on Hsu's df min(3, 4) - 1 = 2, whose
    # two-sided p is 1 - |t| / sqrt(t^2 + 2) (Student's t on 2 df in closed form).
    a, b = [0.0, 2.0, 4.0], [8.0, 12.0, 16.0, 20.0]  # mean 14, var (36+4+4+36)/3 = 80/3
    t = (2.0 - 14.0) / np.sqrt(4.0 / 3 + 80.0 / 3 / 4)
    c = compare("A", a, "B", b)
    assert c.welch_p == pytest.approx(1 - abs(t) / np.sqrt(t**2 + 2), rel=1e-9)
    # Neither the pooled-variance test nor Satterthwaite's df gives this p.
    student = stats.ttest_ind(a, b).pvalue
    satterthwaite = stats.ttest_ind(a, b, equal_var=False).pvalue
    assert abs(c.welch_p - student) > 1e-3 and abs(c.welch_p - satterthwaite) > 1e-3


def test_a_small_significant_difference_has_its_sign():
    # Separated, low variance, the means 0.5 apart: both tests say p < 0.05.
    a, b = [1.0, 1.1, 1.2, 1.3, 1.4], [0.5, 0.6, 0.7, 0.8, 0.9]
    assert compare("A", a, "B", b).verdict == "A better"
    assert compare("B", b, "A", a).verdict == "A better"
    assert compare("B", b, "A", a).mean_difference == pytest.approx(-0.5)


def test_verdict_needs_p_strictly_below_alpha(monkeypatch):
    from harness.report import stats as stats_module

    a, b = [30, 31, 32, 33, 34], [20, 21, 22, 23, 24]
    welch = 2 * stats.t.sf(10.0, 4)  # checked above
    monkeypatch.setattr(stats_module, "ALPHA", welch)  # p equal to alpha: not below
    assert compare("A", a, "B", b).verdict == "inconclusive"
    monkeypatch.setattr(stats_module, "ALPHA", welch * (1 + 1e-9))
    assert compare("A", a, "B", b).verdict == "A better"
    assert compare("B", b, "A", a).verdict == "A better"
    # The family divides the level: p · family against alpha.
    assert compare("A", a, "B", b, family=2).verdict == "inconclusive"
    # Two runs a side, and its p equal to alpha is not below either.
    c = compare("A", [0.0, 2.0], "B", [10.0, 12.0])
    monkeypatch.setattr(stats_module, "ALPHA", c.welch_p)
    assert compare("A", [0.0, 2.0], "B", [10.0, 12.0]).verdict == "inconclusive"
    monkeypatch.setattr(stats_module, "ALPHA", c.welch_p * (1 + 1e-9))
    assert compare("A", [0.0, 2.0], "B", [10.0, 12.0]).verdict == "B better"


def test_one_run_or_no_spread_is_no_test():
    # One run against 40 separated ones: Mann-Whitney's p is 2/41 < 5 %, but it is not the
    # verdict's test, and Welch needs two runs a side.
    one = compare("A", [100.0], "B", [float(i) for i in range(40)])
    assert one.mann_whitney_p == pytest.approx(2 / 41)
    assert (one.test, one.verdict) == ("", "not testable with 1 + 40 seeds")
    flat = compare("A", [3.0, 3.0, 3.0], "B", [1.0, 1.0])
    assert (flat.test, flat.verdict) == ("", "not testable: no spread") and np.isnan(flat.p)


def test_mann_whitney_is_exact_up_to_80_pooled_runs_then_normal():
    # Separated samples: exact p = 2 / C(n_a + n_b, n_a), through 40 + 40 runs; 41 + 40 uses
    # the normal approximation with continuity correction,
    # z = (U - n_a n_b / 2 - 0.5) / sqrt(n_a n_b (n_a + n_b + 1) / 12).
    from math import comb

    # abs=0: both p-values are far below approx's default absolute tolerance (1e-12).
    b = list(range(40))
    c = compare("A", [100.0 + i for i in range(40)], "B", b)
    assert c.mann_whitney_p == pytest.approx(2 / comb(80, 40), rel=1e-9, abs=0)
    c = compare("A", [100.0 + i for i in range(41)], "B", b)
    z = (1640 - 820 - 0.5) / np.sqrt(1640 * 82 / 12)
    assert c.mann_whitney_p == pytest.approx(2 * stats.norm.sf(z), rel=1e-9, abs=0)


def test_mann_whitney_past_80_pooled_runs_row_by_row():
    # Two rows of 41 against 40 (the normal approximation), overlapping, no ties: U counted
    # pair by pair, z as above, each row on its own.
    from harness.report.distributions import mann_whitney

    b = np.arange(40.0)
    a = np.stack([np.arange(41.0) + 0.25, np.arange(41.0) - 6.75])
    u, p = mann_whitney(a, np.stack([b, b]))
    for row in range(2):
        wins = float((a[row][:, None] > b[None, :]).sum())
        z = (abs(wins - 820) - 0.5) / np.sqrt(1640 * 82 / 12)
        assert u[row] == wins and p[row] == pytest.approx(2 * stats.norm.sf(z), rel=1e-9)
    # One run against 80 is 81 pooled: the normal approximation too (where scipy's default
    # would count one side of ≤ 8 runs exactly: 0.247 here). U = 71 of 80 pairs (0 to 70).
    u, p = mann_whitney([70.25], np.arange(80.0))
    z = (abs(71 - 40) - 0.5) / np.sqrt(80 * 82 / 12)
    assert u == 71 and p == pytest.approx(2 * stats.norm.sf(z), rel=1e-9)


def _scores(miou: float) -> dict:
    """Car at twice `miou`, road absent from training (a cross counting 0): the table's mIoU
    is `miou` where 2 x `miou` prints as itself (one decimal)."""
    flags = {"road": {"in_train": False}, "car": {"in_train": True}}
    return {"miou_all": miou, "iou": {"car": 2 * miou, "road": None}, "class_flags": flags}


def _full_record(method, variant, digest, seed, miou, **extra):
    return {
        "method": method, "split": "toy", "variant": variant, "run_set": {"digest": digest},
        "config_hash": "cfg" + method, "repeat": seed, "seed": 100 + seed, "miou_all": miou,
        "miou_present": miou + 0.5, "epochs": 7, "eval_part": "val",
        "protocol": {"checkpoint_policy": "last", "tta_votes": 1, "trainval": False},
        "environment": {"device": "cpu"}, "timings": {"train_seconds": 12.5},
        "record_path": f"/r/{method}/{seed}.json", "classes": ["road", "car"],
        **_scores(miou), "parts": {"val": _scores(miou), "test": _scores(miou - 1)},
        **extra,
    }  # fmt: skip


def test_runs_table_row_by_hand():
    [row, on_test] = runs_table(
        [
            _full_record("a", "v1", "d" * 12, 0, 30.0),
            _full_record("a", "v1", "d" * 12, 1, 5.0, eval_part="test"),
        ]
    ).to_dict("records")
    # A run evaluated on test has test as its part and its val score as a column.
    assert (on_test["eval_part"], on_test["val.miou"], on_test["repeat"]) == ("test", 5.0, 1)
    assert np.isnan(on_test["test.miou"])
    expected = {
        "method": "a", "split": "toy", "variant": "v1", "run_set": "d" * 12, "eval_part": "val",
        "config_hash": "cfga", "repeat": 0, "seed": 100, "miou": 30.0, "miou_all": 30.0,
        "epochs": 7, "checkpoint_policy": "last", "tta_votes": 1,
        "trainval": False, "device": "cpu", "train_seconds": 12.5, "unconverged": False,
        "record": "/r/a/0.json",
        "test.miou": 29.0, "iou.road": row["iou.road"], "iou.car": 60.0,
        "val.miou": row["val.miou"],
    }  # fmt: skip
    assert row == expected and np.isnan(row["iou.road"]) and np.isnan(row["val.miou"])
    # The split's class order, not the JSON's: road before car.
    assert list(row).index("iou.road") == list(row).index("iou.car") - 1
    # A record before run sets: its config hash stands for the digest, its variant "unnamed".
    old = {"method": "a", "split": "toy", "config_hash": "h1", "seed": 1, "miou_all": 1.0,
           "miou_present": 2.0, "classes": ["car"], "iou": {"car": 1.0},
           "class_flags": {"car": {"in_train": True}}}  # fmt: skip
    [row] = runs_table([old]).to_dict("records")
    assert (row["variant"], row["run_set"], row["eval_part"], row["repeat"]) == (
        "unnamed",
        "h1",
        "val",
        None,
    )
    assert (row["epochs"], row["device"], row["train_seconds"], row["record"]) == (None,) * 4
    assert (row["checkpoint_policy"], row["tta_votes"], row["trainval"]) == (None,) * 3


def test_groups_and_pairs_per_run_set():
    records = [_full_record("b", "v", "d3cccccccccc", s, 10.0 + s) for s in range(2)]
    records += [_full_record("a", "w", "d2bbbbbbbbbb", s, 20.123456 + s) for s in range(2)]
    records += [_full_record("a", "v", "d1aaaaaaaaaa", s, 30.0 + 2 * s) for s in range(3)]
    table = runs_table(records)  # out of order: groups and pairs come sorted
    assert group_summary(table).run_set.tolist() == ["d1aaaaaaaaaa", "d2bbbbbbbbbb", "d3cccccccccc"]
    groups = group_summary(table).set_index("run_set")
    first = groups.loc["d1aaaaaaaaaa"]
    assert (first.method, first.variant, first.n, first.best, first["min"], first["max"]) == (
        "a",
        "v",
        3,
        34.0,
        30.0,
        34.0,
    )
    assert (first["mean"], first["median"], first["std"]) == (32.0, 32.0, 2.0)
    half = 0.95 / np.sqrt(2 * 0.975 * 0.025) * 2.0 / np.sqrt(3)  # t(0.975, 2) in closed form
    assert (first.ci95_low, first.ci95_high) == pytest.approx((32 - half, 32 + half))
    # car 40.246912 and 42.246912 print as 40.2 and 42.2: the table's mIoU 20.1 and 21.1
    assert groups.loc["d2bbbbbbbbbb", "runs"] == pytest.approx([20.1, 21.1], abs=1e-12)
    stored = group_summary(table, "miou_all").set_index("run_set")
    assert stored.loc["d3cccccccccc", "mean"] == 10.5  # (10 + 11) / 2
    assert "miou_present" not in table  # a different class set per run: never compared
    # Method a has two run sets: each is labelled with its variant and digest prefix.
    labels = [name for name, _ in run_set_groups(table)]
    assert labels == ["a v [d1aaaaaa]", "a w [d2bbbbbb]", "b"]
    pairs = pairwise(table).set_index(["a", "b"])
    assert sorted(pairs.index) == [
        ("a v [d1aaaaaa]", "a w [d2bbbbbb]"), ("a v [d1aaaaaa]", "b"), ("a w [d2bbbbbb]", "b"),
    ]  # fmt: skip
    assert pairs.loc[("a w [d2bbbbbb]", "b"), "mean_difference"] == pytest.approx(10.1)
    assert set(pairs.split) == {"toy"} and set(pairs.eval_part) == {"val"}
    on_all = pairwise(table, "miou_all").set_index(["a", "b"])
    assert on_all.loc[("a v [d1aaaaaa]", "b"), "mean_difference"] == pytest.approx(21.5)


def test_the_summary_prints_no_nan_where_there_is_no_test():
    from harness.report.summary import _between_methods

    # One run of a against two of b: no Welch p, no Holm p, no power: "–", never "nan".
    records = [_full_record("a", "v", "d1" * 6, 0, 30.0)]
    records += [_full_record("b", "v", "d2" * 6, s, 20.0 + s) for s in range(2)]
    lines = _between_methods(runs_table(records), records)
    [row] = [line for line in lines if line.startswith("| toy | a | b |")]
    assert "nan" not in " ".join(lines)
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[3:] == ["+9.50", "–", "0.667", "1.00", "–", "–", "not testable with 1 + 2 seeds",
                         "–", "–"]  # fmt: skip


def _class_record(method, seed, cells, split="toy", classes=("pole", "sign", "car")):
    """A run whose per-class IoU are `cells` (None: absent from training, a ✗)."""
    iou = {c: (0.0 if v is None else v) for c, v in zip(classes, cells)}
    flags = {c: {"in_train": v is not None} for c, v in zip(classes, cells)}
    return {"method": method, "split": split, "seed": seed, "config_hash": "c" + method,
            "run_set": {"digest": "d" + method}, "variant": "default", "classes": list(classes),
            "iou": iou, "class_flags": flags, "eval_part": "val"}  # fmt: skip


def test_per_class_skips_untestable_classes_wherever_they_are():
    from harness.report.stats import class_table, per_class_pairwise

    # pole ✗ (in b only: one side without a cell is no comparison) and sign 0.0 everywhere come
    # before car: skipping them must not end the loop. car: 50..53 against 40..43, Welch's
    # t = 10 / sqrt(2 · (5/3) / 4) on Hsu's 3 df; m = 1.
    records = [_class_record("a", s, [5.0 + s, 0.0, 50.0 + s]) for s in range(4)]
    records += [_class_record("b", s, [None, 0.0, 40.0 + s]) for s in range(4)]
    [row] = per_class_pairwise(class_table(records)).to_dict("records")
    welch = 2 * stats.t.sf(10 / np.sqrt(2 * (5 / 3) / 4), 3)
    assert (row["class"], row["a"], row["b"], row["split"], row["eval_part"]) == (
        "car", "a", "b", "toy", "val",
    )  # fmt: skip
    assert row["p_holm"] == pytest.approx(welch) and row["verdict"] == "a better"


def test_per_class_verdicts_name_the_better_side():
    from harness.report.stats import class_table, per_class_pairwise

    records = [_class_record("a", s, [1.0 + s, 2.0 + s, 10.0 + s]) for s in range(5)]
    records += [_class_record("b", s, [1.0 + s, 2.0 + s, 30.0 + s]) for s in range(5)]
    rows = per_class_pairwise(class_table(records)).set_index("class")
    # car: t = -20 on Hsu's 4 df, times Holm's m = 3 (the smallest of three p-values).
    assert rows.loc["car", "p_holm"] == pytest.approx(3 * 2 * stats.t.sf(20.0, 4))
    assert rows.loc["car", "verdict"] == "b better"
    assert set(rows.drop("car").verdict) == {"inconclusive"}


def test_pairs_come_sorted_by_split_and_name_the_better_side():
    # Two splits, given in reverse order; on each, b 10 above a, both of variance 1: t = 10 /
    # sqrt(2/3) on Hsu's 2 df; one family of m = 2 pairs.
    records = []
    for split in ("zeta", "alpha"):
        for method, base in (("b", 30.0), ("a", 20.0)):
            records += [_full_record(method, "v", "d" + method * 11, s, base + s) for s in range(3)]
            for r in records[-3:]:
                r["split"] = split
    pairs = pairwise(runs_table(records))
    assert list(pairs.split) == ["alpha", "zeta"] and list(pairs.a) == ["a", "a"]
    t = 10 / np.sqrt(2 / 3)
    p = 1 - t / np.sqrt(t**2 + 2)  # Student's t on 2 df in closed form, two-sided
    assert pairs.p_holm.tolist() == pytest.approx([2 * p, 2 * p])
    assert list(pairs.verdict) == ["b better"] * 2


def test_pairwise_power_columns_are_the_pairs_own():
    from harness.report.distributions import welch_detectable

    # a: 30, 32, 34 (var 4); b: 20, 21 (var 0.5); m = 1: σ_D² = 4/3 + 0.5/2, A's share of it.
    records = [_full_record("a", "v", "d" + "a" * 11, s, 30.0 + 2 * s) for s in range(3)]
    records += [_full_record("b", "v", "d" + "b" * 11, s, 20.0 + s) for s in range(2)]
    [row] = pairwise(runs_table(records)).to_dict("records")
    error2 = 4 / 3 + 0.5 / 2
    expected = welch_detectable((4 / 3) / error2, 3, 2, 0.05) * np.sqrt(error2)
    assert row["detectable_difference"] == pytest.approx(expected)
    assert row["seeds_for_1"] > 2


def test_pairwise_power_columns_are_at_the_tables_level():
    # Three methods, three pairs: each pair's detectable difference is at α/3. Equal spreads
    # (var 4) and 3 + 3 seeds: the statistic is a noncentral t on 4 df against Hsu's t on 2 df,
    # so the difference d σ_D, σ_D² = 4/3 + 4/3, solves that power = 0.8 (scipy, not quadrature).
    from scipy import optimize

    records = [_full_record(m, "v", "d" + m * 11, s, base + 2 * s)
               for m, base in (("a", 30.0), ("b", 20.0), ("c", 10.0)) for s in range(3)]  # fmt: skip
    rows = pairwise(runs_table(records))
    edge = stats.t.isf(0.05 / 3 / 2, 2)

    # The lower tail, P(T < −edge) < 1e-16 near the root (where scipy's nct.cdf gives NaN),
    # is left out.
    d = optimize.brentq(lambda x: stats.nct.sf(edge, 4, x) - 0.8, 1.0, 30.0)
    assert rows.detectable_difference.tolist() == pytest.approx([d * np.sqrt(8 / 3)] * 3, rel=1e-4)


def test_too_few_seeds_for_equivalence_keeps_its_margin():
    from harness.report.stats import equivalence

    e = equivalence([30.0, 31.0], 30.5, delta=2.0)
    assert (e.delta, e.verdict) == (2.0, "too few seeds (2 < 3)")
    assert np.isnan(e.interval[0]) and np.isnan(e.interval[1])


def test_a_class_of_one_point_counts_and_holm_caps_at_one():
    from harness.report.stats import _confusion_miou, class_table, holm

    # One truth point of class 1, predicted right: IoU 1/1 = 100 %, not the 0 of an empty class.
    cm = np.array([[3, 0], [0, 1]])  # class 0: 3 / 3; class 1: 1 / (1 + 1 - 1)
    assert _confusion_miou(cm, np.array([True, True])) == pytest.approx(100.0)
    # A miss of each class adds to its union only: 3 / 4 = 75 %, 1 / 2 = 50 %.
    assert _confusion_miou(cm, np.array([True, True]), np.array([1, 1])) == pytest.approx(62.5)
    # Holm: 2 · 0.8 and 1 · 0.9 capped at 1; NaN stays NaN and does not count in m.
    assert holm([0.8, 0.9]).tolist() == [1.0, 1.0]
    assert holm([0.01, np.nan, 0.04]).tolist()[::2] == pytest.approx([0.02, 0.04])
    # The cells a table prints: one decimal (80.46 prints 80.5), never a whole number.
    [row] = class_table([_class_record("a", 0, [None, 80.46, 1.0])]).to_dict("records")
    assert row["cell.sign"] == 80.5 and np.isnan(row["cell.pole"])


def test_group_runs_are_listed_to_four_decimals():
    records = [_full_record("a", "v", "d" * 12, 0, 10.123456)]
    groups = group_summary(runs_table(records), "miou_all")
    assert groups.runs.tolist() == [[10.1235]]


def test_an_interval_over_sequences_counts_their_misses():
    from harness.report.stats import sequence_interval

    # two like sequences: every resample is 3 / 4 and 1 / 2 (a miss each), 62.5 %
    flags = {c: {"in_train": True} for c in ("car", "road")}
    cm = [[3, 0], [0, 1]]
    scores = {"class_flags": flags, "confusion_per_sequence": {"08": cm, "09": cm},
              "misses_per_sequence": {"08": [1, 1], "09": [1, 1]}}  # fmt: skip
    assert sequence_interval(scores, ["car", "road"]).interval == pytest.approx((62.5, 62.5))
    scores.pop("misses_per_sequence")
    assert sequence_interval(scores, ["car", "road"]).interval == pytest.approx((100.0, 100.0))


def test_an_interval_over_one_sequence_counts_it():
    from harness.report.stats import sequence_interval

    flags = {c: {"in_train": True} for c in ("car", "road")}
    one = sequence_interval({"class_flags": flags, "confusion_per_sequence": {"08": [[4, 1], [0, 7]]}},
                            ["car", "road"])  # fmt: skip
    assert (one.sequences, one.interval) == (1, None)
    none = sequence_interval({"class_flags": flags}, ["car", "road"])
    assert (none.sequences, none.interval) == (0, None)


def test_seeds_needed_print_as_a_number_a_dash_or_beyond_the_search():
    assert [seeds_text(x) for x in (2.0, 200.0)] == ["2", "200"]  # MAX_SEEDS = 200 searched
    assert seeds_text(201.0) == "> 200" and seeds_text(float("nan")) == "–"


def test_the_seeds_search_finds_every_threshold_of_a_monotone_predicate():
    # The truth by construction: enough(n) from n = t on; the search must return t itself
    # for every t it can name (2 to MAX_SEEDS), and MAX_SEEDS + 1 where enough never holds.
    for t in range(2, MAX_SEEDS + 1):
        assert _fewest_seeds(lambda n, t=t: n >= t) == t
    assert _fewest_seeds(lambda n: False) == MAX_SEEDS + 1


def test_two_seeds_suffice_for_a_spread_far_below_one_point():
    # Spread 0.007 a run: 1 mIoU is ~140 standard errors at 2 + 2 seeds, far beyond Welch's
    # cut on 1 df (12.7), so two seeds (the fewest with a test at all) are enough.
    assert detectable([10.0, 10.01], [20.0, 20.01])["seeds_for_1"] == 2


def test_rank_cuts_by_hand():
    # Too low: the smallest j with C(k, j) / C(k + n, j) < 2.5 %. k = 3, n = 5: 3/8, 3/28,
    # 1/56 -> 3. One run against a best of 40: 1/41 < 2.5 % -> 1; of 39: 1/40, not below.
    assert rank_cut(3, 5, low=True) == 3 and rank_cut(2, 5, low=True) is None
    assert rank_cut(1, 40, low=True) == 1 and rank_cut(1, 39, low=True) is None
    # Too high: the largest j with P(J ≤ j) < 2.5 %. k = 40, n = 1: P(J = 0) = 1/41, P(J ≤ 1)
    # = 1 − C(40, 2)/C(41, 2) = 2/41 -> 0. k = 80, n = 1: P(J ≤ j) = (j + 1)/81 -> j = 1.
    assert rank_cut(40, 1, low=False) == 0 and rank_cut(39, 1, low=False) is None
    assert rank_cut(80, 1, low=False) == 1 and rank_cut(5, 5, low=False) is None
