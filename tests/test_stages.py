"""Stage-wise training (harness/train/stages.py) and CENet's three stages, by hand.

The authors' CENet trains 100 epochs at 64 x 512 (two cosine cycles of 50), then 30 at
64 x 1024 and 30 at 64 x 2048, each stage from the last one's weights with a fresh SGD and
schedule (kitti.sh, config/arch/senet-*.yml; compared with their files and scheduler in
tests/test_official_cenet.py). Here: the split of a run's steps, the schedule's restarts,
the optimiser's reset, each stage's image width, a toy run's record and a resume mid-stage.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from harness.data.splits import load_split
from harness.errors import ConfigError
from harness.train.engine import TrainingInterrupted, train_and_evaluate
from harness.train.method import get_method, resolve_config
from harness.train.optimisation import Optimisation
from harness.train.stages import Stage, plan_stages

CENET = (Stage("a", 100, 2), Stage("b", 30), Stage("c", 30))


def test_the_steps_split_in_the_authors_proportions():
    # 48 steps: 48 x 100/160 = 30, 48 x 130/160 = 39.
    plan = plan_stages(CENET, 48)
    assert plan.starts == (0, 30, 39)
    assert [plan.steps(i) for i in range(3)] == [30, 9, 9]
    assert plan.cycle_at(0) == (0, 15) and plan.cycle_at(14) == (0, 15)
    assert plan.cycle_at(15) == (15, 15) and plan.cycle_at(29) == (15, 15)
    assert plan.cycle_at(30) == (30, 9) and plan.cycle_at(47) == (39, 9)
    assert [plan.stage_at(s) for s in (0, 29, 30, 38, 39, 47)] == [0, 0, 1, 1, 2, 2]
    assert plan.restarts(30) and plan.restarts(39)
    assert not plan.restarts(0) and not plan.restarts(15)  # a cycle keeps the optimiser
    # The authors' own epochs: 160 -> 100, 30, 30 exactly.
    assert plan_stages(CENET, 160).starts == (0, 100, 130)
    # 10 steps: 6.25 -> 6, 8.125 -> 8 (halves up: 4 x 100/160 = 2.5 -> 3).
    assert plan_stages(CENET, 10).starts == (0, 6, 8)
    with pytest.raises(ConfigError, match="too few optimiser steps"):
        plan_stages(CENET, 4)  # starts 0, 3 (2.5 up), 3 (3.25): stage b gets no step


def _config(*extra):
    method, split = get_method("cenet"), load_split("toy")
    return resolve_config(method, split, ["optim.optimizer=sgd", "optim.weight_decay=0",
                                          "optim.momentum=0.9", *extra])  # fmt: skip


def _lrs_and_buffers(config, steps_per_epoch, stages=CENET):
    """The lr of every step and the SGD momentum buffer after it, under a constant gradient 1."""
    weight = torch.nn.Parameter(torch.zeros(1))
    model = torch.nn.Module()
    model.weight = weight
    opt = Optimisation.create(model, config, steps_per_epoch, torch.device("cpu"), stages)
    lrs, buffers = [], []
    for _ in range(opt.plan.total if opt.plan else 0):
        lrs.append(opt.optimizer.param_groups[0]["lr"])
        opt.step(weight.sum())  # d/dw = 1
        buffers.append(float(opt.optimizer.state[weight]["momentum_buffer"]))
    return opt, lrs, buffers


def test_every_stage_and_cycle_restarts_the_schedule_and_each_stage_the_optimiser():
    # 160 epochs of 2 steps: stages at steps 0, 200, 260; cycles of 100, 100, 60, 60 steps,
    # each a warm-up of 1 epoch from CENet's optim.warmup_start, the authors' min_lr 1e-4
    # (2 steps: lr 1e-4, then 1e-4 + (0.01 - 1e-4) / 2 = 0.00505) and a cosine from 0.01 to 1e-4.
    config = _config("train.epochs=160", "optim.warmup_epochs=1", "optim.lr=0.01",
                     "optim.final_lr=0.0001")  # fmt: skip
    opt, lrs, buffers = _lrs_and_buffers(config, 2)
    assert opt.plan.starts == (0, 200, 260) and len(lrs) == 320
    for start, length in ((0, 100), (100, 100), (200, 60), (260, 60)):
        assert lrs[start] == pytest.approx(1e-4) and lrs[start + 1] == pytest.approx(0.00505)
        for k in (2, 10, length - 1):
            cosine = 1e-4 + (0.01 - 1e-4) * 0.5 * (1 + math.cos(math.pi * (k - 2) / (length - 2)))
            assert lrs[start + k] == pytest.approx(cosine, rel=1e-12)

    # Momentum 0.9 under a gradient of 1: the buffer after n steps of one optimiser is
    # 1 + 0.9 + ... + 0.9^(n-1). The cycle at step 100 keeps it; the stages reset it.
    def buffer(n):
        return (1 - 0.9**n) / (1 - 0.9)

    assert buffers[99] == pytest.approx(buffer(100)) and buffers[100] == pytest.approx(buffer(101))
    assert buffers[199] == pytest.approx(buffer(200))
    assert buffers[200] == 1.0 and buffers[201] == pytest.approx(1.9)
    assert buffers[260] == 1.0 and buffers[319] == pytest.approx(buffer(60))


def test_a_warm_up_that_fills_a_cycle_is_refused():
    # 10 epochs of 2 steps: stages of 13 (20 x 100/160 = 12.5, up; cycles of 7 and 6),
    # 3 (16.25 down to 16) and 4 steps; a warm-up of 1.5 epochs is 3 steps, all of stage b.
    with pytest.raises(ConfigError, match="warm-up of 3 steps fills stage b's cycles of 3"):
        _lrs_and_buffers(_config("train.epochs=10", "optim.warmup_epochs=1.5"), 2)
    opt, lrs, _ = _lrs_and_buffers(_config("train.epochs=10", "optim.warmup_epochs=1"), 2)
    assert opt.plan.starts == (0, 13, 16)
    assert [opt.plan.cycle_at(s) for s in (6, 7, 12)] == [(0, 7), (7, 6), (7, 6)]  # 6.5 up
    # every warm-up starts at CENet's optim.warmup_start (the authors' min_lr)
    assert [lrs[s] for s in (0, 7, 13, 16)] == pytest.approx([1e-4] * 4)


def test_cenet_trains_its_stages_at_a_quarter_a_half_and_the_whole_width():
    method, split = get_method("cenet"), load_split("toy")
    pipeline = method.pipeline(resolve_config(method, split), split)  # toy: 32 x 512
    assert [s.name for s in pipeline.stages] == ["32 x 128", "32 x 256", "32 x 512"]
    assert [(s.epochs, s.cycles) for s in pipeline.stages] == [(100, 2), (30, 1), (30, 1)]
    scan = _toy_scan()
    for index, width in enumerate((128, 256, 512)):
        sample = pipeline.stage(index).training_sample(scan, None, np.random.default_rng(0))
        assert sample.image.shape == (5, 32, width) and sample.labels.shape == (32 * width,)
    assert pipeline.evaluation_sample(scan, None).image.shape == (5, 32, 512)
    kitti = load_split("kitti_small")
    widths = method.pipeline(resolve_config(method, kitti), kitti).stage_widths
    assert widths == (512, 1024, 2048)
    one = method.pipeline(resolve_config(method, split, ["options.stages=one"]), split)
    assert one.stages == ()
    with pytest.raises(ConfigError, match="options.width=510: .* divide by 4"):
        method.pipeline(resolve_config(method, split, ["options.width=510"]), split)
    with pytest.raises(ConfigError, match="options.stages: 'two'"):
        method.pipeline(resolve_config(method, split, ["options.stages=two"]), split)


def _toy_scan():
    from harness.data.scan import Scan

    rng = np.random.default_rng(1)
    points = rng.uniform(-20, 20, (2000, 3)).astype(np.float32)
    points[:, 2] = rng.uniform(-2, 0.5, 2000)
    return Scan(points, rng.uniform(0, 1, 2000).astype(np.float32),
                rng.integers(0, 19, 2000).astype(np.int64), None, "random")  # fmt: skip


# 2 epochs of the toy's 8 steps: stages of 10 (two cycles of 5), 3 and 3 steps; the
# interruption after epoch 1 (step 8) is inside the first stage.
TWO_EPOCHS = ["train.epochs=2", "optim.warmup_epochs=0.25", "model.depth=4",
              "model.channels=8"]  # fmt: skip


def _run(root, folder, **kw):
    method, split = get_method("cenet"), load_split("toy")
    config = resolve_config(method, split, TWO_EPOCHS)
    return train_and_evaluate(method, split, root, config, 3, folder, torch.device("cpu"),
                              folder.parent / "cache", progress=False, **kw)  # fmt: skip


def test_a_staged_toy_run_records_its_stages_and_resumes_mid_stage(toy_root, tmp_path):
    root = toy_root
    whole = _run(root, tmp_path / "whole")
    assert whole.stages == [
        {"stage": "32 x 128", "first_step": 0, "steps": 10, "cycles": 2, "authors_epochs": 100,
         "starts_from": "the initial weights"},
        {"stage": "32 x 256", "first_step": 10, "steps": 3, "cycles": 1, "authors_epochs": 30,
         "starts_from": "the last weights of stage 32 x 128"},
        {"stage": "32 x 512", "first_step": 13, "steps": 3, "cycles": 1, "authors_epochs": 30,
         "starts_from": "the last weights of stage 32 x 256"},
    ]  # fmt: skip
    assert [h["stage"] for h in whole.history] == ["32 x 128", "32 x 512"]
    with pytest.raises(TrainingInterrupted):
        _run(root, tmp_path / "cut", stop_after_epoch=1)
    resumed = _run(root, tmp_path / "cut")
    assert resumed.resumed_from_epoch == 1
    assert [h["loss"] for h in resumed.history] == [h["loss"] for h in whole.history]
    np.testing.assert_array_equal(resumed.evaluation.confusion, whole.evaluation.confusion)


def test_the_records_protocol_states_the_stages():
    from types import SimpleNamespace

    from harness.run.schema import protocol

    method, split = get_method("cenet"), load_split("toy")
    config = resolve_config(method, split)
    plan = plan_stages(CENET, 48).to_dict()
    outcome = SimpleNamespace(checkpoint_policy="last", best_epoch=None, stages=plan)
    stated = protocol(outcome, config, 1, torch.device("cpu"), split, method)["training_stages"]
    assert [(s["stage"], s["first_step"], s["steps"]) for s in stated] == [
        ("a", 0, 30), ("b", 30, 9), ("c", 39, 9)
    ]  # fmt: skip
    assert [s["starts_from"] for s in stated][1:] == ["the last weights of stage a",
                                                      "the last weights of stage b"]  # fmt: skip
    outcome.stages = None  # one stage: the protocol is as before
    assert "training_stages" not in protocol(outcome, config, 1, torch.device("cpu"), split, method)


def test_a_stage_starts_from_the_last_weights_and_best_is_refused_with_the_reason():
    method, split = get_method("cenet"), load_split("toy")
    pipeline = method.pipeline(resolve_config(method, split), split)
    assert {s.start for s in pipeline.stages} == {"last"}
    with pytest.raises(ConfigError, match="options.stage_start: 'best'.*no held-out part"):
        method.pipeline(resolve_config(method, split, ["options.stage_start=best"]), split)
