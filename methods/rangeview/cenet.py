"""CENet (Cheng et al., ICME 2022): a range-view network with auxiliary heads, trained with
weighted cross-entropy + Lovász + boundary losses on range-image pixels, its predictions
cleaned by k-NN post-processing (authors' code: huixiancheng/CENet, MIT).

Defaults are the authors' SemanticKITTI configuration (config/arch/senet-2048p.yml):
a 64 x 2048 image over +3 / -25 degrees, inputs range, x, y, z, remission standardised
by the sensor's means and spreads, Hardswish, three auxiliary heads weighted 1, Lovász
weighted 1.5, class weights 1 / (frequency + 0.001), k-NN with k = 7 in a 7 x 7 window,
sigma 1, cutoff 2 m. model.channels is the network's width (128), model.depth its number
of residual blocks (16: ResNet-34's 3, 4, 6, 3).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import nn

from harness.config import (
    AT_LEAST_ONE,
    DEGREES,
    FINITE,
    FRACTION,
    NON_NEGATIVE,
    POSITIVE,
    Range,
    RunConfig,
)
from harness.data.splits import Split
from harness.errors import ConfigError
from harness.train.method import CPU, Method, building
from harness.train.stages import Stage
from methods.rangeview.cenet_augment import AugmentSwitches
from methods.rangeview.cenet_loss import LossWeights, class_weights
from methods.rangeview.cenet_network import ACTIVATIONS, CENetNetwork, stage_blocks
from methods.rangeview.cenet_pipeline import CENetData, CENetPipeline, SensorStatistics
from methods.rangeview.knn import KnnParameters
from methods.rangeview.projection import CHANNELS, RangeGeometry


@dataclass(frozen=True)
class CENetOptions:
    height: int = 64  # image rows (the sensor's 64 beams)
    width: int = 2048  # image columns (azimuth steps)
    fov_up: float | None = None  # degrees; None: the split's range_image (SemanticKITTI: 3)
    fov_down: float | None = None  # degrees; None: the split's (SemanticKITTI: -25)
    normalise: bool = True  # standardise the five channels by the sensor's means / stds
    unlabeled_output: bool = True  # the authors' extra output for "unlabeled" (20 on KITTI)
    activation: str = "hardswish"  # hardswish (authors' config), silu or leaky_relu
    aux_heads: bool = True  # a 1x1 head on each of stages 2-4, trained with the same losses
    aux_weight: float = 1.0  # the authors' lamda
    boundary_loss: bool = True  # Bokhovkin et al.'s boundary F1 loss on every head
    class_weighting: bool = True  # 1 / (frequency + epsilon); False: every class 1
    class_weight_epsilon: float = 0.001  # the authors' epsilon_w
    augment_probability: float = 0.5  # of augmenting a training scan at all
    max_drop: float = 0.5  # largest fraction of a training scan's points dropped
    translate: bool = True  # random translation (flip and rotation: augment.flip, .rotation)
    # Per dataset (the recipe's datasets: section, `harness splits measure`): the sensor's
    # means and spreads of range, x, y, z, intensity, and each class's share of all points.
    sensor_means: list[float] | None = None  # null: none known (options.normalise=false)
    sensor_spreads: list[float] | None = None  # standard deviations, the same order
    class_frequencies: dict[str, float] | None = None  # null: none known (class_weighting=false)
    post_processing: str = "knn"  # "knn" (authors') or "nearest" (each point its pixel's)
    stages: str = "three"  # the authors' (width / 4, / 2, width; steps 100:30:30) or "one"
    stage_start: str = "last"  # a stage starts from the last weights of the one before
    knn_k: int = 7  # nearest pixels that vote
    knn_search: int = 7  # side of the search window in pixels (odd)
    knn_sigma: float = 1.0  # of the Gaussian weighting the window, in pixels
    knn_cutoff: float = 2.0  # metres of weighted range difference beyond which no vote
    # The range of each number (harness/config.py option_ranges); a cutoff <= 0: none.
    RANGES: ClassVar[dict[str, Range]] = {
        "height": AT_LEAST_ONE, "width": AT_LEAST_ONE, "fov_up": DEGREES, "fov_down": DEGREES,
        "aux_weight": NON_NEGATIVE, "class_weight_epsilon": POSITIVE,
        "augment_probability": FRACTION, "max_drop": Range(0, 1, high_open=True),
        "knn_k": AT_LEAST_ONE, "knn_search": AT_LEAST_ONE, "knn_sigma": POSITIVE,
        "knn_cutoff": FINITE, "sensor_means": FINITE, "sensor_spreads": POSITIVE,
        "class_frequencies": FRACTION,
    }  # fmt: skip


POST_PROCESSING = ("knn", "nearest")
# The authors' stages (kitti.sh, which trains config/arch/senet-512.yml, then senet-1024p.yml
# and senet-2048p.yml, each from the last one's weights): (divisor of the final width, epochs,
# warm restarts): 100 epochs at 512 columns in two cosine cycles of 50 (first_cycle 50, cycle
# 1), then 30 at 1024 and 30 at 2048, one cycle each; a fresh SGD and schedule every stage.
AUTHORS_STAGES = ((4, 100, 2), (2, 30, 1), (1, 30, 1))
STAGES = ("three", "one")
# What a stage after the first starts from: the previous stage's last weights. The authors
# take its best-validation weights, but validation is the part the record reports and a run
# scores no held-out part to select on instead, so "best" would be a test-time choice.
STAGE_STARTS = ("last",)
# Parameters of the authors' SemanticKITTI model, ResNet_34(20 classes, aux=True) of their
# modules/network/ResNet.py, counted by instantiating it (the activation has none):
# recorded so that `harness methods show` and the tests need no checkout.
OFFICIAL_PARAMETERS = 6_781_968


def class_frequencies(options: CENetOptions, split: Split) -> list[float]:
    shares = options.class_frequencies
    if shares is None:
        raise ConfigError(
            f"options.class_frequencies: none for dataset {split.dataset!r} (measure them with"
            " `harness splits measure` into the recipe's datasets: section);"
            " or set options.class_weighting=false"
        )
    missing = [c for c in split.classes if c not in shares]
    if missing:
        raise ConfigError(
            f"options.class_frequencies: split {split.name} has no share for {', '.join(missing)}"
        )
    return [shares[c] for c in split.classes]


def sensor_statistics(options: CENetOptions, split: Split) -> SensorStatistics:
    if not options.normalise:
        return SensorStatistics((0.0,) * len(CHANNELS), (1.0,) * len(CHANNELS))
    means, spreads = options.sensor_means, options.sensor_spreads
    if means is None or spreads is None:
        raise ConfigError(
            f"options.sensor_means, sensor_spreads: none for dataset {split.dataset!r} (measure"
            " them with `harness splits measure` into the recipe's datasets: section);"
            " or set options.normalise=false"
        )
    if len(means) != len(CHANNELS) or len(spreads) != len(CHANNELS):
        raise ConfigError(
            f"options.sensor_means, sensor_spreads: {len(CHANNELS)} numbers each"
            f" ({', '.join(CHANNELS)}), got {len(means)} and {len(spreads)}"
        )
    return SensorStatistics(tuple(means), tuple(spreads))


def check_unused_keys(config: RunConfig) -> None:
    """Refuse harness keys the range-image pipeline has no use for, rather than ignore them:
    set by a recipe (Method.reads refuses them from --set only), or the harness's own
    instance CutMix and PolarMix, which are not among the shared settings reads covers."""
    a, d = config.augment, config.data
    unsupported = [f"augment.{name}" for name in ("scale", "official_variant", "instance_cutmix",
                                                  "polarmix") if getattr(a, name)]  # fmt: skip
    unsupported += ["data.max_points"] * (d.max_points is not None)
    unsupported += ["data.drop_unlabeled"] * d.drop_unlabeled
    if unsupported:
        raise ConfigError(
            f"method {config.method}: {', '.join(unsupported)} is not part of CENet's "
            "range-image pipeline (every point is projected); set it to false / null"
        )


def cenet_data(options: CENetOptions, config: RunConfig, split: Split) -> CENetData:
    if options.post_processing not in POST_PROCESSING:
        raise ConfigError(
            f"options.post_processing: {options.post_processing!r}; known: {', '.join(POST_PROCESSING)}"
        )
    check_unused_keys(config)
    statistics = sensor_statistics(options, split)
    geometry = RangeGeometry(
        options.height, options.width,
        split.range_fov_up if options.fov_up is None else options.fov_up,
        split.range_fov_down if options.fov_down is None else options.fov_down,
    )  # fmt: skip
    classes = len(split.classes)
    weights = (
        class_weights(
            class_frequencies(options, split),
            options.class_weight_epsilon,
            options.unlabeled_output,
        )
        if options.class_weighting
        else class_weights([0.0] * classes, 1.0, options.unlabeled_output)
    )
    try:
        knn = (
            KnnParameters(options.knn_k, options.knn_search, options.knn_sigma, options.knn_cutoff)
            if options.post_processing == "knn"
            else None
        )
    except ValueError as exc:
        raise ConfigError(f"options.knn_*: {exc}") from None
    return CENetData(
        geometry=geometry,
        statistics=statistics,
        augment=AugmentSwitches(
            options.augment_probability,
            options.max_drop,
            config.augment.flip,
            options.translate,
            config.augment.rotation,
        ),  # fmt: skip
        loss=LossWeights(
            weights,
            options.unlabeled_output,
            config.optim.lovasz_weight,
            options.aux_weight,
            options.boundary_loss,
        ),  # fmt: skip
        knn=knn,
        unlabeled_channel=options.unlabeled_output,
    )


def training_stages(options: CENetOptions) -> tuple[tuple[Stage, int], ...]:
    """(stage, image columns) of each training stage (harness/train/stages.py); () for one."""
    if options.stages not in STAGES:
        raise ConfigError(f"options.stages: {options.stages!r}; known: {', '.join(STAGES)}")
    if options.stage_start not in STAGE_STARTS:
        raise ConfigError(
            f"options.stage_start: {options.stage_start!r}; known: {', '.join(STAGE_STARTS)}"
            " (the authors' best-validation hand-over would select weights on the reported"
            " validation part: a run has no held-out part to select on)"
        )
    if options.stages == "one":
        return ()
    if options.width % 4:
        raise ConfigError(
            f"options.width={options.width}: the authors' three stages train at a quarter and a"
            " half of it, so it must divide by 4; or set options.stages=one"
        )
    return tuple(
        (
            Stage(f"{options.height} x {options.width // d}", epochs, cycles, options.stage_start),
            options.width // d,
        )
        for d, epochs, cycles in AUTHORS_STAGES
    )


class CENet(Method):
    name = "cenet"
    summary = (
        "CENet: range-view ResNet-34 with auxiliary heads and k-NN post-processing (64 x 2048, "
        "C=128; on SemanticKITTI 6,781,968 parameters, as the authors' model)"
    )
    recipe = "methods:recipes/cenet.yaml"
    options = CENetOptions
    reads = ("model.depth", "model.channels", "augment.rotation", "augment.flip",
             "optim.lovasz_weight")  # fmt: skip

    def build_model(self, config: RunConfig, split: Split, device: torch.device = CPU) -> nn.Module:
        options = self.options_of(config)
        try:
            blocks = stage_blocks(config.model.depth)
        except ValueError as exc:
            raise ConfigError(f"model.depth: {exc}") from None
        if options.activation not in ACTIVATIONS:
            raise ConfigError(
                f"options.activation: {options.activation!r}; known: {', '.join(ACTIVATIONS)}"
            )
        with building(device):
            return CENetNetwork(
                len(CHANNELS), len(split.classes) + options.unlabeled_output, config.model.channels,
                blocks, options.activation, options.aux_heads,
            )  # fmt: skip

    def pipeline(self, config: RunConfig, split: Split) -> CENetPipeline:
        options = self.options_of(config)
        return CENetPipeline(cenet_data(options, config, split), training_stages(options))

    def scoring_for(self, config: RunConfig) -> str:
        if self.options_of(config).post_processing == "knn":
            return "the authors' k-NN vote over its range-image window"
        return "its pixel's prediction"
