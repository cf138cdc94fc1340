"""HARNESS_GENERIC_KERNELS=1: the path a CUDA run takes, run on a CPU, against the CPU-only
kernels (numba loops, oneDNN products). The two must give the same training step: logits,
loss, every parameter's gradient and every BatchNorm running estimate; the switch must
actually move the model off those kernels (their calls are counted), and a run records it
in its environment but not in its run-set digest."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import methods.shared.linear as linear_module
import methods.waffleiron.layers as layers
from harness.compiled import GENERIC_KERNELS, generic_kernel_mode, generic_kernels
from harness.data import semantickitti, toy
from harness.data.batch import collate
from harness.data.preprocess import preprocess
from harness.data.splits import load_split
from harness.errors import HarnessError
from harness.train.losses import segmentation_loss
from harness.train.method import get_method, resolve_config

METHODS = ["3pnet", "waffleiron", "waffleandrange"]
# The compiled loops as methods/waffleiron/layers.py calls them.
KERNELS = ("column_moments", "column_covariance", "max_over_neighbours",
           "max_over_neighbours_backward", "weighted_cell_sums")  # fmt: skip
# float64: both paths sum in float64 in another order; 1e-9 relative leaves room for the
# float32 loss (segmentation_loss) between the logits and their gradient.
FLOAT64_RELATIVE = 1e-9


@pytest.fixture(scope="module")
def real_frame_root(tmp_path_factory):
    """One scan of a full-size simulated HDL-64E (64 beams x 2,048 steps, about 120 k
    returns): after the training voxelisation and crop, as large as a real training frame."""
    root = tmp_path_factory.mktemp("real-frame")
    config = toy.ToyConfig(seed=5, sensor=toy.Sensor(beams=64, azimuth_steps=2048),
                           sequences=(toy.ToySequence("00", 1),))  # fmt: skip
    toy.make_toy(root, config, progress=False)
    return root


def _inputs(method_name, root, split_name, frames, overrides):
    split = load_split(split_name)
    method = get_method(method_name)
    config = resolve_config(method, split, overrides)
    pp = method.preprocess_config(config, split)
    samples = [
        preprocess(semantickitti.read_scan(root, "00", f), pp, np.random.default_rng(i))
        for i, f in enumerate(frames)
    ]
    return method, split, config, collate(samples)


def _counted(monkeypatch):
    """Count the calls of every CPU-only kernel the model can take."""
    calls = dict.fromkeys(KERNELS + ("onednn",), 0)

    def counting(name, fn):
        def wrapped(*args, **kwargs):
            calls[name] += 1
            return fn(*args, **kwargs)

        return wrapped

    for name in KERNELS:
        monkeypatch.setattr(layers, name, counting(name, getattr(layers, name)))
    monkeypatch.setattr(linear_module, "_product", counting("onednn", linear_module._product))
    return calls


def _training_step(method, split, config, batch, dtype, generic, monkeypatch):
    """One forward and backward in training mode (DropPath on, BatchNorm on batch
    statistics) -> (logits, loss, gradients by name, buffers by name, kernel calls)."""
    monkeypatch.setenv(GENERIC_KERNELS, "1" if generic else "0")
    calls = _counted(monkeypatch)
    torch.manual_seed(0)
    model = method.build_model(config, split).to(dtype).train()
    with torch.no_grad():  # away from the initial values (BatchNorm biases 0, scales 1)
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    torch.manual_seed(1)  # the DropPath masks
    logits = model(batch.features.to(dtype), batch.cells, batch.occupied.to(dtype),
                   batch.neighbors)  # fmt: skip
    loss = segmentation_loss(logits, batch.labels, config.optim.lovasz_weight)
    loss.backward()
    grads = {n: p.grad for n, p in model.named_parameters()}
    buffers = {n: b for n, b in model.named_buffers() if b.is_floating_point()}
    return logits.detach(), loss.detach(), grads, buffers, dict(calls)


def relative_error(a: torch.Tensor, b: torch.Tensor) -> float:
    """max |a - b| / max |b| (0 for two zero tensors)."""
    scale = float(b.abs().max())
    diff = float((a - b).abs().max())
    return diff / scale if scale else diff


def _worst(errors: dict, count: int = 5) -> list:
    return sorted(errors.items(), key=lambda item: -item[1])[:count]


def _compare(method_name, root, split_name, frames, overrides, dtype, monkeypatch):
    """The worst relative error over logits, loss, gradients and running estimates of
    the generic step against the compiled one, and the kernel calls of each."""
    method, split, config, batch = _inputs(method_name, root, split_name, frames, overrides)
    compiled = _training_step(method, split, config, batch, dtype, False, monkeypatch)
    generic = _training_step(method, split, config, batch, dtype, True, monkeypatch)
    errors = {"logits": relative_error(generic[0], compiled[0]),
              "loss": relative_error(generic[1], compiled[1])}  # fmt: skip
    assert generic[2].keys() == compiled[2].keys()
    for name, grad in compiled[2].items():
        assert grad is not None and generic[2][name] is not None, name
        errors[name] = relative_error(generic[2][name], grad)
    for name, buffer in compiled[3].items():
        errors[name] = relative_error(generic[3][name], buffer)
    worst = max(errors, key=errors.get)
    print(f"{method_name} {split_name} {dtype} N={batch.features.shape[2]}: worst relative "
          f"error {errors[worst]:.2e} ({worst}), loss {float(compiled[1]):.6f}")  # fmt: skip
    return errors, compiled[4], generic[4]


@pytest.mark.parametrize("name", METHODS)
def test_generic_path_gives_the_compiled_training_step_in_float64(name, toy_root, monkeypatch):
    errors, compiled, generic = _compare(
        name, toy_root, "toy", (0, 1), ["model.depth=4", "model.channels=8"], torch.float64,
        monkeypatch,
    )  # fmt: skip
    assert max(errors.values()) <= FLOAT64_RELATIVE, _worst(errors)
    assert all(compiled[k] > 0 for k in KERNELS), compiled  # the compiled path took each loop
    assert not any(generic.values()), generic  # ... and the generic path none


@pytest.mark.parametrize("name", METHODS)
def test_generic_path_gives_the_compiled_training_step_on_real_frames(
    name, real_frame_root, monkeypatch
):
    """kitti_small's planes and grids, two training crops of 20,000 points (the paper's
    max_points) from a full-size scan, float64."""
    errors, compiled, generic = _compare(
        name, real_frame_root, "kitti_small", (0, 0),
        ["model.depth=3", "model.channels=16", "data.max_points=20000"], torch.float64,
        monkeypatch,
    )  # fmt: skip
    assert max(errors.values()) <= FLOAT64_RELATIVE, _worst(errors)
    assert compiled["max_over_neighbours"] > 1 and not any(generic.values())


@pytest.mark.parametrize("name", METHODS)
def test_generic_path_in_float32_leaves_onednn_within_float32_rounding(name, toy_root, monkeypatch):
    """float32, where the compiled path also takes oneDNN's products."""
    errors, compiled, generic = _compare(
        name, toy_root, "toy", (0, 1), ["model.depth=4", "model.channels=8"], torch.float32,
        monkeypatch,
    )  # fmt: skip
    assert errors["logits"] <= 1e-5 and errors["loss"] <= 1e-5, errors
    assert max(errors.values()) <= 1e-3, errors  # small gradients carry cancellation
    if linear_module._ONEDNN is not None:
        assert compiled["onednn"] > 0
    assert not any(generic.values()), generic


def test_a_toy_run_gives_the_same_confusion_matrix_on_both_paths(toy_root, tmp_path, monkeypatch):
    """Two epochs of 3PNet on the toy split through each path: the float32 runs may part
    only by rounding, so the validation confusion matrices agree to a few points."""
    from harness.train.engine import train_and_evaluate

    split, method = load_split("toy"), get_method("3pnet")
    config = resolve_config(method, split, ["model.depth=2", "model.channels=8",
                                            "train.epochs=2", "train.batch_size=2"])  # fmt: skip
    confusions = []
    for generic in ("0", "1"):
        monkeypatch.setenv(GENERIC_KERNELS, generic)
        outcome = train_and_evaluate(method, split, toy_root, config, 7, tmp_path / generic,
                                     torch.device("cpu"), tmp_path / "cache", progress=False)  # fmt: skip
        confusions.append(outcome.evaluation.confusion)
    compiled, generic = confusions
    assert compiled.sum() == generic.sum() > 0
    moved = int(np.abs(compiled - generic).sum()) // 2  # at least this many points differ
    print(f"toy run: {moved} of {compiled.sum()} validation points change their cell")
    assert moved <= compiled.sum() // 1000, (moved, compiled.sum())


def test_the_switch_reads_one_or_zero(monkeypatch):
    monkeypatch.delenv(GENERIC_KERNELS, raising=False)
    assert not generic_kernels()
    monkeypatch.setenv(GENERIC_KERNELS, "1")
    assert generic_kernels() and generic_kernel_mode() == "generic"
    monkeypatch.setenv(GENERIC_KERNELS, "reference")  # a record tells it from 1
    assert generic_kernels() and generic_kernel_mode() == "reference"
    monkeypatch.setenv(GENERIC_KERNELS, "yes")
    with pytest.raises(HarnessError, match="HARNESS_GENERIC_KERNELS='yes': expected 1"):
        generic_kernels()


def test_the_switch_is_in_the_environment_not_in_the_run_set(monkeypatch, toy_root, tmp_path):
    from harness.run.provenance import environment
    from harness.run.runner import RunRequest
    from tests.conftest import run_folder

    request = RunRequest("3pnet", "toy", toy_root, tmp_path / "results", progress=False)
    folders = []
    for value in ("0", "1"):
        monkeypatch.setenv(GENERIC_KERNELS, value)
        assert (
            environment(torch.device("cpu"))["generic_kernels"]
            == {"0": "off", "1": "generic"}[value]
        )
        folders.append(run_folder(request))
    assert folders[0] == folders[1]
