"""Optional tracking sinks. The run record stays the source of truth: a sink receives a
copy of a finished record and never changes what is stored.

mlflow:      one parent run per run set (harness/report/selection.py), one nested run per repeat;
             parameters = the resolved config, metrics = per-epoch loss / lr and the final
             per-class IoU, miou_all, miou_present; artifacts = record.json and a figure.
             Local SQLite store under the results folder unless a URI is given.
tensorboard: event files per run in its run folder.
wandb:       what the MLflow sink logs, in W&B's terms: one W&B run per repeat, grouped by
             run set (W&B's groups are MLflow's parent runs); config = the resolved config,
             history = per-epoch loss / lr / val_miou_all, summary = the final per-class IoU,
             miou_all, miou_present; files = record.json and the figure. Offline unless
             WANDB_MODE says otherwise (nothing leaves the machine before `wandb login` and
             WANDB_MODE=online); the runs lie in RESULTS/wandb (`wandb sync` uploads them).

All are optional dependencies (the tracking and wandb extras), imported only when their
sink is made.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from harness.errors import HarnessError
from harness.report.config_diff import flatten
from harness.report.selection import run_set_key

SINKS = ("mlflow", "tensorboard", "wandb")
HISTORY = ("loss", "lr", "val_miou_all")  # the per-epoch values every sink logs


def final_metrics(record: dict) -> dict[str, float]:
    metrics = {"miou_all": float(record["miou_all"]), "miou_present": float(record["miou_present"])}
    for name, value in record["iou"].items():
        if value is not None:
            metrics[f"iou.{name}"] = float(value)
    return metrics


class MlflowSink:
    def __init__(self, results: Path, uri: str | None = None):
        try:
            from mlflow.tracking import MlflowClient
        except ImportError as exc:
            raise HarnessError(
                "--track mlflow needs MLflow: pip install 'lidar-harness[tracking]' (or pip install mlflow)"
            ) from exc
        results = Path(results).resolve()
        self.uri = uri or f"sqlite:///{results / 'mlflow.db'}"
        self.client = MlflowClient(tracking_uri=self.uri)
        experiment = self.client.get_experiment_by_name("harness")
        if experiment is None:
            artifacts = (results / "mlflow-artifacts").as_uri()
            self.experiment_id = self.client.create_experiment(
                "harness", artifact_location=artifacts
            )
        else:
            self.experiment_id = experiment.experiment_id

    def _parent(self, record: dict) -> str:
        group = "/".join(run_set_key(record))
        found = self.client.search_runs(
            [self.experiment_id], filter_string=f"tags.`harness.group` = '{group}'", max_results=1
        )
        if found:
            return found[0].info.run_id
        run = self.client.create_run(
            self.experiment_id, tags={"harness.group": group, "mlflow.runName": group}
        )
        self.client.log_batch(run.info.run_id, params=_params(record))
        self.client.set_terminated(run.info.run_id)
        return run.info.run_id

    def log_run(self, record: dict, folder: Path) -> str:
        from mlflow.entities import Metric

        parent = self._parent(record)
        run = self.client.create_run(
            self.experiment_id,
            tags={
                "mlflow.parentRunId": parent,
                "mlflow.runName": f"seed-{record['seed']}",
                "harness.seed": str(record["seed"]),
            },
        )
        run_id = run.info.run_id
        metrics = []
        for entry in record.get("history", []):
            for key in HISTORY:
                if key in entry:
                    metrics.append(Metric(key, float(entry[key]), 0, int(entry["epoch"])))
        metrics += [
            Metric(k, v, 0, int(record.get("epochs", 0))) for k, v in final_metrics(record).items()
        ]
        self.client.log_batch(run_id, metrics=metrics, params=_params(record))
        self.client.log_artifact(run_id, str(Path(folder) / "record.json"))
        figure = _run_figure(record, Path(folder))
        if figure is not None:
            self.client.log_artifact(run_id, str(figure))
        self.client.set_terminated(run_id)
        return run_id


def run_params(record: dict) -> dict[str, str]:
    """The parameters every sink logs: the flattened config, the seed and the config hash."""
    values = flatten(record["config"])
    values.update({"seed": str(record["seed"]), "config_hash": record["config_hash"]})
    return values


def _params(record: dict):
    from mlflow.entities import Param

    return [Param(k, v[:6000]) for k, v in sorted(run_params(record).items())]


def _run_figure(record: dict, folder: Path) -> Path | None:
    # matplotlib, pandas and scipy take seconds to import; only this sink draws, so only
    # it pays (a run without tracking starts 2 s sooner).
    from harness.report.plots import per_class_bars
    from harness.report.stats import runs_table

    return per_class_bars(runs_table([record]), record["split"], folder / "per-class-iou.png")


class TensorboardSink:
    def __init__(self, results: Path, uri: str | None = None):
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError as exc:
            raise HarnessError(
                "--track tensorboard needs TensorBoard: pip install 'lidar-harness[tracking]' (or pip install tensorboard)"
            ) from exc
        self.writer_class = SummaryWriter

    def log_run(self, record: dict, folder: Path) -> str:
        log_dir = Path(folder) / "tensorboard"
        writer = self.writer_class(log_dir=str(log_dir))
        for entry in record.get("history", []):
            for key in HISTORY:
                if key in entry:
                    writer.add_scalar(f"train/{key}", entry[key], entry["epoch"])
        for key, value in final_metrics(record).items():
            writer.add_scalar(f"final/{key}", value, record.get("epochs", 0))
        writer.add_text("config", json.dumps(record["config"], indent=1))
        writer.close()
        return str(log_dir)


class WandbSink:
    def __init__(self, results: Path, project: str | None = None):
        # The user's WANDB_MODE wins; otherwise offline: no upload, no login, no telemetry.
        # Set in the environment before W&B is imported: its process-wide settings (and its
        # telemetry) are read from there, not from wandb.init's arguments alone.
        self.mode = os.environ.setdefault("WANDB_MODE", "offline")
        try:
            import wandb
        except ImportError as exc:
            raise HarnessError(
                "--track wandb needs Weights & Biases: pip install 'lidar-harness[wandb]' (or pip install wandb)"
            ) from exc
        self.wandb, self.project = wandb, project or "harness"
        self.dir = Path(results).resolve()  # W&B adds wandb/ below it

    def log_run(self, record: dict, folder: Path) -> str:
        self.dir.mkdir(parents=True, exist_ok=True)
        run = self.wandb.init(
            project=self.project, dir=str(self.dir), mode=self.mode,
            group="/".join(run_set_key(record)), name=f"seed-{record['seed']}",
            config=run_params(record), tags=[f"seed-{record['seed']}"],
            settings=self.wandb.Settings(console="off", silent=True),
        )  # fmt: skip
        steps: dict[int, dict[str, float]] = {}
        for entry in record.get("history", []):
            values = {key: float(entry[key]) for key in HISTORY if key in entry}
            steps.setdefault(int(entry["epoch"]), {}).update(values)
        # The final values at the last epoch, as MLflow has them (W&B's steps only increase).
        last = max([int(record.get("epochs", 0)), *steps])
        steps.setdefault(last, {}).update(final_metrics(record))
        for step in sorted(steps):
            run.log(steps[step], step=step)
        run.summary.update(final_metrics(record))
        figure = _run_figure(record, Path(folder))
        for path in (Path(folder) / "record.json", figure):
            if path is not None:  # copied, not linked: the offline run holds its own files
                copy = Path(run.dir) / path.name
                shutil.copyfile(path, copy)
                run.save(str(copy), base_path=run.dir, policy="now")
        run.finish()
        return run.id


def make_sink(name: str | None, results: Path, uri: str | None = None):
    if name is None:
        return None
    if name == "mlflow":
        return MlflowSink(results, uri)
    if name == "tensorboard":
        return TensorboardSink(results, uri)
    if name == "wandb":
        return WandbSink(results, uri)
    raise HarnessError(f"--track {name}: unknown sink; known: {', '.join(SINKS)}")
