"""One budget for every method (harness/budget.py): N optimiser steps of B scans,
each method's schedule shape scaled to it."""

from __future__ import annotations

import json

import pytest

from harness.budget import Budget, budget_overrides, parse_budget
from harness.data.splits import load_split
from harness.errors import ConfigError
from harness.train.method import get_method, resolve_config


@pytest.mark.parametrize(
    "text, budget",
    [("steps=120", Budget(120)), ("steps=120,batch=2", Budget(120, 2)),
     (" batch=4 , steps=7 ", Budget(7, 4))],
)  # fmt: skip
def test_a_budget_is_parsed(text, budget):
    assert parse_budget(text) == budget


@pytest.mark.parametrize(
    "text, message",
    [("epochs=3", "expected steps=N"), ("steps=0", "steps must be a whole number >= 1"),
     ("steps=1.5", "whole number"), ("batch=2", "expected steps=N"),
     ("steps=3,steps=4", "expected steps=N"), ("steps=²", "whole number"),
     ("steps=５", "whole number"), ("steps=1000000001", "at most 1,000,000,000")],
)  # fmt: skip
def test_a_bad_budget_is_one_line(text, message):
    with pytest.raises(ConfigError, match=message) as caught:
        parse_budget(text)
    assert str(caught.value).startswith(f"--budget {text!r}") and "\n" not in str(caught.value)


def test_the_schedule_shape_is_scaled_to_the_budget():
    config = resolve_config(
        get_method("waffleiron"), load_split("toy"),
        ["train.epochs=10", "optim.warmup_epochs=2", "train.eval_every=4", "train.batch_size=4"],
    )  # fmt: skip
    # 50 scans at batch 2: 25 steps a pass; 60 steps are 2.4 passes, 0.24 of the recipe's 10
    # epochs, so the warm-up (20 % of training) is 0.48 epochs = 12 steps = 20 % of 60.
    got = budget_overrides(config, Budget(60, 2), scans=50)
    assert got == ["train.batch_size=2", "train.steps=60", "train.epochs=3",
                   "optim.warmup_epochs=0.48", "train.eval_every=1"]  # fmt: skip
    # Without batch= the method keeps its own: 12 steps a pass, 5 passes, a factor of 0.5.
    own = budget_overrides(config, Budget(60), scans=50)
    assert own == ["train.batch_size=4", "train.steps=60", "train.epochs=5",
                   "optim.warmup_epochs=1.0", "train.eval_every=2"]  # fmt: skip


def test_a_batch_larger_than_the_training_part_is_refused_with_both_numbers():
    config = resolve_config(get_method("waffleiron"), load_split("toy"), [])
    assert budget_overrides(config, Budget(6, 3), scans=3)[0] == "train.batch_size=3"
    with pytest.raises(ConfigError, match=r"batch=4 is larger than the training part \(3 scans\)"):
        budget_overrides(config, Budget(6, 4), scans=3)


def test_train_steps_must_fit_its_epochs():
    from harness.train.engine import planned_steps

    config = resolve_config(get_method("waffleiron"), load_split("toy"), ["train.epochs=3"])
    assert planned_steps(config, 8) == 24
    for steps, fits in ((17, True), (24, True), (25, False), (16, False)):
        config.train.steps = steps
        if fits:
            assert planned_steps(config, 8) == steps
        else:
            with pytest.raises(ConfigError, match=f"train.steps={steps}"):
                planned_steps(config, 8)


def test_a_budgeted_run_takes_exactly_its_steps_and_records_the_budget(toy_root, tmp_path):
    from harness.run.runner import RunRequest, run_repeats

    # The toy split trains on 16 scans: 8 steps a pass at batch 2, so 10 steps are one whole
    # pass and 2 steps of a second. The cosine ends at final_lr on the last step exactly.
    request = RunRequest("waffleiron", "toy", toy_root, tmp_path, variant="ci",
                         progress=False, budget=Budget(10, 2))  # fmt: skip
    (outcome,) = run_repeats(request)
    record = json.loads((outcome.folder / "record.json").read_text())
    assert record["budget"] == {"steps": 10, "batch": 2}
    assert record["variant"] == "ci"  # the budget is in the record and digest, not the name
    assert [h["epoch"] for h in record["history"]] == [1, 2]
    final_lr = record["config"]["optim"]["final_lr"]
    assert record["history"][-1]["lr"] == pytest.approx(final_lr)
    assert record["history"][0]["lr"] > 10 * final_lr  # mid-schedule after 8 of 10 steps
    # Its convergence is judged and stored: two epochs, so the loss's last fall is known.
    first, last = (h["loss"] for h in record["history"])
    assert record["convergence"]["loss_drop"] == pytest.approx((first - last) / first, abs=1e-6)
    assert record["convergence"]["converged"] is ((first - last) / first <= 0.05)
    # Another budget is another run set.
    other = RunRequest("waffleiron", "toy", toy_root, tmp_path, variant="ci",
                       progress=False, budget=Budget(5, 2))  # fmt: skip
    from harness.run.runner import budgeted, prepare, run_identity

    resolved = budgeted(other)
    method, split, config, root, device = prepare(resolved)
    identity = run_identity(resolved, method, split, config, root, device)
    assert identity.variant == "ci" and identity.folder != outcome.folder.parent.name


def test_a_curve_budget_names_runs_as_run_does_and_excludes_the_steps_schedule(toy_root, tmp_path):
    from harness.run.curve import CurveRequest, plan_curve

    request = CurveRequest("toy", ("waffleiron", "cylinder3d"), ("4",), 1, toy_root, tmp_path,
                           budget=Budget(6))  # fmt: skip
    spec, runs, _ = plan_curve(request)  # both train batch 2 on the toy split: accepted
    assert {r.batch for r in runs} == {2} and {r.variant for r in runs} == {"default"}
    with pytest.raises(ConfigError, match="--schedule steps with --budget"):
        plan_curve(CurveRequest("toy", ("waffleiron",), ("4",), 1, toy_root, tmp_path,
                                schedule="steps", budget=Budget(6)))  # fmt: skip


def test_a_plan_table_carries_its_budget():
    from harness.report.plan import parse_plan

    text = (
        "budget: steps=100,batch=2\ntables:\n"
        "  a: {kind: runs, split: toy, rows: [{method: 3pnet}]}\n"
        "  b: {kind: runs, split: toy, budget: 'steps=50', rows: [{method: 3pnet}]}\n"
    )
    tables = parse_plan(text, "plan.yaml", "p")
    assert tables["a"].budget == Budget(100, 2) and tables["b"].budget == Budget(50)
    with pytest.raises(ConfigError, match="plan.yaml: key 'budget':"):
        parse_plan("budget: steps=x\ntables: {}\n", "plan.yaml", "p")


def test_a_variant_family_gives_each_method_its_member_and_one_budget(toy_root, tmp_path):
    from harness.run.runner import RunRequest, budgeted
    from harness.variants import known_variants, variant_overrides

    family = known_variants()["real-comparison"]
    members = dict(family.family)
    assert len(members) == 7 and family.budget == "steps=48,batch=1"
    for method, member in members.items():
        assert variant_overrides("real-comparison", method) == variant_overrides(member, method)
    with pytest.raises(ConfigError, match="--variant real-comparison: written for"):
        variant_overrides("real-comparison", "external")
    # The family's budget applies where --budget gives none, and --budget replaces it.
    request = budgeted(
        RunRequest("waffleiron", "toy", toy_root, tmp_path, variant="real-comparison")
    )
    assert request.budget == Budget(48, 1)
    assert {"train.steps=48", "train.batch_size=1"} <= set(request.budget_assignments)
    given = RunRequest("waffleiron", "toy", toy_root, tmp_path, variant="real-comparison",
                       budget=Budget(10, 2))  # fmt: skip
    assert budgeted(given).budget == Budget(10, 2)
