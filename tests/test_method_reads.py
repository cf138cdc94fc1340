"""A method declares the shared settings it reads (Method.reads, harness/config.py
METHOD_SETTINGS): its recipe need not set the others, `--set` of one is refused in one line,
and what a built-in declares unread is truly unread: changing it changes neither the model
nor a training step's loss."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest
import torch
from torch import nn

from harness.config import METHOD_SETTINGS, RunConfig
from harness.data.dataset import part_frames, read_frame
from harness.data.splits import load_split
from harness.errors import ConfigError
from harness.train.method import Method, get_method, resolve_config
from harness.train.pipeline import InputPipeline

RECIPE = """\
recipe:
  model: {channels: 8}
  optim: {lr: 0.01}
"""


class NoInput(InputPipeline):
    """A pipeline of its own (what the method reads is what this test is about)."""

    training_sample = evaluation_sample = collate = forward = None


@pytest.fixture
def few_reads(tmp_path, monkeypatch):
    """A method that reads model.channels and nothing else of the shared settings; its
    recipe sets neither model.depth nor any data key."""
    package_name = (
        f"few_reads_{tmp_path.name}"  # one package a test: imports and recipes are cached
    )
    package = tmp_path / package_name
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "few.yaml").write_text(RECIPE)
    monkeypatch.syspath_prepend(str(tmp_path))

    class Few(Method):
        name = "few"
        summary = "reads model.channels only"
        recipe = f"{package_name}:few.yaml"
        reads = ("model.channels",)

        def build_model(self, config: RunConfig, split, device=None) -> nn.Module:
            return nn.Linear(4, config.model.channels)

        def pipeline(self, config: RunConfig, split) -> InputPipeline:
            return NoInput()

    return Few()


def test_a_recipe_leaves_out_what_its_method_does_not_read(few_reads):
    config = resolve_config(few_reads, load_split("toy"))
    assert config.model.channels == 8
    assert config.model.depth is None and config.data.max_points is None
    assert config.data.drop_unlabeled is False


def test_set_of_a_setting_the_method_does_not_read_is_one_line_naming_both(few_reads):
    split = load_split("toy")
    for key, value in (("model.depth", "3"), ("data.max_points", "100"),
                       ("augment.official_variant", "true"), ("optim.lovasz_weight", "0")):  # fmt: skip
        with pytest.raises(ConfigError) as caught:
            resolve_config(few_reads, split, [f"{key}={value}"])
        message = str(caught.value)
        assert "\n" not in message
        assert message.startswith(f"--set {key}: method few does not read it")
        assert "it reads model.channels)" in message
    # what it reads, and what every method reads (the harness's own), are accepted
    config = resolve_config(few_reads, split, ["model.channels=16", "train.epochs=5"])
    assert (config.model.channels, config.train.epochs) == (16, 5)


def test_a_setting_the_method_reads_without_a_value_of_its_own_is_required(few_reads, tmp_path):
    split = load_split("toy")
    package = few_reads.recipe.partition(":")[0]
    (tmp_path / package / "depth.yaml").write_text(RECIPE.replace("channels", "depth"))
    reads_depth = type(few_reads)()
    reads_depth.recipe = f"{package}:depth.yaml"
    reads_depth.reads = ("model.depth", "model.channels")
    with pytest.raises(ConfigError, match=re.escape("depth.yaml: key 'model.channels': missing")):
        resolve_config(reads_depth, split)
    with pytest.raises(
        ConfigError, match=re.escape("--set model.channels=null: method few reads it")
    ):
        resolve_config(few_reads, split, ["model.channels=null"])


def test_a_declaration_naming_an_unknown_setting_is_refused(few_reads):
    few_reads.reads = ("model.channel",)
    with pytest.raises(ConfigError, match="method few: reads 'model.channel', not a setting"):
        resolve_config(few_reads, load_split("toy"))


def test_the_built_ins_refuse_what_they_ignore_and_take_what_they_read():
    split = load_split("toy")
    with pytest.raises(ConfigError, match="--set data.max_points: method frnet does not read it"):
        resolve_config(get_method("frnet"), split, ["data.max_points=5000"])
    with pytest.raises(ConfigError, match="--set optim.lovasz_weight: method frnet does not"):
        resolve_config(get_method("frnet"), split, ["optim.lovasz_weight=0"])
    with pytest.raises(ConfigError, match="--set model.planes: method cylinder3d does not"):
        resolve_config(get_method("cylinder3d"), split, ["model.planes=xy"])
    assert (
        resolve_config(get_method("3pnet"), split, ["data.max_points=5000"]).data.max_points == 5000
    )
    # the WaffleIron family reads every shared setting (its pipeline and backbone)
    assert get_method("waffleiron").reads == METHOD_SETTINGS


# A value other than the recipes' for each shared setting that is not a switch (a valid one
# for its field); a switch (bool) is flipped.
OTHER = {
    "model.depth": 3, "model.channels": 12, "model.planes": ["xy"],
    "model.grids": {"xy": [8, 8]}, "model.drop_path": 0.5, "model.polar_log": "clamp",
    "model.projection_dtype": "float64", "model.range_rows": 1, "model.range_fov_up": 10.0,
    "model.range_fov_down": -10.0, "model.range_origin": "sensor", "data.max_points": 50,
    "data.neighbors": 2, "data.voxel_anchor": "origin", "data.crop_margin": 0.5,
    "optim.lovasz_weight": 0.25,
}  # fmt: skip


def _changed(config: RunConfig, key: str) -> RunConfig:
    section, name = key.split(".")
    values = getattr(config, section)
    now = getattr(values, name)
    value = (not now) if isinstance(now, bool) else OTHER[key]
    assert value != now, key
    return dataclasses.replace(config, **{section: dataclasses.replace(values, **{name: value})})


def _training_step(method: Method, config: RunConfig, split, scan) -> tuple[int, float | str]:
    """(parameters, loss) of one training sample through the freshly built model, every
    random draw seeded alike; (-1, message) when the method refuses the configuration."""
    try:
        torch.manual_seed(0)
        model = method.build_model(config, split)
        pipeline = method.pipeline(config, split)
        sample = pipeline.training_sample(scan, config.augment, np.random.default_rng(0))
        batch = pipeline.collate([sample])
        torch.manual_seed(1)
        loss = pipeline.loss(pipeline.forward(model, batch), batch)
        return sum(p.numel() for p in model.parameters()), float(loss.detach())
    except ConfigError as exc:
        return -1, str(exc)


@pytest.mark.parametrize("name", ["frnet", "cenet", "cylinder3d", "2dpass"])
def test_what_a_built_in_declares_unread_changes_nothing(name, toy_root):
    method, split = get_method(name), load_split("toy")
    config = resolve_config(method, split)
    scan = read_frame(split, toy_root, part_frames(split, toy_root, ("train",))[0])
    reference = _training_step(method, config, split, scan)
    assert reference[0] > 0  # the step ran
    for key in METHOD_SETTINGS:
        if key not in method.reads:  # unread: the same step, or refused by the method
            outcome = _training_step(method, _changed(config, key), split, scan)
            assert outcome == reference or outcome[0] == -1, (key, outcome)
    # the check can fail: a setting each of them reads changes the step
    second = next(k for k in ("optim.lovasz_weight", "augment.rotation") if k in method.reads)
    for key in ("model.channels", second):
        assert _training_step(method, _changed(config, key), split, scan) != reference, key


def test_methods_show_prints_what_a_method_reads(capsys):
    """CENet's declaration, as docs/plugins.md and its module describe it: the depth, width,
    rotation and flip switches and the Lovász weight; every other shared setting unread."""
    import json

    from harness.cli.main import main

    assert main(["methods", "show", "cenet", "--split", "toy"]) == 0
    out = capsys.readouterr().out
    read = "model.depth, model.channels, augment.rotation, augment.flip, optim.lovasz_weight"
    unread = len(METHOD_SETTINGS) - 5
    assert f"reads {read} of the shared settings (--set of the {unread} others is refused)" in out
    assert main(["methods", "show", "waffleiron", "--split", "toy"]) == 0
    assert "reads every shared model, data, augment and loss setting" in capsys.readouterr().out
    assert main(["methods", "show", "frnet", "--split", "toy", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["reads"] == [
        "model.depth", "model.channels", "augment.rotation", "augment.flip", "augment.scale",
    ]  # fmt: skip
