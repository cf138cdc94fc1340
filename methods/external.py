"""`external`: a method the harness drives through the user's commands (harness/run/external.py)."""

from torch import nn

from harness.config import DataConfig, ModelConfig, OptimConfig, RunConfig
from harness.data.splits import Split
from harness.errors import HarnessError
from harness.train.method import Method, register


class ExternalMethod(Method):
    name = "external"
    summary = "any method run through command templates (--set external.train_command=... external.predict_command=...)"
    runs_itself = True

    def default_config(self, split: Split) -> RunConfig:
        # The harness builds no model: these sections only keep the record's schema whole.
        model = ModelConfig(depth=1, channels=1, planes=["xy"], grids={"xy": [1, 1]}, gate=False,
                            layer_skip=False, head_skip=False, drop_path=0.0)  # fmt: skip
        return RunConfig(
            self.name,
            split.name,
            model,
            DataConfig(max_points=None, drop_unlabeled=False),
            OptimConfig(lr=0.0),
        )

    def build_model(self, config: RunConfig, split: Split) -> nn.Module:
        raise HarnessError(
            "method external has no model in the harness: it runs the user's commands"
        )

    def provenance(self) -> dict:
        return {"kind": "external commands"}


register(ExternalMethod())
