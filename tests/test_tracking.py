import json

import pytest

from harness.cli.main import main
from harness.run.tracking import flatten

TINY = ["model.depth=2", "model.channels=8", "train.epochs=2", "train.eval_every=1"]


def _run(toy_root, results, *extra):
    sets = [a for o in TINY for a in ("--set", o)]
    argv = ["run", "--method", "waffleiron", "--split", "toy", "--root", str(toy_root), "--results", str(results),
            "--repeats", "2", "--quiet", *extra]  # fmt: skip
    return main(argv + sets)


def test_flatten():
    assert flatten({"a": {"b": 1, "grids": {"xy": [2, 3]}}, "c": "x"}) == {
        "a.b": "1",
        "a.grids": '{"xy": [2, 3]}',
        "c": "x",
    }


def test_mlflow_nested_runs_match_the_records(toy_root, tmp_path):
    pytest.importorskip("mlflow")
    from mlflow.tracking import MlflowClient

    assert _run(toy_root, tmp_path, "--track", "mlflow") == 0
    records = {
        json.loads(p.read_text())["seed"]: json.loads(p.read_text())
        for p in tmp_path.glob("runs/*/*/*/*/record.json")
    }
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path.resolve() / 'mlflow.db'}")
    experiment = client.get_experiment_by_name("harness")
    runs = client.search_runs([experiment.experiment_id])
    parents = [r for r in runs if "mlflow.parentRunId" not in r.data.tags]
    children = [r for r in runs if "mlflow.parentRunId" in r.data.tags]
    assert len(parents) == 1 and len(children) == 2
    assert {c.data.tags["mlflow.parentRunId"] for c in children} == {parents[0].info.run_id}
    for child in children:
        record = records[int(child.data.tags["harness.seed"])]
        assert child.data.metrics["miou_all"] == pytest.approx(record["miou_all"])
        assert child.data.metrics["iou.road"] == pytest.approx(record["iou"]["road"])
        assert child.data.params["optim.lr"] == str(record["config"]["optim"]["lr"])
        losses = client.get_metric_history(child.info.run_id, "loss")
        assert [m.value for m in sorted(losses, key=lambda m: m.step)] == pytest.approx(
            [h["loss"] for h in record["history"]]
        )
        artifacts = {a.path for a in client.list_artifacts(child.info.run_id)}
        assert {"record.json", "per-class-iou.png"} <= artifacts


def test_tensorboard_event_files(toy_root, tmp_path):
    pytest.importorskip("tensorboard")
    assert _run(toy_root, tmp_path, "--track", "tensorboard") == 0
    events = list(tmp_path.glob("runs/*/*/*/*/tensorboard/events.out.tfevents.*"))
    assert len(events) == 2


def test_missing_extra_is_a_clear_error(toy_root, tmp_path, capsys, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_mlflow(name, *args, **kwargs):
        if name.startswith("mlflow"):
            raise ImportError("no mlflow")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_mlflow)
    assert _run(toy_root, tmp_path, "--track", "mlflow") == 2
    assert "pip install 'lidar-harness[tracking]'" in capsys.readouterr().err
    assert not list(tmp_path.glob("runs/*/*/*/*/record.json"))  # refused before any work
