"""The GPU estimate's meta-device pass (harness/run/estimate.py) against closed forms and
against the same pass on real CPU tensors."""

from __future__ import annotations

import pytest
import torch

from harness.compiled import GENERIC_KERNELS
from harness.data.splits import load_split
from harness.errors import HarnessError
from harness.run.estimate import (
    estimate,
    flop_counter,
    inference_flops,
    training_step_cost,
)
from harness.train.method import get_method, plane_inputs, resolve_config

SMALL = ["model.depth=3", "model.channels=8"]


def _model(name, overrides=SMALL, device="meta"):
    split, method = load_split("toy"), get_method(name)
    config = resolve_config(method, split, overrides)
    torch.manual_seed(0)
    return config, method.build_model(config, split, torch.device(device))


def test_inference_flops_are_the_closed_form_of_the_products():
    """WaffleIron in eval, B scans of M points, K neighbours, C channels: the embedding's
    point product (5 -> C, conv1 folded into final), neighbourhood products (5 -> C -> C over
    K neighbours), its second half of final (C -> C) and the fold itself (C x C x 5); per
    layer two C x C products and two depthwise 3x3 convolutions over the plane; the head."""
    config, model = _model("waffleiron")
    batch, points, k, c = 2, 300, config.data.neighbors, config.model.channels
    grids = [config.model.grids[p] for p in config.model.planes]
    n = batch * points
    embed = 2 * n * (5 * c + 5 * k * c + k * c * c + c * c) + 2 * 5 * c * c
    layers = sum(4 * n * c * c + 2 * 2 * 9 * c * batch * grids[layer % 3][0] * grids[layer % 3][1]
                 for layer in range(config.model.depth))  # fmt: skip
    head = 2 * n * c * 19
    got = inference_flops(model, plane_inputs(batch, points, len(grids), k))
    assert got == embed + layers + head


def test_a_depthwise_convolution_costs_three_forwards_in_training():
    """Forward, the input's gradient and the weight's: each 2 * 9 multiply-adds per output
    value (torch's own backward formula would count the input's gradient C times)."""
    conv = torch.nn.Conv2d(16, 16, 3, padding=1, groups=16, bias=False)
    x = torch.randn(2, 16, 10, 12, requires_grad=True)
    with flop_counter() as counter:
        conv(x).sum().backward()
    assert counter.get_total_flops() == 3 * 2 * 9 * 2 * 16 * 10 * 12


def test_the_meta_pass_counts_what_a_cpu_pass_counts(monkeypatch):
    """The same training step on real tensors (the device-agnostic path: the compiled CPU
    kernels are invisible to the counter) gives the same FLOPs and kept bytes."""
    monkeypatch.setenv(GENERIC_KERNELS, "1")
    costs = []
    for device in ("meta", "cpu"):
        config, model = _model("3pnet", device=device)
        inputs = plane_inputs(2, 300, len(config.model.planes), config.data.neighbors, device)
        if device == "cpu":  # real cells and neighbours: any valid indices
            inputs[1].random_(0, 8)
            inputs[3].random_(0, 300)
        costs.append(training_step_cost(model, inputs))
    meta, cpu = costs
    assert meta == cpu and meta.flops > 0 and meta.activation_bytes > 0


def test_checkpointing_keeps_fewer_activations_for_more_flops():
    split, method = load_split("kitti_small"), get_method("waffleiron")
    config = resolve_config(method, split, ["model.depth=6", "model.channels=16"])
    result = estimate(method, config, split, scan_points=5_000)
    assert result.points == 5_000 < config.data.max_points
    assert result.checkpointed.activation_bytes < result.step.activation_bytes / 2
    assert result.step.flops < result.checkpointed.flops < 2 * result.step.flops
    assert result.per_gpu_bytes(2, result.step) == (
        result.step.activation_bytes // 2 + 16 * result.parameters
    )
    assert any("fits" in line for line in result.lines())


def test_methods_show_estimate_prints_the_table_and_its_json(capsys):
    import json

    from harness.cli.main import main

    small = ["--set", "model.depth=2", "--set", "model.channels=8"]
    assert main(["methods", "show", "waffleiron", "--split", "toy", "--estimate", *small]) == 0
    text = capsys.readouterr().out
    assert "TFLOP forward + backward" in text and "48 GiB" in text
    assert main(["methods", "show", "waffleiron", "--split", "toy", "--estimate", "--json",
                 *small]) == 0  # fmt: skip
    assert json.loads(capsys.readouterr().out)["estimate"]["step_flops"] > 0


# The authors' parameter counts at their SemanticKITTI configuration: SPEC.md section 4 for
# the WaffleIron family, the authors' released models counted for the others (FRNet,
# CENet, Cylinder3D, 2DPASS* baseline: tests/test_official.py and the voxel tests count them
# on the authors' code).
OFFICIAL_PARAMETERS = {
    "3pnet": 7_142_695,
    "waffleiron": 6_840_615,
    "waffleandrange": 6_840_615,
    "frnet": 10_029_572,
    "cenet": 6_781_968,
    "cylinder3d": 55_853_366,
    "2dpass": 1_933_460,
}


# float32 values of model state a parameter under each authors' optimiser: weight and
# gradient, plus AdamW's two moments (the WaffleIron family, FRNet, Cylinder3D's Adam) or
# SGD's momentum buffer (CENet, 2DPASS).
STATE_VALUES = {"3pnet": 4, "waffleiron": 4, "waffleandrange": 4, "frnet": 4, "cenet": 3,
                "cylinder3d": 4, "2dpass": 3}  # fmt: skip


@pytest.mark.parametrize("name", sorted(OFFICIAL_PARAMETERS))
def test_every_family_is_estimated_from_its_meta_model(name):
    """The estimate's parameter bytes are the authors' count in float32, from a model that
    allocated nothing, and its model state follows the recipe's optimiser; the WaffleIron
    family's step is costed, the others say why not."""
    split, method = load_split("kitti_standard"), get_method(name)
    result = estimate(method, resolve_config(method, split), split)
    assert result.parameter_bytes == 4 * OFFICIAL_PARAMETERS[name]
    assert result.state_bytes == 4 * STATE_VALUES[name] * OFFICIAL_PARAMETERS[name]
    assert ("SGD's momentum" in result.lines()[0]) == (STATE_VALUES[name] == 3)
    plane = name in ("3pnet", "waffleiron", "waffleandrange")
    assert (result.step is not None) == plane
    if not plane:
        assert result.unestimated and "not estimated" in result.lines()[-1]
        assert result.to_dict()["activation_bytes"] is None


def test_an_estimate_without_a_model_is_refused_in_one_line():
    split, method = load_split("toy"), get_method("external")
    with pytest.raises(HarnessError, match="^--estimate: method external has no model") as exc:
        estimate(method, resolve_config(method, split), split)
    assert "\n" not in str(exc.value)


def test_methods_show_estimates_a_voxel_method_without_building_it(capsys):
    """Cylinder3D's 56 M parameters counted on the meta device: the same figure as the
    authors', printed with the reason its activations are not estimated."""
    from harness.cli.main import main

    assert main(["methods", "show", "cylinder3d", "--estimate"]) == 0
    text = capsys.readouterr().out
    assert "55,853,366 parameters" in text and "not estimated" in text
    assert f"model state {16 * 55_853_366 / 2**30:.2f} GiB" in text


@pytest.mark.parametrize(
    "failure, refused",
    [
        ("Storage size calculation overflowed with sizes=[4611686018427387904]", True),
        ("Trying to create tensor with negative dimension -1: [-1]", True),
        ("mat1 and mat2 shapes cannot be multiplied (2x3 and 4x5)", False),
    ],
)
def test_only_a_size_failure_of_the_meta_model_is_called_a_size_problem(
    monkeypatch, failure, refused
):
    """A model beyond torch's sizes is refused with the advice to shrink it; any other
    fault while building is the model code's and keeps its own error."""
    from harness.errors import ConfigError
    from harness.train.method import check_model_size

    split, method = load_split("toy"), get_method("cenet")
    config = resolve_config(method, split)

    def broken(*_):
        raise RuntimeError(failure)

    monkeypatch.setattr(type(method), "build_model", broken)
    expected = ConfigError if refused else RuntimeError
    with pytest.raises(expected) as caught:
        check_model_size(method, config, split, torch.device("cpu"))
    assert ("cannot be built" in str(caught.value)) == refused
    assert failure.splitlines()[0] in str(caught.value)
