"""The one value every reader returns: a LiDAR scan with its labels."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Scan:
    """One LiDAR sweep in the sensor (ego) frame.

    labels are training ids (harness.labels.IGNORE for unscored points) or None for
    unlabelled parts such as a test set; instances are the dataset's instance ids
    (0 = none). `ring` is the laser row of each point where the sensor data gives it.
    """

    points: np.ndarray  # (N, 3) float32, metres
    intensity: np.ndarray  # (N,) float32, the dataset's own scale
    labels: np.ndarray | None  # (N,) int64
    instances: np.ndarray | None  # (N,) int64
    source: str  # the file the points came from, for error messages
    ring: np.ndarray | None = None  # (N,) int64

    def __post_init__(self) -> None:
        n = len(self.points)
        for name in ("intensity", "labels", "instances", "ring"):
            value = getattr(self, name)
            if value is not None and len(value) != n:
                raise ValueError(f"{self.source}: {name} has {len(value)} entries for {n} points")

    def __len__(self) -> int:
        return len(self.points)
