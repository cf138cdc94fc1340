"""Issue 35 item 7: every verdict function against a known truth, by simulation.

Under the null (every run from one distribution) no verdict says "better", "below", "above"
or "within" more often than its nominal level α plus three Monte-Carlo standard errors, for
k = 2, 5 and 10 seeds; under a large effect each finds it in most trials (floors stated per
test). The simulations are vectorised: the verdict functions' own primitives over thousands of
trials at once, each checked against the scalar function on a few trials. docs/concepts.md
prints the rates (benchmarks/verdict_calibration.py measures them)."""

import numpy as np
import pytest

from harness.report.distributions import mann_whitney, welch_p
from harness.report.stats import (
    ALPHA,
    TEST_BEST_RANK,
    TEST_RANK,
    best_of_n,
    best_of_n_edges,
    compare,
    equivalence,
    equivalence_interval,
    holm,
    verdict_test,
)

TRIALS = 4000
SEEDS = (2, 5, 10)
N = 5  # the paper's best of N
CLASSES = 13  # pandaset_002's trained classes
METHODS = 7  # the committed table's methods: 21 pairs


def bound(trials: int = TRIALS) -> float:
    """α plus three Monte-Carlo standard errors of a rate α over `trials`."""
    return ALPHA + 3 * np.sqrt(ALPHA * (1 - ALPHA) / trials)


def rng(*key: int) -> np.random.Generator:
    return np.random.default_rng([35, *key])


def flagged_best_of_n(k: int, shift: float, trials: int = TRIALS, seed: int = 0) -> np.ndarray:
    """Per trial: is a reported best of N (its runs shifted by `shift` σ) flagged against k
    harness runs of the same normal."""
    r = rng(1, k, seed)
    harness = r.normal(size=(trials, k))
    reported = r.normal(size=(trials, N)).max(axis=1) + shift
    low, high, _ = best_of_n_edges(harness, N)
    return (reported < low) | (reported > high)


def pair_p(a: np.ndarray, b: np.ndarray, family: int) -> np.ndarray:
    """The p-value `compare` uses: its test chosen at α / family, over the last axis."""
    test = verdict_test(a.shape[-1], b.shape[-1], ALPHA / family)
    return mann_whitney(a, b)[1] if test == TEST_RANK else welch_p(a, b)


@pytest.mark.parametrize("k", SEEDS)
def test_best_of_n_keeps_its_level_when_the_paper_is_one_of_us(k):
    assert flagged_best_of_n(k, 0.0).mean() <= bound()


def test_best_of_n_finds_a_large_gap():
    # A reported best 4 σ above (below) what the harness's best of 5 gives, 10 seeds.
    assert flagged_best_of_n(10, 4.0, 2000).mean() >= 0.8
    assert flagged_best_of_n(10, -4.0, 2000).mean() >= 0.95


def test_best_of_n_edges_are_the_scalar_verdicts():
    r = rng(2)
    for k in SEEDS:
        runs = r.normal(30, 2, size=(20, k))
        reported = r.normal(30, 2, size=(20, N)).max(axis=1) + r.choice([-6, 0, 6], 20)
        low, high, _ = best_of_n_edges(runs, N)
        for i in range(20):
            verdict = best_of_n(runs[i], reported[i], N).verdict
            flagged = "below" in verdict or "above" in verdict
            assert flagged == bool(reported[i] < low[i] or reported[i] > high[i])


@pytest.mark.parametrize("k", SEEDS)
def test_one_pair_keeps_its_level(k):
    r = rng(3, k)
    a, b = r.normal(size=(2, TRIALS, k))
    assert (pair_p(a, b, 1) < ALPHA).mean() <= bound()


@pytest.mark.parametrize("k", SEEDS)
def test_a_tables_pairs_keep_the_family_wise_level(k):
    r = rng(4, k)
    runs = r.normal(size=(TRIALS // 4, METHODS, k))
    i, j = np.triu_indices(METHODS, 1)
    p = pair_p(runs[:, i], runs[:, j], i.size)
    any_better = (holm(p) < ALPHA).any(axis=1)
    assert any_better.mean() <= bound(TRIALS // 4)


def test_a_large_difference_between_two_of_seven_methods_is_found():
    r = rng(5)
    runs = r.normal(size=(1000, METHODS, 5))
    runs[:, 0] += 4.0
    i, j = np.triu_indices(METHODS, 1)
    found = holm(pair_p(runs[:, i], runs[:, j], i.size))[:, : METHODS - 1] < ALPHA
    assert found.any(axis=1).mean() >= 0.8


@pytest.mark.parametrize("k", SEEDS)
def test_per_class_keeps_the_family_wise_level(k):
    r = rng(6, k)
    a, b = r.normal(size=(2, TRIALS // 4, CLASSES, k))
    p = pair_p(a, b, CLASSES)
    assert (holm(p) < ALPHA).any(axis=1).mean() <= bound(TRIALS // 4)


@pytest.mark.parametrize("k, floor", [(5, 0.9), (10, 0.99)])
def test_four_standard_deviations_in_every_class_are_found(k, floor):
    r = rng(7, k)
    a, b = r.normal(size=(2, 1000, CLASSES, k))
    found = (holm(pair_p(a + 4.0, b, CLASSES)) < ALPHA).any(axis=1)
    assert found.mean() >= floor


def test_pair_p_is_what_compare_uses():
    r = rng(8)
    for k, family in ((2, 1), (5, 1), (5, 21), (10, 273)):
        a, b = r.normal(size=(2, k))
        c = compare("A", a, "B", b, family=family)
        assert c.p == pytest.approx(float(pair_p(a, b, family)))


@pytest.mark.parametrize("k", (3, 5, 10))
@pytest.mark.parametrize("spread", (0.25, 1.0))
def test_equivalence_keeps_its_level_at_the_margin(k, spread):
    # The paper's runs 1 point (= δ) above the harness's: "within ±1" is the false claim.
    r = rng(9, k, int(4 * spread))
    harness = r.normal(scale=spread, size=(TRIALS, k))
    reported = r.normal(scale=spread, size=(TRIALS, N)).max(axis=1) + 1.0
    low, high = equivalence_interval(harness, reported, N)
    assert ((-1.0 <= low) & (high <= 1.0)).mean() <= bound()


def test_equivalence_is_shown_for_a_small_spread():
    r = rng(10)
    harness = r.normal(scale=0.1, size=(1000, 5))
    reported = r.normal(scale=0.1, size=(1000, N)).max(axis=1)
    low, high = equivalence_interval(harness, reported, N)
    assert ((-1.0 <= low) & (high <= 1.0)).mean() >= 0.95
    assert equivalence(harness[0], reported[0], 1.0, N).interval == pytest.approx((low[0], high[0]))


def test_vectorised_welch_and_mann_whitney_are_scipys_row_by_row():
    from scipy import stats

    r = rng(11)
    a, b = r.normal(size=(6, 4)), r.normal(size=(6, 5)) + 1.0  # no ties: scipy's exact is right
    welch, (u, mw) = welch_p(a, b), mann_whitney(a, b)
    for i in range(6):
        assert welch[i] == pytest.approx(stats.ttest_ind(a[i], b[i], equal_var=False).pvalue)
        exact = stats.mannwhitneyu(a[i], b[i], method="exact")
        assert (u[i], mw[i]) == pytest.approx((exact.statistic, exact.pvalue))
    assert welch_p(a[:, :1], b).shape == (6,) and np.isnan(welch_p(a[:, :1], b)).all()
    assert np.isnan(welch_p(np.ones((2, 3)), np.ones((2, 3)))).all()  # no spread: no test


@pytest.mark.parametrize("k, family", [(5, 1), (5, 21), (3, 1)])
def test_the_detectable_difference_has_80_percent_power(k, family):
    from harness.report.stats import detectable

    # Two runs sets of pooled std 1 exactly: the detectable difference is in units of σ.
    base = np.linspace(-1, 1, k)
    base /= base.std(ddof=1)
    d = detectable(base, base, family)["detectable_difference"]
    r = rng(12, k, family)
    a, b = r.normal(size=(2, 20000, k))
    from scipy import stats

    t = stats.ttest_ind(a + d, b, axis=1).pvalue  # the equal-spread t-test the power is of
    assert (t < ALPHA / family).mean() == pytest.approx(0.8, abs=3 * np.sqrt(0.16 / 20000))


def test_the_seeds_for_one_point_are_the_fewest_with_80_percent_power():
    from scipy import stats

    from harness.report.stats import detectable

    a, b = np.array([0.0, 2.0]), np.array([10.0, 12.0, 14.0])  # pooled var (2 + 2·4) / 3
    spread = np.sqrt(10 / 3)
    seeds = detectable(a, b)["seeds_for_1"]

    def power(n: int) -> float:  # the noncentral t of n + n runs, difference 1, by simulation
        x = rng(13, n).normal(scale=spread, size=(2, 20000, n))
        return (stats.ttest_ind(x[0] + 1.0, x[1], axis=1).pvalue < ALPHA).mean()

    assert power(seeds) >= 0.8 - 0.01 and power(seeds - 1) <= 0.8 + 0.01
    assert seeds == pytest.approx(2 * (1.96 + 0.84) ** 2 * spread**2, abs=2)  # normal approx.
    one = detectable([1.0], b)
    assert np.isnan(one["detectable_difference"]) and np.isnan(one["seeds_for_1"])
    assert detectable(a * 100, b * 100)["seeds_for_1"] == 201  # past the search: MAX_SEEDS + 1


def test_the_best_of_n_power_columns_by_simulation():
    # Runs of std 0.25: 1 mIoU is a 4 σ shift. At the seeds the row names, the verdict finds a
    # paper best of 5 shifted 4 σ up in ≥ 80 % of trials (the high side is the normal
    # predictive's for k ≤ 39 N, the test the power columns are of); one seed fewer, it does not.
    runs = np.linspace(-1, 1, 5)
    runs *= 0.25 / runs.std(ddof=1)
    row = best_of_n(runs, 0.0, N)
    seeds, se = row.seeds_for_1, 3 * np.sqrt(0.16 / 8000)
    assert 2 < seeds < 40
    assert flagged_best_of_n(seeds, 4.0, 8000, seed=3).mean() >= 0.8 - se
    weaker = min(flagged_best_of_n(seeds - 1, 4.0, 8000, seed=4).mean(),
                 _flagged_low_by_predictive(seeds - 1, 8000))  # fmt: skip
    assert weaker <= 0.8 + se
    # The shifts the row quotes at k = 5, in mIoU: up, by simulation of the same verdict.
    up = row.detectable[1] / 0.25
    assert flagged_best_of_n(5, up, 8000, seed=5).mean() == pytest.approx(0.8, abs=se)


def _flagged_low_by_predictive(k: int, trials: int) -> float:
    """Share of trials the normal predictive's low edge flags a best of N shifted 4 σ down."""
    from harness.report.distributions import predictive_quantile

    r = rng(14, k)
    harness = r.normal(size=(trials, k))
    reported = r.normal(size=(trials, N)).max(axis=1) - 4.0
    edge = harness.mean(axis=1) + harness.std(axis=1, ddof=1) * predictive_quantile(ALPHA / 2, k, N)
    return float((reported < edge).mean())


def test_no_spread_detects_nothing_and_needs_no_seeds_it_cannot_name():
    from harness.report.stats import detectable

    # Every run of both equal (e.g. a class every run prints 0.0 on, or rounded cells): a
    # difference in units of a zero spread is no difference, not "0 mIoU detectable with 2
    # seeds" (the t-test's σ-multiple times 0).
    for a, b in (([1.0] * 3, [1.0] * 3), ([2.0] * 4, [1.0] * 4)):
        power = detectable(a, b, 21)
        assert np.isnan(power["detectable_difference"]) and np.isnan(power["seeds_for_1"])
    # One side with a spread is a spread: a number again.
    assert detectable([1.0, 1.0, 1.0], [0.0, 1.0, 2.0])["detectable_difference"] > 0


@pytest.mark.parametrize("k, family", [(4, 1), (5, 1), (5, 21)])
def test_the_verdicts_own_test_has_less_power_than_quoted(k, family):
    # The quoted detectable difference is the equal-spread t-test's; the verdict's test (exact
    # Mann-Whitney at 4 + 4 and 5 + 5, Welch at 5 + 5 and α/21) finds it less often: the column
    # is a lower bound on the difference the verdict needs (docs/concepts.md, Power).
    from harness.report.stats import detectable

    base = np.linspace(-1, 1, k)
    base /= base.std(ddof=1)
    d = detectable(base, base, family)["detectable_difference"]
    a, b = rng(15, k, family).normal(size=(2, TRIALS, k))
    power = (pair_p(a + d, b, family) < ALPHA / family).mean()
    assert 0.55 < power < 0.8 - 3 * np.sqrt(0.16 / TRIALS)


def test_a_rank_share_of_exactly_half_alpha_is_not_below_it():
    from harness.report.distributions import rank_at_least

    # 39 runs against one: P(all 39 above it) = 1/40 = α/2 exactly; the rank test may take a
    # side only where its share is below α/2 (k > 39 N, harness/report/stats.py), so at
    # k = 39, N = 1 both sides are the normal predictive's, at k = 40 both are by rank.
    assert rank_at_least(39, 39, 1) == ALPHA / 2 and rank_at_least(1, 39, 1) == 39 / 40
    runs = np.linspace(0.0, 1.0, 39)
    assert best_of_n_edges(runs, 1)[2] == ("normal predictive", "normal predictive")
    assert best_of_n_edges(np.linspace(0.0, 1.0, 40), 1)[2] == (TEST_BEST_RANK, TEST_BEST_RANK)


def test_a_table_of_the_committed_spreads_keeps_the_family_wise_level():
    # Under the null of equal means with the committed real-data spreads (docs/real-data.md,
    # 5 seeds a method, 21 pairs): Welch decides at α/21 and is liberal in the tail when spreads
    # differ, but Holm over the table still keeps 5 % (docs/concepts.md, the tests).
    spreads = np.array([1.1, 3.4, 0.8, 0.5, 1.0, 2.6, 0.7])
    runs = rng(16).normal(size=(TRIALS, METHODS, 5)) * spreads[:, None]
    i, j = np.triu_indices(METHODS, 1)
    assert (holm(pair_p(runs[:, i], runs[:, j], i.size)) < ALPHA).any(axis=1).mean() <= bound()


def test_welch_is_liberal_in_the_tail_when_spreads_differ():
    # The limit docs/concepts.md states: at 3 + 3 seeds, spreads 1 and 10, α/21, Welch's
    # Satterthwaite df reject a true null about 2.8 times as often as nominal.
    a, b = rng(17).normal(size=(2, 100000, 3))
    level = ALPHA / 21
    rate = (welch_p(a, 10 * b) < level).mean() / level
    assert 2.2 < rate < 3.4
