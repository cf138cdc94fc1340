"""The column-grid k-NN (harness/data/grid_search.py) against brute force: its order with
exact ties and duplicates, the rows it proves itself, and the hand-over to the KD-tree;
for foreign queries (grid_nearest) and for the cloud's own points in tiles
(grid_self_nearest)."""

import threading
from functools import partial

import numpy as np
import pytest

from harness.data import grid_search
from harness.data.grid_search import (
    CELL,
    MARGIN,
    RINGS,
    TILE,
    column_grid,
    column_width,
    grid_nearest,
    grid_self_nearest,
)
from harness.data.preprocess import NeighbourSearch, nearest, neighbor_indices
from tests.test_preprocess import brute_force


def lattice_with_duplicates(seed: int) -> np.ndarray:
    """A shuffled 9 x 9 x 4 lattice at 0.25 m, 40 points of it twice, as float32.

    Quarter metres and their squares are exact in binary, so every point has many
    neighbours at exactly equal distances, at the 17th place too, and across the
    0.4 m columns; the duplicates put two points at distance 0."""
    axes = [np.arange(9), np.arange(9), np.arange(4)]
    lattice = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3) * 0.25
    rng = np.random.default_rng(seed)
    points = lattice[rng.permutation(len(lattice))]
    return np.concatenate([points, points[rng.choice(len(points), 40, replace=False)]]).astype(
        np.float32
    )


def random_cloud(seed: int) -> np.ndarray:
    """2,000 uniform points over 6 x 6 x 2 m, 30 of them duplicated."""
    rng = np.random.default_rng(seed)
    points = rng.uniform([-3, -3, -1], [3, 3, 1], (2000, 3))
    return np.concatenate([points, points[:30]])


@pytest.mark.parametrize("count", [1, 5, 17])
@pytest.mark.parametrize("cloud", [lattice_with_duplicates, random_cloud])
def test_grid_rows_equal_brute_force_with_ties_and_duplicates(cloud, count):
    points = cloud(3)
    own = np.arange(len(points))
    expected = brute_force(points.astype(np.float64), points.astype(np.float64), count, own)
    result, proven = grid_nearest(column_grid(points), points, count, own)
    assert proven.mean() > 0.9  # the grid itself answers, not the KD-tree behind it
    np.testing.assert_array_equal(result[proven], expected[proven])
    np.testing.assert_array_equal(nearest(NeighbourSearch(points), points, count, own), expected)


def assert_tiles_prove_every_row(points, count, margin=MARGIN):
    """grid_self_nearest answers every row itself, and equals brute force."""
    points64 = points.astype(np.float64)
    result, proven = grid_self_nearest(column_grid(points), count, margin)
    assert proven.all()
    np.testing.assert_array_equal(
        result, brute_force(points64, points64, count, np.arange(len(points)))
    )


@pytest.mark.parametrize("margin", [MARGIN, 0.0])
@pytest.mark.parametrize("count", [1, 5, 17])
@pytest.mark.parametrize("cloud", [lattice_with_duplicates, random_cloud])
def test_tiles_equal_brute_force_with_ties_and_duplicates(cloud, count, margin):
    # The lattice puts points exactly on the tiles' box borders (2.0 m is a border of the
    # 0.4 m columns and a lattice coordinate), tied with neighbours inside. With no
    # margin a tile gathers only the columns and bands its own points lie in: most rows
    # then hinge on those borders, and the rest are searched on their own.
    assert_tiles_prove_every_row(cloud(4), count, margin)


def test_rows_a_tile_cannot_prove_are_searched_on_their_own():
    # A tile of a dense patch (k-th distance about 0.03 m) followed by tiles along a
    # sparse line (0.3 m apart): their candidates, within 1.2 times the patch's distance,
    # are too few, so each line point is searched on its own; then patch tiles again,
    # whose guess from the line's distances admits far more rows than they keep.
    patch = np.stack(np.meshgrid(np.arange(12), np.arange(12), indexing="ij"), -1).reshape(-1, 2)
    patch = np.column_stack([patch * 0.02, np.zeros(len(patch))])
    line = np.column_stack([np.zeros(30), 2.0 + 0.3 * np.arange(30), np.zeros(30)])
    assert_tiles_prove_every_row(np.concatenate([patch[: 2 * TILE], line, patch[2 * TILE :]]), 8)


def test_tiles_whose_reach_falls_short():
    # Tiles alternate between a tight cluster (k-th distance about 0.02 m) and a sparse
    # cloud (about 0.7 m): each sparse tile's reach, from the cluster's distances, leaves
    # many of its rows' neighbours outside the box it gathered, and only the box's true
    # borders tell the rows it proves from those it must search on their own.
    rng = np.random.default_rng(13)
    tight = rng.normal(0, 0.01, (40 * TILE, 3)) + [2.0, 2.0, 0.5]
    sparse = rng.uniform([0, 0, 0], [4, 4, 1.5], (40 * TILE, 3))
    points = np.stack([tight.reshape(40, TILE, 3), sparse.reshape(40, TILE, 3)], 1)
    assert_tiles_prove_every_row(points.reshape(-1, 3), 17)


def test_tiles_of_exact_copies():
    # Every point 20 times over, in order: each row's 17 neighbours lie at distance 0 (its
    # own copies, lowest indices first), and so does each tile's largest 17th distance.
    rng = np.random.default_rng(14)
    assert_tiles_prove_every_row(np.repeat(rng.uniform(0, 3, (60, 3)), 20, axis=0), 17)


def test_a_tile_far_from_the_rest_and_isolated_points():
    # Two clusters 50 m apart in every tile (its box spans both), and points farther from
    # everything than the rings reach: proven by their tile's wide box, or left to the
    # KD-tree.
    rng = np.random.default_rng(12)
    points = np.concatenate([rng.normal(0, 0.3, (200, 3)), rng.normal(0, 0.3, (200, 3)) + 50])
    points = points[np.ravel(np.column_stack([np.arange(200), 200 + np.arange(200)]))]
    far = RINGS * CELL + 1.0
    points = np.concatenate([points, [[25.0, 25.0 + far, 0.0], [-far, 0.0, -far]]])
    own = np.arange(len(points))
    expected = brute_force(points, points, 17, own)
    result, proven = grid_self_nearest(column_grid(points), 17)
    assert proven[:-2].all()
    np.testing.assert_array_equal(result[proven], expected[proven])
    np.testing.assert_array_equal(neighbor_indices(points, 16), expected)


def test_a_query_beyond_the_guess_is_searched_again():
    # Queries alternate between a dense patch (k-th distance about 0.03 m) and a sparse
    # line (0.3 m apart): each sparse query's k-th neighbour lies far beyond 1.25 times its
    # predecessor's, so only the second search, with the proven bound, finds it. The grid
    # still proves every row itself.
    patch = np.stack(np.meshgrid(np.arange(10), np.arange(10), indexing="ij"), -1).reshape(-1, 2)
    patch = np.column_stack([patch * 0.02, np.zeros(100)])
    line = np.column_stack([np.zeros(20), 2.0 + 0.3 * np.arange(20), np.zeros(20)])
    points = np.concatenate([patch, line])
    own = np.arange(len(points))
    order = np.ravel(np.column_stack([np.arange(20), 100 + np.arange(20)]))
    result, proven = grid_nearest(column_grid(points), points[order], 8, own[order])
    assert proven.all()
    np.testing.assert_array_equal(result, brute_force(points, points[order], 8, own[order]))


def test_isolated_points_fall_back_to_the_tree():
    # A dense 0.1 m patch and points farther from everything than the rings reach: the
    # grid cannot prove those rows, the KD-tree answers them.
    patch = np.stack(np.meshgrid(np.arange(30), np.arange(30), indexing="ij"), -1).reshape(-1, 2)
    patch = np.column_stack([patch * 0.1, np.zeros(len(patch))])  # 2.9 m square
    far = RINGS * CELL + 1.0
    isolated = np.array([[2.9 + far, 0.0, 0.0], [0.0, -far, 0.5], [2.9 + 2 * far] * 2 + [0.0]])
    points = np.concatenate([patch, isolated])
    own = np.arange(len(points))
    result, proven = grid_nearest(column_grid(points), points, 17, own)
    assert not proven[len(patch) :].any() and proven[: len(patch)].all()
    expected = brute_force(points, points, 17, own)
    np.testing.assert_array_equal(result[proven], expected[proven])
    np.testing.assert_array_equal(nearest(NeighbourSearch(points), points, 17, own), expected)


def test_queries_outside_the_cloud():
    # Foreign queries (the upsampling index's dropped points): inside the cloud, beside
    # it, and farther from its box than the rings reach, below it or beyond it in x-y
    # (handed over at once); ties go to the lowest index.
    points = lattice_with_duplicates(5).astype(np.float64)
    rng = np.random.default_rng(6)
    queries = np.concatenate([
        rng.uniform(-0.2, 2.2, (300, 3)),
        points[:50] + 0.125,  # halfway between lattice points: exact ties
        [[1.0, 1.0, -25.0], [30.0, 1.0, 0.5], [-40.0, -40.0, 40.0]],
    ])  # fmt: skip
    expected = brute_force(points, queries, 3, np.full(len(queries), -1))
    result, proven = grid_nearest(column_grid(points), queries, 3)
    assert proven[:-3].all() and not proven[-3:].any()
    np.testing.assert_array_equal(result[proven], expected[proven])
    np.testing.assert_array_equal(nearest(NeighbourSearch(points), queries, 3), expected)


def test_a_cloud_over_a_wide_area_gets_wider_columns():
    # Clusters kilometres apart: a 0.4 m column table would dwarf the cloud, so the
    # columns widen; the answers stay exact.
    rng = np.random.default_rng(7)
    centres = rng.uniform(-5000, 5000, (8, 3))
    points = (centres[:, None] + rng.normal(0, 0.3, (8, 60, 3))).reshape(-1, 3)
    grid = column_grid(points)
    assert grid.cell > CELL and grid.shape[0] * grid.shape[1] < 10 * len(points)
    own = np.arange(len(points))
    expected = brute_force(points, points, 17, own)
    np.testing.assert_array_equal(nearest(NeighbourSearch(points), points, 17, own), expected)
    np.testing.assert_array_equal(neighbor_indices(points, 16), expected)  # in tiles


def test_a_thin_cloud_keeps_the_column_table_small():
    # A line of points along x over a thousand kilometres: wide columns, not millions.
    points = np.column_stack([np.linspace(0.0, 1e6, 1000), np.zeros(1000), np.zeros(1000)])
    grid = column_grid(points)
    assert grid.shape[0] * grid.shape[1] <= 4 * len(points)
    own = np.arange(len(points))
    expected = brute_force(points, points, 3, own)
    np.testing.assert_array_equal(nearest(NeighbourSearch(points), points, 3, own), expected)
    np.testing.assert_array_equal(neighbor_indices(points, 2), expected)


def test_absurd_queries_are_handed_over_or_refused():
    points = random_cloud(8)
    grid = column_grid(points)
    # Far enough for the cell coordinates to overflow a 64-bit integer: never searched.
    huge = np.array([[1e19, 0.0, 0.0], [0.0, -1e300, 0.0], [5.0, 5.0, 1e30]])
    result, proven = grid_nearest(grid, huge, 4)
    assert not proven.any() and result.shape == (3, 4)
    far = np.array([[1e6, 2e6, 0.0]])
    np.testing.assert_array_equal(
        nearest(NeighbourSearch(points), far, 4), brute_force(points, far, 4, np.array([-1]))
    )
    with pytest.raises(ValueError, match="query holds non-finite"):
        grid_nearest(grid, np.array([[0.0, np.nan, 0.0]]), 4)
    with pytest.raises(ValueError, match="cloud holds non-finite"):
        column_grid(np.concatenate([points, [[np.inf, 0.0, 0.0]]]))
    with pytest.raises(ValueError, match="cloud holds no points"):  # the compiled pass reads row 0
        column_grid(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="distances overflow float64"):
        neighbor_indices(np.concatenate([points, [[1e200, 0.0, 0.0]]]), 4)
    empty, proven = grid_nearest(grid, points[:5], 0)
    assert empty.shape == (5, 0) and proven.all()


def test_a_tall_cloud_gets_taller_bands():
    # Two clusters a thousand kilometres apart in height (and one 1e150 m away): 0.1 m
    # bands would need a table of 1e7 entries (or overflow), so the bands grow; the
    # answers stay exact.
    rng = np.random.default_rng(9)
    points = np.concatenate(
        [rng.normal(0, 0.3, (300, 3)), rng.normal(0, 0.3, (300, 3)) + [0, 0, 1e6]]
    )
    grid = column_grid(points)
    assert grid.bands <= 4 * len(points) and 1 / grid.inverse[2] > 0.1
    own = np.arange(len(points))
    expected = brute_force(points, points, 17, own)
    np.testing.assert_array_equal(nearest(NeighbourSearch(points), points, 17, own), expected)
    np.testing.assert_array_equal(neighbor_indices(points, 16), expected)
    far = np.concatenate([points[:50], [[0.0, 0.0, 1e150]]])
    grid = column_grid(far)
    assert grid.bands <= 4 * len(far)
    expected = brute_force(far, far, 5, np.arange(len(far)))
    np.testing.assert_array_equal(
        nearest(NeighbourSearch(far), far, 5, np.arange(len(far))), expected
    )
    np.testing.assert_array_equal(neighbor_indices(far, 4), expected)


def test_a_reach_beyond_the_integers_still_reads_every_band():
    # A cloud 1e20 m wide: a reach near 1e19 m overflowed the band index to a band below
    # every point, a column in reach was skipped and the row still counted as proven.
    span = 1e20
    cell = column_width(np.array([span, 0.0, 0.0]), 5)
    points = np.array(
        [[1.05 * cell, 0, 0], [0.95 * cell, 0, 0], [1.9 * cell, 0, 0], [0, 0, 0], [span, 0, 0]]
    )
    own = np.arange(len(points))
    expected = brute_force(points, points, 2, own)
    result, proven = grid_nearest(column_grid(points), points, 2, own)
    np.testing.assert_array_equal(result[proven], expected[proven])
    np.testing.assert_array_equal(nearest(NeighbourSearch(points), points, 2, own), expected)
    result, proven = grid_self_nearest(column_grid(points), 2)
    np.testing.assert_array_equal(result[proven], expected[proven])
    np.testing.assert_array_equal(neighbor_indices(points, 1), expected)
    with pytest.raises(ValueError, match="extent overflows float64"):
        column_grid(np.array([[0.0, 0.0, -1e308], [0.0, 0.0, 1e308]]))


@pytest.mark.parametrize("n", [0, 5, 6, 7, 1000, 1001])
@pytest.mark.parametrize("threads", [1, 2, 3, 4])
def test_row_runs_cover_every_row_once_from_tile_starts(monkeypatch, n, threads):
    monkeypatch.setattr(grid_search, "RUN_ROWS", 100)  # runs of 96 rows: 16 tiles
    runs = grid_search.row_runs(n, threads)
    assert [row for lo, hi in runs for row in range(lo, hi)] == list(range(n))
    assert all(lo % TILE == 0 and lo < hi for lo, hi in runs)
    assert len(runs) == (-(-n // 96) if threads > 1 else min(n, 1))
    searched, followed = [], []
    grid_search.side_by_side(
        lambda lo, hi: searched.append((lo, hi, threading.get_ident())),
        runs, threads, lambda lo, hi: followed.append((lo, hi, threading.get_ident())),
    )  # fmt: skip
    # Each run once (no rows, n = 0: nothing and no error), each followed in its thread.
    assert sorted(searched) == sorted(followed) and sorted(r[:2] for r in searched) == runs


def test_an_error_in_a_search_thread_is_raised_by_the_caller():
    def search(lo, hi):
        if lo == 5:
            raise ValueError("run 5")

    with pytest.raises(ValueError, match="run 5"):
        grid_search.side_by_side(search, [(0, 5), (5, 10), (10, 15)], 2)


def test_the_fallback_hook_runs_once_where_rows_are_left(monkeypatch):
    # Two isolated points (beyond the rings) in different runs of 96 rows: the hook runs
    # once; a cloud whose every row is proven never calls it.
    monkeypatch.setattr(grid_search, "RUN_ROWS", 100)
    patch = np.stack(np.meshgrid(np.arange(30), np.arange(30), indexing="ij"), -1).reshape(-1, 2)
    patch = np.column_stack([patch * 0.1, np.zeros(len(patch))])
    far = RINGS * CELL + 1.0
    points = np.insert(patch, [100, 500], [[2.9 + far, 0.0, 0.0], [0.0, -far, 0.5]], axis=0)
    for cloud, calls in ((points, 1), (patch, 0)):
        called: list[int] = []
        hook = partial(called.append, 1)
        proven = grid_self_nearest(column_grid(cloud), 17, threads=2, unproven=hook)[1]
        assert len(called) == calls and (~proven).sum() == 2 * calls


@pytest.mark.parametrize("cloud", [lattice_with_duplicates, random_cloud])
def test_the_answer_does_not_depend_on_the_threads(monkeypatch, cloud):
    # Runs of 48 rows: each run's first tile starts unbounded, its seeds from its own rows
    # only; every row must still be brute force's, ties and duplicates included.
    monkeypatch.setattr(grid_search, "RUN_ROWS", 50)
    points = cloud(5)
    points64 = points.astype(np.float64)
    own = np.arange(len(points))
    expected = brute_force(points64, points64, 17, own)
    for threads in (1, 2, 3, 4):
        result, proven = grid_self_nearest(column_grid(points), 17, threads=threads)
        assert proven.all()
        np.testing.assert_array_equal(result, expected)
    monkeypatch.setattr(grid_search, "search_threads", lambda: 3)
    result, proven = grid_nearest(column_grid(points), points, 17, own)
    assert proven.mean() > 0.9
    np.testing.assert_array_equal(result[proven], expected[proven])
