"""The voxel methods' own input (pure NumPy): Cylinder3D's cylindrical partition, the 2DPASS
baseline's Cartesian multi-scale voxelisation, and the augmentations both authors apply.

Facts of the authors' code (xinge008/Cylinder3D dataloader/dataset_semantickitti.py,
yanx27/2DPASS dataloader/dataset.py and network/voxel_fea_generator.py) carry over; the
code is the harness's own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AuthorAugment:
    """The 3D augmentations of Cylinder3D and 2DPASS, in their order: point dropout (2DPASS
    only), rotation about z, one of four flips (none, x, y, both; equally likely), scaling of
    x and y by one factor, a Gaussian translation of the whole scan."""

    rotation_degrees: float  # the angle's range r (Cylinder3D 90, 2DPASS 360)
    flip: bool
    scale_range: tuple[float, float]  # (1, 1) = none
    translate_std: float  # metres per axis, 0 = none
    max_dropout: float = 0.0  # a ratio drawn uniform in [0, max) of the points is dropped
    centred_rotation: bool = True  # the angle is r (u - 1/2) (Cylinder3D's); False: r u (2DPASS's)
    dropout_copies: bool = True  # a dropped point becomes a copy of point 0 (2DPASS's); False: gone


def author_augment(
    points: np.ndarray, aug: AuthorAugment, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """(moved points (N', 3) float64, index (N',) of each kept point in `points`).

    Each draw is the authors' (u uniform in [0, 1)), taken in their order, so the same
    draws give the same scan (tests/test_official_voxel_training.py). 2DPASS replaces each
    dropped point by a copy of point 0 (its label too), which keeps the array length and
    weighs point 0 once per copy in the point-wise loss; `dropout_copies=False` removes them."""
    keep = np.arange(len(points))
    if aug.max_dropout > 0:
        ratio = rng.random() * aug.max_dropout
        dropped = rng.random(len(points)) <= ratio
        keep = np.where(dropped, 0, keep) if aug.dropout_copies else keep[~dropped]
    xyz = points[keep].astype(np.float64)
    if aug.rotation_degrees:
        angle = np.deg2rad((rng.random() - 0.5 * aug.centred_rotation) * aug.rotation_degrees)
        c, s = np.cos(angle), np.sin(angle)
        xyz[:, :2] = xyz[:, :2] @ np.array([[c, s], [-s, c]])
    if aug.flip:
        kind = int(rng.integers(4))
        if kind in (1, 3):
            xyz[:, 0] = -xyz[:, 0]
        if kind in (2, 3):
            xyz[:, 1] = -xyz[:, 1]
    lo, hi = aug.scale_range
    if (lo, hi) != (1.0, 1.0):
        xyz[:, :2] *= rng.uniform(lo, hi)
    if aug.translate_std:
        xyz += rng.normal(0.0, aug.translate_std, 3)
    return xyz, keep


def majority_labels(inverse: np.ndarray, labels: np.ndarray, voxels: int) -> np.ndarray:
    """(voxels,) the most frequent label of each voxel's points, IGNORE counted as a label
    (Cylinder3D counts its "unlabelled" 0 the same way); ties go to the smallest value, so
    IGNORE (-1) wins a tie as the authors' 0 does."""
    values, coded = np.unique(labels, return_inverse=True)
    counts = np.zeros((voxels, len(values)), np.int64)
    np.add.at(counts, (inverse, coded.reshape(-1)), 1)
    return values[counts.argmax(axis=1)].astype(np.int64)


def cartesian_to_polar(xyz: np.ndarray) -> np.ndarray:
    """(N, 3) rho, phi (radians, atan2 in (-pi, pi]), z."""
    return np.stack(
        [np.hypot(xyz[:, 0], xyz[:, 1]), np.arctan2(xyz[:, 1], xyz[:, 0]), xyz[:, 2]], axis=1
    )


@dataclass(frozen=True)
class CylinderGrid:
    shape: tuple[int, int, int]  # rho, phi, z cells (480, 360, 32)
    min_bound: tuple[float, float, float]  # (0, -pi, -4)
    max_bound: tuple[float, float, float]  # (50, pi, 2)
    fixed_volume: bool = True  # False: each scan's own min and max

    def holds(self, polar: np.ndarray) -> np.ndarray:
        """(N,) whether each (rho, phi, z) lies in the fixed volume's range and height, bounds
        included (outside, the partition clips it into the edge cells; phi spans the circle,
        up to the authors' rounded pi)."""
        lo, hi = np.asarray(self.min_bound)[[0, 2]], np.asarray(self.max_bound)[[0, 2]]
        return np.all((polar[:, [0, 2]] >= lo) & (polar[:, [0, 2]] <= hi), axis=1)


@dataclass
class CylinderInput:
    features: (
        np.ndarray
    )  # (N, 9) float32: polar offset to the cell centre, rho phi z, x y, intensity
    voxels: np.ndarray  # (V, 3) int32 rho, phi, z cell of each occupied voxel, sorted
    point_voxel: np.ndarray  # (N,) int64 index into voxels of each point


def cylinder_partition(xyz: np.ndarray, intensity: np.ndarray, grid: CylinderGrid) -> CylinderInput:
    """Cylinder3D's partition. The authors divide the range into shape - 1 intervals, so the
    last cell holds only points at (or clipped to) the upper bound, and clip every point into
    the volume rather than dropping it: a point beyond 50 m lands in the outermost ring."""
    polar = cartesian_to_polar(xyz)
    if grid.fixed_volume:
        lo, hi = np.asarray(grid.min_bound), np.asarray(grid.max_bound)
    else:
        lo, hi = polar.min(axis=0), polar.max(axis=0)
    interval = (hi - lo) / (np.asarray(grid.shape) - 1)
    cell = np.floor((np.clip(polar, lo, hi) - lo) / interval).astype(np.int64)
    centre = (cell + 0.5) * interval + lo
    features = np.concatenate(
        [polar - centre, polar, xyz[:, :2], intensity.reshape(-1, 1)], axis=1
    ).astype(np.float32)
    voxels, point_voxel = np.unique(cell, axis=0, return_inverse=True)
    return CylinderInput(features, voxels.astype(np.int32), point_voxel.reshape(-1))


@dataclass(frozen=True)
class CartesianGrid:
    shape: tuple[int, int, int]  # x, y, z cells at scale 1 (1000, 1000, 60)
    min_bound: tuple[float, float, float]  # (-50, -50, -4)
    max_bound: tuple[float, float, float]  # (50, 50, 2)
    scales: tuple[int, ...]  # (2, 4, 8, 16): the encoder's voxel scales


def inside_volume(xyz: np.ndarray, grid: CartesianGrid) -> np.ndarray:
    """2DPASS keeps the points strictly inside the volume (open bounds) and drops the rest."""
    lo, hi = np.asarray(grid.min_bound), np.asarray(grid.max_bound)
    return np.all((xyz > lo) & (xyz < hi), axis=1)


@dataclass
class ScaleVoxels:
    voxels: np.ndarray  # (V, 3) int32 z, y, x cell (spconv's order), sorted by x, y, z
    point_voxel: np.ndarray  # (N,) int64


def cartesian_voxels(xyz: np.ndarray, grid: CartesianGrid, scale: int) -> ScaleVoxels:
    """The voxels at one scale. At scale s the authors divide each axis into ceil(shape / s)
    cells, so the cell is not s times the scale-1 cell where s does not divide the shape
    (scale 16: 63 x 63 x 4 cells of 1.587 x 1.587 x 1.5 m)."""
    lo, hi = np.asarray(grid.min_bound), np.asarray(grid.max_bound)
    cells = np.ceil(np.asarray(grid.shape) / scale)
    index = np.floor(cells * (xyz - lo) / (hi - lo)).astype(np.int64)
    unique, point_voxel = np.unique(index, axis=0, return_inverse=True)
    return ScaleVoxels(unique[:, ::-1].astype(np.int32).copy(), point_voxel.reshape(-1))


def voxel_features(xyz: np.ndarray, intensity: np.ndarray, grid: CartesianGrid) -> np.ndarray:
    """(N, 10) the 2DPASS point features: x y z intensity, the offset to the mean of the
    point's scale-1 voxel, the offset to that voxel's corner (the authors call it the centre:
    cell * size + min, no half cell)."""
    lo, hi = np.asarray(grid.min_bound), np.asarray(grid.max_bound)
    fine = cartesian_voxels(xyz, grid, 1)
    count = np.bincount(fine.point_voxel, minlength=len(fine.voxels)).astype(np.float64)
    mean = np.stack(
        [np.bincount(fine.point_voxel, xyz[:, a], len(fine.voxels)) / count for a in range(3)], 1
    )
    size = (hi - lo) / np.asarray(grid.shape)
    corner = fine.voxels[fine.point_voxel][:, ::-1] * size + lo
    return np.concatenate(
        [xyz, intensity.reshape(-1, 1), xyz - mean[fine.point_voxel], xyz - corner], axis=1
    ).astype(np.float32)
