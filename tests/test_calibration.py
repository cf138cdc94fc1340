"""Issue 35 item 7: every verdict function against a known truth, by simulation.

Under the null (equal means; for the tests between methods, spreads equal or 5× and 10×
apart) no verdict says "better", "below", "above" or "within" more often than its nominal
level α plus three Monte-Carlo standard errors, for k = 2, 5 and 10 seeds; under a large
effect each finds it in most trials (floors stated per test). The simulations are vectorised:
the verdict functions' own primitives over thousands of trials at once, each checked against
the scalar function on a few trials. docs/concepts.md prints the rates
(benchmarks/verdict_calibration.py measures them)."""

import numpy as np
import pytest
from scipy import stats

from harness.report.distributions import (
    predictive_detectable,
    rank_at_least,
    rank_power,
    welch_p,
    welch_power,
)
from harness.report.stats import (
    ALPHA,
    TEST_BEST_RANK,
    TEST_WELCH,
    best_of_n,
    best_of_n_edges,
    compare,
    detectable,
    equivalence,
    equivalence_interval,
    holm,
    side_detectable,
)

TRIALS = 4000
SEEDS = (2, 5, 10)
RATIOS = (1, 5, 10)  # the ratio of two run sets' spreads (2DPASS* 0.3 against 3PNet 2.2: 7×)
N = 5  # the paper's best of N
CLASSES = 13  # pandaset_002's trained classes
METHODS = 7  # the committed table's methods: 21 pairs


def bound(trials: int = TRIALS) -> float:
    """α plus three Monte-Carlo standard errors of a rate α over `trials`."""
    return ALPHA + 3 * np.sqrt(ALPHA * (1 - ALPHA) / trials)


def rng(*key: int) -> np.random.Generator:
    return np.random.default_rng([35, *key])


def flagged_best_of_n(
    k: int, shift: float, trials: int = TRIALS, seed: int = 0, scale: float = 1.0
) -> np.ndarray:
    """Per trial: is a reported best of N (its runs shifted by `shift` σ) flagged against k
    harness runs of the same normal (σ = `scale`)."""
    r = rng(1, k, seed)
    harness = scale * r.normal(size=(trials, k))
    reported = scale * (r.normal(size=(trials, N)).max(axis=1) + shift)
    low, high, _ = best_of_n_edges(harness, N)
    return (reported < low) | (reported > high)


def pair_p(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The p-value `compare` decides by (Welch, Hsu's df), over the last axis."""
    return welch_p(a, b)


def spreads(ratio: float, count: int) -> np.ndarray:
    """`count` spreads from 1 to `ratio`, evenly on a log scale."""
    return np.geomspace(1.0, ratio, count)


# --- Best of N --------------------------------------------------------------------------------


@pytest.mark.parametrize("k", SEEDS)
@pytest.mark.parametrize("scale", RATIOS)
def test_best_of_n_keeps_its_level_when_the_paper_is_one_of_us(k, scale):
    # The paper's runs and the harness's from one normal of spread 1, 5 or 10. (Spreads that
    # differ between the paper and the harness are not this verdict's null: a wider paper
    # spread gives a higher best of N, which "below" rightly reports.)
    assert flagged_best_of_n(k, 0.0, scale=scale).mean() <= bound()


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


def test_rows_of_one_run_each_get_one_open_edge_per_row():
    # One run a row: no spread, so neither side can be tested in any row (k = 1 < 40 N rules
    # out the rank test): an edge of ±inf per row, one per row as for any k.
    low, high, tests = best_of_n_edges(np.array([[30.0], [31.0], [32.0]]), N)
    assert low.shape == high.shape == (3,) and tests == ("", "")
    assert np.all(low == -np.inf) and np.all(high == np.inf)


# --- Between methods: one pair, a table's pairs, class by class ------------------------------


@pytest.mark.parametrize("k", SEEDS)
@pytest.mark.parametrize("ratio", RATIOS)
def test_one_pair_keeps_its_level(k, ratio):
    a, b = rng(3, k, ratio).normal(size=(2, TRIALS, k))
    assert (pair_p(a, ratio * b) < ALPHA).mean() <= bound()


@pytest.mark.parametrize(
    "n_a, n_b, ratio", [(3, 3, 10), (2, 5, 5), (5, 2, 5), (5, 5, 10), (10, 10, 10), (2, 2, 10)]
)
def test_one_pair_keeps_its_level_far_in_the_tail(n_a, n_b, ratio):
    # At α/21, where Satterthwaite's df rejected 2.8× (3 + 3, ratio 10) and 15× (2 + 5, the
    # 2-run side spreading 5× more) as often as nominal. A spread ratio on the smaller side is
    # Hsu's worst case.
    trials, level = 100000, ALPHA / 21
    r = rng(17, n_a, n_b, ratio)
    a, b = ratio * r.normal(size=(trials, n_a)), r.normal(size=(trials, n_b))
    rate = (pair_p(a, b) < level).mean()
    assert rate <= level + 3 * np.sqrt(level * (1 - level) / trials)


@pytest.mark.parametrize("k", SEEDS)
@pytest.mark.parametrize("ratio", RATIOS)
def test_a_tables_pairs_keep_the_family_wise_level(k, ratio):
    runs = (
        rng(4, k, ratio).normal(size=(TRIALS // 4, METHODS, k)) * spreads(ratio, METHODS)[:, None]
    )
    i, j = np.triu_indices(METHODS, 1)
    any_better = (holm(pair_p(runs[:, i], runs[:, j])) < ALPHA).any(axis=1)
    assert any_better.mean() <= bound(TRIALS // 4)


@pytest.mark.parametrize("k, effect, floor", [(5, 6.0, 0.8), (10, 4.0, 0.99)])
@pytest.mark.parametrize("ratio", RATIOS)
def test_a_large_difference_between_two_of_seven_methods_is_found(k, effect, floor, ratio):
    # Method 0 `effect` times the largest spread above six others; a pair of them found.
    scale = spreads(ratio, METHODS)
    runs = rng(5, k, ratio).normal(size=(1000, METHODS, k)) * scale[:, None]
    runs[:, 0] += effect * ratio
    i, j = np.triu_indices(METHODS, 1)
    found = holm(pair_p(runs[:, i], runs[:, j]))[:, : METHODS - 1] < ALPHA
    assert found.any(axis=1).mean() >= floor


@pytest.mark.parametrize("k", SEEDS)
@pytest.mark.parametrize("ratio", RATIOS)
def test_per_class_keeps_the_family_wise_level(k, ratio):
    a, b = rng(6, k, ratio).normal(size=(2, TRIALS // 4, CLASSES, k))
    p = pair_p(a, ratio * b)
    assert (holm(p) < ALPHA).any(axis=1).mean() <= bound(TRIALS // 4)


@pytest.mark.parametrize("k, floor", [(5, 0.9), (10, 0.99)])
@pytest.mark.parametrize("ratio", RATIOS)
def test_four_standard_deviations_in_every_class_are_found(k, floor, ratio):
    # B's spread `ratio` times A's, the difference 4 times the larger.
    a, b = rng(7, k, ratio).normal(size=(2, 1000, CLASSES, k))
    found = (holm(pair_p(a + 4.0 * ratio, ratio * b)) < ALPHA).any(axis=1)
    assert found.mean() >= floor


def test_pair_p_is_what_compare_uses():
    r = rng(8)
    for k, family, ratio in ((2, 1, 1), (5, 1, 5), (5, 21, 10), (10, 273, 1), (3, 1, 10)):
        a, b = r.normal(size=(2, k))
        c = compare("A", a, "B", ratio * b, family=family)
        assert c.test == TEST_WELCH and c.p == pytest.approx(float(pair_p(a, ratio * b)))
        assert (c.verdict != "inconclusive") == bool(c.p * family < ALPHA)


# --- Equivalence ------------------------------------------------------------------------------


@pytest.mark.parametrize("k", (3, 5, 10))
@pytest.mark.parametrize("spread", (0.25, 1.0, 5.0, 10.0))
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


def test_vectorised_welch_and_mann_whitney_are_closed_forms_and_scipy_row_by_row():
    from harness.report.distributions import mann_whitney

    r = rng(11)
    a, b = r.normal(size=(6, 4)), 3 * r.normal(size=(6, 5)) + 1.0  # no ties: scipy's exact is right
    welch, (u, mw) = welch_p(a, b), mann_whitney(a, b)
    for i in range(6):
        t = (a[i].mean() - b[i].mean()) / np.sqrt(a[i].var(ddof=1) / 4 + b[i].var(ddof=1) / 5)
        assert welch[i] == pytest.approx(2 * stats.t.sf(abs(t), 3))  # Hsu: min(4, 5) - 1
        exact = stats.mannwhitneyu(a[i], b[i], method="exact")
        assert (u[i], mw[i]) == pytest.approx((exact.statistic, exact.pvalue))
    assert welch_p(a[:, :1], b).shape == (6,) and np.isnan(welch_p(a[:, :1], b)).all()
    assert np.isnan(welch_p(np.ones((2, 3)), np.ones((2, 3)))).all()  # no spread: no test


def test_welch_rows_broadcast_alike_with_one_run_or_with_two():
    # Leading axes broadcast as in numpy: (4, 1) rows against (1, 3) give a (4, 3) table, of
    # NaN where a side has one run (no test), of p-values where each has two.
    b = rng(14).normal(size=(1, 3, 5))
    assert welch_p(np.zeros((4, 1, 2)) + [0.0, 1.0], b).shape == (4, 3)
    one = welch_p(np.zeros((4, 1, 1)), b)
    assert one.shape == (4, 3) and np.isnan(one).all()


def test_no_spread_gives_nan_without_a_floating_point_warning():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # 0/0 (equal means) and 1/0 (different means)
        p = welch_p(np.array([[2.0, 2.0], [3.0, 3.0]]), np.array([[2.0, 2.0], [2.0, 2.0]]))
    assert np.isnan(p).all()


# --- Power: the columns are the deciding test's ------------------------------------------------


@pytest.mark.parametrize("n, alpha", [(2, 0.05), (3, 0.05 / 13), (5, 0.05 / 21), (10, 0.05)])
def test_welch_power_at_equal_spreads_is_the_noncentral_t(n, alpha):
    # n + n runs of one spread: S² = (U_A + U_B) / 2 is χ² on 2(n − 1) df over its df, so the
    # statistic is a noncentral t on 2(n − 1) df, tested against Hsu's t on n − 1.
    edge = stats.t.isf(alpha / 2, n - 1)
    for shift in (1.0, 4.0, 9.0):
        closed = stats.nct.sf(edge, 2 * (n - 1), shift) + stats.nct.cdf(-edge, 2 * (n - 1), shift)
        assert welch_power(shift, 0.5, n, n, alpha) == pytest.approx(closed, abs=1e-5)


def _exact_spread(k: int, std: float) -> np.ndarray:
    """k runs of sample std exactly `std`."""
    base = np.linspace(-1, 1, k)
    return base * std / base.std(ddof=1)


@pytest.mark.parametrize(
    "n_a, n_b, ratio, family",
    [(5, 5, 1, 1), (5, 5, 5, 21), (3, 3, 10, 1), (2, 5, 5, 1), (10, 4, 1, 13)],
)
def test_the_detectable_difference_has_80_percent_power(n_a, n_b, ratio, family):
    # By simulation of the verdict's own test at the spreads the runs show (σ_A = 1, σ_B = ratio).
    d = detectable(_exact_spread(n_a, 1.0), _exact_spread(n_b, ratio), family)[
        "detectable_difference"
    ]
    trials = 20000
    r = rng(12, n_a, n_b, ratio, family)
    a, b = r.normal(size=(trials, n_a)) + d, ratio * r.normal(size=(trials, n_b))
    power = (pair_p(a, b) < ALPHA / family).mean()
    assert power == pytest.approx(0.8, abs=3 * np.sqrt(0.16 / trials))


def test_the_seeds_for_one_point_are_the_fewest_with_80_percent_power():
    # Equal spreads, so the power at n + n seeds is the noncentral t of the test above.
    spread = 1.5
    seeds = detectable(_exact_spread(3, spread), _exact_spread(4, spread))["seeds_for_1"]

    def power(n: int) -> float:
        edge, nc = stats.t.isf(ALPHA / 2, n - 1), 1.0 / (spread * np.sqrt(2 / n))
        return stats.nct.sf(edge, 2 * (n - 1), nc) + stats.nct.cdf(-edge, 2 * (n - 1), nc)

    assert power(seeds) >= 0.8 > power(seeds - 1)
    assert seeds == pytest.approx(2 * (1.96 + 0.84) ** 2 * spread**2, abs=3)  # normal approx.
    # Unequal spreads: by simulation at n + n with the two spreads the runs show.
    a, b = _exact_spread(5, 0.5), _exact_spread(5, 2.5)
    seeds = detectable(a, b)["seeds_for_1"]
    x = rng(13).normal(size=(2, 20000, seeds))
    found = (pair_p(0.5 * x[0] + 1.0, 2.5 * x[1]) < ALPHA).mean()
    assert found == pytest.approx(0.8, abs=0.04)  # the fewest: at most one seed's step above
    one = detectable([1.0], b)
    assert np.isnan(one["detectable_difference"]) and np.isnan(one["seeds_for_1"])
    assert detectable(a * 100, b * 100)["seeds_for_1"] == 201  # past the search: MAX_SEEDS + 1


@pytest.mark.parametrize("k", (3, 5, 10))
def test_rank_power_under_the_null_is_the_rank_law(k):
    # No shift: P(at least j of k above the best of N) = C(k, j) / C(k + N, j), a closed form.
    for j in range(1, k + 1):
        assert rank_power(0.0, k, N, j, False) == pytest.approx(rank_at_least(j, k, N), abs=1e-6)
        if j < k:
            assert rank_power(0.0, k, N, j, True) == pytest.approx(
                1 - rank_at_least(j + 1, k, N), abs=1e-6
            )


def test_the_best_of_n_power_columns_by_simulation():
    # At k = 5 and N = 5 the low side is the rank test's, the high side the normal predictive's;
    # each quoted shift is found in 80 % of trials by the verdict itself.
    runs = _exact_spread(5, 0.25)
    row = best_of_n(runs, 0.0, N)
    assert row.tests == (TEST_BEST_RANK, "normal predictive")
    se = 3 * np.sqrt(0.16 / 8000)
    down, up = (shift / 0.25 for shift in row.detectable)
    assert flagged_best_of_n(5, up, 8000, seed=5).mean() == pytest.approx(0.8, abs=se)
    assert flagged_best_of_n(5, -down, 8000, seed=6).mean() == pytest.approx(0.8, abs=se)
    # The seeds for 1 mIoU (a 4 σ shift both ways): enough there, not one seed fewer.
    seeds = row.seeds_for_1
    assert 2 < seeds < 40
    both = [min(flagged_best_of_n(m, 4.0, 8000, seed=7).mean(),
                flagged_best_of_n(m, -4.0, 8000, seed=8).mean()) for m in (seeds - 1, seeds)]  # fmt: skip
    assert both[1] >= 0.8 - se and both[0] <= 0.8 + se


def test_eighty_seeds_find_one_point_both_ways_at_a_spread_of_046():
    # 1 mIoU is 2.17 σ at s = 0.46; the verdict at 80 seeds (rank below, normal predictive
    # above) finds it both ways in more than 80 % of trials.
    shift, se = 1 / 0.46, 3 * np.sqrt(0.16 / 8000)
    assert flagged_best_of_n(80, shift, 8000, seed=9).mean() >= 0.8 + se
    assert flagged_best_of_n(80, -shift, 8000, seed=10).mean() >= 0.8 + se


def test_the_seeds_for_one_point_of_a_best_of_n_are_the_fewest_that_find_it():
    # 80 seeds suffice at s = 0.46 (the test above), though 200 do not: past k = 39 N = 195
    # the high side is the rank test's, which needs 2.23 σ at 200 seeds, where the normal
    # predictive needed 2.02 at 195 (a bisection from 200 said "> 200").
    assert side_detectable(200, N, False) > 1 / 0.46 > side_detectable(195, N, False)
    seeds = best_of_n(_exact_spread(5, 0.46), 0.0, N).seeds_for_1
    assert seeds == 43  # <= 80, and the fewest (below)
    # ... and it is the fewest: one seed fewer misses one side (each side's quoted shift is
    # checked against simulation above)
    assert max(side_detectable(seeds - 1, N, low) for low in (True, False)) > 1 / 0.46
    assert max(side_detectable(seeds, N, low) for low in (True, False)) <= 1 / 0.46


def test_more_seeds_can_need_a_larger_shift_and_the_fewest_are_still_found():
    # N = 2, s = 1/3.05: 1 mIoU is 3.05 σ. The low side is the rank test's from k = 8, its
    # shift rising with k between cut changes (2.99 σ at 11 seeds, 3.06 at 13, 3.09 at 14,
    # 2.59 at 15); the high side's falls (3.08 at 10, 3.00 at 11). 11 suffice, 13 and 14 do
    # not: a bisection over k cannot be trusted.
    def needed(k):
        return max(side_detectable(k, 2, low) for low in (True, False))

    assert needed(10) > 3.05 >= needed(11) and min(needed(13), needed(14)) > 3.05
    assert best_of_n(_exact_spread(5, 1 / 3.05), 0.0, 2).seeds_for_1 == 11


def test_the_normal_predictive_shift_falls_with_the_seeds():
    # what lets _best_of_n_seeds bisect on a side's normal-predictive prefix
    for n, upward in ((5, True), (1, False), (1, True)):
        shifts = [predictive_detectable(k, n, ALPHA, upward) for k in (2, 3, 5, 9, 17, 39)]
        assert shifts == sorted(shifts, reverse=True)


def test_no_spread_detects_nothing_and_needs_no_seeds_it_cannot_name():
    # Every run of both equal (e.g. a class every run prints 0.0 on, or rounded cells): a
    # difference in units of a zero spread is no difference.
    for a, b in (([1.0] * 3, [1.0] * 3), ([2.0] * 4, [1.0] * 4)):
        power = detectable(a, b, 21)
        assert np.isnan(power["detectable_difference"]) and np.isnan(power["seeds_for_1"])
    # One side with a spread is a spread: a number again.
    assert detectable([1.0, 1.0, 1.0], [0.0, 1.0, 2.0])["detectable_difference"] > 0


def test_a_rank_share_of_exactly_half_alpha_is_not_below_it():
    # 39 runs against one: P(all 39 above it) = 1/40 = α/2 exactly; the rank test may take a
    # side only where its share is below α/2 (k > 39 N, harness/report/stats.py), so at
    # k = 39, N = 1 both sides are the normal predictive's, at k = 40 both are by rank.
    assert rank_at_least(39, 39, 1) == ALPHA / 2 and rank_at_least(1, 39, 1) == 39 / 40
    runs = np.linspace(0.0, 1.0, 39)
    assert best_of_n_edges(runs, 1)[2] == ("normal predictive", "normal predictive")
    assert best_of_n_edges(np.linspace(0.0, 1.0, 40), 1)[2] == (TEST_BEST_RANK, TEST_BEST_RANK)


def test_a_table_of_the_committed_spreads_keeps_the_family_wise_level():
    # Under the null of equal means with the committed real-data spreads (docs/real-data.md,
    # 5 seeds a method, 21 pairs).
    committed = np.array([0.30, 2.22, 1.04, 1.94, 0.83, 2.77, 1.69])  # 2DPASS* .. WaffleIron
    runs = rng(16).normal(size=(TRIALS, METHODS, 5)) * committed[:, None]
    i, j = np.triu_indices(METHODS, 1)
    assert (holm(pair_p(runs[:, i], runs[:, j])) < ALPHA).any(axis=1).mean() <= bound()
