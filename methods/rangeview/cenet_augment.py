"""CENet's training augmentation (the authors' data loader, facts of their code).

With probability `probability` a scan is augmented; it then loses a fraction
U(0, max_drop) of its points (indices drawn with replacement, so fewer distinct points
go), and each of three transforms applies with probability 1/2, in this order: the y
axis mirrored, a translation by U(-5, 5), U(-3, 3), U(-1, 0) metres in x, y, z, and a
rotation about z by an angle drawn from N(0, 90 degrees). Otherwise the scan is left as it is.

The draws are the authors', in their order (their parser draws the translation's switch
before the mirror's, u > 1/2 says yes), so the same draws give the same scan
(tests/test_official_cenet.py replays theirs).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from harness.data.scan import Scan
from harness.geometry import rotation_z

TRANSLATION_LOW = (-5.0, -3.0, -1.0)
TRANSLATION_HIGH = (5.0, 3.0, 0.0)
ROTATION_STD_DEGREES = 90.0


@dataclass(frozen=True)
class AugmentSwitches:
    probability: float = 0.5  # of augmenting a scan at all
    max_drop: float = 0.5  # largest fraction of points dropped (0: none)
    flip: bool = True  # y -> -y
    translate: bool = True
    rotate: bool = True


def augment_scan(scan: Scan, switches: AugmentSwitches, rng: np.random.Generator) -> Scan:
    if rng.random() <= 1.0 - switches.probability:
        return scan
    translate, flip, rotate = (rng.random() > 0.5 for _ in range(3))
    n = len(scan)
    dropped = rng.integers(0, max(n - 1, 1), size=int(n * rng.uniform(0, switches.max_drop)))
    keep = np.ones(n, dtype=bool)
    keep[dropped] = False
    points = scan.points[keep].astype(np.float64)
    if switches.flip and flip:
        points[:, 1] = -points[:, 1]
    if switches.translate and translate:
        points += rng.uniform(TRANSLATION_LOW, TRANSLATION_HIGH)
    if switches.rotate and rotate:
        # minus the drawn angle, as theirs: they transpose scipy's (1, 3, 3) stack of one
        # matrix into (3, 3, 1), and `points.dot` of that multiplies by the matrix itself
        angle = -np.radians(rng.normal(0.0, ROTATION_STD_DEGREES))
        points = points @ rotation_z(angle).T
    return replace(
        scan,
        points=points.astype(np.float32),
        intensity=scan.intensity[keep],
        labels=None if scan.labels is None else scan.labels[keep],
        instances=None if scan.instances is None else scan.instances[keep],
        ring=None if scan.ring is None else scan.ring[keep],
    )
