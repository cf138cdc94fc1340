"""Scan -> Sample: voxelise, crop, features, neighbours, plane cells, upsampling index.

Each step is a pure function (NumPy, or a numba loop where that is several times
faster); `preprocess` chains them in the order of SPEC section 2. Kept points are stored
in Morton (Z-curve) order of their voxel: consecutive nearest-neighbour queries are then
neighbours in space, which the grid search uses to bound each query's list by the
previous one's (harness/data/grid_search.py).

Nearest neighbours are exact under one stated order: by squared float64 distance, then
by index (a point's own index first among points at its own position), so equal
distances never leave the choice to the tree (`nearest`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property, partial

import numpy as np

from harness.compiled import inline, jit, one_openmp_thread
from harness.config import VOXEL_ANCHORS
from harness.data.grid_search import (
    column_grid,
    grid_nearest,
    grid_order,
    grid_self_nearest,
    row_runs,
    search_threads,
    side_by_side,
    squared_distance,
)
from harness.data.labels import IGNORE
from harness.data.projections import PlaneSpec, cell_index
from harness.data.scan import Scan
from harness.errors import DataError
from harness.geometry import row_norms

# pykdtree's bundled OpenMP runtime reads OMP_NUM_THREADS once, when it loads. With one
# thread it never starts a thread pool, which a process forked afterwards (a data-loader
# worker) would inherit locked and hang on; a worker's preprocessing stays on one core.
# (Where a user's code imported pykdtree before the harness, its setting stands.)
with one_openmp_thread():
    from pykdtree.kdtree import KDTree

NUM_FEATURES = 5  # intensity, x, y, z, range
OFFICIAL_CROP_MARGIN = 1e-4  # the authors' crop keeps points this far inside the box
# Points per KD-tree leaf: 8 to 32 measured alike for the 17-NN of a real frame; 16 is
# pykdtree's default.
KD_LEAFSIZE = 16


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
        points = np.ascontiguousarray(points, dtype=np.float32)
        return _float32_offset_keys(points, column_min(points), np.float32(voxel_size))
    if anchor != "origin":
        raise ValueError(f"unknown voxel anchor {anchor!r}; known: {', '.join(VOXEL_ANCHORS)}")
    coords = np.floor(np.asarray(points, dtype=np.float64) / voxel_size).astype(np.int64)
    return coords - column_min(coords)


@jit
def _float32_offset_keys(points, low, size):
    """trunc((p - low) / size) in float32 arithmetic, one pass instead of numpy's three."""
    keys = np.empty(points.shape, np.int64)
    for i in range(len(points)):
        for axis in range(3):
            keys[i, axis] = int((points[i, axis] - low[axis]) / size)
    return keys


def column_min(values: np.ndarray) -> np.ndarray:
    """values.min(axis=0) of an (N, 3) array, column by column: NumPy's reduction across
    the short axis is about ten times slower than one reduction per column."""
    return np.array([values[:, axis].min() for axis in range(values.shape[1])], values.dtype)


def column_max(values: np.ndarray) -> np.ndarray:
    """values.max(axis=0), column by column (see column_min)."""
    return np.array([values[:, axis].max() for axis in range(values.shape[1])], values.dtype)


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
    by_voxel, first = _voxel_groups(points, voxel_size, rng, anchor)
    keep = np.zeros(len(points), dtype=bool)  # ascending without a second sort
    keep[by_voxel[first]] = True
    return np.flatnonzero(keep)


def voxels(
    points: np.ndarray,
    voxel_size: float,
    rng: np.random.Generator | None = None,
    anchor: str = "scan-min",
) -> tuple[np.ndarray, np.ndarray]:
    """`voxel_downsample`'s kept indices, and for every point the index of the point kept
    from its voxel (the upsampling index starts from it)."""
    by_voxel, first = _voxel_groups(points, voxel_size, rng, anchor)
    chosen = by_voxel[first]
    keep = np.zeros(len(points), dtype=bool)
    keep[chosen] = True
    representative = np.empty(len(points), dtype=np.int64)
    representative[by_voxel] = chosen[np.cumsum(first) - 1]
    return np.flatnonzero(keep), representative


def _voxel_groups(points, voxel_size, rng, anchor) -> tuple[np.ndarray, np.ndarray]:
    """The point indices grouped by voxel (each voxel's in file order, or in a random
    order with `rng`), and whether each is the first of its voxel."""
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool)
    coords = voxel_keys(points, voxel_size, anchor)
    extent = column_max(coords) + 1
    flat = (coords[:, 0] * extent[1] + coords[:, 1]) * extent[2] + coords[:, 2]
    order = rng.permutation(len(points)) if rng is not None else None
    if order is not None:
        flat = flat[order]
    by_voxel = stable_argsort(flat)
    ordered = flat[by_voxel]
    first = np.empty(len(flat), dtype=bool)
    first[0] = True
    np.not_equal(ordered[1:], ordered[:-1], out=first[1:])
    return (by_voxel if order is None else order[by_voxel]), first


def stable_argsort(keys: np.ndarray) -> np.ndarray:
    """The permutation np.argsort(keys, kind="stable") returns, for non-negative int keys.

    When key and position fit in 63 bits together, the position is packed into the low
    bits and one plain sort of the packed values does it (all values distinct, so the
    order is unique): several times faster than NumPy's stable sort of int64.
    """
    keys = np.asarray(keys, dtype=np.int64)
    shift = max(len(keys) - 1, 1).bit_length()
    if len(keys) == 0 or int(keys.max()) >= 1 << (63 - shift):
        return np.argsort(keys, kind="stable")
    packed = np.sort((keys << shift) | np.arange(len(keys), dtype=np.int64))
    return packed & ((1 << shift) - 1)


def crop_mask(points: np.ndarray, low, high, margin: float = OFFICIAL_CROP_MARGIN) -> np.ndarray:
    """True for points strictly inside the box shrunk by `margin` on every side.

    The bounds are rounded to the points' precision before comparing, as the authors'
    float32 comparison does; margin 0 is the box itself.
    """
    points = np.asarray(points)
    low, high = _crop_bounds(points.dtype, low, high, margin)
    inside = (points > low) & (points < high)
    return inside[:, 0] & inside[:, 1] & inside[:, 2]  # np.all(axis=1), ten times faster


def _crop_bounds(dtype, low, high, margin) -> tuple[np.ndarray, np.ndarray]:
    dtype = dtype if dtype.kind == "f" else np.dtype(np.float64)
    low = (np.asarray(low, dtype=np.float64) + margin).astype(dtype)
    high = (np.asarray(high, dtype=np.float64) - margin).astype(dtype)
    return low, high


def kept_inside(
    points: np.ndarray, kept: np.ndarray, low, high, margin: float = OFFICIAL_CROP_MARGIN
) -> np.ndarray:
    """kept[crop_mask(points[kept], low, high, margin)]: for float (N, 3) points one
    compiled pass (the rows' gather and NumPy's six comparisons took about 1.5 ms on the
    real frame)."""
    points, kept = np.asarray(points), np.asarray(kept)
    compiled = (
        points.dtype in (np.float32, np.float64)
        and points.shape[1:] == (3,)
        and kept.dtype.kind in "iu"  # indices: a mask or a bad index takes NumPy's path
        and (not len(kept) or (kept.min() >= 0 and kept.max() < len(points)))
    )
    if not compiled:
        return kept[crop_mask(rows(points, kept), low, high, margin)]
    low, high = _crop_bounds(points.dtype, low, high, margin)
    inside = _kept_inside(np.ascontiguousarray(points), kept.astype(np.int64), low, high)
    return inside.astype(kept.dtype, copy=False)


@jit
def _kept_inside(points, kept, low, high):
    inside = np.empty(len(kept), np.int64)
    n = 0
    for i in kept:
        if (
            low[0] < points[i, 0] < high[0]
            and low[1] < points[i, 1] < high[1]
            and low[2] < points[i, 2] < high[2]
        ):
            inside[n] = i
            n += 1
    return inside[:n].copy()


# Spreading the 21 low bits of a coordinate to every third bit (bit b goes to bit 3b).
_MORTON_SPREAD = ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F),
                  (4, 0x10C30C30C30C30C3), (2, 0x1249249249249249))  # fmt: skip


def morton_order(coords: np.ndarray) -> np.ndarray:
    """Permutation sorting non-negative integer coordinates (N, 3) along the Z-order curve.

    The code interleaves the low 21 bits of x, y, z (x lowest); equal codes keep their
    input order (a stable sort).
    """
    if len(coords) == 0:
        return np.zeros(0, dtype=np.int64)
    code = _morton_codes(np.ascontiguousarray(coords, dtype=np.int64))
    return stable_argsort(code)  # 63 bits at most: non-negative as int64


def voxel_morton_order(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """morton_order(voxel_keys(points, voxel_size)) (the scan-min grid): the keys, the
    codes and the positions packed below them in one compiled pass, then one plain sort
    (stable_argsort's packing; real frame: about 0.5 ms less than the three steps)."""
    points = np.ascontiguousarray(points, dtype=np.float32)
    shift = max(len(points) - 1, 1).bit_length()
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    packed, top = _packed_morton(points, column_min(points), np.float32(voxel_size), shift)
    if top >= 1 << (63 - shift):  # codes and positions do not fit in 63 bits together
        return morton_order(voxel_keys(points, voxel_size))
    packed.sort()
    return packed & ((1 << shift) - 1)


@inline
def _morton_code(kx, ky, kz):
    code = 0
    for axis, key in enumerate((kx, ky, kz)):
        bits = key & 0x1FFFFF
        for spread, mask in _MORTON_SPREAD:
            bits = (bits | (bits << spread)) & mask
        code |= bits << axis
    return code


@jit
def _morton_codes(coords):
    """One pass instead of numpy's 45 (about ten times faster)."""
    code = np.zeros(len(coords), np.int64)
    for i in range(len(coords)):
        code[i] = _morton_code(coords[i, 0], coords[i, 1], coords[i, 2])
    return code


@jit
def _packed_morton(points, low, size, shift):
    """Each point's code (`_float32_offset_keys`' keys) shifted up by `shift` bits, its
    position in the low bits, and the largest code."""
    packed = np.empty(len(points), np.int64)
    top = 0
    for i in range(len(points)):
        code = _morton_code(int((points[i, 0] - low[0]) / size),
                            int((points[i, 1] - low[1]) / size),
                            int((points[i, 2] - low[2]) / size))  # fmt: skip
        top = max(top, code)
        packed[i] = (code << shift) | i
    return packed, top


def training_crop(points: np.ndarray, max_points: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of the `max_points` points nearest a random point of the cloud (all if fewer)."""
    if len(points) <= max_points:
        return np.arange(len(points))
    centre = points[rng.integers(len(points))]
    distance = np.sum((points - centre) ** 2, axis=1)
    return np.sort(np.argpartition(distance, max_points - 1)[:max_points])


def voxelised_crop(scan: Scan, config: PreprocessConfig, rng: np.random.Generator) -> np.ndarray:
    """The authors' first training steps, before any augmentation: one random point per
    voxel of the scan as read, then the `max_points` of them nearest a random one (their
    crop to max_points comes before the crop box)."""
    kept = voxel_downsample(scan.points, config.voxel_size, rng, config.voxel_anchor)
    if config.max_points is not None:
        kept = kept[training_crop(rows(scan.points, kept), config.max_points, rng)]
    return kept


def rows(array: np.ndarray, index: np.ndarray) -> np.ndarray:
    """array[index] along the first axis: for an (N, 3) array np.take is about four
    times faster than indexing."""
    return np.take(array, index, axis=0)


def point_features(points: np.ndarray, intensity: np.ndarray) -> np.ndarray:
    """The 5 input features per point: intensity, x, y, z, range."""
    points = np.asarray(points, dtype=np.float32)
    features = np.empty((len(points), NUM_FEATURES), dtype=np.float32)
    features[:, 0] = intensity
    features[:, 1:4] = points
    row_norms(points, out=features[:, 4])
    return features


class NeighbourSearch:
    """The searches `nearest` runs over one cloud: the column grid (harness/data/
    grid_search.py; the real frame's 17-NN in tiles about 1.9x faster than pykdtree's
    build and query), and for the few queries the grid cannot prove, a pykdtree
    KD-tree over float64 copies of the points (exact for float32 input; about 1.8x
    faster than scipy's cKDTree), built on first need."""

    def __init__(self, points: np.ndarray) -> None:
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self.grid = column_grid(self.points)
        self.n = len(self.points)

    @cached_property
    def tree(self) -> KDTree:
        return KDTree(self.points, leafsize=KD_LEAFSIZE)


def nearest(
    search: NeighbourSearch, queries: np.ndarray, count: int, own: np.ndarray | None = None
) -> np.ndarray:
    """(M, min(count, search.n)) indices of each query's nearest cloud points, exact.

    Order: squared distance (float64, ((dx² + dy²) + dz²)), then the query's `own` index
    first, then ascending index. The grid answers what it proves; the KD-tree the rest.
    """
    count = min(count, search.n)
    result, proven = grid_nearest(search.grid, queries, count, own)
    return _completed(search, queries, result, proven, own)


def nearest_of_own(search: NeighbourSearch, count: int) -> np.ndarray:
    """`nearest(search, search.points, count, own=arange(N))`: each cloud point's nearest
    cloud points, itself first, the grid searching the points in tiles of consecutive
    ones (harness/data/grid_search.py: grid_self_nearest). The KD-tree for the rows it
    cannot prove is built in a search thread, beside the others' search (real frame:
    its build about 4 ms of the 16-NN's wall time otherwise)."""
    count = min(count, search.n)
    result, proven = grid_self_nearest(search.grid, count, unproven=lambda: search.tree)
    return _completed(search, search.points, result, proven, np.arange(search.n))


def _completed(search, queries, result, proven, own) -> np.ndarray:
    """`result` with the rows the grid did not prove answered by the KD-tree."""
    rest = np.flatnonzero(~proven)
    if len(rest):
        result[rest] = tree_nearest(
            search.tree, np.asarray(queries)[rest], result.shape[1],
            None if own is None else own[rest],
        )  # fmt: skip
    return result


def tree_nearest(
    tree: KDTree, queries: np.ndarray, count: int, own: np.ndarray | None = None
) -> np.ndarray:
    """`nearest` by the KD-tree alone (count <= tree.n). The tree returns equal
    distances in an order of its own, so rows with a tie among the count + 1 nearest are
    re-sorted, widening the search until no point ties with the last one kept."""
    queries = np.ascontiguousarray(queries, dtype=np.float64)
    width = min(count + 1, tree.n)
    dist, idx = _query(tree, queries, width)
    result = idx[:, :count].astype(np.int64)
    tied = np.flatnonzero(np.any(dist[:, 1:] == dist[:, :-1], axis=1))
    if width == count:  # the whole cloud is returned: only the order is to fix
        tied = np.arange(len(queries))
    dist, idx = dist[tied], idx[tied].astype(np.int64)
    while len(tied):
        mine = (own[tied] if own is not None else np.full(len(tied), -1))[:, None]
        order = np.lexsort((idx, idx != mine, dist), axis=-1)[:, :count]
        settled = (width == tree.n) | (dist[:, count - 1] < dist[:, -1])
        result[tied[settled]] = np.take_along_axis(idx, order, axis=1)[settled]
        tied, width = tied[~settled], min(2 * width, tree.n)
        if len(tied):
            dist, idx = _query(tree, queries[tied], width)
            idx = idx.astype(np.int64)
    return result


def _query(tree: KDTree, queries: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    dist, idx = tree.query(queries, k=width, sqr_dists=True)
    if (idx >= tree.n).any():  # pykdtree's "none found": no finite distance to compare
        raise ValueError(
            "neighbour search: squared distances overflow float64 (coordinates of about "
            "1e154 m or more)"
        )
    return dist.reshape(len(queries), width), idx.reshape(len(queries), width)


def warm_up() -> None:
    """Compile (or load from the disk cache) the preprocessing loops in this process:
    data-loader workers forked afterwards inherit them instead of each loading them."""
    points = np.eye(3)
    morton_order(voxel_keys(points, 0.1))
    voxel_morton_order(points, 0.1)
    kept_inside(points.astype(np.float32), np.arange(3), (-1, -1, -1), (1, 1, 1))
    search = NeighbourSearch(points[:2])
    neighbors = neighbor_indices(points[:2], 1, search)
    upsample_index(search, points, np.arange(2), np.array([0, 1, 0]), neighbors)


def neighbor_indices(
    points: np.ndarray, k: int, search: NeighbourSearch | None = None
) -> np.ndarray:
    """(N, k + 1) indices of each point's k nearest neighbours, the point itself in column 0.

    Exact, in `nearest`'s order: by distance, the point itself first even among exact
    duplicates, equal distances by ascending index (also at the k-th distance: of the
    points tied there, the lowest indices are kept). `search` is NeighbourSearch(points)
    where the caller has it already.
    """
    search = NeighbourSearch(points) if search is None else search
    idx = nearest_of_own(search, k + 1)
    if idx.shape[1] < k + 1:  # tiny clouds: repeat the farthest neighbour
        idx = np.concatenate([idx, np.repeat(idx[:, -1:], k + 1 - idx.shape[1], axis=1)], axis=1)
    return idx


def upsample_index(
    search: NeighbourSearch,
    all_points: np.ndarray,
    kept: np.ndarray,
    representative: np.ndarray | None = None,
    neighbors: np.ndarray | None = None,
) -> np.ndarray:
    """For every scan point, the index (into `kept`) of its nearest kept point; `search`
    is NeighbourSearch(all_points[kept]). Equal distances go to the lowest index.

    Given `representative` (each point's voxel's kept point, from `voxels`) and the kept
    points' `neighbors` (`neighbor_indices`), a point lying close to its representative r
    is answered from r's list alone: its nearest kept point n has |r - n| <= 2 |r - p|,
    so where that is below the distance of r's last neighbour, n and every point tied
    with it are in the list. The others are searched. Real frame: 31,800 of the 34,488
    dropped points answered so, the index in 7.6 ms instead of 13.4 (interleaved medians)."""
    result = np.empty(len(all_points), dtype=np.int64)
    result[kept] = np.arange(len(kept))
    others = np.ones(len(all_points), dtype=bool)
    others[kept] = False
    dropped = np.flatnonzero(others)
    if len(dropped) and representative is not None and neighbors is not None:
        position = np.full(len(all_points), -1, dtype=np.int64)
        position[kept] = np.arange(len(kept))
        start = position[representative[dropped]]
        # In the order of their start points the lists are read in sequence (real frame:
        # 4.6 -> 2.8 ms for the loop); points whose representative is cropped go last.
        order = stable_argsort(np.where(start < 0, len(kept), start))
        dropped, start = dropped[order], start[order]
        queries = np.ascontiguousarray(rows(all_points, dropped), dtype=np.float64)
        answer = np.empty(len(dropped), dtype=np.int64)
        found = nearest_in_lists(queries, start, search.points, neighbors, answer)
        result[dropped[found]] = answer[found]
        dropped = dropped[~found]
    if len(dropped):
        # In grid order each search starts bounded by a near predecessor's answer (in the
        # scan's own order the index takes about a third longer).
        queries = rows(all_points, dropped)
        order = grid_order(search.grid, queries)
        result[dropped[order]] = nearest(search, rows(queries, order), 1)[:, 0]
    return result


# Without underflow or overflow the computed squared distances are within a relative 1e-15
# of the exact ones (pykdtree's too, for the lists the KD-tree answered: the same formula),
# so the bound |r - n| <= 2 |r - p| holds for them with a relative margin of 1e-12. The
# absolute floor lies far below the square of any difference of float32 coordinates
# (about 2e-90 at least); below it, the search answers.
_LIST_MARGIN = 1e-12
_LIST_FLOOR = 1e-290


def nearest_in_lists(queries, start, points, neighbors, answer) -> np.ndarray:
    """Per query q with a start point s = start[q] >= 0: where 4 |q - s|^2 (with the
    margins above) is below the squared distance of s's last neighbour, answer[q] is the
    nearest of s's neighbours (equal distances: lowest index) and the row is found.
    Returns the found rows. `start` and `neighbors` index rows of `points`, unchecked.
    Runs of queries go to threads side by side: each row's answer is its own."""
    found = np.zeros(len(queries), dtype=bool)
    rows_of = partial(_nearest_in_lists, queries, start, points, neighbors, answer, found)
    threads = search_threads()
    side_by_side(rows_of, row_runs(len(queries), threads), threads)
    return found


@partial(jit, nogil=True)
def _nearest_in_lists(queries, start, points, neighbors, answer, found, lo, hi):
    """`nearest_in_lists` for the queries lo .. hi."""
    last = neighbors.shape[1] - 1
    for q in range(lo, hi):
        s = start[q]
        if s < 0:
            continue
        px, py, pz = queries[q, 0], queries[q, 1], queries[q, 2]
        far = neighbors[s, last]
        reach = squared_distance(points[s, 0], points[s, 1], points[s, 2],
                                 points[far, 0], points[far, 1], points[far, 2])  # fmt: skip
        own = squared_distance(points[s, 0], points[s, 1], points[s, 2], px, py, pz)
        if not 4.0 * own * (1.0 + _LIST_MARGIN) + _LIST_FLOOR < reach:
            continue
        best, best_d = -1, np.inf
        for m in range(last + 1):
            j = neighbors[s, m]
            d = squared_distance(points[j, 0], points[j, 1], points[j, 2], px, py, pz)
            if d < best_d or (d == best_d and j < best):
                best, best_d = j, d
        answer[q] = best
        found[q] = True


def preprocess(
    scan: Scan,
    config: PreprocessConfig,
    rng: np.random.Generator | None = None,
    with_upsample: bool = False,
    feature_points: np.ndarray | None = None,
    voxelised: bool = False,
) -> Sample:
    """One scan to one Sample. `rng` switches on the training behaviour (random voxel
    representative, training crop, dropping unlabelled points). `feature_points`
    replaces the xyz the input features are computed from (the official augmentation).
    `voxelised`: the scan is one point per voxel already, cut to max_points (the authors'
    training order, `voxelised_crop`): only the crop box and what follows it remain."""
    training = rng is not None
    if voxelised:
        kept = np.arange(len(scan))
    elif with_upsample:
        kept, representative = voxels(scan.points, config.voxel_size, rng, config.voxel_anchor)
    else:
        kept = voxel_downsample(scan.points, config.voxel_size, rng, config.voxel_anchor)
    kept = kept_inside(scan.points, kept, config.crop_min, config.crop_max, config.crop_margin)
    if training and config.drop_unlabeled and scan.labels is not None:
        kept = kept[scan.labels[kept] != IGNORE]
    if not len(kept):
        raise DataError(
            scan.source,
            f"no {'labelled ' if training and config.drop_unlabeled else ''}point strictly inside "
            f"the crop box {tuple(config.crop_min)} .. {tuple(config.crop_max)} m",
        )
    if training and config.max_points is not None and not voxelised:
        kept = kept[training_crop(rows(scan.points, kept), config.max_points, rng)]
    xyz = rows(scan.points, kept)
    order = voxel_morton_order(xyz, config.voxel_size)
    kept, xyz = kept[order], rows(xyz, order)
    ring = scan.ring[kept] if scan.ring is not None else None
    cells = np.zeros((len(config.planes), len(kept)), dtype=np.int64)
    for row, plane in enumerate(config.planes):
        cells[row] = cell_index(xyz, plane, ring)
    search = NeighbourSearch(xyz)  # one grid (and tree) for the k-NN and the upsampling
    neighbors = neighbor_indices(xyz, config.neighbors, search)
    upsample = None
    if with_upsample:
        upsample = upsample_index(search, scan.points, kept, representative, neighbors)
    return Sample(
        features=point_features(
            xyz if feature_points is None else rows(feature_points, kept), scan.intensity[kept]
        ),
        neighbors=neighbors,
        cells=cells,
        labels=scan.labels[kept] if scan.labels is not None else None,
        kept=kept,
        upsample=upsample,
        meta={"source": scan.source, "range_rows": "laser_id" if ring is not None else "elevation"},
    )
