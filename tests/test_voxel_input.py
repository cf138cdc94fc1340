"""The voxel methods' own input: values worked out by hand from the authors' formulas."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from harness.data.labels import IGNORE
from methods.voxel.input import (
    AuthorAugment,
    CartesianGrid,
    CylinderGrid,
    author_augment,
    cartesian_voxels,
    cylinder_partition,
    inside_volume,
    majority_labels,
    voxel_features,
)
from methods.voxel.scatter import scatter_max, scatter_mean

# 4 rho intervals of 1 m over 5 cells, 3 phi intervals of 120 degrees, 2 z intervals of 3 m
SMALL_CYLINDER = CylinderGrid((5, 4, 3), (0.0, -np.pi, -4.0), (4.0, np.pi, 2.0))
KITTI_CARTESIAN = CartesianGrid(
    (1000, 1000, 60), (-50.0, -50.0, -4.0), (50.0, 50.0, 2.0), (2, 4, 8, 16)
)


def test_cylinder_cells_and_features_by_hand():
    xyz = np.array([[1.5, 0.0, -4.0], [100.0, 0.0, 10.0], [0.0, -2.5, -1.0]])
    out = cylinder_partition(xyz, np.array([0.25, 0.5, 0.75]), SMALL_CYLINDER)
    # point 0: rho 1.5 -> cell 1, phi 0 -> (0 + pi) / (2 pi / 3) = 1.5 -> 1, z -4 -> 0
    # point 1: clipped to rho 4 -> the last cell 4 (only clipped points reach it), z 2 -> 2
    # point 2: rho 2.5 -> 2, phi -pi/2 -> 0.75 -> 0, z -1 -> 1
    cells = out.voxels[out.point_voxel]
    np.testing.assert_array_equal(cells, [[1, 1, 0], [4, 1, 2], [2, 0, 1]])
    # the cell centre of point 0 is rho 1.5, phi 0, z -2.5
    np.testing.assert_allclose(
        out.features[0], [0.0, 0.0, -1.5, 1.5, 0.0, -4.0, 1.5, 0.0, 0.25], atol=1e-6
    )
    # point 1 keeps its own (unclipped) coordinates in the features; its centre is rho 4.5, z 3.5
    np.testing.assert_allclose(out.features[1, [0, 2, 3, 6]], [95.5, 6.5, 100.0, 100.0], rtol=1e-6)
    # point 2: phi centre (0.5) * 120 - 180 = -120 degrees, the point at -90
    np.testing.assert_allclose(out.features[2, 1], np.pi / 6, rtol=1e-6)


def test_cylinder_voxels_are_sorted_and_unique():
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-60, 60, (500, 3)) * [1, 1, 0.05]
    out = cylinder_partition(
        xyz, np.zeros(500), CylinderGrid((480, 360, 32), (0, -np.pi, -4), (50, np.pi, 2))
    )
    keys = [tuple(v) for v in out.voxels]
    assert keys == sorted(set(keys))
    assert out.voxels.max(axis=0).tolist() <= [479, 359, 31]


def test_per_scan_volume_spans_the_points():
    xyz = np.array([[1.0, 0.0, 0.0], [3.0, 0.0, 1.0], [0.0, 2.0, 0.5]])
    grid = CylinderGrid((3, 3, 3), (0, -np.pi, -4), (50, np.pi, 2), fixed_volume=False)
    out = cylinder_partition(xyz, np.zeros(3), grid)
    # rho from 1 to 3 in 2 intervals of 1; phi from 0 to pi/2; z from 0 to 1
    np.testing.assert_array_equal(out.voxels[out.point_voxel], [[0, 0, 0], [2, 0, 2], [1, 2, 1]])


def test_majority_counts_ignore_and_breaks_ties_low():
    inverse = np.array([0, 0, 0, 1, 1, 2, 2, 3])
    labels = np.array([IGNORE, IGNORE, 3, 2, 5, IGNORE, 4, 7])
    np.testing.assert_array_equal(majority_labels(inverse, labels, 4), [IGNORE, 2, IGNORE, 7])


def test_cartesian_scale_16_has_63_cells_of_one_and_a_half_metres_high():
    xyz = np.array([[49.9, -49.9, 1.9], [-49.9, 0.0, -3.9], [0.0, 0.0, 0.0]])
    out = cartesian_voxels(xyz, KITTI_CARTESIAN, 16)
    # 63 cells of 100/63 m in x and y, 4 of 1.5 m in z: z y x order
    np.testing.assert_array_equal(
        out.voxels[out.point_voxel], [[3, 0, 62], [0, 31, 0], [2, 31, 31]]
    )
    fine = cartesian_voxels(np.array([[49.95, -49.95, 1.95]]), KITTI_CARTESIAN, 1)
    np.testing.assert_array_equal(fine.voxels, [[59, 0, 999]])


def test_volume_is_open():
    xyz = np.array([[50.0, 0, 0], [49.99, 0, 0], [0, 0, -4.0], [0, 0, 1.99]])
    np.testing.assert_array_equal(inside_volume(xyz, KITTI_CARTESIAN), [False, True, False, True])


def test_voxel_features_by_hand():
    # two points in the voxel whose corner is (0, 0, 0) (cells of 0.1 m), one alone
    xyz = np.array([[0.02, 0.03, 0.01], [0.06, 0.05, 0.03], [1.04, 1.04, 1.04]])
    out = voxel_features(xyz, np.array([1.0, 2.0, 3.0]), KITTI_CARTESIAN)
    np.testing.assert_allclose(out[:, :4], np.c_[xyz, [1, 2, 3]], rtol=1e-6)
    np.testing.assert_allclose(out[0, 4:7], [-0.02, -0.01, -0.01], atol=1e-6)
    np.testing.assert_allclose(out[1, 4:7], [0.02, 0.01, 0.01], atol=1e-6)
    np.testing.assert_allclose(out[2, 4:7], [0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(out[:2, 7:], xyz[:2], atol=1e-6)
    np.testing.assert_allclose(out[2, 7:], [0.04, 0.04, 0.04], atol=1e-5)


NONE = AuthorAugment(rotation_degrees=0, flip=False, scale_range=(1.0, 1.0), translate_std=0.0)


def test_no_augmentation_is_the_identity():
    xyz = np.random.default_rng(1).normal(size=(20, 3))
    moved, keep = author_augment(xyz, NONE, np.random.default_rng(2))
    np.testing.assert_array_equal(moved, xyz)
    np.testing.assert_array_equal(keep, np.arange(20))


def test_rotation_stays_within_its_range_and_keeps_z():
    xyz = np.array([[10.0, 0.0, 1.0]])
    angles = []
    for seed in range(200):
        aug = AuthorAugment(rotation_degrees=90, flip=False, scale_range=(1, 1), translate_std=0)
        moved, _ = author_augment(xyz, aug, np.random.default_rng(seed))
        assert moved[0, 2] == 1.0 and np.hypot(*moved[0, :2]) == pytest.approx(10.0)
        angles.append(np.degrees(np.arctan2(moved[0, 1], moved[0, 0])))
    assert -45 <= min(angles) < -40 and 40 < max(angles) <= 45


def test_flips_are_four_equally_likely_kinds():
    xyz = np.array([[1.0, 2.0, 3.0]])
    aug = AuthorAugment(rotation_degrees=0, flip=True, scale_range=(1, 1), translate_std=0)
    kinds = {}
    for seed in range(800):
        moved, _ = author_augment(xyz, aug, np.random.default_rng(seed))
        key = tuple(np.sign(moved[0, :2]).astype(int))
        kinds[key] = kinds.get(key, 0) + 1
    assert set(kinds) == {(1, 1), (-1, 1), (1, -1), (-1, -1)}
    assert all(150 < n < 250 for n in kinds.values())


def test_scale_moves_xy_only_and_translation_moves_all():
    xyz = np.array([[10.0, 10.0, 10.0], [0.0, 0.0, 0.0]])
    scaled, _ = author_augment(
        xyz, AuthorAugment(0, False, (0.95, 1.05), 0.0), np.random.default_rng(3)
    )
    factor = scaled[0, 0] / 10
    assert 0.95 <= factor <= 1.05 and scaled[0, 1] == scaled[0, 0] and scaled[0, 2] == 10.0
    moved, _ = author_augment(xyz, AuthorAugment(0, False, (1, 1), 0.1), np.random.default_rng(3))
    np.testing.assert_allclose(moved[0] - xyz[0], moved[1] - xyz[1])
    assert np.all(moved[1] != 0)


def test_dropout_keeps_at_least_the_complement_of_its_maximum():
    xyz = np.zeros((10_000, 3))
    aug = AuthorAugment(0, False, (1, 1), 0.0, max_dropout=0.2, dropout_copies=False)
    kept = [len(author_augment(xyz, aug, np.random.default_rng(s))[1]) for s in range(20)]
    assert min(kept) > 7_700 and max(kept) <= 10_000 and len(set(kept)) > 1


def test_dropout_copies_replace_each_dropped_point_by_point_zero():
    xyz = np.arange(30_000, dtype=np.float64).reshape(10_000, 3)
    removed = AuthorAugment(0, False, (1, 1), 0.0, max_dropout=0.2, dropout_copies=False)
    copied = AuthorAugment(0, False, (1, 1), 0.0, max_dropout=0.2)
    for seed in range(5):
        _, kept = author_augment(xyz, removed, np.random.default_rng(seed))
        moved, index = author_augment(xyz, copied, np.random.default_rng(seed))
        # the same draws drop the same points; the copies keep the length, in place
        assert len(index) == 10_000
        dropped = np.setdiff1d(np.arange(1, 10_000), kept)
        assert len(dropped) > 0 and np.all(index[dropped] == 0)
        np.testing.assert_array_equal(index[kept], kept)
        np.testing.assert_array_equal(moved[dropped], np.broadcast_to(xyz[0], (len(dropped), 3)))


def test_an_uncentred_rotation_starts_at_zero():
    # u = 0.25 of a 360 degree range: 90 degrees from 0 (2DPASS), -90 centred (Cylinder3D)
    class Quarter:
        def random(self):
            return 0.25

    xyz = np.array([[10.0, 0.0, 1.0]])
    for centred, angle in ((False, 90.0), (True, -90.0)):
        aug = AuthorAugment(360, False, (1, 1), 0.0, centred_rotation=centred)
        moved, _ = author_augment(xyz, aug, Quarter())
        assert np.degrees(np.arctan2(moved[0, 1], moved[0, 0])) == pytest.approx(angle)


def test_scatter_against_a_loop():
    values = torch.tensor([[1.0, -2.0], [3.0, 0.5], [-1.0, 4.0], [2.0, 2.0]])
    index = torch.tensor([0, 2, 0, 2])
    np.testing.assert_allclose(scatter_max(values, index, 3), [[1, 4], [0, 0], [3, 2]])
    np.testing.assert_allclose(scatter_mean(values, index, 3), [[0, 1], [0, 0], [2.5, 1.25]])
