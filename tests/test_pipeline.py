"""A method that owns its input: a plug-in with its own pipeline and options trains and is
scored through the normal path, and every original point of every scan is scored."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from harness.cli.main import main
from harness.data.dataset import EvaluationSet, part_frames, read_frame
from harness.data.labels import IGNORE
from harness.data.splits import load_split
from harness.run.records import load_records
from harness.train.engine import evaluate
from harness.train.method import get_method, resolve_config
from tests.test_plugins import install

POINTWISE = """\
    from dataclasses import dataclass

    import numpy as np
    import torch
    from torch import nn

    from harness.errors import ConfigError
    from harness.train.method import Method
    from harness.train.pipeline import InputPipeline


    @dataclass(frozen=True)
    class Options:
        width: int = 8
        use_intensity: bool = True

        def __post_init__(self):
            if self.width < 1:
                raise ConfigError(f"options.width: at least 1, got {self.width}")


    @dataclass
    class Points:
        features: np.ndarray
        labels: np.ndarray | None
        upsample: np.ndarray | None = None

        def __len__(self):
            return len(self.features)


    @dataclass
    class Batch:
        features: torch.Tensor
        labels: torch.Tensor

        def to(self, device, non_blocking=False):
            return Batch(self.features.to(device), self.labels.to(device))


    class PerPoint(InputPipeline):
        def __init__(self, options, lovasz_weight):
            self.options, self.lovasz_weight = options, lovasz_weight

        def _sample(self, scan):
            columns = [scan.points, scan.intensity[:, None]] if self.options.use_intensity else [scan.points]
            labels = scan.labels if scan.labels is not None else np.full(len(scan.points), -1)
            return Points(np.concatenate(columns, axis=1).astype(np.float32), labels.astype(np.int64),
                          np.arange(len(scan.points)))

        def training_sample(self, scan, augment, rng):
            return self._sample(scan)

        def evaluation_sample(self, scan, rng):
            return self._sample(scan)

        def collate(self, samples):
            width = max(len(s) for s in samples)
            channels = samples[0].features.shape[1]
            features = torch.zeros(len(samples), channels, width)
            labels = torch.full((len(samples), width), -1, dtype=torch.int64)
            for b, s in enumerate(samples):
                features[b, :, : len(s)] = torch.from_numpy(s.features.T)
                labels[b, : len(s)] = torch.from_numpy(s.labels)
            return Batch(features, labels)

        def forward(self, model, batch):
            return model(batch.features)


    class Pointwise(Method):
        name = "pointwise"
        summary = "a per-point MLP that reads raw points (its own pipeline)"
        recipe = "pointwise_plugin:pointwise.yaml"
        options = Options

        def build_model(self, config, split, device=None):  # tiny: the CPU for every device
            o = self.options_of(config)
            channels = 4 if o.use_intensity else 3
            return nn.Sequential(nn.Conv1d(channels, o.width, 1), nn.ReLU(),
                                 nn.Conv1d(o.width, len(split.classes), 1))

        def pipeline(self, config, split):
            return PerPoint(self.options_of(config), config.optim.lovasz_weight)
"""

RECIPE = """\
recipe:
  model: {depth: 2, channels: 8}
  data: {max_points: null, drop_unlabeled: false}
  optim: {lr: 0.01, warmup_epochs: 0.0}
  train: {epochs: 1, batch_size: 2}
  options: {width: 6}
"""


@pytest.fixture
def site(tmp_path, monkeypatch):
    site = tmp_path / "site"
    install(
        site, "pointwise-plugin", "[harness.methods]\npointwise = pointwise_plugin:Pointwise\n",
        {"pointwise_plugin/__init__.py": POINTWISE, "pointwise_plugin/pointwise.yaml": RECIPE},
    )  # fmt: skip
    monkeypatch.syspath_prepend(str(site))
    return site


def _labelled_points(split, root, part: str) -> int:
    """The labelled points of `part`, counted from the label files themselves."""
    total = 0
    for ref in part_frames(split, root, (part,)):
        labels = read_frame(split, root, ref).labels
        total += int((labels != IGNORE).sum())
    return total


def test_a_method_with_its_own_input_scores_every_point(site, toy_root, tmp_path):
    results = tmp_path / "results"
    argv = ["run", "--method", "pointwise", "--split", "toy", "--root", str(toy_root),
            "--results", str(results), "--quiet", "--set", "options.width=5"]  # fmt: skip
    assert main(argv) == 0
    (record,) = load_records(results)
    assert record["config"]["options"] == {"width": 5, "use_intensity": True}
    assert record["variant"] == "width-5"
    split = load_split("toy")
    for part, scores in record["parts"].items():
        confusion = np.asarray(scores["confusion"])
        assert confusion.sum() == _labelled_points(split, toy_root, part)


def test_options_are_checked_like_every_other_key(site):
    from harness.errors import ConfigError

    method, split = get_method("pointwise"), load_split("toy")
    assert resolve_config(method, split).options == {"width": 6, "use_intensity": True}
    cases = {
        "options.width=wide": "--set options.width=wide: expected a whole number",
        "options.depth=3": "unknown key; method pointwise has width, use_intensity",
        "options.width=0": "options.width: at least 1, got 0",
    }
    for assignment, message in cases.items():
        with pytest.raises(ConfigError, match=message):
            resolve_config(method, split, [assignment])
    with pytest.raises(ConfigError, match="method 3pnet has training_order"):
        resolve_config(get_method("3pnet"), split, ["options.width=3"])


def test_the_engine_reads_each_points_score_from_the_pipeline(site, toy_root):
    """A post-processing (point_scores) decides every point's class: here it always says
    class 2, so every labelled point is predicted 2 whatever the model says."""
    method, split = get_method("pointwise"), load_split("toy")
    config = resolve_config(method, split)
    pipeline = method.pipeline(config, split)

    def always_two(probabilities, sample):
        scores = np.zeros((len(sample.upsample), probabilities.shape[0]))
        scores[:, 2] = 1.0
        return scores

    pipeline.point_scores = always_two
    frames = part_frames(split, toy_root, ("val",))
    data = EvaluationSet(split, toy_root, frames, pipeline)
    torch.manual_seed(0)
    result = evaluate(method.build_model(config, split), data, config, torch.device("cpu"),
                      progress=False)  # fmt: skip
    confusion = result.confusion
    assert confusion.sum() == _labelled_points(split, toy_root, "val")
    assert confusion[:, 2].sum() == confusion.sum()


def test_a_non_finite_option_is_refused_as_every_other_number(site):
    """A record is JSON, where NaN and infinity are written null: a run with such an option
    would read back as another configuration (options.scale None), so it never starts."""
    from dataclasses import dataclass

    from harness.config import apply_overrides
    from harness.errors import ConfigError

    @dataclass(frozen=True)
    class Scaled:
        scale: float = 1.0
        weights: list[float] | None = None

    method, split = get_method("pointwise"), load_split("toy")
    config = resolve_config(method, split)
    config.options = {"scale": 1.0, "weights": None}
    for assignment in ("options.scale=.nan", "options.scale=-.inf", "options.scale=!!float nan",
                       "options.weights=[1.0, .inf]"):  # fmt: skip
        with pytest.raises(ConfigError, match=r"options\.(scale|weights): must be a finite number"):
            apply_overrides(config, [assignment], Scaled)
    assert apply_overrides(config, ["options.scale=2.5"], Scaled).options["scale"] == 2.5
