"""What points a scan holds, whatever their order: the fingerprint that finds near-copies.

Two parts of a split that share a scan make a run train on what it then scores. A copied file
is found by its SHA-256 (harness/data/content.py); a copy whose points were reordered, or a
few dropped, has other bytes. So each scan's points are quantised to QUANTUM (1 mm: far below
a lidar's range noise, far above float32 rounding of a copy written as float64) and hashed one
by one. The sorted set of those hashes gives
- `digest`: equal for two scans exactly when they hold the same points (any order), and
- `sketch`: its SKETCH smallest hashes, a bottom-k sketch (Broder 1997; Cohen & Kaplan 2007)
  from which the share of two scans' points in common is estimated without either scan.
Comparing every scan of one part with every scan of another would cost a product of their
sizes; scans are instead paired only where their sketches share hashes (`overlaps`), which
unrelated scans do not (64-bit hashes of distinct points do not collide).

A rigid motion of the points (a copy moved into another pose), or noise of more than about a
millimetre, is not found: the fingerprint compares points, not scenes.
"""

from __future__ import annotations

import hashlib
from collections import Counter
from dataclasses import dataclass
from itertools import combinations

import numpy as np

QUANTUM = 1e-3  # m
SKETCH = 256
# The share of the smaller scan's points that the other also holds, from which two scans of
# different parts are flagged. Real consecutive frames share far less: 6.7 % at most between
# any two consecutive frames of PandaSet sequence 002 (docs/bad-input.md has the measurement).
HIGH_OVERLAP = 0.5
# Scans paired by fewer common sketch values than this share too little to be worth
# estimating (about 1.5 % of their points); a hash common to more scans than COMMON (a point
# every scan holds, such as the origin) says nothing about any one pair and is skipped.
MIN_COMMON = 4
COMMON = 32
_MASK = np.uint64(0xFFFFFFFFFFFFFFFF)


@dataclass(frozen=True)
class PointFingerprint:
    points: int  # distinct points at QUANTUM
    digest: str  # SHA-256 of the sorted point hashes: the point set, not its order
    sketch: np.ndarray  # (min(points, SKETCH),) uint64: the smallest point hashes, ascending


def _mix(x: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser: a bijection of uint64 whose output bits each depend on all input bits."""
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def point_hashes(points: np.ndarray) -> np.ndarray:
    """The sorted, distinct 64-bit hashes of the (N, 3) points rounded to QUANTUM."""
    cells = np.rint(np.asarray(points, dtype=np.float64) / QUANTUM).astype(np.int64)
    cells = cells.view(np.uint64)
    with np.errstate(over="ignore"):
        h = _mix(cells[:, 0])
        for axis in (1, 2):
            h = _mix((h ^ cells[:, axis]) & _MASK)
    return np.unique(h)


def fingerprint(points: np.ndarray) -> PointFingerprint:
    hashes = point_hashes(points)
    digest = hashlib.sha256(hashes.tobytes()).hexdigest()
    return PointFingerprint(len(hashes), digest, hashes[:SKETCH].copy())


def shared_share(a: PointFingerprint, b: PointFingerprint) -> float:
    """Estimated share of the smaller scan's points that the other scan also holds.

    The bottom-k estimate of the Jaccard index J = |A∩B| / |A∪B| is the share of the k
    smallest hashes of A∪B found in both sketches; |A∩B| = J (|A| + |B|) / (1 + J)."""
    k = min(len(a.sketch), len(b.sketch))
    if k == 0:
        return 0.0
    union = np.union1d(a.sketch[:k], b.sketch[:k])[:k]
    both = np.intersect1d(a.sketch[:k], b.sketch[:k])
    jaccard = np.isin(union, both).sum() / k
    common = jaccard * (a.points + b.points) / (1 + jaccard)
    return float(min(1.0, common / min(a.points, b.points)))


def overlaps(
    fingerprints: list[PointFingerprint], groups: list[str]
) -> list[tuple[int, int, float]]:
    """(i, j, share) for the scans i < j of different groups (parts) whose estimated shared
    share is HIGH_OVERLAP or more, from the sketches alone."""
    if not fingerprints:
        return []
    values = np.concatenate([f.sketch for f in fingerprints])
    owners = np.repeat(np.arange(len(fingerprints)), [len(f.sketch) for f in fingerprints])
    order = np.argsort(values, kind="stable")
    values, owners = values[order], owners[order]
    starts = np.flatnonzero(np.r_[True, values[1:] != values[:-1]])
    sizes = np.diff(np.r_[starts, len(values)])
    pairs: Counter = Counter()
    telling = (sizes > 1) & (sizes <= COMMON)
    for start, size in zip(starts[telling], sizes[telling]):
        members = sorted(set(owners[start : start + size].tolist()))
        pairs.update((i, j) for i, j in combinations(members, 2) if groups[i] != groups[j])
    found = []
    for (i, j), n in sorted(pairs.items()):
        if n < MIN_COMMON:
            continue
        share = shared_share(fingerprints[i], fingerprints[j])
        if share >= HIGH_OVERLAP:
            found.append((i, j, share))
    return found
