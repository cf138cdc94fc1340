"""Scan -> Sample: voxelise, crop, features, neighbours, plane cells, upsampling index.

Each step is a pure vectorised function; `preprocess` chains them in the order of
SPEC section 2. Kept points are stored in Morton (Z-curve) order of their voxel: the
nearest-neighbour queries then walk the KD-tree in a cache-friendly order, which is
most of what makes the 17-NN search fit the time budget (see benchmarks/).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pykdtree.kdtree import KDTree
from scipy.spatial import cKDTree

from harness.config import VOXEL_ANCHORS
from harness.data.labels import IGNORE
from harness.data.projections import PlaneSpec, cell_index
from harness.data.scan import Scan
from harness.errors import DataError

NUM_FEATURES = 5  # intensity, x, y, z, range
OFFICIAL_CROP_MARGIN = 1e-4  # the authors' crop keeps points this far inside the box


@dataclass(frozen=True)
class PreprocessConfig:
    voxel_size: float
    crop_min: tuple[float, float, float]
    crop_max: tuple[float, float, float]
    planes: tuple[PlaneSpec, ...]
    neighbors: int = 16
    max_points: int | None = None  # training crop around a random centre
    drop_unlabeled: bool = False  # 3PNet drops unlabelled points in training
    voxel_anchor: str = "scan-min"
    crop_margin: float = OFFICIAL_CROP_MARGIN


@dataclass
class Sample:
    """Everything a model and the metric need for one scan."""

    features: np.ndarray  # (N, 5) float32
    neighbors: np.ndarray  # (N, K + 1) int64, column 0 is the point itself
    cells: np.ndarray  # (P, N) int64, one row per plane
    labels: np.ndarray | None  # (N,) int64 training ids of the kept points
    kept: np.ndarray  # (N,) int64, index of each kept point in the scan
    upsample: np.ndarray | None = None  # (M,) int64, nearest kept point of every scan point
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.features)


def voxel_keys(points: np.ndarray, voxel_size: float, anchor: str = "scan-min") -> np.ndarray:
    """Integer voxel coordinates (N, 3), shifted to start at 0.

    `scan-min` anchors the grid at the scan's minimum corner and rounds as the authors'
    code does: float32 offsets divided by the float32 voxel size, truncated. `origin`
    anchors it at (0, 0, 0): floor(p / size) in float64. The two keep different points.
    """
    if len(points) == 0:
        return np.zeros((0, 3), dtype=np.int64)
    if anchor == "scan-min":
        offsets = np.asarray(points, dtype=np.float32)
        offsets = offsets - offsets.min(axis=0)
        return (offsets / np.float32(voxel_size)).astype(np.int64)
    if anchor != "origin":
        raise ValueError(f"unknown voxel anchor {anchor!r}; known: {', '.join(VOXEL_ANCHORS)}")
    coords = np.floor(np.asarray(points, dtype=np.float64) / voxel_size).astype(np.int64)
    return coords - coords.min(axis=0)


def voxel_downsample(
    points: np.ndarray,
    voxel_size: float,
    rng: np.random.Generator | None = None,
    anchor: str = "scan-min",
) -> np.ndarray:
    """Indices of one point per occupied voxel, ascending.

    Without `rng` the kept point is the first of its voxel in file order (evaluation);
    with it, a uniformly random one (training).
    """
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    coords = voxel_keys(points, voxel_size, anchor)
    extent = coords.max(axis=0) + 1
    flat = (coords[:, 0] * extent[1] + coords[:, 1]) * extent[2] + coords[:, 2]
    order = rng.permutation(len(points)) if rng is not None else np.arange(len(points))
    _, first = np.unique(flat[order], return_index=True)
    return np.sort(order[first])


def crop_mask(points: np.ndarray, low, high, margin: float = OFFICIAL_CROP_MARGIN) -> np.ndarray:
    """True for points strictly inside the box shrunk by `margin` on every side.

    The bounds are rounded to the points' precision before comparing, as the authors'
    float32 comparison does; margin 0 is the box itself.
    """
    points = np.asarray(points)
    dtype = points.dtype if points.dtype.kind == "f" else np.float64
    low = (np.asarray(low, dtype=np.float64) + margin).astype(dtype)
    high = (np.asarray(high, dtype=np.float64) - margin).astype(dtype)
    return np.all((points > low) & (points < high), axis=1)


def morton_order(coords: np.ndarray) -> np.ndarray:
    """Permutation sorting non-negative integer coordinates (N, 3) along the Z-order curve."""
    code = np.zeros(len(coords), dtype=np.uint64)
    if len(coords) == 0:
        return np.zeros(0, dtype=np.int64)
    values = np.asarray(coords, dtype=np.uint64) & np.uint64(0x1FFFFF)
    bits = max(int(values.max()).bit_length(), 1)
    for bit in range(bits):
        for axis in range(3):
            code |= ((values[:, axis] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(
                3 * bit + axis
            )
    return np.argsort(code, kind="stable")


def training_crop(points: np.ndarray, max_points: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of the `max_points` points nearest a random point of the cloud (all if fewer)."""
    if len(points) <= max_points:
        return np.arange(len(points))
    centre = points[rng.integers(len(points))]
    distance = np.sum((points - centre) ** 2, axis=1)
    return np.sort(np.argpartition(distance, max_points - 1)[:max_points])


def point_features(points: np.ndarray, intensity: np.ndarray) -> np.ndarray:
    """The 5 input features per point: intensity, x, y, z, range."""
    points = np.asarray(points, dtype=np.float32)
    depth = np.linalg.norm(points, axis=1, keepdims=True)
    return np.concatenate([np.asarray(intensity, np.float32)[:, None], points, depth], axis=1)


def neighbor_indices(points: np.ndarray, k: int) -> np.ndarray:
    """(N, k + 1) indices of each point's k nearest neighbours, the point itself in column 0.

    Exact k-NN with pykdtree (float64 distances; measured about 1.8x faster than scipy's
    cKDTree on the real frame, benchmarks/bench_preprocess.py). Ties: the point itself is
    always first, even among exact duplicates; otherwise neighbours at equal distance come
    in the tree's order, and at the k-th distance the tree picks which of them is kept.
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    count = min(k + 1, len(points))
    _, idx = KDTree(points, leafsize=16).query(points, k=count)
    idx = idx.reshape(len(points), count).astype(np.int64)
    if count < k + 1:  # tiny clouds: repeat the farthest neighbour
        idx = np.concatenate([idx, np.repeat(idx[:, -1:], k + 1 - count, axis=1)], axis=1)
    own = np.arange(len(points))
    # Exact duplicates tie at distance 0; put the point itself first whatever the tie order.
    misplaced = idx[:, 0] != own
    if misplaced.any():
        rows = np.where(misplaced)[0]
        where_self = np.argmax(idx[rows] == own[rows, None], axis=1)
        idx[rows, where_self] = idx[rows, 0]
        idx[rows, 0] = own[rows]
    return idx


def upsample_index(tree: cKDTree, all_points: np.ndarray, kept: np.ndarray) -> np.ndarray:
    """For every scan point, the index (into `kept`) of its nearest kept point."""
    result = np.empty(len(all_points), dtype=np.int64)
    result[kept] = np.arange(len(kept))
    others = np.ones(len(all_points), dtype=bool)
    others[kept] = False
    if others.any():
        _, nearest = tree.query(all_points[others], k=1)
        result[others] = nearest
    return result


def preprocess(
    scan: Scan,
    config: PreprocessConfig,
    rng: np.random.Generator | None = None,
    with_upsample: bool = False,
    feature_points: np.ndarray | None = None,
) -> Sample:
    """One scan to one Sample. `rng` switches on the training behaviour (random voxel
    representative, training crop, dropping unlabelled points). `feature_points`
    replaces the xyz the input features are computed from (the official augmentation)."""
    training = rng is not None
    kept = voxel_downsample(scan.points, config.voxel_size, rng, config.voxel_anchor)
    kept = kept[crop_mask(scan.points[kept], config.crop_min, config.crop_max, config.crop_margin)]
    if training and config.drop_unlabeled and scan.labels is not None:
        kept = kept[scan.labels[kept] != IGNORE]
    if not len(kept):
        raise DataError(
            scan.source,
            f"no {'labelled ' if training and config.drop_unlabeled else ''}point strictly inside "
            f"the crop box {tuple(config.crop_min)} .. {tuple(config.crop_max)} m",
        )
    if training and config.max_points is not None:
        kept = kept[training_crop(scan.points[kept], config.max_points, rng)]
    kept = kept[morton_order(voxel_keys(scan.points[kept], config.voxel_size))]
    xyz = scan.points[kept]
    ring = scan.ring[kept] if scan.ring is not None else None
    cells = np.zeros((len(config.planes), len(kept)), dtype=np.int64)
    for row, plane in enumerate(config.planes):
        cells[row] = cell_index(xyz, plane, ring)
    upsample = None
    if with_upsample:  # evaluation only; this 1-NN keeps scipy's tree (its ties unchanged)
        tree = cKDTree(xyz, balanced_tree=False, compact_nodes=False)
        upsample = upsample_index(tree, scan.points, kept)
    return Sample(
        features=point_features(
            xyz if feature_points is None else feature_points[kept], scan.intensity[kept]
        ),
        neighbors=neighbor_indices(xyz, config.neighbors),
        cells=cells,
        labels=scan.labels[kept] if scan.labels is not None else None,
        kept=kept,
        upsample=upsample,
        meta={"source": scan.source, "range_rows": "laser_id" if ring is not None else "elevation"},
    )
