"""The null distributions and power behind the verdicts of harness/report/stats.py.

- Welch's t with Hsu's degrees of freedom: t = (x̄_A − x̄_B) / sqrt(s_A²/n_A + s_B²/n_B) against
  Student's t with min(n_A, n_B) − 1 degrees of freedom. Whatever the ratio of the two spreads,
  P(|t| > c) under equal means is at most that law's tail at every c (Mickey & Brown 1966,
  attained as one side's share of the variance goes to 1), so the test keeps its level at
  every α; Satterthwaite's degrees of freedom do not (liberal in the tail when spreads differ).
  Its power at given spreads is exact by quadrature: given the two χ² of the sample variances,
  the statistic is normal.
- Mann–Whitney, exact with ties: the statistic is the sum of A's midranks over the pooled
  values; under the null every split of the pooled values into groups of n_A and n_B is equally
  likely (a permutation distribution), counted exactly by a subset-sum recursion over the
  doubled midranks (integers), so ties are handled exactly and nothing is sampled.
- Best of N by rank (distribution-free): when the k harness runs and the paper's N runs are
  exchangeable, the number J of harness runs above the paper's best of N has
  P(J ≥ j) = C(k, j) / C(k + N, j) (the j largest of the k + N runs are all harness runs).
- Best of N, normal predictive: with x̄ and s the mean and sample std of k normal runs and M the
  best of N further runs of the same normal, T = (M − x̄) / s is a pivot: its law depends only
  on k and N, T = (max_i Z_i − Z̄) / S with Z_i standard normal, Z̄ ~ N(0, 1/k) and
  S² ~ χ²_{k−1} / (k − 1) independent. Its CDF, P(T ≤ t) = E[Φ(Z̄ + tS)^N], is computed by
  quadrature (Gauss–Hermite in Z̄, Gauss–Legendre over the CDF of S). The same law is the Bayesian
  predictive under the prior 1/σ²; unlike a plug-in normal it carries the uncertainty of x̄
  and s, so a test on it keeps its level for every k ≥ 2.
"""

from __future__ import annotations

from functools import lru_cache
from math import comb

import numpy as np
from scipy import optimize, special

# scipy.stats is imported where it is used: it takes 0.6-0.8 s to import (most of it writing
# its distributions' docstrings), and the tables, the report and `harness run`'s closing
# summary of a run set without pairs or several sequences call none of it.

EXACT_POOLED = 80  # pooled runs up to which Mann–Whitney is counted exactly (beyond: normal)
POWER = 0.8  # the power at which the smallest detectable difference is quoted


def mann_whitney(a, b) -> tuple[np.ndarray, np.ndarray]:
    """(U of A, two-sided p), over the last axis (leading axes: independent comparisons): U
    counts the pairs where A's run beats B's, ties one half; p is P(|R − E R| ≥ |r − E R|)
    under the permutation distribution of A's midrank sum R given the pooled values."""
    from scipy import stats

    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    pooled = np.concatenate([a, b], axis=-1)  # leading axes alike
    n_a = a.shape[-1]
    doubled = np.rint(2 * stats.rankdata(pooled, axis=-1)).astype(np.int64)
    observed = doubled[..., :n_a].sum(axis=-1)
    u = observed / 2 - n_a * (n_a + 1) / 2
    centre = n_a * (pooled.shape[-1] + 1)  # E[doubled rank sum]
    if pooled.shape[-1] > EXACT_POOLED:
        return u, stats.mannwhitneyu(a, b, method="asymptotic", axis=-1).pvalue
    # One exact law per pattern of ties (one for all when there are none).
    patterns, which = np.unique(
        np.sort(doubled, axis=-1).reshape(-1, pooled.shape[-1]), axis=0, return_inverse=True
    )
    p = np.empty(which.size)
    distance = np.abs(observed.reshape(-1) - centre)
    for index, pattern in enumerate(patterns):
        counts = _rank_sum_counts(tuple(pattern.tolist()), n_a)
        cumulative = _extreme_shares(counts, centre)
        rows = which.reshape(-1) == index
        p[rows] = cumulative[distance[rows]]
    return u, p.reshape(observed.shape)


def _extreme_shares(counts: np.ndarray, centre: int) -> np.ndarray:
    """share[d]: P(|R − centre| ≥ d) for every integer distance d of the doubled rank sum."""
    sums = np.arange(counts.size)
    by_distance = np.bincount(np.abs(sums - centre), weights=counts, minlength=counts.size + 1)
    return np.cumsum(by_distance[::-1])[::-1] / counts.sum()


def welch_p(a, b) -> np.ndarray:
    """Welch's two-sided p over the last axis with Hsu's degrees of freedom, min(n_A, n_B) − 1
    (valid at every level whatever the spreads); NaN with fewer than two runs a side or no
    spread in either."""
    from scipy import stats

    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    n_a, n_b = a.shape[-1], b.shape[-1]
    if min(n_a, n_b) < 2:
        return np.full(np.broadcast_shapes(a.shape[:-1], b.shape[:-1]), np.nan)
    se2 = a.var(axis=-1, ddof=1) / n_a + b.var(axis=-1, ddof=1) / n_b
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (a.mean(axis=-1) - b.mean(axis=-1)) / np.sqrt(se2)
        return np.where(se2 > 0, 2 * stats.t.sf(np.abs(t), min(n_a, n_b) - 1), np.nan)


@lru_cache(maxsize=4096)
def _rank_sum_counts(doubled: tuple[int, ...], size: int) -> np.ndarray:
    """counts[r]: how many subsets of `size` of the pooled runs have doubled-rank sum r."""
    table = np.zeros((size + 1, sum(doubled) + 1))
    table[0, 0] = 1.0
    for r in doubled:
        table[1:, r:] = table[1:, r:] + table[:-1, : table.shape[1] - r]
    return table[size]


# --- Best of N by rank ----------------------------------------------------------------------


def rank_at_least(j: int, k: int, n: int) -> float:
    """P(J ≥ j): at least j of k exchangeable harness runs above the best of n others."""
    if j <= 0:
        return 1.0
    if j > k:
        return 0.0
    # Whole numbers, one rounding: a product of ratios rounds 1/40 (k = 39, j = 39, n = 1)
    # to just below 0.025, and a test at exactly α/2 would pass as below it.
    return comb(k, j) / comb(k + n, j)


# --- Best of N, normal predictive -----------------------------------------------------------

_HERMITE = 48  # Gauss–Hermite nodes in Z̄
_SPREAD = 600  # Gauss–Legendre nodes in the probability of S


@lru_cache(maxsize=256)
def _nodes(k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Quadrature nodes and weights of Z̄ ~ N(0, 1/k) and S ~ sqrt(χ²_{k−1} / (k − 1)); S
    by Gauss–Legendre over its CDF u ∈ (0, 1), E[g(S)] = ∫ g(F⁻¹(u)) du, whose nodes crowd
    the ends, where S is near 0 (a large t: the tails) or large."""
    from scipy import stats

    x, w = special.roots_hermitenorm(_HERMITE)
    u, uw = special.roots_legendre(_SPREAD)
    s = stats.chi(k - 1, scale=1 / np.sqrt(k - 1)).ppf((u + 1) / 2)
    return x / np.sqrt(k), w / w.sum(), s, uw / uw.sum()


def predictive_cdf(t, k: int, n: int, shift: float = 0.0) -> np.ndarray:
    """P(T ≤ t) for T = (M − x̄)/s, M the best of n runs shifted up by `shift` σ."""
    zbar, zw, s, sw = _nodes(k)
    t = np.asarray(t, dtype=np.float64)
    x = zbar[:, None] + t[..., None, None] * s[None, :] - shift
    return np.einsum("...ij,i,j->...", np.exp(n * special.log_ndtr(x)), zw, sw)


@lru_cache(maxsize=1024)
def predictive_quantile(q: float, k: int, n: int) -> float:
    """The q-quantile of T (k ≥ 2 runs, best of n)."""
    low, high = -1.0, 1.0
    while predictive_cdf(low, k, n) > q:
        low *= 2
    while predictive_cdf(high, k, n) < q:
        high *= 2
    return float(optimize.brentq(lambda t: predictive_cdf(t, k, n) - q, low, high, xtol=1e-10))


def expected_max_normal(n: int) -> float:
    """E[max of n standard normals], by Gauss–Hermite quadrature of n z φ(z) Φ(z)^(n−1)."""
    x, w = special.roots_hermitenorm(96)
    return float(np.sum(w * x * n * special.ndtr(x) ** (n - 1)) / w.sum())


@lru_cache(maxsize=1024)
def predictive_detectable(k: int, n: int, alpha: float, upward: bool) -> float:
    """The shift in σ of the reported best of n (up, or down) that the predictive test at
    level α/2 on that side finds with probability POWER: the power is
    1 − P(T' ≤ t_{1−α/2}) upward (T' the pivot with M shifted) and P(T' ≤ t_{α/2}) downward."""
    if upward:
        edge = predictive_quantile(1 - alpha / 2, k, n)
        power = lambda d: 1 - predictive_cdf(edge, k, n, d)  # noqa: E731
    else:
        edge = predictive_quantile(alpha / 2, k, n)
        power = lambda d: predictive_cdf(edge, k, n, -d)  # noqa: E731
    high = 1.0
    while power(high) < POWER:
        high *= 2
    return float(optimize.brentq(lambda d: power(d) - POWER, 0.0, high, xtol=1e-8))


# --- Two groups: the power of Welch's t with Hsu's degrees of freedom -----------------------

_CHI = 128  # Gauss–Legendre nodes over the CDF of each sample variance


@lru_cache(maxsize=256)
def _variance_nodes(df: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights of χ²_df / df (a sample variance over its σ²), over its CDF."""
    from scipy import stats

    u, w = special.roots_legendre(_CHI)
    return stats.chi2(df).ppf((u + 1) / 2) / df, w / w.sum()


def welch_power(shift: float, share: float, n_a: int, n_b: int, alpha: float) -> float:
    """P(p < alpha) for `welch_p` with n_a and n_b normal runs whose means differ by `shift`
    standard errors σ_D = sqrt(σ_A²/n_A + σ_B²/n_B), A holding `share` = (σ_A²/n_A) / σ_D² of
    it. Exact up to quadrature: given the sample variances (U_A, U_B ~ χ²/df) the statistic is
    (shift + Z) / S, S² = share U_A + (1 − share) U_B, Z standard normal."""
    from scipy import stats

    ua, wa = _variance_nodes(n_a - 1)
    ub, wb = _variance_nodes(n_b - 1)
    edge = stats.t.isf(alpha / 2, min(n_a, n_b) - 1)
    s = np.sqrt(share * ua[:, None] + (1 - share) * ub[None, :])
    return float(wa @ (special.ndtr(shift - edge * s) + special.ndtr(-shift - edge * s)) @ wb)


@lru_cache(maxsize=4096)
def welch_detectable(share: float, n_a: int, n_b: int, alpha: float) -> float:
    """The difference of means, in standard errors σ_D, that `welch_p` finds at `alpha` with
    probability POWER (`welch_power`)."""
    return _reaching_power(lambda d: welch_power(d, share, n_a, n_b, alpha))


def _reaching_power(power_at) -> float:
    """The effect d >= 0 at which the increasing `power_at(d)` reaches POWER: the bracket
    doubled until it holds the root, then Brent's method."""
    high = 1.0
    while power_at(high) < POWER:
        high *= 2
    return float(optimize.brentq(lambda d: power_at(d) - POWER, 0.0, high, xtol=1e-8))


# --- Best of N by rank: power -----------------------------------------------------------------


def rank_power(shift: float, k: int, n: int, j: int, upward: bool) -> float:
    """P(the rank test flags) when the paper's n runs are the k harness runs' normal law shifted
    by `shift` σ: downward, P(at least j of k runs above the best of n); upward, P(at most j of
    k runs at or above it). Given the best M, the count above it is binomial(k, Φ(−M)); M's
    law is integrated over its CDF, M = Φ⁻¹(u^(1/n)) ± shift."""
    from scipy import stats

    best, w = _best_nodes(n)
    above = special.ndtr(-(best + (shift if upward else -shift)))
    flagged = stats.binom.cdf(j, k, above) if upward else stats.binom.sf(j - 1, k, above)
    return float(w @ flagged / w.sum())


@lru_cache(maxsize=256)
def _best_nodes(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss–Legendre nodes over the CDF u of the best of n standard normals, Φ⁻¹(u^(1/n)),
    and their weights."""
    u, w = special.roots_legendre(_SPREAD)
    return special.ndtri(((u + 1) / 2) ** (1 / n)), w


@lru_cache(maxsize=1024)
def rank_detectable(k: int, n: int, j: int, upward: bool) -> float:
    """The shift in σ of the paper's runs that the rank test (cut j, `rank_power`) finds with
    probability POWER."""
    return _reaching_power(lambda d: rank_power(d, k, n, j, upward))
