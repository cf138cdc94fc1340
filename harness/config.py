"""The resolved configuration of one run: typed sections, `--set` overrides, a stable hash.

A RunConfig is built from the method's defaults for the split, then each `--set
section.key=value` replaces one field after checking the key exists and the value has
the field's type. The dumped JSON is exactly what ran; its hash names the run.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any

from harness.errors import ConfigError
from harness.names import stable_hash
from harness.yamltext import load_strict

CHECKPOINT_POLICIES = ("last", "best")
# AdamW (the WaffleIron family's) or SGD with momentum (CENet's, 2DPASS's).
OPTIMIZERS = ("adamw", "sgd")
# The learning-rate schedule (harness/train/optimisation.py, lr_factor): warm-up + cosine (SPEC
# section 5), OneCycle (FRNet's), or 2DPASS's (its cosine spans the warm-up too).
SCHEDULES = ("warmup-cosine", "onecycle", "2dpass")
VOXEL_ANCHORS = ("scan-min", "origin")  # scan-min: the authors' code; origin: a fixed grid
# log(rho + eps) as the authors' code, or log(max(rho, eps)); they differ next to rho_min.
POLAR_LOGS = ("shift", "clamp")
# Arithmetic of the polar and range projections: the authors' code runs it in float32.
PROJECTION_DTYPES = ("float32", "float64")
# Where the range image's elevation is measured from: the scan frame's origin, as the
# authors' code does, or the split's sensor height above it (range_image.origin_z).
RANGE_ORIGINS = ("scan", "sensor")
# The part every choice is made on: the checkpoint under policy `best`, the best run of a
# run set. Never the test part.
SELECTION_PART = "val"
# A split's part for choosing hyperparameters (`harness tune`, harness/run/tune.py): never
# scored by a run of the split itself, only by the tuning runs, which validate on it.
TUNING_PART = "tune"
# Fields that cannot change the numbers: data loader processes; activation checkpointing
# (recomputed in backward, the same gradients: tested); the validation rhythm under policy
# `last` (evaluation never touches the training's random state).
BOOKKEEPING = ("train.num_workers", "model.checkpointing")
OPTIONS = "options"  # the section of a method's own settings
LAST_POLICY_BOOKKEEPING = ("train.eval_every",)


@dataclass(frozen=True)
class Range:
    """The values a numeric field accepts: finite, low <= v (or <) and v <= high (or <)."""

    low: float
    high: float = math.inf
    low_open: bool = False  # the low end itself is excluded
    high_open: bool = False

    def accepts(self, value: float) -> bool:
        if not math.isfinite(value):
            return False
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return above and below

    def describe(self) -> str:
        low = f"{'>' if self.low_open else '>='} {_bound(self.low)}"
        if math.isinf(self.low) and math.isinf(self.high):
            return "a finite number"
        if math.isinf(self.high):
            return f"a finite number {low}"
        return f"a finite number {low} and {'<' if self.high_open else '<='} {_bound(self.high)}"


def _bound(value: float) -> str:
    """A range's end as written: 2147483647, not 2.14748e+09."""
    return str(int(value)) if float(value).is_integer() else f"{value:g}"


AT_LEAST_ONE = Range(1)
NON_NEGATIVE = Range(0)
POSITIVE = Range(0, low_open=True)
FINITE = Range(-math.inf)
FRACTION = Range(0, 1)
DEGREES = Range(-90, 90)
# Every numeric field of every section (a test checks none is missing); for lists and
# dicts of numbers, the range of each entry.
RANGES: dict[str, Range] = {
    "model.depth": AT_LEAST_ONE,
    "model.channels": AT_LEAST_ONE,
    "model.grids": AT_LEAST_ONE,
    "model.drop_path": Range(0, 1, high_open=True),
    "model.range_rows": AT_LEAST_ONE,
    "model.range_fov_up": Range(-90, 90),
    "model.range_fov_down": Range(-90, 90),
    "data.max_points": AT_LEAST_ONE,
    "data.neighbors": AT_LEAST_ONE,
    "data.crop_margin": NON_NEGATIVE,
    "optim.lr": NON_NEGATIVE,  # above 0 for a method the harness trains: check_trainable
    "optim.weight_decay": NON_NEGATIVE,
    "optim.warmup_epochs": NON_NEGATIVE,
    "optim.warmup_start": NON_NEGATIVE,
    "optim.final_lr": NON_NEGATIVE,
    "optim.lovasz_weight": NON_NEGATIVE,
    "optim.momentum": Range(0, 1, high_open=True),
    "optim.eps": Range(0, 1, low_open=True),
    "train.epochs": AT_LEAST_ONE,
    "train.batch_size": AT_LEAST_ONE,
    "train.num_workers": NON_NEGATIVE,
    "train.eval_every": AT_LEAST_ONE,
    "train.steps": AT_LEAST_ONE,
    "augment.cutmix_max_per_class": AT_LEAST_ONE,
    "eval.tta_votes": AT_LEAST_ONE,
}


@dataclass
class ModelConfig:
    # Most methods' size; unset (null) only for a method that does not read them
    # (Method.reads, METHOD_SETTINGS): one that does must set them (REQUIRED_WHEN_READ).
    depth: int | None = None
    channels: int | None = None
    # The WaffleIron family's backbone (methods/waffleiron/segmenter.py); another method leaves them
    # unset and keeps its own settings in RunConfig.options.
    planes: list[str] = field(
        default_factory=list
    )  # the plane cycle; layer l uses planes[l % len(planes)]
    grids: dict[str, list[int]] = field(default_factory=dict)  # plane kind -> [H, W]
    gate: bool = False  # 3PNet's swish gate (False: WaffleIron's per-channel scale)
    layer_skip: bool = False  # 3PNet's skip from layer l - P on the same plane
    head_skip: bool = False  # head on backbone output + max-pooled neighbour features
    drop_path: float = 0.2
    polar_official_sector: bool = False  # official rounding of the polar sector index
    # Preprocessing details of the planes; the defaults are the authors' code (docs/authors-code.md,
    # "Where the harness follows the authors' code"). A method sets its own in its recipe.
    polar_log: str = "shift"  # log(rho + 1e-6) ("shift", official) or log(max(rho, 1e-6)) ("clamp")
    projection_dtype: str = "float32"  # arithmetic of the polar and range cells
    range_rows: int | None = None  # rows the range image's field of view spans (None: all)
    range_fov_up: float | None = None  # degrees; None: the split's range_image.fov_up
    range_fov_down: float | None = None  # degrees; None: the split's range_image.fov_down
    # "scan": elevation from the scan frame's origin (official); "sensor": from the split's
    # range_image.origin_z above it (PandaSet: 1.5 m, its poses' origin is not the sensor)
    range_origin: str = "scan"
    checkpointing: bool = False  # activation checkpointing: recompute layers in backward


@dataclass
class DataConfig:
    max_points: int | None = None  # training crop around a random centre (None: none)
    drop_unlabeled: bool = False  # drop unlabelled points in training (3PNet)
    neighbors: int = 16
    laser_root: str | None = None  # PandaSet: converted files holding the laser row per point
    voxel_anchor: str = "scan-min"  # grid from each scan's minimum corner (official), or "origin"
    crop_margin: float = 1e-4  # metres kept clear inside the crop box (official 1e-4)


@dataclass
class OptimConfig:
    lr: float
    weight_decay: float = 0.003
    warmup_epochs: float = 4.0
    warmup_start: float = 0.0  # the lr a linear warm-up rises from (CENet's: its min_lr)
    final_lr: float = 1e-5
    lovasz_weight: float = 1.0
    optimizer: str = "adamw"
    momentum: float = 0.9  # SGD only
    nesterov: bool = False  # SGD only
    eps: float = 1e-8  # AdamW only: the denominator's guard (FRNet's code: 1e-6)
    # The shape of the learning rate over the steps (SCHEDULES); warm-up share and length
    # are warmup_epochs and train.epochs (or a budget's train.steps) for every one.
    schedule: str = "warmup-cosine"


@dataclass
class TrainConfig:
    epochs: int = 45
    batch_size: int = 4  # total over all GPUs
    num_workers: int | None = None  # loader processes (None: engine.loader_workers decides)
    amp: bool = True  # mixed precision, on CUDA only
    checkpoint_policy: str = "last"  # which checkpoint the reported numbers come from
    eval_every: int | None = None  # also validate every N epochs (None: once, after the last)
    trainval: bool = False  # train on train + val (then no honest validation exists)
    # A budget's optimiser steps (harness/budget.py): the schedule spans them and
    # training stops there, inside the last of `epochs`; None: every step of `epochs`.
    steps: int | None = None

    @property
    def parts(self) -> tuple[str, ...]:
        """The split parts the model is trained on."""
        return ("train", "val") if self.trainval else ("train",)


@dataclass
class AugmentConfig:
    rotation: bool = True
    flip: bool = True
    scale: bool = True
    official_variant: bool = False  # the official code's inconsistent geometry/feature transforms
    instance_cutmix: bool = False
    geometry_aware: bool = False
    cutmix_max_per_class: int = 20  # paste 0 .. max - 1 instances per class
    polarmix: bool = False


@dataclass
class EvalConfig:
    tta_votes: int = 1  # 1 = no test-time augmentation


@dataclass
class ExternalConfig:
    """Command templates of an external method (harness/run/external.py lists the placeholders)."""

    name: str = ""
    train_command: str = ""
    predict_command: str = ""


@dataclass
class RunConfig:
    method: str
    split: str
    model: ModelConfig
    data: DataConfig
    optim: OptimConfig
    train: TrainConfig = field(default_factory=TrainConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    external: ExternalConfig = field(default_factory=ExternalConfig)
    # The method's own settings (its `options` dataclass, harness/train/method.py), as a
    # plain mapping so that a stored record reads back without the method's code.
    options: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def digest(self) -> str:
        """A short stable hash of everything that ran."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:12]

    def validate(self) -> None:
        for name, value, known in (
            ("train.checkpoint_policy", self.train.checkpoint_policy, CHECKPOINT_POLICIES),
            ("optim.optimizer", self.optim.optimizer, OPTIMIZERS),
            ("optim.schedule", self.optim.schedule, SCHEDULES),
            ("data.voxel_anchor", self.data.voxel_anchor, VOXEL_ANCHORS),
            ("model.polar_log", self.model.polar_log, POLAR_LOGS),
            ("model.projection_dtype", self.model.projection_dtype, PROJECTION_DTYPES),
            ("model.range_origin", self.model.range_origin, RANGE_ORIGINS),
        ):
            if value not in known:
                raise ConfigError(f"{name}: {value!r} is not one of {list(known)}")
        if self.optim.nesterov and not self.optim.momentum:
            raise ConfigError("optim.nesterov: Nesterov's method needs optim.momentum above 0")
        check_optimiser_reads(self.optim)
        up, down = self.model.range_fov_up, self.model.range_fov_down
        if up is not None and down is not None and up <= down:
            raise ConfigError(
                f"model.range_fov_up ({up}) must be above model.range_fov_down ({down})"
            )
        missing = [p for p in self.model.planes if p not in self.model.grids]
        if missing:
            raise ConfigError(f"model.planes: no grid in model.grids for {missing}")
        for name, value in numeric_values(self):
            if name in RANGES and not RANGES[name].accepts(value):
                raise ConfigError(f"{name}: must be {RANGES[name].describe()}, got {value}")
        # A method's options have their ranges in its dataclass (option_ranges), but a record
        # is JSON: a NaN or infinity would read back as null, another configuration.
        for name, value in option_numbers(self.options):
            if not math.isfinite(value):
                raise ConfigError(f"{name}: must be a finite number, got {value}")

    def check_trainable(self) -> None:
        """What the harness's own optimiser needs beyond validate() (an external method's
        optimiser section is a placeholder)."""
        if not self.optim.lr > 0:
            raise ConfigError(f"optim.lr: must be above 0 to train, got {self.optim.lr}")
        if self.optim.final_lr > self.optim.lr:
            raise ConfigError(
                f"optim.final_lr: {self.optim.final_lr} is above optim.lr={self.optim.lr}"
            )
        if self.optim.warmup_start > self.optim.lr:
            raise ConfigError(
                f"optim.warmup_start: {self.optim.warmup_start} is above optim.lr={self.optim.lr}"
                " (a warm-up rises to optim.lr)"
            )
        if self.optim.warmup_start and self.optim.schedule == "onecycle":
            raise ConfigError(
                "optim.warmup_start: onecycle's rise starts from optim.lr / 25; the start applies"
                " to the linear warm-ups (warmup-cosine, 2dpass): set it to 0"
            )
        if self.optim.warmup_start and not self.optim.warmup_epochs:
            raise ConfigError(
                f"optim.warmup_start: {self.optim.warmup_start} with optim.warmup_epochs=0: no"
                " warm-up rises from it; set a warm-up or the start to 0"
            )
        warmup, epochs = self.optim.warmup_epochs, self.train.epochs
        if warmup >= epochs:  # a budget scales both alike (harness/budget.py)
            raise RecipeError(
                f"warm-up {warmup:g} epochs >= training {epochs} epochs: the learning rate "
                f"never reaches its peak {self.optim.lr:g}"
            )


# The settings of the shared sections that only some methods read: the WaffleIron family's
# backbone and plane preprocessing (model, data but the laser rows, which the harness reads
# for every method), the switches of a pipeline's rotation / flip / scale and the weight
# of the harness's Lovász loss. A method declares the ones it reads (Method.reads, every
# one by default); a recipe need not set the others and `--set` of one is refused, since
# the run would ignore it and still split the run set.
METHOD_SETTINGS = (
    *(f"model.{f.name}" for f in dataclasses.fields(ModelConfig)),
    *(f"data.{f.name}" for f in dataclasses.fields(DataConfig) if f.name != "laser_root"),
    "augment.rotation", "augment.flip", "augment.scale", "augment.official_variant",
    "optim.lovasz_weight",
)  # fmt: skip
# Settings without a value of their own: a method that reads one must set it.
REQUIRED_WHEN_READ = ("model.depth", "model.channels")


def check_reads(reads: tuple[str, ...], method: str) -> None:
    """Refuse a declaration of reads naming a setting that is not among METHOD_SETTINGS."""
    unknown = sorted(set(reads) - set(METHOD_SETTINGS))
    if unknown:
        raise ConfigError(
            f"method {method}: reads {unknown[0]!r}, not a setting a method may leave unread; "
            f"those are {', '.join(METHOD_SETTINGS)}"
        )


def check_read(key: str, value: Any, method: str, reads: tuple[str, ...] | None) -> None:
    """Refuse `--set key=value` of a setting method `method` does not read, or a setting it
    reads that has no value of its own set to null (`reads` None: every one is read)."""
    if reads is not None and key in METHOD_SETTINGS and key not in reads:
        theirs = ", ".join(r for r in METHOD_SETTINGS if r in reads) or "none of them"
        raise ConfigError(
            f"--set {key}: method {method} does not read it (of the shared model, data, "
            f"augment and loss settings it reads {theirs}); its own settings are options.*"
        )
    if value is None and key in REQUIRED_WHEN_READ:
        raise ConfigError(f"--set {key}=null: method {method} reads it; expected a whole number")


class RecipeError(ConfigError):
    """A configuration that runs but cannot be what its recipe means: a schedule that never
    reaches its peak, a setting the optimiser never reads."""


# The settings only one optimiser reads; another one set away from its default would be
# ignored by the run and still split the run set.
OPTIMISER_ONLY = {"momentum": "sgd", "nesterov": "sgd", "eps": "adamw"}


def check_optimiser_reads(optim: OptimConfig) -> None:
    """Refuse a setting, changed from its default, that the chosen optimiser does not read."""
    defaults = {f.name: f.default for f in dataclasses.fields(OptimConfig)}
    for key, reader in OPTIMISER_ONLY.items():
        value = getattr(optim, key)
        if optim.optimizer != reader and value != defaults[key]:
            raise RecipeError(
                f"optim.{key}={value}: optimizer {optim.optimizer} does not read it (only "
                f"{reader} does); leave it at {defaults[key]} or set optim.optimizer={reader}"
            )


def numeric_values(config: RunConfig):
    """(section.key, number) for every number of every section; list and dict entries each."""
    for section in dataclasses.fields(config):
        values = getattr(config, section.name)
        if not dataclasses.is_dataclass(values):
            continue
        for item in dataclasses.fields(values):
            value = getattr(values, item.name)
            flat = value.values() if isinstance(value, dict) else [value]
            for entry in flat:
                for number in entry if isinstance(entry, list) else [entry]:
                    if isinstance(number, (int, float)) and not isinstance(number, bool):
                        yield f"{section.name}.{item.name}", number


def option_numbers(options: dict[str, Any]):
    """(options.key, number) for every float of config.options, list and dict entries each."""
    for key, value in options.items():
        entries = value.values() if isinstance(value, dict) else value
        for number in entries if isinstance(value, (list, dict)) else [value]:
            if isinstance(number, float):
                yield f"{OPTIONS}.{key}", number


def run_config_from_dict(data: dict[str, Any]) -> RunConfig:
    """Rebuild a RunConfig from its dumped dict (a stored record or checkpoint)."""
    sections = {f.name: f.type for f in dataclasses.fields(RunConfig)}
    kwargs: dict[str, Any] = {}
    hints = typing.get_type_hints(RunConfig)
    for name in sections:
        value = data[name] if name != OPTIONS else data.get(name, {})  # records before options
        cls = hints[name]
        kwargs[name] = cls(**value) if dataclasses.is_dataclass(cls) else value
    return RunConfig(**kwargs)


def option_ranges(options: type | None) -> dict[str, Range]:
    """Key -> the range of each number of a method's option: its options dataclass declares
    them beside its fields, as `RANGES: ClassVar[dict[str, Range]]`."""
    return dict(getattr(options, "RANGES", {})) if options is not None else {}


def check_option(options: type | None, key: str, value: Any, where: str) -> None:
    """A ConfigError starting with `where` when a number of option `key` is out of range."""
    accepts = option_ranges(options).get(key)
    if accepts is None:
        return
    entries = value.values() if isinstance(value, dict) else value
    for number in entries if isinstance(value, (list, dict)) else [value]:
        if isinstance(number, (int, float)) and not isinstance(number, bool):
            if not accepts.accepts(number):
                each = "each entry " if isinstance(value, (list, dict)) else ""
                raise ConfigError(f"{where}: {each}must be {accepts.describe()}, got {number}")


def option_hints(options: type | None) -> dict[str, Any]:
    """Key -> type of a method's options dataclass (none for a method without one)."""
    return typing.get_type_hints(options) if options is not None else {}


def apply_overrides(
    config: RunConfig, assignments: list[str], options: type | None = None,
    reads: tuple[str, ...] | None = None,
) -> RunConfig:  # fmt: skip
    """Return a copy of `config` with each `section.key=value` applied, type-checked;
    `options.key` against the method's options dataclass `options`; a setting of
    METHOD_SETTINGS refused unless among `reads` (None: no method's reads are checked)."""
    config = run_config_from_dict(config.to_dict())
    for assignment in assignments:
        key, sep, raw = assignment.partition("=")
        if not sep:
            raise ConfigError(f"--set {assignment!r}: expected section.key=value")
        section_name, dot, field_name = key.strip().partition(".")
        sections = {
            f.name: getattr(config, f.name)
            for f in dataclasses.fields(config)
            if dataclasses.is_dataclass(getattr(config, f.name))
        }
        if section_name == OPTIONS and dot:
            hints = option_hints(options)
            if field_name not in hints:
                has = ", ".join(hints) if hints else "no options"
                raise ConfigError(f"--set {key}: unknown key; method {config.method} has {has}")
            config.options[field_name] = _parse_value(raw, hints[field_name], key)
            check_option(options, field_name, config.options[field_name], key)
            continue
        if not dot or section_name not in sections:
            raise ConfigError(
                f"--set {key}: unknown key; sections are {', '.join([*sections, OPTIONS])}"
            )
        section = sections[section_name]
        hints = typing.get_type_hints(type(section))
        if field_name not in hints:
            raise ConfigError(f"--set {key}: unknown key; {section_name} has {', '.join(hints)}")
        value = _parse_value(raw, hints[field_name], key)
        check_read(key.strip(), value, config.method, reads)
        setattr(section, field_name, value)
    config.validate()
    return config


def _parse_value(raw: str, annotation: Any, key: str) -> Any:
    if annotation is str:  # commands and names are taken as written, never as YAML
        return raw
    try:  # the strict loader: nesting bounded, so `[[[[...` is refused, not a RecursionError
        value = load_strict(raw, f"--set {key}") if raw.strip() else None
    except ConfigError:
        value = raw
    origin = typing.get_origin(annotation)
    if isinstance(value, str) and float in (annotation, *typing.get_args(annotation)):
        try:  # YAML 1.1 reads 1e-6 (no dot) as text; a float field takes it as the number
            value = float(value)
        except ValueError:
            pass
    if origin is list and isinstance(value, str) and "," in value:
        value = [v.strip() for v in value.split(",")]
    elif origin is list and isinstance(value, str):
        value = [value]
    return _checked(value, annotation, f"--set {key}={raw}")


def _checked(value: Any, annotation: Any, where: str) -> Any:
    """`value` if it has the field's type, else a ConfigError starting with `where`."""
    if not _matches(value, annotation):
        raise ConfigError(f"{where}: expected {_type_name(annotation)}")
    numeric = (annotation,) + typing.get_args(annotation)
    if float in numeric and int not in numeric and type(value) is int:
        value = float(value)  # `float` and `float | None` fields store floats
    return value


def checked_sections(
    sections: dict[str, Any], source: str, options: type | None = None
) -> dict[str, dict[str, Any]]:
    """Section -> {key: value} (part of a method's recipe) with every section, key and value
    checked as `--set` checks them (`options` against the method's dataclass); errors start
    with `source`."""
    hints = typing.get_type_hints(RunConfig)
    known = [name for name, cls in hints.items() if dataclasses.is_dataclass(cls)] + [OPTIONS]
    unknown = sorted(set(sections) - set(known))
    if unknown:
        raise ConfigError(
            f"{source}: unknown section {unknown[0]!r}; sections are {', '.join(known)}"
        )
    out = {}
    for name, values in sections.items():
        fields = option_hints(options) if name == OPTIONS else typing.get_type_hints(hints[name])
        out[name] = {}
        for key, value in (values or {}).items():
            if key not in fields:
                raise ConfigError(
                    f"{source}: key '{name}.{key}': unknown; {name} has {', '.join(fields)}"
                )
            where = f"{source}: key '{name}.{key}'"
            out[name][key] = _checked(value, fields[key], where)
            if name == OPTIONS:
                check_option(options, key, out[name][key], where)
    return out


def config_from_sections(
    method: str, split: str, sections: dict[str, dict[str, Any]], source: str,
    options: type | None = None, reads: tuple[str, ...] = METHOD_SETTINGS,
) -> RunConfig:  # fmt: skip
    """A RunConfig from sections as checked_sections returns them; a field left out keeps
    its dataclass default (an option its `options` dataclass's default), except a setting
    of REQUIRED_WHEN_READ the method `reads`."""
    defaults = dataclasses.asdict(options()) if options is not None else {}
    built: dict[str, Any] = {OPTIONS: {**defaults, **sections.get(OPTIONS, {})}}
    for name, cls in typing.get_type_hints(RunConfig).items():
        if not dataclasses.is_dataclass(cls):
            continue
        values = sections.get(name, {})
        missing = [
            f.name for f in dataclasses.fields(cls)
            if f.name not in values
            and (f"{name}.{f.name}" in REQUIRED_WHEN_READ and f"{name}.{f.name}" in reads
                 or f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING)
        ]  # fmt: skip
        if missing:
            raise ConfigError(f"{source}: key '{name}.{missing[0]}': missing (no default)")
        built[name] = cls(**values)
    return RunConfig(method, split, **built)


def _matches(value: Any, annotation: Any) -> bool:
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        return any(_matches(value, a) for a in args)
    if annotation is type(None):
        return value is None
    if annotation is bool:
        return isinstance(value, bool)
    if annotation is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if annotation is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if annotation is str:
        return isinstance(value, str)
    if origin is list:
        return isinstance(value, list) and all(_matches(v, args[0]) for v in value)
    if origin is dict:
        return isinstance(value, dict) and all(
            _matches(k, args[0]) and _matches(v, args[1]) for k, v in value.items()
        )
    return False


def _type_name(annotation: Any) -> str:
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(annotation))
    if annotation is type(None):
        return "null"
    if origin is not None:
        return str(annotation).replace("typing.", "")
    return {bool: "true or false", int: "a whole number", float: "a number", str: "a string"}.get(
        annotation, str(annotation)
    )


def science_config(config: RunConfig) -> dict[str, Any]:
    """The resolved configuration without the fields that cannot change the numbers."""
    data = config.to_dict()
    dropped = BOOKKEEPING + (
        LAST_POLICY_BOOKKEEPING if config.train.checkpoint_policy == "last" else ()
    )
    for key in dropped:
        section, name = key.split(".")
        data[section].pop(name, None)
    return data


def config_digest(config: RunConfig) -> str:
    return stable_hash(science_config(config))[:12]
