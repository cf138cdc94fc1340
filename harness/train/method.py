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
    OptimConfig,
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

CPU, META = torch.device("cpu"), torch.device("meta")


def building(device: torch.device | str) -> torch.device:
    """Where a builder creates its model for `device` (a context manager): the meta device when
    asked (shapes, no memory); else the CPU, whose generator draws a seed's initial weights
    alike for every device (CUDA's draws others), and the harness moves the model there."""
    return torch.device("meta") if torch.device(device).type == "meta" else torch.device("cpu")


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

    def memory_floor(self, config: RunConfig) -> int:
        """Bytes that training under `config` takes at least, from the settings alone: a
        cheap refusal before the meta model is built (0: none known)."""
        return 0

    def estimate_inputs(self, config: RunConfig, batch: int, points: int) -> tuple | None:
        """The model's input for `batch` scans of `points` points on the meta device, for the
        estimate's shape-only pass (harness/run/estimate.py); None where the model needs
        values the meta device has not (a voxel method's kernel maps)."""
        return None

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
    def build_model(self, config: RunConfig, split: Split, device: torch.device = CPU) -> nn.Module:
        """A fresh model for `device`, whose input is what `pipeline` makes (by default
        forward(features, cells, occupied, neighbors) -> logits). The meta device asks for
        shapes only (the estimate, the size check): build under `building(device)`."""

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


# A lower bound of what training a WaffleIron-family model takes, from its settings alone
# (the meta model of model.depth=100000 takes minutes to build): per layer of depth at least
# 2 C x C weights (3PNet has 2.3 C^2 a layer) with their gradient and AdamW's two moments in
# float32 (16 bytes a value), and at least one float32 of C channels per training point
# (measured: 24 bytes, docs/performance.md) for at most 10,000 points a scan.
_WEIGHT_BYTES, _ACTIVATION_BYTES, _POINTS_BOUND = 2 * 16, 4, 10_000


def state_bytes_per_parameter(optim: OptimConfig) -> int:
    """The float32 values training keeps per parameter: its weight and gradient, and the
    optimiser's state: AdamW's two moments, SGD's momentum buffer where it has momentum."""
    moments = 2 if optim.optimizer == "adamw" else int(optim.momentum > 0)
    return 4 * (2 + moments)


def state_description(optim: OptimConfig) -> str:
    if optim.optimizer == "adamw":
        return "weights, gradients and AdamW's two moments"
    return (
        "weights, gradients and SGD's momentum" if optim.momentum > 0 else "weights and gradients"
    )


SIZE_SETTINGS = ("model.depth", "model.channels")
# What torch says of a tensor beyond its sizes on the meta device (a depth that doubles C).
_SIZE_FAILURES = ("size calculation overflowed", "negative dimension")


def plane_memory_floor(config: RunConfig) -> int:
    """Bytes that training the WaffleIron family's backbone under `config` takes at least."""
    depth, channels = config.model.depth, config.model.channels
    points = config.train.batch_size * min(config.data.max_points or _POINTS_BOUND, _POINTS_BOUND)
    return depth * channels * (channels * _WEIGHT_BYTES + points * _ACTIVATION_BYTES)


def plane_inputs(batch: int, points: int, planes: int, neighbours: int, device="meta") -> tuple:
    """(features, cells, occupied, neighbors) of `batch` scans of `points` points: the
    Segmenter's input (values irrelevant on the meta device)."""
    return (
        torch.zeros(batch, NUM_FEATURES, points, device=device),
        torch.zeros(batch, planes, points, dtype=torch.int64, device=device),
        torch.ones(batch, points, device=device),
        torch.zeros(batch, neighbours + 1, points, dtype=torch.int64, device=device),
    )


def meta_parameters(method: Method, config: RunConfig, split: Split) -> int:
    """The parameter count of the method's model, built on the meta device (no memory)."""
    return sum(p.numel() for p in method.build_model(config, split, META).parameters())


def check_model_size(method: Method, config: RunConfig, split: Split, device: torch.device) -> int:
    """Refuse a model whose training needs more memory than the device has, before any is
    allocated: the method's floor from its settings, then the model state of its meta model
    (16 bytes a parameter under AdamW, 12 under SGD with momentum). Returns the parameter
    count."""
    sizes = [key for key in SIZE_SETTINGS if key in method.reads]
    values = [getattr(config.model, key.split(".")[1]) for key in sizes]
    named = ", ".join(f"{k}={v}" for k, v in zip(sizes, values)) or f"method {method.name}"
    lower = f"lower {' or '.join(sizes)}" if sizes else "choose a smaller model"
    if device.type == "cuda":
        available = torch.cuda.get_device_properties(device).total_memory
    else:
        available = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    floor = method.memory_floor(config)
    if floor <= available:
        try:
            parameters = meta_parameters(method, config, split)
        except RuntimeError as exc:
            reason = str(exc).splitlines()[0]
            if not any(s in reason for s in _SIZE_FAILURES):
                raise  # a fault of the model's code, not of its size: its traceback tells
            raise ConfigError(f"{named}: the model cannot be built ({reason}); {lower}") from None
        state = state_bytes_per_parameter(config.optim) * parameters
        if state <= available:
            return parameters
        floor, what = state, f"its {parameters:,} parameters need"
    else:
        what = "the model needs at least"
    raise ConfigError(
        f"{named}: {what} {floor / 2**30:,.0f} GiB to train, more than the "
        f"{available / 2**30:,.0f} GiB of {device.type}; {lower}"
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
