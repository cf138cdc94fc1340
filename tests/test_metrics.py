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
