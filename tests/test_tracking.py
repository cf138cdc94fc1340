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


def wandb_records(path):
    """Every record of a W&B offline run file (its LevelDB-style log: a 7-byte header, then
    32 KiB blocks of chunks, each `crc u32, length u16, type u8` then the bytes; type 1 a
    whole record, 2 / 3 / 4 its first, middle and last part), parsed as W&B's protobuf."""
    import struct

    from wandb.proto import wandb_internal_pb2

    data, position, pending, block = path.read_bytes(), 7, b"", 32768
    assert data[:4] == b":W&B"
    while position + 7 <= len(data):
        left = block - position % block
        _, length, kind = struct.unpack("<IHB", data[position : position + 7])
        if left < 7 or (length == 0 and kind == 0):  # the rest of a block is padding
            position += left
            continue
        chunk = data[position + 7 : position + 7 + length]
        position += 7 + length
        pending = chunk if kind in (1, 2) else pending + chunk
        if kind in (1, 4):
            record = wandb_internal_pb2.Record()
            record.ParseFromString(pending)
            yield record


def test_wandb_offline_runs_hold_what_mlflow_gets(toy_root, tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    monkeypatch.delenv("WANDB_MODE", raising=False)  # the default: offline
    monkeypatch.setenv("WANDB_SILENT", "true")
    assert _run(toy_root, tmp_path, "--track", "wandb") == 0
    records = {
        r["seed"]: r
        for r in (json.loads(p.read_text()) for p in tmp_path.glob("runs/*/*/*/*/record.json"))
    }
    runs = sorted((tmp_path / "wandb").glob("offline-run-*"))
    assert len(runs) == 2 and not list((tmp_path / "wandb").glob("run-*"))  # none online
    for folder in runs:
        (log,) = folder.glob("run-*.wandb")
        parsed = list(wandb_records(log))
        (run,) = [r.run for r in parsed if r.WhichOneof("record_type") == "run"]
        record = records[int(run.display_name.removeprefix("seed-"))]
        variant, digest = record["variant"], record["run_set"]["digest"]
        assert run.run_group == f"waffleiron/toy/{variant}/{digest}"
        config = {
            c.key or "/".join(c.nested_key): json.loads(c.value_json) for c in run.config.update
        }
        assert config["optim.lr"] == str(record["config"]["optim"]["lr"])
        assert config["seed"] == str(record["seed"])
        history = [
            {i.key or "/".join(i.nested_key): json.loads(i.value_json) for i in r.history.item}
            for r in parsed
            if r.WhichOneof("record_type") == "history"
        ]
        assert [h["_step"] for h in history] == [h["epoch"] for h in record["history"]]
        assert [h["loss"] for h in history] == pytest.approx([h["loss"] for h in record["history"]])
        assert history[-1]["miou_all"] == pytest.approx(record["miou_all"])
        assert history[-1]["iou.road"] == pytest.approx(record["iou"]["road"])
        stored = json.loads((folder / "files" / "record.json").read_text())
        assert stored["seed"] == record["seed"] and stored["confusion"] == record["confusion"]
        assert (folder / "files" / "per-class-iou.png").stat().st_size > 0


def test_wandb_mode_is_offline_unless_the_user_set_one(tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    from harness.run.tracking import make_sink

    monkeypatch.delenv("WANDB_MODE", raising=False)
    assert make_sink("wandb", tmp_path).mode == "offline"
    monkeypatch.setenv("WANDB_MODE", "online")
    assert make_sink("wandb", tmp_path).mode == "online"
