import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from harness.data.dataset import EvaluationSet, part_frames
from harness.data.splits import load_split
from harness.errors import ConfigError, HarnessError
from harness.run.records import load_records
from harness.run.runner import RunRequest, run_repeats
from harness.train.engine import (
    Optimisation,
    TrainingInterrupted,
    epoch_batches,
    epoch_order,
    evaluate,
    iter_predictions,
    lr_factor,
    resolve_device,
    train_and_evaluate,
)
from harness.train.method import get_method, resolve_config

TINY = [
    "model.depth=2",
    "model.channels=8",
    "train.epochs=2",
    "train.batch_size=2",
    "train.eval_every=1",
]


def test_lr_schedule_by_hand():
    base, final = 0.002, 1e-5
    assert lr_factor(0, 4, 20, base, final) == 0.0
    assert lr_factor(2, 4, 20, base, final) == 0.5
    assert lr_factor(4, 4, 20, base, final) == pytest.approx(1.0)
    # halfway through the cosine: (1 + floor) / 2
    assert lr_factor(12, 4, 20, base, final) == pytest.approx((1 + final / base) / 2)
    assert lr_factor(20, 4, 20, base, final) * base == pytest.approx(final)
    assert lr_factor(8, 4, 20, base, final) == pytest.approx(
        final / base + (1 - final / base) * 0.5 * (1 + math.cos(math.pi * 4 / 16))
    )


def test_a_warm_up_rises_from_its_start_by_hand():
    # optim.warmup_start 1e-4 (CENet's authors' min_lr) to lr 0.01 over 4 steps: 1e-4,
    # 1e-4 + 9.9e-3 / 4 = 0.002575, 0.00505, 0.007525, then 0.01 (the cosine's start).
    base, final, start = 0.01, 1e-4, 1e-4
    lrs = [base * lr_factor(k, 4, 20, base, final, warmup_start=start) for k in range(5)]
    assert lrs == pytest.approx([1e-4, 0.002575, 0.00505, 0.007525, 0.01], rel=1e-12)
    # after the warm-up the schedule is the one from 0's
    assert lr_factor(8, 4, 20, base, final, warmup_start=start) == lr_factor(8, 4, 20, base, final)
    assert lr_factor(1, 4, 20, base, final, "2dpass", start) * base == pytest.approx(0.002575)


def test_a_warm_up_start_above_the_rate_under_onecycle_or_without_a_warm_up_is_refused():
    method, split = get_method("cenet"), load_split("toy")
    assert resolve_config(method, split).optim.warmup_start == 1e-4  # the authors' min_lr
    assert resolve_config(get_method("waffleiron"), split).optim.warmup_start == 0.0
    for overrides, why in (
        (["optim.lr=0.00005", "optim.final_lr=0"], "optim.warmup_start: 0.0001 is above optim.lr"),
        (["optim.schedule=onecycle"], "onecycle's rise starts from optim.lr / 25"),
        (["optim.warmup_epochs=0"], "with optim.warmup_epochs=0: no warm-up rises from it"),
    ):
        with pytest.raises(ConfigError, match=why):
            resolve_config(method, split, overrides).check_trainable()


def test_onecycle_equals_torchs_one_cycle_lr():
    # FRNet's schedule: torch's OneCycleLR (cosine, two phases, div 25, final div 100) is the
    # independent reference; 20 % warm-up of 50 steps.
    base, total, warmup = 0.01, 50, 10
    model = torch.nn.Linear(1, 1)
    optimizer = torch.optim.AdamW(model.parameters(), lr=base)
    reference = torch.optim.lr_scheduler.OneCycleLR(
        optimizer, max_lr=base, total_steps=total, pct_start=warmup / total, div_factor=25.0,
        final_div_factor=100.0,
    )  # fmt: skip
    expected = []
    for _ in range(total):
        expected.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        reference.step()
    final = base / 25 / 100
    ours = [base * lr_factor(k, warmup, total, base, final, "onecycle") for k in range(total)]
    assert ours == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_the_2dpass_schedule_spans_its_cosine_over_every_step():
    # Its authors' per-step factor after the warm-up: 0.5 (1 + cos(pi (k - w) / total)).
    for k in (3, 10, 19):
        got = lr_factor(k, 3, 20, 0.24, 0.0, "2dpass")
        assert got == pytest.approx(0.5 * (1 + math.cos(math.pi * (k - 3) / 20)))
    assert lr_factor(1, 3, 20, 0.24, 0.0, "2dpass") == pytest.approx(1 / 3)


def test_epoch_order_shards_are_disjoint_and_equal():
    shards = [epoch_order(11, 5, 3, rank, 2) for rank in range(2)]
    assert len(shards[0]) == len(shards[1]) == 5
    assert not set(shards[0]) & set(shards[1])
    assert epoch_order(11, 5, 3) != epoch_order(11, 5, 4)
    assert sorted(epoch_order(11, 5, 3)) == list(range(11))


def _setup(extra=()):
    split = load_split("toy")
    method = get_method("3pnet")
    return method, split, resolve_config(method, split, TINY + list(extra))


def _train(toy_root, folder, cache, seed=7, **kw):
    method, split, config = _setup(kw.pop("extra", ()))
    return train_and_evaluate(
        method,
        split,
        toy_root,
        config,
        seed,
        folder,
        torch.device("cpu"),
        cache,
        progress=False,
        **kw,
    )


@pytest.fixture(scope="session")
def tiny_3pnet(toy_root, tmp_path_factory):
    """The TINY 3PNet of seed 7, trained once for the tests that only read its outcome
    (session-scoped, so those tests still spread over the xdist workers)."""
    base = tmp_path_factory.mktemp("tiny-3pnet")
    return _train(toy_root, base / "run", base / "cache")


def test_same_seed_same_confusion_matrix(toy_root, tmp_path, tiny_3pnet):
    a = tiny_3pnet
    b = _train(toy_root, tmp_path / "b", tmp_path / "cache")
    np.testing.assert_array_equal(a.evaluation.confusion, b.evaluation.confusion)
    assert a.evaluation.confusion.dtype == np.int64


def test_confusion_counts_every_labelled_point(toy_root, tiny_3pnet):
    from harness.data import semantickitti

    outcome = tiny_3pnet
    labelled = sum(
        int((semantickitti.read_labels(toy_root, "01", f) != -1).sum())
        for f in semantickitti.list_frames(toy_root, "01")
    )
    assert outcome.evaluation.confusion.sum() == labelled
    assert set(outcome.evaluation.per_sequence) == {"01"}
    # By distance: the same pass's bins sum to the part's matrix, and each bin's truth holds
    # the labelled points whose x, y, z norm lies in [lower, upper) (np.histogram's edges).
    per_distance = outcome.evaluation.per_distance
    np.testing.assert_array_equal(per_distance.sum(axis=0), outcome.evaluation.confusion)
    expected = np.zeros(6, dtype=np.int64)
    for f in semantickitti.list_frames(toy_root, "01"):
        points, _ = semantickitti.read_points(semantickitti.scan_path(toy_root, "01", f))
        keep = semantickitti.read_labels(toy_root, "01", f) != -1
        r = np.sqrt((points[keep].astype(np.float64) ** 2).sum(axis=1))
        expected += np.histogram(r, bins=[0, 10, 20, 30, 40, 50, np.inf])[0]
    np.testing.assert_array_equal(per_distance.sum(axis=2).sum(axis=1), expected)
    assert expected[1:].sum() > 0  # the toy's points reach past the first bin


def test_resume_after_interruption_gives_the_same_result(toy_root, tmp_path, tiny_3pnet):
    cache = tmp_path / "cache"
    whole = tiny_3pnet
    with pytest.raises(TrainingInterrupted):
        _train(toy_root, tmp_path / "cut", cache, stop_after_epoch=1)
    assert (tmp_path / "cut" / "last.pt").is_file()
    resumed = _train(toy_root, tmp_path / "cut", cache)
    assert resumed.resumed_from_epoch == 1
    np.testing.assert_array_equal(whole.evaluation.confusion, resumed.evaluation.confusion)
    assert [h["loss"] for h in whole.history] == [h["loss"] for h in resumed.history]


def test_a_checkpoint_of_another_option_value_is_not_resumed(toy_root, tmp_path):
    """A method option changes the numbers (here the order of the training transforms): a
    last.pt trained with one value must not continue under another."""
    cache, folder = tmp_path / "cache", tmp_path / "cut"
    with pytest.raises(TrainingInterrupted):
        _train(toy_root, folder, cache, stop_after_epoch=1)
    with pytest.raises(HarnessError, match="checkpoint of another configuration"):
        _train(toy_root, folder, cache, extra=["options.training_order=augment-first"])


def test_best_checkpoint_policy_is_recorded(toy_root, tmp_path):
    outcome = _train(
        toy_root, tmp_path / "b", tmp_path / "cache", extra=["train.checkpoint_policy=best"]
    )
    assert outcome.checkpoint.endswith("best.pt") and outcome.best_epoch in (1, 2)
    best_miou = max(h["val_miou_all"] for h in outcome.history)
    assert outcome.evaluation.miou_all == pytest.approx(best_miou, abs=1e-3)


def test_instance_cutmix_bank_is_cached_per_training_frames(toy_root, tmp_path):
    cache = tmp_path / "cache"
    _train(
        toy_root,
        tmp_path / "c",
        cache,
        extra=["augment.instance_cutmix=true", "augment.geometry_aware=true"],
    )
    banks = list((cache / "instance-banks").glob("toy-*.npz"))
    assert len(banks) == 1


def test_tta_votes_evaluate(toy_root, tmp_path):
    method, split, config = _setup(["eval.tta_votes=3"])
    model = method.build_model(config, split)
    frames = part_frames(split, toy_root, ("val",))
    data = EvaluationSet(split, toy_root, frames, method.pipeline(config, split), votes=3, seed=1)
    assert len(data[0].votes) == 3
    result = evaluate(model, data, config, torch.device("cpu"), progress=False)
    assert result.confusion.sum() > 0


def test_epoch_batches_drop_the_tail_or_keep_one_short_batch():
    assert [len(b) for b in epoch_batches(11, 5, 3, batch=4)] == [4, 4]  # 3 left out
    assert sum(epoch_batches(11, 5, 3, batch=4), []) == epoch_order(11, 5, 3)[:8]
    assert epoch_batches(3, 5, 3, batch=4) == [epoch_order(3, 5, 3)]
    assert epoch_batches(1, 5, 3, batch=2, rank=1, world=2) == []


def test_batched_scoring_predicts_what_scan_by_scan_scoring_predicts(toy_root):
    # Padding a scan into a batch with larger ones must not change its predictions: 8 scans
    # with 2 votes each, scored one by one and 3 at a time (the last batch short).
    method, split, config = _setup(["eval.tta_votes=2"])
    torch.manual_seed(3)
    model = method.build_model(config, split)
    frames = part_frames(split, toy_root, ("val",))
    data = EvaluationSet(split, toy_root, frames, method.pipeline(config, split), 2)
    by_batch = {}
    for batch_size in (1, 3):
        config.train.batch_size = batch_size
        by_batch[batch_size] = [
            p for _, p in iter_predictions(model, data, config, torch.device("cpu"), progress=False)
        ]
        by_batch[batch_size, "cm"] = evaluate(model, data, config, torch.device("cpu"), False)
    assert len(by_batch[1]) == len(by_batch[3]) == len(frames) == 8
    assert len({int(p.max()) for p in by_batch[1]}) > 1  # not one class for every scan
    for one, three in zip(by_batch[1], by_batch[3]):
        np.testing.assert_array_equal(one, three)
    np.testing.assert_array_equal(by_batch[1, "cm"].confusion, by_batch[3, "cm"].confusion)


def test_loader_workers_do_not_change_the_run(toy_root, tmp_path):
    inline = _train(toy_root, tmp_path / "a", tmp_path / "c", extra=["train.num_workers=0"])
    workers = _train(toy_root, tmp_path / "b", tmp_path / "c", extra=["train.num_workers=2"])
    np.testing.assert_array_equal(inline.evaluation.confusion, workers.evaluation.confusion)
    assert [h["loss"] for h in inline.history] == [h["loss"] for h in workers.history]


@pytest.mark.parametrize(
    "assignment, match",
    [
        ("optim.lrate=1", r"--set optim\.lrate: unknown key; optim has lr, weight_decay"),
        ("optimizer.lr=1", r"--set optimizer\.lr: unknown key; sections are model, data"),
        ("optim.lr=fast", r"--set optim\.lr=fast: expected a number"),
        ("train.epochs=2.5", r"--set train\.epochs=2\.5: expected a whole number"),
        ("model.gate=maybe", r"--set model\.gate=maybe: expected true or false"),
        ("train.checkpoint_policy=worst", r"train\.checkpoint_policy: 'worst' is not one of"),
        ("lr", r"--set 'lr': expected section\.key=value"),
    ],
)
def test_bad_overrides(assignment, match):
    with pytest.raises(ConfigError, match=match):
        _setup([assignment])


def test_device_that_is_not_there():
    if torch.cuda.is_available():
        pytest.skip("a CUDA device is present")
    with pytest.raises(HarnessError, match="--device cuda: no CUDA device"):
        resolve_device("cuda")
    with pytest.raises(HarnessError, match="expected cpu, cuda or cuda:N"):
        resolve_device("tpu")


def test_missing_root_fails_before_work(tmp_path):
    request = RunRequest("3pnet", "kitti_small", tmp_path / "nowhere", tmp_path / "results")
    with pytest.raises(HarnessError, match="nowhere: SemanticKITTI root does not exist"):
        run_repeats(request)
    assert not (tmp_path / "results").exists()


def test_two_processes_on_gloo(toy_root, tmp_path):
    from harness.run.launch import spawn_local

    request = RunRequest(
        "3pnet",
        "toy",
        toy_root,
        tmp_path / "results",
        overrides=TINY,
        progress=False,
        cache_dir=tmp_path / "c",
    )
    spawn_local(request, 2)
    [record] = load_records(tmp_path / "results")
    assert record["protocol"]["processes"] == 2
    # The summed confusion matrix equals one process evaluating the same final weights.
    method, split, config = _setup()
    model = method.build_model(config, split)
    state = torch.load(
        Path(record["record_path"]).parent / record["checkpoint"],
        map_location="cpu",
        weights_only=True,
    )
    model.load_state_dict(state["model"])
    frames = part_frames(split, toy_root, ("val",))
    single = evaluate(
        model,
        EvaluationSet(split, toy_root, frames, method.pipeline(config, split)),
        config,
        torch.device("cpu"),
        progress=False,
    )
    np.testing.assert_array_equal(np.array(record["confusion"]), single.confusion)


@pytest.mark.xdist_group("two_rank_runs")
def test_two_ranks_resumed_train_as_if_never_stopped(two_rank_runs):
    # Each rank draws its own DropPath masks. A resumed run must draw, on every rank, what
    # the uninterrupted run drew; restoring the one random state the checkpoint holds (the
    # writing rank's) on every rank did not. The runs: tests/two_ranks.py.
    whole, cut = (
        np.load(two_rank_runs / "whole" / "losses.npy"),
        np.load(two_rank_runs / "cut" / "losses.npy"),
    )
    assert len(whole) == 2
    np.testing.assert_array_equal(whole, cut)


def test_standard_setup_defaults_follow_the_recipe():
    method, split = get_method("3pnet"), load_split("kitti_standard")
    config = resolve_config(method, split)
    assert (
        config.augment.polarmix
        and config.augment.instance_cutmix
        and config.augment.cutmix_max_per_class == 40
    )
    small = resolve_config(method, load_split("kitti_small"))
    assert not small.augment.polarmix and not small.augment.instance_cutmix


def test_trainval_and_polarmix_run_end_to_end_and_are_recorded(toy_root, tmp_path):
    request = RunRequest(
        "3pnet", "toy", toy_root, tmp_path / "results", progress=False, cache_dir=tmp_path / "c",
        overrides=TINY + ["train.trainval=true", "augment.polarmix=true", "augment.instance_cutmix=true"],
    )  # fmt: skip
    [outcome] = run_repeats(request)
    record = outcome.record
    assert (
        record["protocol"]["trainval"] is True and record["config"]["augment"]["polarmix"] is True
    )
    # train + val: classes of the validation sequence now count as seen in training
    assert record["class_flags"]["truck"]["in_train"]


def test_policy_last_scores_once_and_never_twice(toy_root, tmp_path, monkeypatch):
    # Finding 8: without eval_every, policy last evaluates once, after the last epoch; with
    # eval_every=1 the last epoch is not scored a second time; the weights are the same.
    import harness.train.engine as engine

    calls = []
    real = engine.evaluate
    monkeypatch.setattr(engine, "evaluate", lambda *a, **k: calls.append(1) or real(*a, **k))
    method, split, config = _setup()
    config.train.eval_every = None
    once = train_and_evaluate(method, split, toy_root, config, 7, tmp_path / "a",
                              torch.device("cpu"), tmp_path / "c", progress=False)  # fmt: skip
    assert len(calls) == 1 and [("val_miou_all" in h) for h in once.history] == [False, True]
    calls.clear()
    every = _train(toy_root, tmp_path / "b", tmp_path / "c")  # TINY has eval_every=1
    assert len(calls) == 2  # epoch 1, then the final weights once
    np.testing.assert_array_equal(once.evaluation.confusion, every.evaluation.confusion)


def test_best_policy_reuses_the_validation_of_the_chosen_weights(toy_root, tmp_path, monkeypatch):
    import harness.train.engine as engine

    calls = []
    real = engine.evaluate
    monkeypatch.setattr(engine, "evaluate", lambda *a, **k: calls.append(1) or real(*a, **k))
    _train(toy_root, tmp_path / "b", tmp_path / "c", extra=["train.checkpoint_policy=best"])
    assert len(calls) == 2  # one validation per epoch, none repeated at the end (toy has no test)


def test_every_labelled_part_is_scored_with_the_same_weights(toy_root, tmp_path):
    # Finding 3: a split with a test part scores val and test from one training; here the test
    # part is the validation sequence plus one unlabelled point far outside the crop box in
    # each scan (other files, so no shared scan, and the same scored points), so both
    # confusion matrices must be equal.
    text = (Path(__file__).resolve().parents[1] / "splits" / "toy.yaml").read_text()
    path = tmp_path / "toy_test.yaml"
    path.write_text(text.replace('  val: {sequences: ["01"], scans: 8}',
                                 '  val: {sequences: ["01"]}\n  test: {sequences: ["02"]}'))  # fmt: skip
    root = tmp_path / "data"
    shutil.copytree(toy_root, root)
    shutil.copytree(root / "sequences" / "01", root / "sequences" / "02")
    for scan in (root / "sequences" / "02" / "velodyne").glob("*.bin"):
        with scan.open("ab") as f:
            f.write(np.array([1000.0, 1000.0, 1000.0, 0.0], dtype="<f4").tobytes())
        with (scan.parent.parent / "labels" / (scan.stem + ".label")).open("ab") as f:
            f.write(np.zeros(1, dtype="<u4").tobytes())  # unlabelled: never scored
    request = RunRequest("3pnet", str(path), root, tmp_path / "results", overrides=TINY,
                         progress=False, cache_dir=tmp_path / "c", eval_part="test")  # fmt: skip
    [outcome] = run_repeats(request)
    parts = outcome.record["parts"]
    assert sorted(parts) == ["test", "val"] and outcome.record["eval_part"] == "val"
    assert parts["test"]["confusion"] == parts["val"]["confusion"] == outcome.record["confusion"]


def test_unlabelled_or_unlabelled_looking_parts_are_refused_before_training(
    toy_root, tmp_path, capsys
):
    # Finding 4: an unlabelled part is refused (pointing to export), missing label files too.
    from harness.cli.main import main

    argv = ["run", "--method", "3pnet", "--split", "kitti_standard", "--eval-part", "test",
            "--root", str(toy_root), "--results", str(tmp_path / "r")]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "part test of split kitti_standard has no labels" in err and "harness export" in err
    broken = tmp_path / "broken"
    shutil.copytree(toy_root, broken)
    shutil.rmtree(broken / "sequences" / "01" / "labels")
    argv = ["run", "--method", "3pnet", "--split", "toy", "--root", str(broken),
            "--results", str(tmp_path / "r"), "--quiet"] + [a for o in TINY for a in ("--set", o)]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "8 scans of the labelled val part of split toy have no label file" in err
    assert not list((tmp_path / "r").glob("runs/*/*/*/*/last.pt"))  # nothing trained


def test_trainval_bank_is_never_reused_by_train_only_runs(toy_root, tmp_path):
    # Finding 5: the bank is keyed by its frame list; bicycles appear in validation only.
    from harness.data.dataset import class_ids, training_bank

    split = load_split("toy")
    bicycle = split.classes.index("bicycle")
    cache = tmp_path / "cache"
    both = training_bank(split, toy_root, part_frames(split, toy_root, ("train", "val")), cache)
    train = training_bank(split, toy_root, part_frames(split, toy_root, ("train",)), cache)
    assert len(list((cache / "instance-banks").glob("*.npz"))) == 2
    assert bicycle in class_ids(split, ("bicycle",))
    assert len(train.instances[bicycle]) == 0
    assert len(both.instances[bicycle]) > 0


def test_a_relabelled_copy_builds_its_own_bank(toy_root, tmp_path):
    """The review's case: person points relabelled as road kept the old bank of persons."""
    import shutil

    from harness.data.dataset import training_bank

    split = load_split("toy")
    person = split.classes.index("person")
    cache = tmp_path / "cache"
    original = training_bank(split, toy_root, part_frames(split, toy_root, ("train",)), cache)
    assert len(original.instances[person]) > 0
    copy = tmp_path / "copy"
    shutil.copytree(toy_root, copy)
    for path in (copy / "sequences" / "00" / "labels").glob("*.label"):
        raw = np.fromfile(path, dtype="<u4")
        semantic = raw & 0xFFFF
        raw[semantic == 30] = (raw[semantic == 30] & ~np.uint32(0xFFFF)) | 40  # person -> road
        raw.tofile(path)
    relabelled = training_bank(split, copy, part_frames(split, copy, ("train",)), cache)
    assert len(relabelled.instances[person]) == 0
    assert len(list((cache / "instance-banks").glob("*.npz"))) == 2


def test_the_optimiser_is_the_recipes_choice():
    """optim.optimizer picks torch's SGD (momentum, Nesterov) or AdamW (eps); one SGD step
    moves a weight by -lr * gradient from rest, by hand."""
    method, split, config = _setup(["optim.optimizer=sgd", "optim.momentum=0.5",
                                    "optim.nesterov=true", "optim.weight_decay=0.0",
                                    "optim.warmup_epochs=0.0"])  # fmt: skip
    weight = torch.nn.Parameter(torch.tensor([1.0, -2.0]))
    model = torch.nn.Module()
    model.weight = weight
    chosen = Optimisation.create(model, config, 10, torch.device("cpu"))
    sgd = chosen.optimizer
    assert isinstance(sgd, torch.optim.SGD)
    assert sgd.defaults["momentum"] == 0.5 and sgd.defaults["nesterov"] is True
    lr = chosen.lr  # the schedule's rate at step 0
    chosen.step((weight * torch.tensor([3.0, 4.0])).sum())
    # Nesterov from rest: buffer = g, update = g + momentum * g = 1.5 g
    assert torch.allclose(
        weight.detach(), torch.tensor([1.0, -2.0]) - lr * 1.5 * torch.tensor([3.0, 4.0])
    )
    _, _, adamw = _setup(["optim.eps=1e-6"])
    adam = Optimisation.create(torch.nn.Linear(2, 2), adamw, 10, torch.device("cpu")).optimizer
    assert isinstance(adam, torch.optim.AdamW) and adam.defaults["eps"] == 1e-6
    with pytest.raises(ConfigError, match="optim.optimizer: 'lamb' is not one of"):
        _setup(["optim.optimizer=lamb"])
    with pytest.raises(ConfigError, match="optim.nesterov: Nesterov's method needs optim.momentum"):
        _setup(["optim.optimizer=sgd", "optim.nesterov=true", "optim.momentum=0"])


def test_adamw_over_all_parameters_at_once_steps_as_parameter_by_parameter_bit_for_bit():
    """The harness's AdamW takes its steps over all parameters at once (foreach); torch's
    per-parameter loop (what a checkpoint saved before that resumes on, its groups holding
    foreach=None) is the reference: 50 steps of warm-up + cosine with weight decay, equal
    weights, moments and rates."""
    _, _, config = _setup(["optim.weight_decay=0.05", "optim.warmup_epochs=1", "train.epochs=5"])
    runs = []
    for foreach in (True, False):
        torch.manual_seed(0)
        model = torch.nn.Sequential(torch.nn.Linear(6, 16), torch.nn.LayerNorm(16),
                                    torch.nn.GELU(), torch.nn.Linear(16, 3))  # fmt: skip
        before = [p.detach().clone() for p in model.parameters()]
        optimisation = Optimisation.create(model, config, 10, torch.device("cpu"))
        assert optimisation.optimizer.defaults["foreach"] is True
        for group in optimisation.optimizer.param_groups:
            group["foreach"] = foreach
        data, lrs = torch.Generator().manual_seed(1), []
        for _ in range(50):
            lrs.append(optimisation.lr)
            optimisation.step(model(torch.randn(8, 6, generator=data)).square().mean())
        moments = [s[key] for s in optimisation.optimizer.state.values()
                   for key in ("exp_avg", "exp_avg_sq")]  # fmt: skip
        runs.append((list(model.parameters()), moments, lrs))
    (weights, moments, lrs), (weights_ref, moments_ref, lrs_ref) = runs
    assert lrs == lrs_ref and lrs[0] == 0.0 and max(lrs) == config.optim.lr
    assert not any(torch.equal(w, b) for w, b in zip(weights, before))  # the steps moved them
    assert all(torch.equal(a, b) for a, b in zip(weights + moments, weights_ref + moments_ref))
