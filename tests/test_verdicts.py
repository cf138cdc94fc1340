"""Issue 30, items 2 and 3: a harness row against a reported best of N, per-class tests with
Holm's correction, an interval over sequences for one run, and the paper's own numbers checked.
Every expected value is computed another way: by hand, a closed form, or an exact enumeration
of every bootstrap resample."""

import itertools

import numpy as np
import pytest
from scipy import stats

from harness.cli.main import main
from harness.report.reported_check import check, cross_table_mismatches, miou_mismatches
from harness.report.small_tables import reproduction_rows
from harness.report.stats import (
    _confusion_miou,
    best_of_n,
    class_table,
    equivalence,
    expected_best_of_n,
    holm,
    per_class_pairwise,
    sequence_interval,
)
from harness.report.tables import load_reported


def _maxima(values, n):
    """The best of n of every one of the k^n equally likely draws with replacement."""
    return np.array([max(draw) for draw in itertools.product(values, repeat=n)])


# ------------------------------------------------------------------ best of N


@pytest.mark.parametrize(
    "values, n", [([20.0, 21.0, 25.0, 22.5], 3), ([1.0, 1.0, 2.0], 4), ([7.0], 2), ([3.0, 1.0], 1)]
)
def test_expected_best_of_n_equals_the_mean_over_every_draw(values, n):
    assert expected_best_of_n(values, n) == pytest.approx(_maxima(values, n).mean())


def test_expected_best_of_two_of_two_values_by_hand():
    # max of two draws from {a, b}: a only when both are a (1/4).
    assert expected_best_of_n([10.0, 30.0], 2) == pytest.approx(10 / 4 + 30 * 3 / 4)


def test_best_of_n_probability_and_interval_by_enumeration():
    values, n = [24.0, 25.0, 25.0, 26.5, 27.0], 3
    maxima = np.sort(_maxima(values, n))
    for reported in (24.0, 25.0, 26.0, 26.5, 27.0):
        b = best_of_n(values, reported, n)
        assert b.p_at_least == pytest.approx(np.mean(maxima >= reported))
    # The interval: the smallest maxima whose share at or below them reaches 2.5 % / 97.5 %.
    low = next(m for m in maxima if np.mean(maxima <= m) >= 0.025)
    high = next(m for m in maxima if np.mean(maxima <= m) >= 0.975)
    assert best_of_n(values, 25.0, n).interval == (low, high) == (25.0, 27.0)


def test_best_of_n_verdicts_and_the_normal_fit():
    runs = [1.0, 2.0, 3.0]  # mean 2, std 1
    above_every_run = best_of_n(runs, 3.5, 2)
    assert above_every_run.p_at_least == 0 and above_every_run.verdict == "best of 2 below"
    # The normal fit still gives a chance: 1 - Φ(1.5)^2.
    assert above_every_run.p_at_least_normal == pytest.approx(1 - 0.9331928**2, abs=1e-6)
    assert best_of_n(runs, 3.0, 2).p_at_least_normal == pytest.approx(1 - 0.8413447**2, abs=1e-6)
    # Below every run: P(best of N ≤ 0.5) = 0.
    assert best_of_n(runs, 0.5, 2).verdict == "best of 2 above"
    # P(best of 2 ≥ 3) = 1 - (2/3)^2 = 5/9: consistent.
    middle = best_of_n(runs, 3.0, 2)
    assert (
        middle.p_at_least == pytest.approx(5 / 9) and middle.verdict == "consistent with best of 2"
    )
    # One run above the others, N = 5: P(best of 5 ≥ max) = 1 - (2/3)^5 = 0.868.
    assert best_of_n(runs, 3.0, 5).p_at_least == pytest.approx(1 - (2 / 3) ** 5)
    assert best_of_n([5.0], 5.0, 5).verdict == "one seed: no noise estimate"
    with pytest.raises(ValueError, match="N ≥ 1"):
        best_of_n(runs, 3.0, 0)


# ------------------------------------------------------------------ TOST


def test_equivalence_without_spread_is_the_distance_to_the_reported_value():
    assert equivalence([30.0] * 3, 30.9, delta=1.0).verdict == "within ±1"
    assert equivalence([30.0] * 3, 31.1, delta=1.0).verdict == "not shown within ±1"
    assert equivalence([30.0] * 3, 31.1, delta=1.5).verdict == "within ±1.5"
    assert equivalence([30.0], 30.0).verdict == "one seed: no noise estimate"
    for delta in (0.0, -1.0):
        with pytest.raises(ValueError, match="margin"):
            equivalence([1.0, 2.0], 1.0, delta=delta)


def test_equivalence_interval_is_the_exact_bootstraps_within_its_monte_carlo_error():
    # Three runs: 27 equally likely resamples, each with its E[best of 5] in closed form.
    values, n = [20.0, 21.0, 25.0], 5
    resampled = np.sort([expected_best_of_n(r, n) for r in itertools.product(values, repeat=3)])
    cdf = np.arange(1, 28) / 27
    # 5 % and 95 % fall inside plateaus (CDF 1/27 -> 4/27 and 23/27 -> 26/27), so the Monte
    # Carlo percentiles land on the exact atoms.
    low, high = resampled[np.searchsorted(cdf, 0.05)], resampled[np.searchsorted(cdf, 0.95)]
    e = equivalence(values, 24.0, delta=1.0, n=n)
    assert e.interval == pytest.approx((low, high))
    # 20.87 is 3.1 below 24: no equivalence within 1 point, but within 4.
    assert e.verdict == "not shown within ±1"
    assert equivalence(values, 23.0, delta=4.0, n=n).verdict == "within ±4"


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


def test_per_class_comparisons_are_holm_adjusted_over_the_pairs_classes():
    records = [_record("a", s, [90.0 + s, 10.0 + s, None, 0.0]) for s in range(5)]
    records += [_record("b", s, [80.04 + s, 10.0 + s, None, 0.0]) for s in range(5)]
    rows = per_class_pairwise(class_table(records)).set_index("class")
    # pole is ✗ and sign 0.0 in every run: neither is a test, neither counts in Holm's m.
    assert list(rows.index) == ["car", "road"]
    # car: cells 90..94 against 80.0..84.0 (80.04 prints 80.0). Welch: difference 10, both
    # variances 2.5, se = sqrt(2·2.5/5) = 1, t = 10 on 8 degrees of freedom; exact
    # Mann-Whitney of two separated samples of 5: 2 / C(10, 5). Two classes: Holm doubles
    # the smaller p-value of each family.
    car = rows.loc["car"]
    assert car.mean_difference == pytest.approx(10.0)
    assert car.welch_p_holm == pytest.approx(2 * 2 * stats.t.sf(10, 8))
    assert car.mann_whitney_p_holm == pytest.approx(2 * 2 / 252)
    assert car.verdict == "a better"
    road = rows.loc["road"]  # the same runs: p = 1 in both families
    assert (road.welch_p_holm, road.mann_whitney_p_holm, road.verdict) == (1.0, 1.0, "inconclusive")


def test_a_difference_significant_alone_is_not_after_holm():
    # Four runs each, car fully separated: exact Mann-Whitney p = 2 / C(8, 4) = 2/70 = 0.029,
    # significant alone; times 4 classes = 0.114: inconclusive after Holm.
    records = [_record("a", s, [50.0 + s, 10.0 + s, 20.0 + s, 1.0 + s]) for s in range(4)]
    records += [_record("b", s, [40.0 + s, 10.0 + s, 20.0 + s, 1.0 + s]) for s in range(4)]
    rows = per_class_pairwise(class_table(records)).set_index("class")
    assert rows.loc["car"].mann_whitney_p_holm == pytest.approx(4 * 2 / 70)
    assert rows.loc["car"].verdict == "inconclusive"


# ------------------------------------------------------------------ one run over sequences


def test_confusion_miou_by_hand():
    cm = np.array([[4, 1], [0, 7]])  # IoU 4/(5+4-4) = 80 %, 7/(7+8-7) = 87.5 %
    assert _confusion_miou(cm, np.array([True, True])) == pytest.approx((80.0 + 87.5) / 2)
    assert _confusion_miou(cm, np.array([True, False])) == pytest.approx(40.0)  # ✗ = 0
    # A class with no truth and no prediction counts 0 too; 2/3 prints 66.7.
    cm = np.array([[2, 1, 0], [0, 0, 0], [0, 0, 0]])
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
    [row] = reproduction_rows(load_reported(), records, best_of=5, delta=1.0).rows
    # One ✗ among 19 classes: the runs' table mIoU are 25, 26, 27 times 18/19.
    runs = [m * 18 / 19 for m in (25.0, 26.0, 27.0)]  # 23.68, 24.63, 25.58
    weights = [(1 / 3) ** 5, (2 / 3) ** 5 - (1 / 3) ** 5, 1 - (2 / 3) ** 5]
    expected = sum(w * v for w, v in zip(weights, runs))
    assert row[7].startswith(f"{expected:.1f} [{runs[1]:.1f}, {runs[2]:.1f}]")
    # Tab. 5 row 4 reports 26.2, above every run: P(best of 5 ≥ 26.2) = 0.
    assert row[8].startswith("0.00 (") and row[9] == "best of 5 below"
    # TOST, 90 %: of the 27 resamples of 3 runs, "the lowest three times" has 1/27 < 5 %, so
    # the lower end is the resample (lowest, lowest, middle): E = w1·23.68 + w2·23.68 +
    # w3·24.63 = 24.5; the upper end is at most the top run, 25.58.
    lower = (weights[0] + weights[1]) * runs[0] + weights[2] * runs[1]
    assert row[10] == f"not shown within ±1 [{lower:.1f}, {runs[2]:.1f}]"  # 24.5 < 26.2 - 1
    wide = reproduction_rows(load_reported(), records, best_of=5, delta=2.0).rows[0]
    assert wide[10].startswith("within ±2 [")  # 24.5 ≥ 26.2 - 2 and 25.58 ≤ 28.2
    assert row[11].startswith("no per-sequence matrices")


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
    assert len(row) == len(table.header) == 12
    assert row[7:11] == ["–", "–", "one seed: no noise estimate", "–"]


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
    assert "E\\[best of 3\\]" in header and "TOST ±0.5" in header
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


def test_best_of_n_at_its_boundaries_by_hand():
    import warnings

    from harness.report.stats import best_of_n

    # N = 1 is allowed: the best of one run is a run; P(a run >= 2) of runs 1, 2, 3 is 2 / 3.
    one = best_of_n([1.0, 2.0, 3.0], 2.0, n=1)
    assert one.expected == pytest.approx(2.0) and one.p_at_least == pytest.approx(2 / 3)
    # Paper below every run but one: P(best of 5 <= 10) = (1 / 4)^5 < 2.5 %: the harness is above.
    assert best_of_n([10.0, 20.0, 21.0, 22.0], 10.0, n=5).verdict == "best of 5 above"
    # A reported value equal to a run counts as reached: P(best of 1 <= 10) = 1 / 3.
    assert best_of_n([10.0, 11.0, 12.0], 10.0, n=1).verdict == "consistent with best of 1"
    # Two runs 10, 12: std sqrt(2), P_normal(best of 1 >= 13) = 1 - Phi(2 / sqrt(2)) = 0.0786.
    assert best_of_n([10.0, 12.0], 13.0, n=1).p_at_least_normal == pytest.approx(0.078650, abs=1e-6)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # one run: no spread, and no numpy warning either
        single = best_of_n([10.0], 10.0, n=5)
    assert (
        single.verdict == "one seed: no noise estimate"
        and single.p_at_least_normal != single.p_at_least_normal
    )


def test_best_of_n_verdicts_at_alpha_by_hand():
    """The verdict's 2.5 % on either side, with runs 0, 1, ..., k - 1 (counts by hand)."""
    from harness.report.stats import best_of_n

    # 99 of 100 runs below 98.5: P(best of 2 >= 98.5) = 1 - 0.99^2 = 0.0199 < 0.025.
    assert best_of_n(range(100), 98.5, n=2).verdict == "best of 2 below"
    # 49 of 50: 1 - 0.98^2 = 0.0396, not below 0.025.
    assert best_of_n(range(50), 48.5, n=2).verdict == "consistent with best of 2"
    # One of 50 runs at or below 0: P(best of 1 <= 0) = 0.02 < 0.025; one of 25: 0.04.
    assert best_of_n(range(50), 0.0, n=1).verdict == "best of 1 above"
    assert best_of_n(range(25), 0.0, n=1).verdict == "consistent with best of 1"
    # Two runs are enough for a verdict; equal runs have no normal fit.
    assert best_of_n([10.0, 12.0], 11.0, n=1).verdict == "consistent with best of 1"
    equal = best_of_n([5.0, 5.0], 6.0, n=1)
    assert equal.p_at_least_normal != equal.p_at_least_normal
