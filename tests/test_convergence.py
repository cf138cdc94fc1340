"""Unconverged runs are marked (harness/report/convergence.py): in the record, the tables
and `harness results`."""

from __future__ import annotations

import pytest

from harness.report.convergence import (
    LOSS_DROP_SHARE,
    convergence,
    mark,
    of_record,
    unconverged_note,
)


def _history(losses, vals=None):
    return [
        {"epoch": i + 1, "loss": loss, **({"val_miou_all": vals[i]} if vals else {})}
        for i, loss in enumerate(losses)
    ]


@pytest.mark.parametrize(
    "losses, vals, converged, reason",
    [
        # 1.00 -> 0.90: a 10 % fall over the last epoch, above the stated 5 %.
        ([2.0, 1.0, 0.9], None, False, "training loss fell 10 % over its last epoch"),
        # 1.00 -> 0.97: 3 %, below it.
        ([2.0, 1.0, 0.97], None, True, None),
        # the loss flat, validation up 2 points between its last two validations
        ([1.0, 1.0, 1.0], [10.0, 12.0, 14.0], False, "validation mIoU still rising (+2.0 points)"),
        ([1.0, 1.0, 1.0], [10.0, 14.0, 14.2], True, None),
        # one epoch, no validation: nothing to judge by
        ([3.0], None, None, None),
    ],
)
def test_convergence_by_hand(losses, vals, converged, reason):
    got = convergence(_history(losses, vals))
    assert got["converged"] is converged
    assert got["loss_drop_share"] == LOSS_DROP_SHARE == 0.05
    assert (reason in got["reasons"]) if reason else got["reasons"] == []


def test_an_old_record_without_the_field_is_judged_from_its_history():
    old = {"history": _history([2.0, 1.0, 0.5])}
    assert of_record(old)["converged"] is False and "convergence" not in old
    assert mark([old, {"history": _history([1.0, 1.0])}]) == ", 1 of 2 unconverged"
    assert mark([{"history": []}]) == ""  # cannot tell: the table's note counts it
    assert "1 of 1 runs are unjudged" in unconverged_note([[{"history": []}]])


def test_a_table_marks_an_unconverged_run_beside_its_numbers():
    from harness.report.tables import runs_only_table
    from tests.test_tables import _record

    records = [_record("waffleiron", 30.0 + s, 90.0, seed=s) for s in range(2)]
    records[0]["history"] = _history([2.0, 1.0, 0.5])
    records[1]["history"] = _history([2.0, 1.0, 0.99])
    records[0]["budget"] = records[1]["budget"] = {"steps": 100, "batch": 2}
    table = runs_only_table("kitti_small", "val", records, "mean")
    assert "1 of 2 unconverged" in table.rows[0].text
    assert "fell more than 5 % over their last epoch" in table.note
    assert "Every row trained 100 optimiser steps of 2 scans." in table.note
    records[0]["history"] = records[1]["history"]
    table = runs_only_table("kitti_small", "val", records, "mean")
    assert "unconverged" not in table.rows[0].text + table.note


def test_a_stage_switch_is_no_loss_drop():
    # CENet's last epoch at 2048 columns after one at 1024: the loss of another input, after a
    # restarted schedule. 2.0 -> 1.0 in one stage is a 50 % fall; across stages it is nothing.
    staged = _history([3.0, 2.0, 1.0])
    for entry, stage in zip(staged, ("512", "1024", "2048"), strict=True):
        entry["stage"] = stage
    got = convergence(staged)
    assert got["loss_drop"] is None and got["converged"] is None
    staged[1]["stage"] = "2048"
    assert convergence(staged)["loss_drop"] == 0.5
