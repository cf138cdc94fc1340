import os
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial import cKDTree

from harness.data.batch import collate
from harness.data.preprocess import (
    NeighbourSearch,
    PreprocessConfig,
    crop_mask,
    kept_inside,
    morton_order,
    nearest_in_lists,
    neighbor_indices,
    point_features,
    preprocess,
    stable_argsort,
    training_crop,
    upsample_index,
    voxel_downsample,
    voxel_keys,
    voxel_morton_order,
    voxels,
)
from harness.data.projections import cartesian_plane, cell_index
from harness.data.scan import Scan
from harness.data.splits import load_split
from harness.errors import ConfigError
from harness.geometry import row_norms
from harness.train.method import get_method, resolve_config

VOXEL_POINTS = np.array(
    [[0.01, 0.0, 0.0], [0.05, 0.05, 0.0], [0.15, 0.0, 0.0], [0.02, 0.02, 0.02], [0.16, 0.01, 0.0]]
)


def test_voxel_keeps_first_in_file_order():
    assert voxel_downsample(VOXEL_POINTS, 0.1).tolist() == [0, 2]


def test_voxel_random_keeps_one_per_voxel():
    seen = set()
    for seed in range(30):
        kept = voxel_downsample(VOXEL_POINTS, 0.1, np.random.default_rng(seed)).tolist()
        assert len(kept) == 2 and len({0, 1, 3} & set(kept)) == 1 and len({2, 4} & set(kept)) == 1
        seen.add(tuple(kept))
    assert len(seen) > 2  # the representative really is random


def test_voxel_representative_is_the_first_in_the_drawn_order():
    # Reference: np.unique's first occurrence of each voxel in the permuted order.
    rng = np.random.default_rng(4)
    points = rng.uniform(-3, 3, (3000, 3)).astype(np.float32)
    coords = voxel_keys(points, 0.5)
    flat = (coords[:, 0] * 100 + coords[:, 1]) * 100 + coords[:, 2]
    for seed in (None, 0, 1):
        order = np.arange(3000) if seed is None else np.random.default_rng(seed).permutation(3000)
        _, first = np.unique(flat[order], return_index=True)
        draw = None if seed is None else np.random.default_rng(seed)
        assert voxel_downsample(points, 0.5, draw).tolist() == np.sort(order[first]).tolist()


@pytest.mark.parametrize("high", [50, 2**40])  # packed sort, and NumPy's stable sort
def test_stable_argsort_equals_numpys(high):
    keys = np.random.default_rng(5).integers(0, high, 5000)
    keys[::7] = keys[0]  # many equal keys: their input order must be kept
    np.testing.assert_array_equal(stable_argsort(keys), np.argsort(keys, kind="stable"))


def test_voxel_grid_anchor():
    points = np.array([[0.05, 0.0, 0.0], [0.12, 0.0, 0.0], [0.26, 0.0, 0.0]], dtype=np.float32)
    # From the scan's minimum corner the x offsets are 0, 0.07, 0.21: voxels 0, 0, 2.
    assert voxel_downsample(points, 0.1).tolist() == [0, 2]
    # From the origin x / 0.1 = 0.5, 1.2, 2.6: voxels 0, 1, 2.
    assert voxel_downsample(points, 0.1, anchor="origin").tolist() == [0, 1, 2]
    with pytest.raises(ValueError, match="unknown voxel anchor 'corner'"):
        voxel_downsample(points, 0.1, anchor="corner")


def test_scan_min_keys_round_as_float32_numpy():
    # The authors' arithmetic written out in numpy: float32 offsets from the minimum
    # corner, divided by the float32 voxel size, truncated; offsets on voxel borders too.
    rng = np.random.default_rng(11)
    points = rng.uniform(-80, 80, (50000, 3)).astype(np.float32)
    points[:500] = np.round(points[:500] * 10) / 10  # multiples of 0.1 m
    offsets = points - points.min(axis=0)
    expected = (offsets / np.float32(0.1)).astype(np.int64)
    np.testing.assert_array_equal(voxel_keys(points, 0.1), expected)
    np.testing.assert_array_equal(voxel_keys(points.astype(np.float64), 0.1), expected)


def test_crop_is_strict():
    points = np.array([[0.0, 0.0, 0.0], [50.0, 0.0, 0.0], [-49.99, 49.99, 1.99], [0.0, 0.0, -3.0]])
    assert crop_mask(points, (-50, -50, -3), (50, 50, 2), margin=0).tolist() == [
        True,
        False,
        True,
        False,
    ]


def test_crop_keeps_the_authors_margin_inside_the_box():
    # 49.99995 and -2.99995 are inside the box but within 1e-4 of a side; 49.9998 is not.
    points = np.array([[49.99995, 0, 0], [49.9998, 0, 0], [0, 0, -2.99995]], dtype=np.float32)
    assert crop_mask(points, (-50, -50, -3), (50, 50, 2)).tolist() == [False, True, False]
    assert crop_mask(points, (-50, -50, -3), (50, 50, 2), margin=0).all()


def test_the_compiled_crop_keeps_the_points_of_the_mask():
    # The compiled pass against the mask by NumPy, on the box's faces, within the margin
    # and outside it, in float32 and float64, of a subset given in any order.
    rng = np.random.default_rng(3)
    faces = rng.choice([-50.0, -49.99995, -49.9998, 0.0, 49.9998, 49.99995, 50.0], (600, 3))
    points = np.concatenate([faces, rng.uniform(-60, 60, (600, 3))])
    kept = rng.permutation(len(points))[:900]
    for dtype in (np.float32, np.float64):
        cloud = points.astype(dtype)
        for margin in (0.0, 1e-4):
            expected = kept[crop_mask(cloud[kept], (-50, -50, -50), (50, 50, 50), margin)]
            got = kept_inside(cloud, kept, (-50, -50, -50), (50, 50, 50), margin)
            assert 0 < len(expected) < len(kept) and got.tolist() == expected.tolist()
    box = ((-50, -50, -50), (50, 50, 50))
    # indices keep their type; an index out of range is refused (NumPy's path); a mask
    # gives what the NumPy expression gives, not the compiled loop's reading of it
    assert kept_inside(points, kept.astype(np.int32), *box).dtype == np.int32
    for bad in ([len(points)], [0, -len(points) - 1]):
        with pytest.raises(IndexError):
            kept_inside(points, np.array(bad), *box)
    mask = np.zeros(len(points), bool)
    mask[kept] = True
    expected = mask[crop_mask(np.take(points, mask, axis=0), *box)]
    assert kept_inside(points, mask, *box).tolist() == expected.tolist()


@pytest.mark.parametrize(
    "assignment, match",
    [
        ("data.voxel_anchor=corner", r"data\.voxel_anchor: 'corner' is not one of \['scan-min', 'origin'\]"),
        ("data.crop_margin=-0.1", r"data\.crop_margin: must be a finite number >= 0"),
        ("data.crop_margin=2.5", r"data\.crop_margin: 2\.5 m leaves nothing of the kitti_small crop box"),
        ("model.polar_log=exact", r"model\.polar_log: 'exact' is not one of \['shift', 'clamp'\]"),
        ("model.projection_dtype=float16", r"model\.projection_dtype: 'float16' is not one of"),
        ("model.range_rows=65", r"model\.range_rows: must be between 1 and the range grid height 64, got 65"),
        ("model.range_fov_up=-40", r"model\.range_fov_up \(-40\.0\) must be above model\.range_fov_down \(-30\.0\)"),
    ],
)  # fmt: skip
def test_bad_preprocessing_switches_are_named(assignment, match):
    split = load_split("kitti_small")
    with pytest.raises(ConfigError, match=match):
        resolve_config(get_method("waffleandrange"), split, [assignment])


def test_defaults_follow_the_authors_code():
    split = load_split("kitti_small")
    for name in ("3pnet", "waffleiron", "waffleandrange"):
        config = resolve_config(get_method(name), split)
        assert (config.data.voxel_anchor, config.data.crop_margin) == ("scan-min", 1e-4)
        assert (config.model.polar_log, config.model.projection_dtype) == ("shift", "float32")
    war = get_method("waffleandrange")
    [range_plane] = [p for p in war.planes(resolve_config(war, split), split) if p.kind == "range"]
    assert (range_plane.shape, range_plane.fov_rows) == ((64, 1024), 32)
    assert (range_plane.fov_up, range_plane.fov_down) == (10.0, -30.0)
    tp = get_method("3pnet")
    [range_plane] = [p for p in tp.planes(resolve_config(tp, split), split) if p.kind == "range"]
    assert (range_plane.fov_rows, range_plane.fov_up, range_plane.fov_down) == (None, 3.0, -25.0)


def test_features_by_hand():
    f = point_features(np.array([[3.0, 4.0, 12.0]]), np.array([0.5]))
    assert f.tolist() == [[0.5, 3.0, 4.0, 12.0, 13.0]]


def test_range_feature_is_numpys_float32_norm_bit_for_bit():
    points = np.random.default_rng(9).uniform(-80, 80, (20000, 3)).astype(np.float32)
    expected = np.linalg.norm(points, axis=1)
    np.testing.assert_array_equal(point_features(points, np.zeros(20000))[:, 4], expected)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_row_norms_are_numpys_norm_bit_for_bit(dtype):
    # The range image's depth: its cells must not move at a border by a rounding.
    points = np.random.default_rng(10).uniform(-80, 80, (20000, 3)).astype(dtype)
    norms = row_norms(points)
    assert norms.dtype == dtype
    np.testing.assert_array_equal(norms, np.linalg.norm(points, axis=1))


def test_morton_order_matches_bit_interleaving():
    rng = np.random.default_rng(0)
    coords = rng.integers(0, 16, (200, 3))

    def code(c):  # interleave bits as a string: z3 y3 x3 z2 y2 x2 ...
        return "".join(f"{c[2] >> b & 1}{c[1] >> b & 1}{c[0] >> b & 1}" for b in range(3, -1, -1))

    codes = [code(c) for c in coords]
    ordered = [codes[i] for i in morton_order(coords)]
    assert ordered == sorted(codes)


def test_the_one_pass_morton_order_is_the_keys_then_the_order():
    # Points sharing voxels (equal codes: input order), and a cloud whose codes and
    # positions do not fit in 63 bits together (the stable sort of the codes instead).
    rng = np.random.default_rng(8)
    points = rng.uniform(-3, 3, (5000, 3)).astype(np.float32)
    points[::3] = points[1::3] + np.float32(0.01)
    wide = np.array([[0, 0, 0], [2e5, 2e5, 2e5], [1, 2e5, 3]] * 3, dtype=np.float32)
    for cloud in (points, wide, points[:1]):
        expected = morton_order(voxel_keys(cloud, 0.1))
        np.testing.assert_array_equal(voxel_morton_order(cloud, 0.1), expected)


def test_morton_order_of_wide_coordinates_is_stable():
    rng = np.random.default_rng(6)
    coords = rng.integers(0, 2**21, (300, 3))
    coords[150:] = coords[:150]  # equal codes keep their input order

    def code(c):  # 21 bits per axis, most significant first
        return "".join(f"{c[2] >> b & 1}{c[1] >> b & 1}{c[0] >> b & 1}" for b in range(20, -1, -1))

    expected = sorted(range(300), key=lambda i: (code(coords[i]), i))
    assert morton_order(coords).tolist() == expected


def ranked(squared, candidates, own, count):
    """`count` candidates per row by (squared distance, own index first, index)."""
    order = np.lexsort((candidates, candidates != own[:, None], squared), axis=-1)
    return np.take_along_axis(candidates, order, axis=1)[:, :count]


def brute_force(points, queries, count, own):
    squared = np.sum((queries[:, None] - points[None]) ** 2, axis=2)
    candidates = np.broadcast_to(np.arange(len(points)), squared.shape)
    return ranked(squared, candidates, own, count)


def test_neighbours_match_brute_force():
    rng = np.random.default_rng(1)
    points = rng.uniform(-5, 5, (300, 3))
    idx = neighbor_indices(points, 16)
    assert idx.shape == (300, 17)
    np.testing.assert_array_equal(idx, brute_force(points, points, 17, np.arange(300)))


def test_neighbour_ties_go_to_the_lowest_index():
    # A shuffled integer grid: every point has many neighbours at exactly equal distances
    # (squares of small integers are exact), including at the 17th place.
    grid = np.stack(np.meshgrid(*[np.arange(6)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    points = grid[np.random.default_rng(8).permutation(len(grid))].astype(np.float32)
    points = np.concatenate([points, points[:20]])  # exact duplicates too: self comes first
    own = np.arange(len(points))
    expected = brute_force(points.astype(np.float64), points.astype(np.float64), 17, own)
    np.testing.assert_array_equal(neighbor_indices(points, 16), expected)


def test_neighbours_of_the_real_frame_equal_an_exact_search(shared_data):
    """On the real frame (float32 coordinates, 1 cm-scale gaps) the neighbours, order
    included, are scipy's exact cKDTree's, re-ranked with ties by index."""
    from harness.data import pandaset

    points = pandaset.read_scan(shared_data / "pandaset-sample", "002", 0).points[::3]
    points = points.astype(np.float64)
    _, candidates = cKDTree(points).query(points, k=24)
    squared = np.sum((points[candidates] - points[:, None]) ** 2, axis=2)
    order = np.sort(squared, axis=1)
    assert (order[:, 16] < order[:, 23]).all()  # 24 candidates hold every tie at the 17th
    expected = ranked(squared, candidates, np.arange(len(points)), 17)
    np.testing.assert_array_equal(neighbor_indices(points, 16), expected)


def test_self_first_even_with_duplicates():
    points = np.array([[0.0, 0, 0], [0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]])
    idx = neighbor_indices(points, 2)
    assert (idx[:, 0] == np.arange(4)).all()
    assert set(idx[0]) == {0, 1, 2} and set(idx[1]) == {0, 1, 2}


def test_tiny_cloud_repeats_neighbours():
    points = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    idx = neighbor_indices(points, 16)
    assert idx.shape == (2, 17) and idx[0, 0] == 0 and set(idx[0]) == {0, 1}


def test_upsample_matches_brute_force():
    rng = np.random.default_rng(2)
    all_points = rng.uniform(-5, 5, (400, 3))
    kept = np.sort(rng.choice(400, 120, replace=False))
    up = upsample_index(NeighbourSearch(all_points[kept]), all_points, kept)
    dist = np.linalg.norm(all_points[:, None] - all_points[kept][None], axis=2)
    np.testing.assert_allclose(dist[np.arange(400), up], dist.min(axis=1))
    assert (up[kept] == np.arange(120)).all()


def test_upsample_ties_go_to_the_lowest_kept_index():
    # Kept: a shuffled integer grid; dropped: cell centres and edge midpoints, each exactly
    # as far from 8 or 2 kept points (halves and their squares are exact in binary).
    grid = np.stack(np.meshgrid(*[np.arange(5)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    grid = grid[np.random.default_rng(10).permutation(len(grid))].astype(np.float64)
    dropped = np.concatenate([grid[:40] + 0.5, grid[40:80] + [0.5, 0.0, 0.0]])
    all_points = np.concatenate([dropped, grid])
    kept = np.arange(len(dropped), len(all_points))
    up = upsample_index(NeighbourSearch(all_points[kept]), all_points, kept)
    expected = brute_force(grid, dropped, 1, np.full(len(dropped), -1))[:, 0]
    np.testing.assert_array_equal(up[: len(dropped)], expected)
    assert (up[kept] == np.arange(len(kept))).all()


def test_voxels_give_each_point_the_kept_point_of_its_voxel():
    rng = np.random.default_rng(11)
    points = rng.uniform(-2, 2, (4000, 3)).astype(np.float32)
    keys = voxel_keys(points, 0.5)
    for seed in (None, 3):
        draw = None if seed is None else np.random.default_rng(seed)
        kept, representative = voxels(points, 0.5, draw)
        again = None if seed is None else np.random.default_rng(seed)
        np.testing.assert_array_equal(kept, voxel_downsample(points, 0.5, again))
        assert set(representative.tolist()) == set(kept.tolist())
        np.testing.assert_array_equal(keys[representative], keys)  # the same voxel
        assert (representative[kept] == kept).all()


def _lattice_and_dropped(seed):
    """Kept points on a shuffled 0.125 m lattice (exact in binary: many equal distances)
    and dropped points near them, each with the lattice point it rounds to as its
    representative (as a voxel's kept point would be); 60 of them lie exactly halfway between two lattice points, and 20 have a
    representative that is not kept (a cropped voxel point: they are searched)."""
    rng = np.random.default_rng(seed)
    lattice = np.stack(np.meshgrid(*[np.arange(12)] * 2, [0, 1], indexing="ij"), axis=-1)
    lattice = lattice.reshape(-1, 3)[rng.permutation(288)]
    near = lattice[rng.integers(0, 288, 900)] * 0.125 + rng.uniform(-0.05, 0.05, (900, 3))
    halves = lattice[:60] * 0.125 + [0.0625, 0.0, 0.0]
    all_points = np.concatenate([lattice * 0.125, near, halves])
    index = {tuple(p): i for i, p in enumerate(lattice.tolist())}
    representative = np.array(
        [index.get(tuple(p), -1) for p in np.rint(all_points / 0.125).astype(int).tolist()]
    )
    outside = np.flatnonzero(representative < 0)  # rounded off the lattice: a cropped one
    representative[outside] = outside
    representative[300:320] = np.arange(300, 320)
    return all_points, np.arange(288), representative


def test_upsample_from_the_representatives_lists_equals_brute_force():
    all_points, kept, representative = _lattice_and_dropped(12)
    xyz = all_points[kept]
    search = NeighbourSearch(xyz)
    neighbors = neighbor_indices(xyz, 16, search)
    up = upsample_index(search, all_points, kept, representative, neighbors)
    expected = brute_force(xyz, all_points, 1, np.full(len(all_points), -1))[:, 0]
    np.testing.assert_array_equal(up, expected)
    # The lists answered most rows themselves (ties included), the rest were searched.
    dropped = np.arange(288, len(all_points))
    start = np.where(representative[dropped] < 288, representative[dropped], -1)
    answer = np.full(len(dropped), -1)
    found = nearest_in_lists(all_points[dropped], start, xyz, neighbors, answer)
    assert found.sum() > 800 and not found[300 - 288 : 320 - 288].any()
    halves = start[-60:] >= 0  # the halfway points that round onto the lattice: ties
    assert halves.sum() > 40 and found[-60:][halves].all()
    np.testing.assert_array_equal(answer[found], expected[dropped][found])


def test_upsample_searches_a_point_too_far_from_its_representative():
    # s = 0 keeps 16 copies of (-1, 0, 0) as its neighbours (radius 1); x = 1.005 lies
    # outside that list. p = 0.505 is nearer x than s, and 4 |p - s|^2 = 1.0201 > 1: only
    # the search finds x. p = 0.3 is answered from the list (4 * 0.09 < 1): s.
    kept_points = np.array([[0.0, 0, 0]] + [[-1.0, 0, 0]] * 16 + [[1.005, 0, 0]])
    all_points = np.concatenate([kept_points, [[0.505, 0, 0], [0.3, 0, 0]]])
    kept = np.arange(18)
    search = NeighbourSearch(kept_points)
    neighbors = neighbor_indices(kept_points, 16, search)
    assert 17 not in neighbors[0]
    up = upsample_index(search, all_points, kept, np.array([*range(18), 0, 0]), neighbors)
    assert up[18:].tolist() == [17, 0]


def test_upsample_searches_a_point_at_exactly_half_the_lists_radius():
    # r = 0 (index 17) lists itself and 16 of the 17 points at distance 1, the lowest
    # indices: m = (1, 0, 0), index 16, is left out. p = (0.5, 0, 0) is as far from m as
    # from r, and 4 |p - r|^2 equals the list's radius: the list cannot prove p's answer,
    # which is m (the tie goes to the lower index).
    ring = [[0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0], [0, 0, -1.0]] * 4
    kept_points = np.array(ring + [[1.0, 0, 0], [0.0, 0, 0]])
    all_points = np.concatenate([kept_points, [[0.5, 0, 0]]])
    search = NeighbourSearch(kept_points)
    neighbors = neighbor_indices(kept_points, 16, search)
    assert 16 not in neighbors[17]
    up = upsample_index(search, all_points, np.arange(18), np.array([*range(18), 17]), neighbors)
    assert up[18] == 16


@pytest.mark.parametrize("threads", [1, 3])
def test_preprocess_upsampling_of_points_sharing_voxels(monkeypatch, threads):
    # About 12 points a voxel: most dropped points are answered from their voxel's list
    # (counted through the module's function), and every one equals brute force, also
    # with every search split into runs of 48 rows over 3 threads.
    from harness.data import grid_search
    from harness.data import preprocess as module

    monkeypatch.setattr(grid_search, "RUN_ROWS", 50)
    monkeypatch.setattr(grid_search, "search_threads", lambda: threads)
    monkeypatch.setattr(module, "search_threads", lambda: threads)

    rng = np.random.default_rng(13)
    points = rng.uniform([-0.5, -0.5, -1.0], [0.5, 0.5, -0.5], (6000, 3)).astype(np.float32)
    points[::50] = points[1::50]  # exact duplicates across voxels' kept points too
    scan = Scan(points, np.ones(6000, np.float32), None, None, "mem")
    answered, lists = [], module.nearest_in_lists

    def counted(*args):
        found = lists(*args)
        answered.append(int(found.sum()))
        return found

    monkeypatch.setattr(module, "nearest_in_lists", counted)
    sample = preprocess(scan, PreprocessConfig(0.1, LOW, HIGH, PLANES), with_upsample=True)
    xyz = points[sample.kept].astype(np.float64)
    expected = brute_force(xyz, points.astype(np.float64), 1, np.full(6000, -1))[:, 0]
    np.testing.assert_array_equal(sample.upsample, expected)
    assert answered and answered[0] > 0.5 * (6000 - len(sample))  # 4,303 of 5,500


def test_training_crop_keeps_a_ball_around_one_of_its_points():
    rng = np.random.default_rng(3)
    points = rng.uniform(-10, 10, (500, 3))
    kept = training_crop(points, 100, np.random.default_rng(7))
    assert len(kept) == 100 == len(set(kept.tolist()))
    others = np.setdiff1d(np.arange(500), kept)

    def is_ball_centre(c):
        d = np.linalg.norm(points - points[c], axis=1)
        return d[kept].max() <= d[others].min()

    assert any(is_ball_centre(c) for c in kept)
    assert len(training_crop(points, 600, rng)) == 500


def _scan(n=2000, seed=0):
    rng = np.random.default_rng(seed)
    points = rng.uniform(-60, 60, (n, 3)).astype(np.float32)
    points[:, 2] = rng.uniform(-4, 3, n)
    labels = rng.integers(-1, 19, n)
    return Scan(
        points, rng.uniform(0, 1, n).astype(np.float32), labels, np.zeros(n, np.int64), "mem"
    )


LOW, HIGH = (-50.0, -50.0, -3.0), (50.0, 50.0, 2.0)
PLANES = (cartesian_plane("xy", (250, 250), LOW, HIGH), cartesian_plane("xz", (250, 12), LOW, HIGH))


def test_preprocess_evaluation_path():
    scan = _scan()
    sample = preprocess(scan, PreprocessConfig(0.1, LOW, HIGH, PLANES), with_upsample=True)
    xyz = scan.points[sample.kept]
    assert crop_mask(xyz, LOW, HIGH).all()
    expected_inside = crop_mask(scan.points, LOW, HIGH).sum()  # random points: voxels are distinct
    assert len(sample) == expected_inside
    np.testing.assert_array_equal(sample.cells[1], cell_index(xyz, PLANES[1]))
    np.testing.assert_array_equal(sample.labels, scan.labels[sample.kept])
    np.testing.assert_array_equal(sample.features[:, 1:4], xyz)
    assert (sample.neighbors[:, 0] == np.arange(len(sample))).all()
    # Every original point, inside the box or not, maps to its nearest kept point.
    dist = np.linalg.norm(scan.points[:, None] - xyz[None], axis=2)
    np.testing.assert_allclose(
        dist[np.arange(len(scan)), sample.upsample], dist.min(axis=1), rtol=1e-6
    )


def test_preprocess_training_path_drops_unlabelled_and_crops():
    scan = _scan()
    config = PreprocessConfig(0.1, LOW, HIGH, PLANES, max_points=300, drop_unlabeled=True)
    sample = preprocess(scan, config, rng=np.random.default_rng(0))
    assert len(sample) == 300 and (sample.labels != -1).all()
    assert sample.upsample is None


def test_collate_pads():
    config = PreprocessConfig(0.1, LOW, HIGH, PLANES)
    a, b = preprocess(_scan(200, 1), config), preprocess(_scan(300, 2), config)
    batch = collate([a, b])
    n = max(len(a), len(b))
    assert batch.features.shape == (2, 5, n) and batch.cells.shape == (2, 2, n)
    assert batch.neighbors.shape == (2, 17, n) and batch.sizes == (len(a), len(b))
    assert batch.occupied[0].sum() == len(a) and batch.occupied[0, len(a) :].sum() == 0
    assert (batch.labels[0, len(a) :] == -1).all() and (batch.cells[0, :, len(a) :] == 0).all()
    np.testing.assert_array_equal(batch.features[1, :, : len(b)].numpy(), b.features.T)
    with pytest.raises(ValueError):
        collate([])


def test_a_worker_forked_after_a_tree_query_still_queries():
    # pykdtree's OpenMP pool, started in a parent, hangs a forked child's next query (a
    # data-loader worker after warm_up or a parent-side evaluation): the harness loads it
    # with one thread, so no pool exists to inherit.
    script = """
import multiprocessing, numpy as np
from harness.data.preprocess import KDTree
points = np.random.default_rng(0).uniform(size=(5000, 3))
KDTree(points).query(points, k=3)
def child(_):
    return float(KDTree(points).query(points, k=3)[0].sum())
with multiprocessing.get_context("fork").Pool(1) as pool:
    try:
        print("answered", pool.map_async(child, [0]).get(timeout=30))
    except multiprocessing.TimeoutError:
        print("hung")
"""
    env = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=120, env=env)  # fmt: skip
    assert out.stdout.startswith("answered"), out.stdout + out.stderr
