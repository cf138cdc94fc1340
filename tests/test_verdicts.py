"""Issue 30, items 2 and 3: a harness row against a reported best of N, per-class tests with
Holm's correction, an interval over sequences for one run, and the paper's own numbers checked.
Every expected value is computed another way: by hand, a closed form, or an exact enumeration
of every bootstrap resample."""

import itertools

import numpy as np
import pytest
from scipy import stats

from harness.cli.main import main
from harness.report.distributions import (
    _reaching_power,
    expected_max_normal,
    predictive_cdf,
    predictive_quantile,
    rank_at_least,
)
from harness.report.reported_check import check, cross_table_mismatches, miou_mismatches
from harness.report.small_tables import reproduction_rows
from harness.report.stats import (
    TEST_WELCH,
    _confusion_miou,
    best_of_n,
    class_table,
    compare,
    equivalence,
    holm,
    per_class_pairwise,
    sequence_interval,
)
from harness.report.tables import load_reported


def _pivot(k, n, size=400_000, seed=0):
    """Draws of T = (best of n − x̄) / s for k standard normal runs, by simulation."""
    rng = np.random.default_rng(seed)
    runs = rng.standard_normal((size, k))
    best = rng.standard_normal((size, n)).max(axis=1)
    return (best - runs.mean(axis=1)) / runs.std(axis=1, ddof=1)


# ------------------------------------------------------------------ best of N


def test_the_rank_law_by_enumerating_every_order():
    # k harness runs and n paper runs, every one of the C(k + n, n) placements of the paper's
    # runs in the pooled order equally likely: J = harness runs above the paper's best.
    for k, n in ((3, 2), (5, 5), (4, 1)):
        j = [min(places) for places in itertools.combinations(range(k + n), n)]
        for at_least in range(k + 2):
            share = np.mean([x >= at_least for x in j])
            assert rank_at_least(at_least, k, n) == pytest.approx(share)


@pytest.mark.parametrize("k", [2, 3, 6])
def test_the_predictive_law_of_one_run_is_students_t(k):
    # N = 1: (Y − x̄) / (s sqrt(1 + 1/k)) is Student's t with k − 1 degrees of freedom.
    t = np.array([-3.0, -0.5, 0.0, 1.0, 4.0, 12.0])
    expected = stats.t.cdf(t / np.sqrt(1 + 1 / k), k - 1)
    assert predictive_cdf(t, k, 1) == pytest.approx(expected, abs=2e-5)


@pytest.mark.parametrize("k, n", [(2, 5), (3, 5), (5, 5), (10, 3)])
def test_the_predictive_law_of_a_best_of_n_against_simulation(k, n):
    draws = _pivot(k, n)
    for q in (0.025, 0.5, 0.975):
        x = predictive_quantile(q, k, n)
        assert np.mean(draws <= x) == pytest.approx(q, abs=4 * np.sqrt(q * (1 - q) / draws.size))


def test_expected_maximum_of_standard_normals_in_closed_form():
    # E[max of 1] = 0, of 2 = 1/√π, of 3 = 3/(2√π); of 5: 1.16296 (tabulated, Harter 1961).
    for n, value in ((1, 0.0), (2, 1 / np.sqrt(np.pi)), (3, 3 / (2 * np.sqrt(np.pi)))):
        assert expected_max_normal(n) == pytest.approx(value, abs=1e-9)
    assert expected_max_normal(5) == pytest.approx(1.16296, abs=5e-6)


def test_the_effect_reaching_80_percent_power_of_a_closed_form_power_curve():
    # Power Φ(a d − b) reaches 0.8 at d = (b + z_0.8) / a: below 1 (the bracket starts at 0),
    # at 1 exactly, and far above it (the bracket doubles).
    z = stats.norm.ppf(0.8)
    for a, b in ((3.0, 1.0), (1.0, 1.0 - z), (1.0, 6.0)):
        d = _reaching_power(lambda x, a=a, b=b: float(stats.norm.cdf(a * x - b)))
        assert d == pytest.approx((b + z) / a, abs=1e-7)


def test_best_of_n_by_rank_at_five_against_five():
    # P(J ≥ 5) = 1/252 and P(J ≥ 4) = 5/210 = 0.0238 are below 2.5 %, P(J ≥ 3) = 10/120 is not:
    # a reported best of 5 with 4 or 5 of the 5 runs strictly above it is flagged, by rank.
    runs = [10.0, 20.0, 21.0, 22.0, 23.0]
    low = best_of_n(runs, 15.0, 5)
    assert low.verdict == "best of 5 above" and low.tests[0] == "rank" and low.flags[0] == 20.0
    assert best_of_n(runs, 20.0, 5).verdict == "consistent with best of 5"  # 20 is not above 20
    assert low.p_rank == pytest.approx(1 - 1 / 252)  # P(J ≤ 4 runs at or above it)
    # Too high is never testable by rank at k = 5 (P(J = 0) = 5/10): the normal predictive.
    assert low.tests[1] == "normal predictive"


def test_best_of_n_by_rank_with_fifty_runs_and_n_one():
    # N = 1: P(J ≥ j) = (51 − j) / 51, P(J ≤ 0) = 1/51 < 2.5 % and P(J ≥ 50) = 1/51.
    runs = np.arange(50.0)
    assert best_of_n(runs, 49.5, 1).verdict == "best of 1 below"
    assert best_of_n(runs, 49.0, 1).verdict == "consistent with best of 1"  # one run reaches it
    assert best_of_n(runs, -0.5, 1).verdict == "best of 1 above"
    assert best_of_n(runs, 0.0, 1).verdict == "consistent with best of 1"
    assert best_of_n(runs, 0.0, 1).tests == ("rank", "rank")


def test_best_of_n_normal_predictive_by_students_t():
    # Runs 10, 12, N = 1: x̄ 11, s √2; flagged beyond 11 ± √2 · √1.5 · t(0.975, 1) = 11 ± 22.0.
    edge = np.sqrt(2) * np.sqrt(1.5) * stats.t.ppf(0.975, 1)
    b = best_of_n([10.0, 12.0], 11 + edge - 0.01, 1)
    assert (b.n, b.k) == (1, 2)  # N reported runs, k harness runs
    assert b.verdict == "consistent with best of 1" and b.flags == pytest.approx(
        (11 - edge, 11 + edge)
    )
    assert b.interval == pytest.approx((11 - edge, 11 + edge))
    assert best_of_n([10.0, 12.0], 11 + edge + 0.01, 1).verdict == "best of 1 below"
    assert best_of_n([10.0, 12.0], 11 - edge - 0.01, 1).verdict == "best of 1 above"
    # P(best of 1 ≥ 13) = P(t_1 ≥ 2 / (√2 √1.5)).
    expected = stats.t.sf(2 / np.sqrt(3), 1)
    assert best_of_n([10.0, 12.0], 13.0, 1).p_at_least == pytest.approx(expected, abs=2e-5)
    # E[best of 2] of the normal fit: x̄ + s E[max of 2 standard normals] = x̄ + s / √π.
    assert best_of_n([1.0, 2.0, 3.0], 2.0, 2).expected == pytest.approx(2 + 1 / np.sqrt(np.pi))


def test_best_of_n_says_when_seeds_cannot_tell():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # one run: no spread, and no numpy warning either
        single = best_of_n([10.0], 30.0, n=5)
    assert single.verdict == "1 seed cannot tell" and single.flags == (-np.inf, np.inf)
    assert np.isnan(single.p_at_least) and single.tests == ("", "")
    # Equal runs: no spread, so no predictive test, and k = 2 too few for the rank one.
    equal = best_of_n([5.0, 5.0], 9.0, n=1)
    assert equal.verdict == "2 seeds cannot tell"
    # Five equal runs: too low is testable by rank; too high by nothing: no claim.
    assert best_of_n([22.0] * 5, 20.0, 5).verdict == "best of 5 above"
    assert best_of_n([22.0] * 5, 30.0, 5).verdict == "5 seeds cannot tell"
    with pytest.raises(ValueError, match="N ≥ 1"):
        best_of_n([1.0, 2.0], 3.0, 0)
    with pytest.raises(ValueError, match="^best of N needs at least one run$"):
        best_of_n([], 3.0, 5)


def test_a_run_equal_to_the_reported_best_counts_as_at_or_above_it():
    # Runs 1..5, reported 5: one run at or above it, so p_rank = P(J ≤ 1) for k = N = 5,
    # 1 − C(5, 2)/C(10, 2) = 1 − 10/45 = 7/9 (strictly above only: P(J ≤ 0) = 1/2).
    assert best_of_n([1.0, 2.0, 3.0, 4.0, 5.0], 5.0, 5).p_rank == pytest.approx(7 / 9)


# ------------------------------------------------------------------ TOST


def test_equivalence_needs_seeds_and_a_spread():
    assert equivalence([30.0, 30.5], 30.2).verdict == "too few seeds (2 < 3)"
    # Zero spread is no evidence: three equal runs never show equivalence.
    flat = equivalence([30.0] * 3, 30.0)
    assert flat.verdict == "no spread across seeds: no evidence" and flat.delta == 1.0
    assert np.isnan(flat.interval).all()
    for delta in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="margin"):
            equivalence([1.0, 2.0, 3.0], 1.0, delta=delta)


def test_equivalence_interval_of_one_reported_run_is_students_t():
    # N = 1: θ's 90 % interval is gap ± s √(1 + 1/k) t(0.95, k − 1); runs 20, 21, 22: x̄ 21,
    # s 1, gap 0.5, half-width √(4/3) · 2.92 = 3.37.
    half = np.sqrt(4 / 3) * stats.t.ppf(0.95, 2)
    e = equivalence([20.0, 21.0, 22.0], 21.5, delta=1.0, n=1)
    assert e.interval == pytest.approx((0.5 - half, 0.5 + half), abs=1e-4)
    assert e.verdict == "not shown within ±1" and e.delta == 1.0
    assert equivalence([20.0, 21.0, 22.0], 21.5, delta=3.9, n=1).verdict == "within ±3.9"
    assert equivalence([20.0, 21.0, 22.0], 21.5, delta=3.8, n=1).verdict == "not shown within ±3.8"


def test_equivalence_interval_of_a_best_of_five_against_simulation():
    runs = np.array([30.0, 31.0, 30.5, 29.5, 31.5])
    draws = _pivot(5, 5)
    gap, s = 31.0 - runs.mean(), runs.std(ddof=1)
    expected = (gap - s * np.quantile(draws, 0.95), gap - s * np.quantile(draws, 0.05))
    assert equivalence(runs, 31.0, 5.0, 5).interval == pytest.approx(expected, abs=0.02)


# ------------------------------------------------------------------ Holm


def test_holm_by_hand():
    # sorted 0.005·4 = 0.02, 0.01·3 = 0.03, 0.03·2 = 0.06, 0.04·1 = 0.04 -> monotone 0.06.
    assert holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    adjusted = holm([np.nan, 0.5, 0.6])  # NaN is not a test: m = 2, capped at 1
    assert np.isnan(adjusted[0]) and list(adjusted[1:]) == [1.0, 1.0]
    assert holm([0.02, 0.5]) == pytest.approx([0.04, 0.5])


def _record(method, seed, cells, classes=("car", "road", "pole", "sign")):
    """A run whose per-class IoU are `cells` (None: absent from training)."""
    iou = {c: (0.0 if v is None else v) for c, v in zip(classes, cells)}
    flags = {c: {"in_train": v is not None} for c, v in zip(classes, cells)}
    return {"method": method, "split": "toy", "seed": seed, "config_hash": "c" + method,
            "run_set": {"digest": "d" + method}, "variant": "default", "classes": list(classes),
            "iou": iou, "class_flags": flags, "eval_part": "val"}  # fmt: skip


def test_per_class_comparisons_are_one_holm_family():
    records = [_record("a", s, [90.0 + s, 10.0 + s, None, 0.0]) for s in range(5)]
    records += [_record("b", s, [80.04 + s, 10.0 + s, None, 0.0]) for s in range(5)]
    rows = per_class_pairwise(class_table(records)).set_index("class")
    # pole is ✗ and sign 0.0 in every run: neither is a test, neither counts in Holm's m.
    assert list(rows.index) == ["car", "road"]
    # m = 2. car: 90..94 against 80.0..84.0 (80.04 prints 80.0): Welch's t = 10 on Hsu's
    # 4 df, doubled by Holm; the exact Mann-Whitney (separated: 2/252) is shown, not used.
    car = rows.loc["car"]
    assert car.mean_difference == pytest.approx(10.0) and car.test == TEST_WELCH
    assert car.welch_p == pytest.approx(2 * stats.t.sf(10, 4))  # t = 10 on 4 df, by hand
    assert car.mann_whitney_p == pytest.approx(2 / 252)
    assert car.p_holm == pytest.approx(2 * car.welch_p) and car.verdict == "a better"
    road = rows.loc["road"]  # the same runs: p = 1
    assert (road.p_holm, road.verdict) == (1.0, "inconclusive")


def test_welch_decides_each_class_on_hsus_degrees_of_freedom():
    # Four runs each, four classes: car 50..53 against 40..43, t = 10 / sqrt(2 · (5/3) / 4)
    # on min(4, 4) - 1 = 3 df; the other classes equal (p = 1).
    records = [_record("a", s, [50.0 + s, 10.0 + s, 20.0 + s, 1.0 + s]) for s in range(4)]
    records += [_record("b", s, [40.0 + s, 10.0 + s, 20.0 + s, 1.0 + s]) for s in range(4)]
    rows = per_class_pairwise(class_table(records)).set_index("class")
    car = rows.loc["car"]
    assert car.test == TEST_WELCH and car.mann_whitney_p == pytest.approx(2 / 70)
    welch = 2 * stats.t.sf(10 / np.sqrt(2 * (5 / 3) / 4), 3)
    assert car.p_holm == pytest.approx(4 * welch) and car.verdict == "a better"
    assert set(rows.drop("car").verdict) == {"inconclusive"}


def test_one_seed_is_not_testable_and_says_so():
    c = compare("A", [30.0], "B", [20.0, 21.0, 22.0])
    assert c.test == "" and c.verdict == "not testable with 1 + 3 seeds"
    # Two equal runs a side: no spread, so no test (Welch divides by the spread).
    c = compare("A", [30.0, 30.0], "B", [20.0, 20.0])
    assert c.test == "" and c.verdict == "not testable: no spread"


def test_mann_whitney_is_exact_with_ties_by_enumeration():
    a, b = [1.0, 2.0, 2.0, 3.0, 5.0], [2.0, 3.0, 3.0, 4.0, 6.0]
    pooled = np.array(a + b)
    ranks = stats.rankdata(pooled)
    sums = np.array([ranks[list(c)].sum() for c in itertools.combinations(range(10), 5)])
    centre = 5 * 11 / 2
    expected = np.mean(np.abs(sums - centre) >= abs(ranks[:5].sum() - centre) - 1e-9)
    c = compare("A", a, "B", b)
    assert c.mann_whitney_p == pytest.approx(expected)
    wins = sum((x > y) + 0.5 * (x == y) for x in a for y in b)
    assert c.p_improvement == pytest.approx(wins / 25)


def _mann_whitney_by_enumeration(a, b):
    """Two-sided p of A's midrank sum over every split of the pooled runs."""
    pooled = np.concatenate([a, b])
    ranks = stats.rankdata(pooled)
    splits = itertools.combinations(range(pooled.size), len(a))
    sums = np.array([ranks[list(c)].sum() for c in splits])
    centre = len(a) * (pooled.size + 1) / 2
    return np.mean(np.abs(sums - centre) >= abs(ranks[: len(a)].sum() - centre) - 1e-9)


def test_mann_whitney_rows_of_different_tie_patterns_each_get_their_own_law():
    from harness.report.distributions import mann_whitney

    a = np.array([[1.0, 2.0, 2.0, 3.0, 5.0], [1.0, 3.0, 5.0, 7.0, 9.0], [1.0, 1.0, 1.0, 4.0, 4.0]])
    b = np.array([[2.0, 3.0, 3.0, 4.0, 6.0], [2.0, 4.0, 6.0, 8.0, 10.0], [1.0, 4.0, 4.0, 4.0, 6.0]])
    _, p = mann_whitney(a, b)
    assert p == pytest.approx([_mann_whitney_by_enumeration(x, y) for x, y in zip(a, b)])


# ------------------------------------------------------------------ one run over sequences


def test_confusion_miou_by_hand():
    cm = np.array([[4, 1], [0, 7]])  # IoU 4/(5+4-4) = 80 %, 7/(7+8-7) = 87.5 %
    assert _confusion_miou(cm, np.array([True, True])) == pytest.approx((80.0 + 87.5) / 2)
    assert _confusion_miou(cm, np.array([True, False])) == pytest.approx(40.0)  # ✗ = 0
    # A class with no truth and no prediction counts 0 too (0/0, without a warning); 2/3
    # prints 66.7.
    import warnings

    cm = np.array([[2, 1, 0], [0, 0, 0], [0, 0, 0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _confusion_miou(cm, np.array([True] * 3)) == pytest.approx(66.7 / 3)


def _scores(per_sequence):
    classes = ["car", "road"]
    flags = {c: {"in_train": True} for c in classes}
    return {"class_flags": flags, "confusion_per_sequence": per_sequence}, classes


def test_two_sequences_give_the_range_of_their_resamples():
    # Resamples: AA (1/4), AB and BA (1/2), BB (1/4). 2.5 % and 97.5 % fall in the AA and
    # BB plateaus: the interval is [mIoU(B), mIoU(A)] when A+B lies between them.
    a, b = [[4, 1], [0, 7]], [[9, 1], [1, 9]]  # A: (80 + 87.5)/2; B: 9/11, 9/11 print 81.8
    # A+B = [[13, 2], [1, 16]]: 13/16 and 16/19 print 81.3 and 84.2, mean 82.75: between.
    scores, classes = _scores({"01": a, "00": b})
    result = sequence_interval(scores, classes)
    assert result.interval == pytest.approx((81.8, (80.0 + 87.5) / 2))
    assert result.sequences == 2 and "2 sequences" in result.note


def test_five_sequences_give_the_percentile_interval_not_bcas():
    # Four good sequences G and one bad B; a resample holds Binomial(5, 1/5) copies of B:
    # P(≥ 4) = 21/3125 = 0.7 % and P(≥ 3) = 181/3125 = 5.8 %, so the 2.5 % percentile lies in
    # the plateau of three B (±0.3 % of resampling noise at 2,999 resamples), and the 97.5 %
    # one in that of none (P = 32 %). With j of 5 bad, both classes have IoU
    # (9(5 − j) + j) / (11(5 − j) + 19 j): j = 3, 21/79 = 26.6 %; j = 0, 9/11 = 81.8 %.
    # BCa (scipy's default) moves the lower end down a plateau, to j = 4: 14.9.
    good, bad = [[9, 1], [1, 9]], [[1, 9], [9, 1]]
    scores, classes = _scores({f"{i:02d}": bad if i == 2 else good for i in range(5)})
    result = sequence_interval(scores, classes)
    assert result.interval == pytest.approx((26.6, 81.8))
    assert result.sequences == 5 and result.note == "5 sequences resampled"


def test_one_sequence_says_so():
    scores, classes = _scores({"08": [[4, 1], [0, 7]]})
    result = sequence_interval(scores, classes)
    assert result.interval is None and result.note.startswith("one sequence")
    assert sequence_interval(_scores({})[0], classes).note.startswith("no per-sequence")


# ------------------------------------------------------------------ the reproduction table


def test_reproduction_row_compares_best_of_five_with_best_of_five():
    from .test_selection import _run  # the records the selection tests use

    kitti = load_reported()["per_class"]["val-semantickitti-sdata"]["classes"]
    records = [
        _run("3pnet", "no-polar", "e1", s, 25.0 + s, split="kitti_small", classes=kitti)
        for s in range(3)
    ]
    table = reproduction_rows(load_reported(), records, best_of=5, delta=1.0)
    [row] = table.rows
    assert len(row) == len(table.header) == 14
    # One ✗ among 19 classes: the runs' table mIoU are 25, 26, 27 times 18/19.
    runs = np.array([m * 18 / 19 for m in (25.0, 26.0, 27.0)])  # 23.68, 24.63, 25.58
    mean, s = runs.mean(), runs.std(ddof=1)
    draws = _pivot(3, 5)
    low, high = mean + s * np.quantile(draws, [0.025, 0.975])
    interval = [float(x) for x in row[6].strip("[]").split(", ")]
    assert interval == pytest.approx([low, high], abs=0.1)  # printed to 0.1, and the MC error
    # Tab. 5 row 4 reports 26.2: inside; too low is tested by rank (P(J ≥ 3) = 1/56 < 2.5 %,
    # flagged below the lowest run), too high by the normal predictive.
    assert row[8] == "consistent with best of 5 (low: rank; high: normal predictive)"
    assert row[9].startswith(f"[{runs[0]:.1f}, ")
    # TOST: gap 26.2 − x̄ = 1.57, minus s times the pivot's 95 % and 5 % quantiles.
    gap = 26.2 - mean
    tost = gap - s * np.quantile(draws, [0.95, 0.05])
    assert row[12].startswith("not shown within ±1 [")
    wide = reproduction_rows(load_reported(), records, best_of=5, delta=8.0).rows[0]
    assert wide[12] == f"within ±8 [{tost[0]:+.1f}, {tost[1]:+.1f}]"
    assert row[13].startswith("no per-sequence matrices")


# ------------------------------------------------------------------ the paper's own numbers


def _table(rows):
    return {"per_class": {"t1": {"rows": rows}}}


def test_printed_miou_against_its_cells_within_rounding():
    rows = [
        {"method": "exact", "miou": 10.0, "iou": [10.0, 20.0, None]},
        {"method": "rounded", "miou": 10.1, "iou": [10.0, 20.1, None]},  # mean 10.033
        {"method": "boundary", "miou": 10.2, "iou": [10.0, 20.3, 0.0]},  # 0.1 away: allowed
        {"method": "off", "miou": 10.3, "iou": [10.0, 20.3, 0.0]},  # 0.2 away
        {"method": "nanmean", "miou": 30.0, "iou": [30.0, None, None]},  # ✗ taken as absent
        {"method": "just over", "miou": 10.2, "iou": [10.0, 20.0, 0.3]},  # 10.1 + 0.1 + 0.0
    ]
    found = miou_mismatches(_table(rows))
    assert [(f.row, f.printed, round(f.expected, 4)) for f in found] == [
        ("off", 10.3, 10.1), ("nanmean", 30.0, 10.0),
    ]  # fmt: skip


def test_one_setup_in_two_tables():
    reported = {
        "per_class": {"t1": {"rows": [{"method": "A", "miou": 25.0, "iou": [25.0]},
                                      {"method": "B", "miou": 26.0, "iou": [26.0]}]}},
        "ablation-study": {"rows": [{"miou": 25.0}, {"miou": 26.1}]},
        "augmentation_comparison": {"rows": [
            {"method": "A", "full_pc": True, "baseline": 25.3, "cutmix": 26.0},
            {"method": "A", "full_pc": False, "baseline": 25.0, "cutmix": 26.0}]},
    }  # fmt: skip
    groups = [
        (("t1", "A"), ("ablation-study", 0), ("augmentation_comparison", ("A", False, "baseline"))),
        (("t1", "B"), ("ablation-study", 1)),
        (("t1", "A"), ("augmentation_comparison", ("A", True, "baseline"))),
        (("t1", "missing"), ("ablation-study", 7)),  # rows a table does not have: no finding
    ]
    found = cross_table_mismatches(reported, groups)
    assert [(f.table, f.row, f.printed, f.expected) for f in found] == [
        ("ablation-study", "row 2", 26.1, 26.0),
        ("augmentation_comparison", "A (full PC, baseline)", 25.3, 25.0),
    ]


def test_the_papers_flagged_rows():
    # Summed by hand from ../shared/reference/3pnet-paper.tex (Tab. 2 and 4, 14 classes):
    # 2DPASS* val 479.5 / 14 = 34.25, WaffleIron val 479.9 / 14 = 34.28, Cylinder3D on the
    # PandaSet test set 843.9 / 14 = 60.28; Tab. 6's baselines against Tab. 1.
    found = [(f.table, f.row, f.printed, round(f.expected, 2)) for f in check(load_reported())]
    assert found == [
        ("pandaset-smalldata", "2DPASS* [validation]", 33.5, 34.25),
        ("pandaset-smalldata", "WaffleIron [validation]", 34.4, 34.28),
        ("test-pandaset", "Cylinder3D", 61.1, 60.28),
        ("augmentation_comparison", "Cylinder3D (full PC, baseline)", 24.3, 23.7),
        ("augmentation_comparison", "3PNet (Our) (full PC, baseline)", 26.5, 26.8),
    ]


def test_tables_check_prints_the_rows_and_fails(capsys):
    assert main(["tables", "--reported", "--check"]) == 1
    out = capsys.readouterr().out
    flagged = [line for line in out.splitlines() if line.startswith("✗ ")]
    assert len(flagged) == 5 and "test-pandaset, Cylinder3D: printed mIoU 61.1" in out


def test_the_comparison_sign_prints_in_latex():
    from harness.report.escape import latex

    assert latex("P(best of 5 ≥ paper) ≤ 1") == "P(best of 5 $\\geq$ paper) $\\leq$ 1"


def test_one_seed_row_has_every_column_and_says_why():
    from .test_selection import _run

    kitti = load_reported()["per_class"]["val-semantickitti-sdata"]["classes"]
    records = [_run("3pnet", "no-polar", "e1", 0, 25.0, split="kitti_small", classes=kitti)]
    table = reproduction_rows(load_reported(), records)
    [row] = table.rows
    assert len(row) == len(table.header) == 14
    assert row[6:13] == [
        "",
        "–",
        "1 seed cannot tell (none)",
        "[–, –]",
        "–",
        "–",
        "too few seeds (1 < 3)",
    ]


def test_a_plan_says_its_best_of_n():
    from harness.errors import ConfigError
    from harness.report.plan import load_plan, parse_plan

    assert load_plan("paper")["ablation-study"].best_of == 5
    text = "best_of: {}\ntables:\n  t:\n    kind: runs\n    split: toy\n    rows: [{{method: 3pnet}}]\n"
    assert parse_plan(text.format(3), "p.yaml", "p")["t"].best_of == 3
    with pytest.raises(ConfigError, match="best_of.*at least 1, got 0"):
        parse_plan(text.format(0), "p.yaml", "p")


@pytest.mark.parametrize("command", ["tables", "report"])
def test_best_of_and_delta_reach_the_reproduction_table(command, tmp_path):
    from .test_faults import _stored
    from .test_tables import _record

    results = tmp_path / "results"
    for seed, miou in enumerate((40.0, 41.0)):
        _stored(results, _record("3pnet", miou, 95.0, seed=seed))
    out = tmp_path / "out"
    argv = [command, "--results", str(results), "--out", str(out), "--best-of", "3"]
    assert main(argv + ["--delta", "0.5"]) == 0
    folder = out if command == "tables" else out / "tables"
    header = (folder / "reproduction.md").read_text().splitlines()[0]
    assert "best of 3 \\[95 % predictive\\]" in header and "TOST ±0.5" in header
    assert (
        "test-pandaset, Cylinder3D: printed mIoU 61.1" in (folder / "reproduction.md").read_text()
    )


def test_the_summary_gives_the_best_runs_interval_over_sequences(tmp_path):
    from harness.report.summary import write_report

    from .test_selection import CLASSES, _run

    k = len(CLASSES)  # the first class is a ✗
    a = 10 * np.eye(k, dtype=int)  # every class found: IoU 100, mIoU 13·100/14 = 92.86
    b = a.copy()
    b[:, 0] += 10  # each class half missed into the ✗ class: IoU 10/20, mIoU 13·50/14 = 46.43
    # A + B: 20/30 per class prints 66.7, mIoU 61.9, between the two ends.
    records = [_run("3pnet", "default", "f1", s, 30.0 + s) for s in range(2)]
    for r in records:
        r["parts"]["val"]["confusion_per_sequence"] = {"s1": a.tolist(), "s2": b.tolist()}
    summary = write_report(tmp_path, records).read_text()
    assert "| [46.4, 92.9] (2 sequences resampled) |" in summary
