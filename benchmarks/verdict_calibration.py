"""The verdicts' false-positive rates and power, measured by simulation (issue 35 item 7).

Run:  python benchmarks/verdict_calibration.py [--trials 20000] [--figure docs/verdict-power.png]

The same simulations as tests/test_calibration.py (its helpers), with more trials: prints the
Markdown table of docs/concepts.md ("How often a verdict is wrong") and draws the power curves:
the share of trials a verdict finds an effect of d standard deviations of one run.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from harness.report.stats import ALPHA, equivalence_interval, holm  # noqa: E402
from tests.test_calibration import (  # noqa: E402
    CLASSES,
    METHODS,
    RATIOS,
    N,
    flagged_best_of_n,
    pair_p,
    rng,
    spreads,
)

SEEDS = (2, 3, 5, 10)


def null_rates(k: int, trials: int) -> dict[str, float]:
    """Per verdict function, the share of null trials where it claims something."""
    r = rng(100, k)
    i, j = np.triu_indices(METHODS, 1)
    rates = {"best of 5 (below or above)": flagged_best_of_n(k, 0.0, trials, seed=100).mean()}
    for ratio in RATIOS:
        a, b = r.normal(size=(2, trials, k))
        runs = r.normal(size=(trials // 4, METHODS, k)) * spreads(ratio, METHODS)[:, None]
        ca, cb = r.normal(size=(2, trials // 4, CLASSES, k))
        rates[f"one pair (better), spreads 1 : {ratio}"] = (pair_p(a, ratio * b) < ALPHA).mean()
        rates[f"one pair at α/21, spreads 1 : {ratio} (÷ α/21)"] = (
            pair_p(a, ratio * b) < ALPHA / 21
        ).mean() / (ALPHA / 21)
        rates[f"{METHODS} methods, any of {i.size} pairs, spreads 1 to {ratio}"] = (
            (holm(pair_p(runs[:, i], runs[:, j])) < ALPHA).any(axis=1).mean()
        )
        rates[f"2 methods, any of {CLASSES} classes, spreads 1 : {ratio}"] = (
            (holm(pair_p(ca, ratio * cb)) < ALPHA).any(axis=1).mean()
        )
    if k >= 3:  # below, equivalence says "too few seeds"
        for spread in (1.0, 0.25):
            harness = r.normal(scale=spread, size=(trials, k))
            reported = r.normal(scale=spread, size=(trials, N)).max(axis=1) + 1.0  # θ = δ
            low, high = equivalence_interval(harness, reported, N)
            rates[f"within ±1 at θ = δ, σ = {spread:g}"] = ((-1 <= low) & (high <= 1)).mean()
    return rates


def power(k: int, shift: float, trials: int) -> dict[str, float]:
    r = rng(200, k, int(10 * shift))
    a, b = r.normal(size=(2, trials, k))
    ca, cb = r.normal(size=(2, trials, CLASSES, k))
    return {
        "best of 5, reported higher": flagged_best_of_n(k, shift, trials, seed=200).mean(),
        "best of 5, reported lower": flagged_best_of_n(k, -shift, trials, seed=201).mean(),
        "one pair": (pair_p(a + shift, b) < ALPHA).mean(),
        f"any of {CLASSES} classes": (holm(pair_p(ca + shift, cb)) < ALPHA).any(axis=1).mean(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20000)
    parser.add_argument("--figure", type=Path, default=Path("docs/verdict-power.png"))
    args = parser.parse_args()
    rates = {k: null_rates(k, args.trials) for k in SEEDS}
    names = list(rates[SEEDS[-1]])
    print("| verdict (null: one distribution) | " + " | ".join(f"k = {k}" for k in SEEDS) + " |")
    print("|---|" + "---|" * len(SEEDS))
    for name in names:
        cells = [f"{rates[k][name]:.3f}" if name in rates[k] else "–" for k in SEEDS]
        print(f"| {name} | " + " | ".join(cells) + " |")
    se = np.sqrt(ALPHA * (1 - ALPHA) / args.trials)
    print(
        f"\nnominal {ALPHA}; Monte-Carlo SE {se:.4f} ({args.trials} trials; 1/4 of them for families)"
    )
    shifts = np.arange(0, 8.5, 0.5)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), sharey=True)
    for ax, k in zip(axes, (3, 5, 10)):
        curves = [power(k, d, 2000) for d in shifts]
        for name in curves[0]:
            ax.plot(shifts, [c[name] for c in curves], marker=".", label=name)
        ax.axhline(ALPHA, color="grey", lw=0.8, ls=":")
        ax.axhline(0.8, color="grey", lw=0.8, ls="--")
        ax.set(title=f"k = {k} seeds a side", xlabel="effect (standard deviations of one run)")
    axes[0].set_ylabel("share of trials with a verdict")
    axes[-1].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(args.figure, dpi=110)
    print(f"wrote {args.figure}")


if __name__ == "__main__":
    main()
