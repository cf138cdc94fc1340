import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

from harness.train.metrics import (
    class_flags,
    confusion_matrix,
    iou_per_class,
    miou_all_from_ious,
    miou_present_from_ious,
    split_misses,
    summarise,
)

REPORTED = Path(__file__).resolve().parents[1] / "results" / "reported" / "paper_tables.yaml"


def test_confusion_matrix_by_hand():
    truth = np.array([0, 0, 1, 1, 2, -1, 2])
    pred = np.array([0, 1, 1, 1, 0, 2, 2])
    expected = np.array([[1, 1, 0], [0, 2, 0], [1, 0, 1]])
    cm = confusion_matrix(truth, pred, 3)
    assert cm.dtype == np.int64
    np.testing.assert_array_equal(cm, expected)


def test_iou_by_hand():
    cm = np.array([[1, 1, 0, 0], [0, 2, 0, 0], [1, 0, 1, 0], [0, 0, 0, 0]])
    # class 0: TP 1, FP 1, FN 1 -> 1/3; class 1: 2/(2+1) ; class 2: 1/2; class 3: 0/0
    ious = iou_per_class(cm)
    np.testing.assert_allclose(ious[:3], [1 / 3, 2 / 3, 1 / 2])
    assert np.isnan(ious[3])
    assert miou_all_from_ious(ious) == pytest.approx((1 / 3 + 2 / 3 + 1 / 2 + 0) / 4)
    assert miou_present_from_ious(ious) == pytest.approx((1 / 3 + 2 / 3 + 1 / 2) / 3)


def test_predicted_but_absent_class_counts_zero_in_both():
    cm = np.array([[3, 1], [0, 0]])  # class 1 never in the truth but predicted once
    ious = iou_per_class(cm)
    assert ious.tolist() == [0.75, 0.0]
    assert miou_present_from_ious(ious) == pytest.approx(0.375)


def test_class_flags_and_summary():
    cm = np.array([[2, 0, 1], [0, 0, 0], [0, 0, 3]])
    flags = class_flags(cm, np.array([10, 0, 5]))
    assert [(f.in_train, f.in_eval_truth, f.predicted) for f in flags] == [
        (True, True, True), (False, False, False), (True, True, True),
    ]  # fmt: skip
    summary = summarise(cm, ("a", "b", "c"), np.array([10, 0, 5]))
    assert summary["iou"] == {"a": pytest.approx(200 / 3, abs=1e-3), "b": None, "c": 75.0}
    assert summary["miou_all"] == pytest.approx((200 / 3 + 0 + 75) / 3, abs=1e-3)
    assert summary["miou_present"] == pytest.approx((200 / 3 + 75) / 2, abs=1e-3)


def test_misses_by_hand():
    """A miss is a false negative of its class and a false positive of none: it adds to its
    class's union only. cm rows truth [[3, 1, 0], [2, 4, 0], [0, 0, 0]], misses [2, 0, 5]:
    class a: TP 3, FP 2, FN 1, misses 2 -> 3/8; b: TP 4, FP 1, FN 2 -> 4/7; c: no truth in
    the matrix, never predicted, 5 misses -> 0/5 = 0 (defined: it has truth)."""
    cm = np.array([[3, 1, 0], [2, 4, 0], [0, 0, 0]])
    misses = np.array([2, 0, 5])
    ious = iou_per_class(cm, misses)
    np.testing.assert_allclose(ious, [3 / 8, 4 / 7, 0.0])
    np.testing.assert_allclose(iou_per_class(cm)[:2], [3 / 6, 4 / 7])  # without: c undefined
    assert np.isnan(iou_per_class(cm)[2])
    summary = summarise(cm, ("a", "b", "c"), np.array([1, 1, 1]), misses)
    assert summary["iou"] == {"a": 37.5, "b": pytest.approx(400 / 7, abs=1e-4), "c": 0.0}
    assert summary["miou_all"] == pytest.approx((37.5 + 400 / 7) / 3, abs=1e-4)
    # c is in the evaluation's truth through its misses alone, and never predicted
    assert summary["class_flags"]["c"] == {
        "in_train": True,
        "in_eval_truth": True,
        "predicted": False,
    }
    # the wide matrix: truth rows, the last column the points predicted "miss" (id K)
    wide = confusion_matrix(np.array([0, 0, 1, 2]), np.array([0, 3, 3, 3]), 4)
    narrow, counted = split_misses(wide)
    np.testing.assert_array_equal(narrow, [[1, 0, 0], [0, 0, 0], [0, 0, 0]])
    np.testing.assert_array_equal(counted, [1, 1, 1])


def test_bad_labels():
    with pytest.raises(ValueError, match="outside"):
        confusion_matrix(np.array([0, 3]), np.array([0, 1]), 3)
    with pytest.raises(ValueError, match="2 labels but 1"):
        confusion_matrix(np.array([0, 1]), np.array([0]), 3)


def _rows():
    tables = yaml.safe_load(REPORTED.read_text())["per_class"]
    for label, table in tables.items():
        for row in table["rows"]:
            yield label, row


def test_paper_convention_reproduces_the_printed_miou():
    """Tab. 1-4: the mean over all classes, crosses as 0, gives the printed mIoU to 0.1,
    except the three rows SPEC section 6 lists as inconsistent in the paper itself."""
    inconsistent = []
    for label, row in _rows():
        ious = np.array([np.nan if v is None else v for v in row["iou"]])
        if abs(miou_all_from_ious(ious) - row["miou"]) > 0.1 + 1e-9:
            inconsistent.append((label, row["method"], row.get("part")))
    assert sorted(inconsistent) == [
        ("pandaset-smalldata", "2DPASS*", "validation"),
        ("pandaset-smalldata", "WaffleIron", "validation"),
        ("test-pandaset", "Cylinder3D", None),
    ]


def test_tab1_3pnet_row_sums_to_509_3():
    row = next(
        r
        for label, r in _rows()
        if label == "val-semantickitti-sdata" and r["method"] == "3PNet (Our)"
    )
    assert sum(v or 0 for v in row["iou"]) == pytest.approx(509.3)


def test_class_flags_tell_training_truth_and_prediction_apart():
    # Each class has another pattern of (in train, in the truth, predicted), read off by hand:
    # class 0 is in the truth only (its points predicted as 1), class 1 predicted only,
    # class 2 in all three, class 3 in none but the training set.
    cm = np.array([[0, 4, 0, 0], [0, 0, 0, 0], [0, 1, 2, 0], [0, 0, 0, 0]])
    flags = class_flags(cm, np.array([0, 7, 1, 3]))
    assert [(f.in_train, f.in_eval_truth, f.predicted) for f in flags] == [
        (False, True, False), (True, False, True), (True, True, True), (True, False, False),
    ]  # fmt: skip
    summary = summarise(cm, ("a", "b", "c", "d"), np.array([0, 7, 1, 3]))
    assert summary["class_flags"] == {
        "a": {"in_train": False, "in_eval_truth": True, "predicted": False},
        "b": {"in_train": True, "in_eval_truth": False, "predicted": True},
        "c": {"in_train": True, "in_eval_truth": True, "predicted": True},
        "d": {"in_train": True, "in_eval_truth": False, "predicted": False},
    }
    # IoU: a 0 / 4, b 0 / 5, c 2 / 3, d undefined; stored in % to four decimals.
    assert summary["iou"] == {"a": 0.0, "b": 0.0, "c": 66.6667, "d": None}
    assert summary["miou_all"] == 16.6667  # (0 + 0 + 200/3 + 0) / 4
    assert summary["miou_present"] == 22.2222  # (0 + 0 + 200/3) / 3


def test_summary_rounds_to_four_decimals():
    # class 0: TP 1, FN 6 -> 1 / 7 = 14.285714..%; class 1: TP 6, FP 6 -> 50 %
    cm = np.array([[1, 6], [0, 6]])
    summary = summarise(cm, ("a", "b"), np.array([1, 1]))
    assert summary["iou"] == {"a": 14.2857, "b": 50.0}
    assert summary["miou_all"] == summary["miou_present"] == 32.1429  # 32.142857..


def test_confusion_matrix_bounds_are_exact():
    # The largest valid id is K - 1; K and anything below 0 (other than IGNORE in the truth) are not.
    np.testing.assert_array_equal(
        confusion_matrix([2, 0], [0, 2], 3), [[0, 0, 1], [0, 0, 0], [1, 0, 0]]
    )
    with pytest.raises(ValueError, match=r"^ground truth outside 0\.\.2$"):
        confusion_matrix(np.array([3]), np.array([0]), 3)
    with pytest.raises(ValueError, match=r"^ground truth outside 0\.\.2$"):
        confusion_matrix(np.array([-2]), np.array([0]), 3)
    with pytest.raises(ValueError, match=r"^predictions outside 0\.\.2$"):
        confusion_matrix(np.array([0]), np.array([3]), 3)
    with pytest.raises(ValueError, match=r"^predictions outside 0\.\.2$"):
        confusion_matrix(np.array([0]), np.array([-1]), 3)
    with pytest.raises(ValueError, match=r"^2 labels but 1 predictions$"):
        confusion_matrix(np.array([0, 1]), np.array([0]), 3)
    # The prediction of an ignored point is not checked: it is not scored.
    assert confusion_matrix([-1, 1], [7, 1], 2).tolist() == [[0, 0], [0, 1]]


def test_empty_and_all_ignored_inputs_give_a_zero_matrix():
    for truth, pred in (([], []), ([-1, -1], [0, 1])):  # plain lists, as a caller may pass
        cm = confusion_matrix(truth, pred, 2)
        assert cm.tolist() == [[0, 0], [0, 0]] and cm.dtype == np.int64


def test_confusion_matrix_of_small_integer_and_float_labels():
    # uint8 labels (K = 20): truth * K + prediction reaches 19 * 20 + 19 = 399, past uint8's 255.
    truth = np.array([19, 19, 0, 13], dtype=np.uint8)
    pred = np.array([19, 18, 0, 19], dtype=np.uint8)
    expected = np.zeros((20, 20), dtype=np.int64)
    for t, p in ((19, 19), (19, 18), (0, 0), (13, 19)):
        expected[t, p] += 1
    np.testing.assert_array_equal(confusion_matrix(truth, pred, 20), expected)
    floats = confusion_matrix(np.array([1.0, 0.0]), np.array([1.0, 1.0], dtype=np.float32), 2)
    assert floats.tolist() == [[0, 1], [0, 1]]


def test_miou_present_of_no_defined_class_is_nan_and_miou_all_is_zero():
    ious = np.array([np.nan, np.nan])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # NaN by the rule, not numpy's mean of an empty slice
        assert np.isnan(miou_present_from_ious(ious)) and miou_all_from_ious(ious) == 0.0
    assert miou_all_from_ious([0.5, np.nan, 1.0]) == 0.5  # (0.5 + 0 + 1) / 3
    # A record's undefined IoU is a JSON null: None counts 0 in miou_all, is left out of present.
    assert miou_all_from_ious([0.5, None]) == 0.25
    assert miou_present_from_ious([0.5, None]) == 0.5


def test_an_empty_class_gives_nan_without_a_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ious = iou_per_class(np.array([[2, 0], [0, 0]]))
    assert ious[0] == 1.0 and np.isnan(ious[1])


def test_class_flags_count_a_single_point():
    # One training point, one point of truth, one prediction each make the flag true.
    cm = np.array([[1, 0], [0, 0]])
    [flag, other] = class_flags(cm, np.array([1, 0]))
    assert (flag.in_train, flag.in_eval_truth, flag.predicted) == (True, True, True)
    assert (other.in_train, other.in_eval_truth, other.predicted) == (False, False, False)
