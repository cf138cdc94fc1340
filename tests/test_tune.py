"""`harness tune` (harness/run/tune.py): one grid, one seed a point, chosen on the tuning part."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

from harness.data.splits import load_split, split_files
from harness.errors import ConfigError, HarnessError
from harness.run.tune import parse_grid


def test_a_grid_is_parsed_and_a_bad_one_refused():
    grid = parse_grid("optim.lr=0.003, 0.01,0.03")
    assert (grid.key, grid.values) == ("optim.lr", ("0.003", "0.01", "0.03"))
    # 0.001 and 1e-3 train one and the same point
    for bad in (
        "optim.lr=0.1",
        "lr=0.1,0.2",
        "optim.lr",
        "optim.lr=0.1,0.1",
        "optim.lr=0.001,1e-3",
    ):
        with pytest.raises(ConfigError, match="--grid"):
            parse_grid(bad)


def test_pandaset_002_has_a_tuning_part_disjoint_from_train_and_val():
    split = load_split("pandaset_002")
    frames = {name: set(part.frames) for name, part in split.parts.items()}
    assert frames["tune"] == {f"{i:02d}" for i in range(50, 56)}
    assert not frames["tune"] & (frames["train"] | frames["val"])
    assert split.parts["val"].frames == tuple(f"{i:02d}" for i in range(60, 80))
    from harness.train.engine import scored_parts

    assert scored_parts(split) == ("val",)  # a run of the split never scores tune


def _split_with_tune_part(tmp_path):
    text = split_files()["toy"].read_text()
    text = text.replace('train: {sequences: ["00"], scans: 16}',
                        'train: {sequences: ["00"], frames: "000000-000011", scans: 12}\n'
                        '  tune: {sequences: ["00"], frames: "000012-000015", scans: 4}')  # fmt: skip
    path = tmp_path / "toytune.yaml"
    path.write_text(text.replace("name: toy", "name: toytune"))
    return path


def test_tune_chooses_on_the_tuning_part_and_run_applies_and_names_it(toy_root, tmp_path):
    from harness.budget import Budget
    from harness.run.runner import RunRequest, run_repeats
    from harness.run.tune import tune

    split = _split_with_tune_part(tmp_path)
    results = tmp_path / "r"
    base = RunRequest("waffleiron", str(split), toy_root, results, variant="ci",
                      progress=False, budget=Budget(4, 2))  # fmt: skip
    result = tune(base, parse_grid("optim.lr=0.0001,0.01"))
    assert result["grid"] == {"key": "optim.lr", "values": ["0.0001", "0.01"]}
    records = [json.loads((results / p["records"][0] / "record.json").read_text())
               for p in result["points"]]  # fmt: skip
    # Each point trained on train and was scored on the tuning part's 4 scans, never on val.
    for record, point in zip(records, result["points"]):
        assert record["split"] == "toytune-tune" and list(record["parts"]) == ["val"]
        assert record["run_set"]["data"]["val"]["scans"] == 4
        assert record["config"]["optim"]["lr"] == float(point["value"])
    assert len({r["seed"] for r in records}) == 1  # one seed, the same for every point
    best = max(result["points"], key=lambda p: p["miou"])["value"]
    assert result["choice"] == {"optim.lr": best}
    # A run with --tuning trains with the choice and names the file.
    request = RunRequest("waffleiron", str(split), toy_root, results, variant="ci",
                         progress=False, budget=Budget(4, 2), tuning=results / "tuning")  # fmt: skip
    (outcome,) = run_repeats(request)
    record = json.loads((outcome.folder / "record.json").read_text())
    assert record["config"]["optim"]["lr"] == float(best)
    assert record["tuning"]["choice"] == {"optim.lr": best}
    assert record["tuning"]["file"] == "waffleiron/toytune/ci-steps-4_batch-2.json"
    # Untuned for this budget: refused, naming what is missing.
    other = RunRequest("waffleiron", str(split), toy_root, results, variant="ci",
                       progress=False, budget=Budget(6, 2), tuning=results / "tuning")  # fmt: skip
    with pytest.raises(HarnessError, match="no tuning of waffleiron on toytune"):
        run_repeats(other)


def test_a_split_without_a_tuning_part_is_refused(tmp_path):
    from harness.run.tune import tuning_split_file

    with pytest.raises(ConfigError, match="--split toy: no 'tune' part"):
        tuning_split_file("toy", tmp_path)


def test_a_flat_schedule_stays_flat_at_every_grid_point(tmp_path):
    """Cylinder3D's CPU variant holds lr = final lr = 0.01; a grid point of 0.003 with the
    final rate left at 0.01 would be refused (final above peak) or no longer flat."""
    from harness.run.runner import RunRequest
    from harness.run.tune import _flat_schedule

    flat = RunRequest("cylinder3d", "pandaset_002", tmp_path, tmp_path, variant="cpu-cylinder3d")
    assert _flat_schedule(flat)
    decaying = RunRequest("frnet", "pandaset_002", tmp_path, tmp_path, variant="cpu-real-frnet")
    assert not _flat_schedule(decaying)


@pytest.mark.parametrize("grid, why", [
    ("optim.lr=0.01,abc", "abc"),  # a typo in the last value
    ("optim.lr=0.01,-1", "-1"),  # out of range
    ("optim.nosuch=1,2", "nosuch"),  # no such key
])  # fmt: skip
def test_every_grid_point_is_refused_before_the_first_trains(
    tmp_path, monkeypatch, capsys, grid, why
):
    from harness.cli.main import main
    from harness.run import sharing

    def trained(*args, **kwargs):
        raise AssertionError("a point trained before the grid was checked")

    monkeypatch.setattr(sharing, "run_repeats", trained)
    split = _split_with_tune_part(tmp_path)
    argv = ["tune", "--method", "waffleiron", "--split", str(split), "--results",
            str(tmp_path / "r"), "--grid", grid, "--quiet"]  # fmt: skip
    assert main(argv) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and error[0].startswith("harness: error:") and why in error[0]
    assert not (tmp_path / "r" / "runs").exists()


def test_a_good_grid_passes_the_check_with_a_flat_schedule(tmp_path):
    # Cylinder3D's flat schedule: 0.003 is below its flat final rate 0.01, trained with the
    # final rate moved along (refused if the check forgot the rule). No data is read.
    from harness.run.runner import RunRequest
    from harness.run.tune import _grid_requests, tuning_split_file

    def _check_points(request, grid):  # every point resolved as tune() resolves it first
        _grid_requests(request, grid, tuning_split_file(request.split, tmp_path / "tuning"))

    flat = RunRequest("cylinder3d", "pandaset_002", tmp_path, tmp_path, variant="cpu-cylinder3d")
    _check_points(flat, parse_grid("optim.lr=0.003,0.03"))
    with pytest.raises(ConfigError, match="final"):  # a final rate above the peak 0.01
        _check_points(flat, parse_grid("optim.final_lr=0.02,0.03"))


def test_the_point_past_an_edge_by_hand():
    from harness.run.tune import beyond_edge

    def points(*pairs):
        return [{"value": v, "miou": m} for v, m in pairs]

    # best at the highest: 0.03 * (0.03 / 0.01) = 0.09; at the lowest: 0.003 * 0.3 = 0.0009
    assert beyond_edge(points(("0.003", 4.5), ("0.01", 6.4), ("0.03", 8.3))) == "0.09"
    assert beyond_edge(points(("0.003", 9.1), ("0.01", 5.2), ("0.03", 5.3))) == "0.0009"
    assert beyond_edge(points(("0.03", 9.1), ("0.003", 5.2), ("0.01", 5.3))) == "0.09"  # any order
    assert beyond_edge(points(("0.003", 7.1), ("0.01", 14.2), ("0.03", 13.4))) is None
    # equals: the first is the choice (here the lowest, so the step goes down)
    assert beyond_edge(points(("0.01", 5.0), ("0.03", 5.0))) == "0.00333333"
    # close values: six digits keep the step new and past the edge (0.1 * 0.1 / 0.0999)
    assert beyond_edge(points(("0.0999", 1.0), ("0.1", 2.0))) == "0.1001"
    # a step that six digits cannot tell from the edge is no point
    assert beyond_edge(points(("1.0000001", 1.0), ("1.0000002", 2.0))) is None
    # whole numbers stay whole: 2000 * 2 = 4000; 4 * 4 / 3 = 5.33 -> 5
    assert beyond_edge(points(("1000", 1.0), ("2000", 2.0))) == "4000"
    assert beyond_edge(points(("3", 1.0), ("4", 2.0))) == "5"
    assert beyond_edge(points(("0.003", 6.0), ("0.01", 7.0), ("0.03", 7.0))) is None
    # a grid through zero steps by the difference; a grid of words has no edge
    assert beyond_edge(points(("0", 1.0), ("1", 2.0), ("2", 3.0))) == "3"
    assert beyond_edge(points(("a", 1.0), ("b", 2.0))) is None


def _fake_training(monkeypatch, score):
    """Every point 'trains' by writing, for each of its repeats, a one-class record scored
    score(lr) on its tuning part (score(lr, repeat) where score takes two arguments)."""
    import inspect

    from harness.run import sharing

    trained = []
    per_repeat = len(inspect.signature(score).parameters) == 2

    def run_repeats(request, on_outcome=None):
        lr = float([o for o in request.overrides if o.startswith("optim.lr=")][-1].split("=")[1])
        trained.append(lr)
        outcomes = []
        for repeat in range(request.repeats):
            folder = request.results / "runs" / f"point{len(trained)}" / f"repeat{repeat}"
            folder.mkdir(parents=True)
            iou = score(lr, repeat) if per_repeat else score(lr)
            part = {"class_flags": {"a": {"in_train": True}}, "iou": {"a": iou}}
            record = {"parts": {"val": part}, "classes": ["a"]}
            (folder / "record.json").write_text(json.dumps(record))
            outcomes.append(SimpleNamespace(repeat=repeat, folder=folder, seed=7 + repeat,
                                            status="run", note=""))  # fmt: skip
        return outcomes

    monkeypatch.setattr(sharing, "run_repeats", run_repeats)
    return trained


def test_tune_extends_past_the_edge_until_the_best_is_inside(tmp_path, monkeypatch):
    import math

    from harness.run.runner import RunRequest
    from harness.run.tune import tune

    results = tmp_path / "r"
    # a peak at 0.1: 0.003 4.8, 0.01 10.0, 0.03 14.8, then 0.09 19.5 and 0.27 15.7
    trained = _fake_training(monkeypatch, lambda lr: 20 - 10 * abs(math.log10(lr / 0.1)))
    base = RunRequest("waffleiron", str(_split_with_tune_part(tmp_path)), tmp_path, results,
                      variant="ci", progress=False)  # fmt: skip
    result = tune(base, parse_grid("optim.lr=0.003,0.01,0.03"), extend=3)
    assert trained == [0.003, 0.01, 0.03, 0.09, 0.27]  # stopped once 0.09 was inside
    assert result["extended"] == ["0.09", "0.27"] and not result["at_edge"]
    assert result["choice"] == {"optim.lr": "0.09"}
    # one extension allowed: it stops at 0.09, still at the edge, and says so
    trained.clear()
    result = tune(replace_results(base, tmp_path / "r1"), parse_grid("optim.lr=0.003,0.01,0.03"),
                  extend=1)  # fmt: skip
    assert trained == [0.003, 0.01, 0.03, 0.09] and result["at_edge"]
    # no extension: the grid alone, flagged
    trained.clear()
    result = tune(replace_results(base, tmp_path / "r2"), parse_grid("optim.lr=0.003,0.01,0.03"))
    assert trained == [0.003, 0.01, 0.03] and result["at_edge"] and result["extended"] == []


def replace_results(base, results):
    from dataclasses import replace

    return replace(base, results=results)


def test_a_point_past_the_edge_that_cannot_train_ends_the_extension(tmp_path, monkeypatch):
    from harness.run.runner import RunRequest
    from harness.run.tune import tune

    results = tmp_path / "r"
    trained = _fake_training(monkeypatch, lambda lr: -1000 * lr)  # the lower the better
    base = RunRequest("waffleiron", str(_split_with_tune_part(tmp_path)), tmp_path, results,
                      variant="ci", progress=False)  # fmt: skip
    # 1e-5 is the ci variant's final rate (allowed, equal); 1e-6 is below it: refused, not run
    result = tune(base, parse_grid("optim.lr=0.001,0.0001"), extend=3)
    assert trained == [0.001, 0.0001, 1e-05]
    assert result["extension_refused"].startswith("optim.lr=1e-06") and result["at_edge"]


def test_a_point_past_the_edge_that_diverges_ends_the_extension(tmp_path, monkeypatch):
    from harness.run import sharing
    from harness.run.runner import RunRequest
    from harness.run.tune import tune
    from harness.train.optimisation import TrainingDiverged

    results = tmp_path / "r"
    trained = _fake_training(monkeypatch, lambda lr: 1000 * lr)  # the higher the better
    scored = sharing.run_repeats

    def diverging(request, on_outcome=None):
        if any(o == "optim.lr=0.09" for o in request.overrides):
            trained.append(0.09)
            raise TrainingDiverged(3, "the loss is nan")
        return scored(request, on_outcome)

    monkeypatch.setattr(sharing, "run_repeats", diverging)
    base = RunRequest("waffleiron", str(_split_with_tune_part(tmp_path)), tmp_path, results,
                      variant="ci", progress=False)  # fmt: skip
    result = tune(base, parse_grid("optim.lr=0.003,0.01,0.03"), extend=2)
    assert trained == [0.003, 0.01, 0.03, 0.09]  # nothing tried past the diverged point
    assert result["choice"] == {"optim.lr": "0.03"} and result["at_edge"]
    assert result["extension_refused"] == (
        "optim.lr=0.09: training diverged at step 3: the loss is nan; no record was written"
    )
    # a grid point that diverges is the user's grid: the tune stops with it
    with pytest.raises(TrainingDiverged):
        tune(replace_results(base, tmp_path / "r2"), parse_grid("optim.lr=0.03,0.09"))


def test_a_point_another_process_holds_is_waited_for_while_the_others_train(tmp_path, monkeypatch):
    """Two tunes of one grid at once: the point the other holds (busy at the first two
    looks) is looked at again after the points this one trains, until its records are
    there; the tuning file then holds every point, as it would without the other."""
    from harness.run import sharing
    from harness.run.runner import RunRequest
    from harness.run.tune import tune

    looks, slept = {"0.01": 0}, []
    fake = _fake_training(monkeypatch, lambda lr: {0.01: 5.0, 0.03: 4.0}[lr])
    trains = sharing.run_repeats

    def held(request, on_outcome=None):
        if "optim.lr=0.01" in request.overrides and looks["0.01"] < 2:
            looks["0.01"] += 1
            return [SimpleNamespace(repeat=0, folder=tmp_path / "held", seed=7, status="busy",
                                    note="held by someone pid 1")]  # fmt: skip
        return trains(request, on_outcome)

    monkeypatch.setattr(sharing, "run_repeats", held)
    monkeypatch.setattr(sharing.time, "sleep", slept.append)
    base = RunRequest("waffleiron", str(_split_with_tune_part(tmp_path)), tmp_path,
                      tmp_path / "r", variant="ci", progress=False)  # fmt: skip
    result = tune(base, parse_grid("optim.lr=0.01,0.03"))
    assert fake == [0.03, 0.01]  # 0.03 while 0.01 was held, then 0.01 at the third look
    assert slept == [sharing.BUSY_POLL_SECONDS] * 2
    assert [p["miou"] for p in result["points"]] == [5.0, 4.0]
    assert result["choice"] == {"optim.lr": "0.01"}


def test_with_several_seeds_a_point_scores_their_mean(tmp_path, monkeypatch):
    """A lucky seed: repeat 0 puts 0.03 ahead (9 against 8), repeat 1 puts it far behind
    (3 against 8). One seed chooses 0.03; two choose 0.01 by the means 8.0 and 6.0."""
    from harness.run.runner import RunRequest
    from harness.run.tune import tune

    scores = {(0.01, 0): 8.0, (0.01, 1): 8.0, (0.03, 0): 9.0, (0.03, 1): 3.0}
    _fake_training(monkeypatch, lambda lr, repeat: scores[(lr, repeat)])
    base = RunRequest("waffleiron", str(_split_with_tune_part(tmp_path)), tmp_path,
                      tmp_path / "r", variant="ci", progress=False)  # fmt: skip
    grid = parse_grid("optim.lr=0.01,0.03")
    assert tune(base, grid)["choice"] == {"optim.lr": "0.03"}
    result = tune(replace_results(base, tmp_path / "r2"), grid, seeds=2)
    assert result["choice"] == {"optim.lr": "0.01"} and result["seeds_per_point"] == 2
    low, high = result["points"]
    assert (low["miou"], low["mious"]) == (8.0, [8.0, 8.0])
    assert (high["miou"], high["mious"], high["seeds"]) == (6.0, [9.0, 3.0], [7, 8])
    assert len(set(high["records"])) == 2
    with pytest.raises(ConfigError, match="--seeds 0: must be 1 or more"):
        tune(base, grid, seeds=0)


def test_tuning_again_with_more_seeds_trains_only_the_new_ones(toy_root, tmp_path):
    """Repeats 0 to K-1 of each point's run set: a second tune with K = 2 finds repeat 0
    finished and trains repeat 1 alone, whose seed differs."""
    from harness.budget import Budget
    from harness.run.runner import RunRequest
    from harness.run.tune import tune

    split = _split_with_tune_part(tmp_path)
    results = tmp_path / "r"
    base = RunRequest("waffleiron", str(split), toy_root, results, variant="ci",
                      progress=False, budget=Budget(2, 2))  # fmt: skip
    grid = parse_grid("optim.lr=0.001,0.01")
    first = tune(base, grid)
    statuses = []
    second = tune(base, grid, on_outcome=lambda o: statuses.append(o.status), seeds=2)
    assert statuses == ["skipped", "finished"] * 2
    for one, two in zip(first["points"], second["points"]):
        assert two["records"][0] == one["records"][0] and two["seeds"][0] == one["seeds"][0]
        assert two["seeds"][1] != two["seeds"][0]
        assert two["miou"] == round(sum(two["mious"]) / 2, 4)
