"""The options both voxel methods share, declared once: Cylinder3D's and 2DPASS*'s options
dataclasses derive from VoxelOptions and give their own volume and rotation defaults."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from harness.config import FINITE, NON_NEGATIVE, POSITIVE, Range
from harness.errors import ConfigError
from methods.voxel.method import check_backend, check_volume


@dataclass(frozen=True)
class VoxelOptions:
    # fmt: off
    grid: list[int]  # cells per axis (each method's own default)
    min_volume: list[float]  # the volume's lower bounds
    max_volume: list[float]  # its upper bounds
    rotation_degrees: float  # training rotation about z, uniform in +-half this
    intensity_scale: float | None = None  # null: as read on SemanticKITTI, / 255 on PandaSet (SiMoM0's fork)
    scale_low: float = 0.95  # x and y scaled by one factor in [low, high]
    scale_high: float = 1.05  # upper end of the scaling
    translate_std: float = 0.1  # Gaussian translation of the scan, metres per axis
    sparse_backend: str = "auto"  # auto (spconv on CUDA where installed, else harness), harness, spconv
    unlabeled_output: bool = True  # the authors' extra "unlabelled" output (channel 0), trained, never predicted
    # fmt: on
    # The range of each number (harness/config.py option_ranges); cells up to int32's
    # largest, the sparse backends' site index. A method's own ranges extend these.
    RANGES: ClassVar[dict[str, Range]] = {
        "grid": Range(2, 2**31 - 1),
        "min_volume": FINITE,
        "max_volume": FINITE,
        "intensity_scale": POSITIVE,
        "rotation_degrees": Range(0, 360),
        "scale_low": POSITIVE,
        "scale_high": POSITIVE,
        "translate_std": NON_NEGATIVE,
    }  # fmt: skip
    # The choices of each text option of a method (options.outside's, its own).
    CHOICES: ClassVar[dict[str, tuple[str, ...]]] = {}

    def __post_init__(self):
        check_volume("grid", self.grid, self.min_volume, self.max_volume)
        check_backend(self.sparse_backend)
        for name, allowed in self.CHOICES.items():
            value = getattr(self, name)
            if value not in allowed:
                raise ConfigError(f"options.{name}: {value!r}; choose one of {', '.join(allowed)}")
