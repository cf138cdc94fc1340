"""Whether a run had stopped learning when training ended, read from its epoch history.

A run is unconverged when its mean training loss fell by more than LOSS_DROP_SHARE over
its last epoch (against the epoch before), or when its validation mIoU (where validated
during training, train.eval_every) rose by more than VAL_RISE_POINTS between its last two
validations. A run of one epoch without two validations cannot tell: `converged` is None.
Records before the `convergence` field are judged from their stored history, the same way.
"""

from __future__ import annotations

LOSS_DROP_SHARE = 0.05  # a loss still falling 5 % an epoch has more to learn
VAL_RISE_POINTS = 0.5  # mIoU points between the last two validations


def unconverged_note(run_lists: list[list[dict]]) -> str:
    """The sentence under a table that marks unconverged runs ('' where it marks none)."""
    runs = [r for runs in run_lists for r in runs]
    count = sum(of_record(r)["converged"] is None for r in runs)
    unjudged = (
        f" {count} of {len(runs)} runs are unjudged for convergence: one epoch, validated fewer "
        "than twice, where neither test can tell."
        if count
        else ""
    )
    if not any(unconverged(r) for r in runs):
        return unjudged
    return unjudged + (
        f' "k of n unconverged": k runs whose training loss fell more than '
        f"{100 * LOSS_DROP_SHARE:.0f} % over their last epoch or whose validation mIoU was "
        f"still rising (more than {VAL_RISE_POINTS} points): trained longer, they may score "
        "otherwise."
    )


def convergence(history: list[dict]) -> dict:
    """{converged, loss_drop, val_rise, reasons, the thresholds} of an epoch history
    (entries with `loss` and, where validated, `val_miou_all`)."""
    trained = [h for h in history if h.get("loss") is not None]
    vals = [h["val_miou_all"] for h in history if h.get("val_miou_all") is not None]
    drop = None
    # across a stage switch (CENet's widths: harness/train/stages.py) the losses are of other
    # inputs and restarted schedules: no drop to judge by
    if len(trained) >= 2 and trained[-2]["loss"] > 0 and _same_stage(*trained[-2:]):
        drop = round((trained[-2]["loss"] - trained[-1]["loss"]) / trained[-2]["loss"], 6)
    rise = round(vals[-1] - vals[-2], 4) if len(vals) >= 2 else None
    reasons = []
    if drop is not None and drop > LOSS_DROP_SHARE:
        reasons.append(f"training loss fell {100 * drop:.0f} % over its last epoch")
    if rise is not None and rise > VAL_RISE_POINTS:
        reasons.append(f"validation mIoU still rising ({rise:+.1f} points)")
    known = drop is not None or rise is not None
    return {
        "converged": (not reasons) if known else None,
        "loss_drop": drop,
        "val_rise": rise,
        "reasons": reasons,
        "loss_drop_share": LOSS_DROP_SHARE,
        "val_rise_points": VAL_RISE_POINTS,
    }


def of_record(record: dict) -> dict:
    """The record's convergence, or for an older record the same judgement of its history."""
    return record.get("convergence") or convergence(record.get("history") or [])


def unconverged(record: dict) -> bool:
    return of_record(record)["converged"] is False


def mark(runs: list[dict]) -> str:
    """What a table prints beside a run set's numbers: '' or ', k of n unconverged' (runs it
    cannot judge are counted in the table's note, unconverged_note)."""
    count = sum(unconverged(r) for r in runs)
    return f", {count} of {len(runs)} unconverged" if count else ""


def _same_stage(before: dict, last: dict) -> bool:
    """Whether two epochs trained in one stage (an unstaged history has none)."""
    return before.get("stage") == last.get("stage")
