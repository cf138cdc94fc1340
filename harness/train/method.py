"""The method interface and the registry that finds a method by name.

A method is a model builder, its input pipeline (harness/train/pipeline.py) and its
per-split defaults; it never reads files, seeds anything or writes results. The harness
owns the scans, their random draws, training, the scoring of every point, metric and tables.
Methods are plug-ins: each is an entry point of the group "harness.methods" naming a
Method subclass (the built-ins are declared in the harness's pyproject.toml the same way).
"""

from __future__ import annotations

import dataclasses
import os
from abc import ABC, abstractmethod
from typing import Any

import torch
from torch import nn

from harness import plugins
from harness.config import (
    METHOD_SETTINGS,
    OPTIONS,
    RecipeError,
    RunConfig,
    apply_overrides,
    check_option,
    check_reads,
)
from harness.data.preprocess import NUM_FEATURES, PreprocessConfig
from harness.data.projections import CARTESIAN_AXES, PlaneSpec, cartesian_plane
from harness.data.splits import Split
from harness.errors import ConfigError
from harness.train.pipeline import InputPipeline, PlanePipeline
from harness.train.recipe import recipe_config


class Method(ABC):
    name: str
    summary: str
    # "package:path/file.yaml": the method's recipe file (harness/train/recipe.py).
    recipe: str | None = None
    # A dataclass of the method's own settings, every field with the authors' default: they
    # are config.options (`--set options.KEY=VALUE`, a recipe's `options:` section).
    options: type | None = None
    # The shared settings (harness/config.py METHOD_SETTINGS) the method reads: every one by
    # default (the plane pipeline and backbone read them all). A method with its own input
    # names its few; its recipe need not set the rest, and `--set` of one is refused.
    reads: tuple[str, ...] = METHOD_SETTINGS
    # Where an original point's prediction comes from, as the record's protocol says it
    # (a method whose answer depends on its options overrides scoring_for).
    scoring: str = "nearest kept point"

    def default_config(self, split: Split) -> RunConfig:
        """The method's recipe for `split`, before any --set override: its recipe file's
        values for the split's setup (a method without a file overrides this)."""
        if self.recipe is None:
            raise ConfigError(f"method {self.name}: no recipe file and no default_config")
        return recipe_config(self.recipe, self.name, split, self.options, self.reads)

    def scoring_for(self, config: RunConfig) -> str:
        """Where each original point's prediction comes from under `config`."""
        return self.scoring

    @abstractmethod
    def build_model(self, config: RunConfig, split: Split) -> nn.Module:
        """A fresh model, whose input is what `pipeline` makes (by default
        forward(features, cells, occupied, neighbors) -> logits)."""

    def pipeline(self, config: RunConfig, split: Split) -> InputPipeline:
        """Scans to the model's input and its outputs to every original point's scores."""
        return PlanePipeline(self.preprocess_config(config, split), config.optim.lovasz_weight)

    def execution(self, config: RunConfig, device_type: str) -> dict[str, Any]:
        """What the device decides about how this method computes, beyond device and
        precision (e.g. which sparse-convolution library): part of the run set's identity."""
        return {}

    def options_of(self, config: RunConfig) -> Any:
        """config.options as the method's options dataclass (None without one); the ranges
        it declares and its own checks (__post_init__) run here."""
        if self.options is None:
            if config.options:
                raise ConfigError(
                    f"options: method {self.name} has none, got {sorted(config.options)}"
                )
            return None
        known = {f.name for f in dataclasses.fields(self.options)}
        unknown = sorted(set(config.options) - known)
        if unknown:
            raise ConfigError(
                f"options.{unknown[0]}: unknown; method {self.name} has {', '.join(sorted(known))}"
            )
        for key, value in config.options.items():
            check_option(self.options, key, value, f"{OPTIONS}.{key}")
        return self.options(**config.options)

    # A method that trains and predicts by itself (external commands) instead of the engine.
    runs_itself = False

    def provenance(self) -> dict:
        """Facts about where the model comes from, stored in each run record."""
        return {}

    def planes(self, config: RunConfig, split: Split) -> tuple[PlaneSpec, ...]:
        """The projections the model needs, in the order of config.model.planes."""
        return plane_specs(config, split)

    def preprocess_config(self, config: RunConfig, split: Split) -> PreprocessConfig:
        margin = config.data.crop_margin
        narrowest = min(hi - lo for lo, hi in zip(split.crop_min, split.crop_max))
        if 2 * margin >= narrowest:
            raise ConfigError(
                f"data.crop_margin: {margin} m leaves nothing of the {split.name} crop box "
                f"(narrowest side {narrowest} m)"
            )
        return PreprocessConfig(
            voxel_size=split.voxel_size,
            crop_min=split.crop_min,
            crop_max=split.crop_max,
            planes=self.planes(config, split),
            neighbors=config.data.neighbors,
            max_points=config.data.max_points,
            drop_unlabeled=config.data.drop_unlabeled,
            voxel_anchor=config.data.voxel_anchor,
            crop_margin=margin,
        )


def plane_specs(config: RunConfig, split: Split) -> tuple[PlaneSpec, ...]:
    m = config.model
    if not m.planes:
        raise ConfigError("model.planes: at least one plane is needed")
    specs = []
    for kind in m.planes:
        shape = tuple(m.grids[kind])
        if kind in CARTESIAN_AXES:
            specs.append(cartesian_plane(kind, shape, split.crop_min, split.crop_max))
        elif kind == "polar":
            specs.append(
                PlaneSpec("polar", shape, official_sector=m.polar_official_sector,
                          polar_log=m.polar_log, dtype=m.projection_dtype)
            )  # fmt: skip
        elif kind == "range":
            if m.range_rows is not None and not 1 <= m.range_rows <= shape[0]:
                raise ConfigError(
                    f"model.range_rows: must be between 1 and the range grid height {shape[0]}, got {m.range_rows}"
                )
            up = split.range_fov_up if m.range_fov_up is None else m.range_fov_up
            down = split.range_fov_down if m.range_fov_down is None else m.range_fov_down
            specs.append(
                PlaneSpec("range", shape, fov_up=up, fov_down=down, fov_rows=m.range_rows,
                          origin_z=split.range_origin_height(m.range_origin), dtype=m.projection_dtype)
            )  # fmt: skip
        else:
            raise ConfigError(
                f"model.planes: unknown plane {kind!r}; known: xy, xz, yz, polar, range"
            )
    return tuple(specs)


def input_channels() -> int:
    return NUM_FEATURES


def known_methods() -> list[str]:
    """Every declared method, loaded or not (a broken plug-in fails only when used)."""
    return plugins.names(plugins.METHODS)


def get_method(name: str) -> Method:
    return plugins.get(plugins.METHODS, name, Method, "method")


def resolve_config(
    method: Method, split: Split, overrides: list[str] | None = None, variant: str | None = None
) -> RunConfig:
    """The method's recipe on `split` with `overrides`, checked (`variant`: the name the
    overrides start with, for the error's first words)."""
    check_reads(method.reads, method.name)
    try:
        config = apply_overrides(
            method.default_config(split), overrides or [], method.options, method.reads
        )
        if not method.runs_itself:
            config.check_trainable()
    except RecipeError as exc:  # which recipe, variant and split, in the one line
        named = f" variant {variant}" if variant else ""
        raise RecipeError(f"recipe {method.name}{named} on {split.name}: {exc}") from None
    method.options_of(config)  # fail early on a bad option,
    method.pipeline(config, split)  # a bad plane list or crop margin
    return config


# A lower bound of what training a model of this size takes, so that no size that fits is
# ever refused: per layer of depth at least 2 C x C weights (3PNet has 2.3 C^2 a layer) with
# their gradient and AdamW's two moments in float32 (16 bytes a value), and at least one
# float32 of C channels per training point (measured: 24 bytes, docs/performance.md) for
# at most 10,000 points a scan. Enough to refuse `model.depth=100000` before allocating.
_WEIGHT_BYTES, _ACTIVATION_BYTES, _POINTS_BOUND = 2 * 16, 4, 10_000


def check_model_size(config: RunConfig, device: torch.device) -> None:
    """Refuse a model size whose estimated memory exceeds the device's, naming the keys."""
    depth, channels = config.model.depth, config.model.channels
    if depth is None or channels is None:  # a method that reads neither: no size to bound
        return
    points = config.train.batch_size * min(config.data.max_points or _POINTS_BOUND, _POINTS_BOUND)
    needed = depth * channels * (channels * _WEIGHT_BYTES + points * _ACTIVATION_BYTES)
    if device.type == "cuda":
        available = torch.cuda.get_device_properties(device).total_memory
    else:
        available = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    if needed > available:
        raise ConfigError(
            f"model.depth={depth}, model.channels={channels}: the model needs at least "
            f"{needed / 2**30:,.0f} GiB to train, more than the {available / 2**30:,.0f} GiB "
            f"of {device.type}; lower model.depth or model.channels"
        )


def check_logits(logits: object, method: str, expected: tuple[int, int, int]) -> None:
    """The method boundary, once per run before its first step: the model returns floating
    logits of shape B x classes x N (a wrong shape would otherwise end deep in the loss)."""
    if (
        isinstance(logits, torch.Tensor)
        and logits.is_floating_point()
        and tuple(logits.shape) == expected
    ):
        return
    got = (
        f"{logits.dtype} of shape {tuple(logits.shape)}"
        if isinstance(logits, torch.Tensor)
        else type(logits).__name__
    )
    raise ConfigError(
        f"method {method}: the model returned {got}; expected floating-point logits of shape "
        f"(batch, classes, points) = {expected}"
    )
