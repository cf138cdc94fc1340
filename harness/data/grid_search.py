"""Exact k-nearest-neighbour search on a grid of vertical columns, compiled with numba.

Why a grid: the 17-NN of a voxelised LiDAR frame is a local question (median radius about
0.3 m), and a dense table of x-y columns answers "which points lie near here" with one
lookup instead of a KD-tree descent. Each query walks square rings of columns outward
from its own column, skipping columns (and the height bands within a column) that lie
farther than its current k-th distance, and stops once the next ring is farther than
that: no point left unvisited can then enter the list. The list starts bounded by the
distances to the previous query's neighbours (queries arrive in Morton order, so that
bound is close), which keeps the insertion list short; tighter still, it is first bounded
by a guess, 1.25 times the previous query's k-th distance, and searched again with the
proven bound where fewer than k points lie within the guess.

The cloud's own points (the k-NN of a scan) are searched in tiles of consecutive points
instead (`grid_self_nearest`): a tile gathers the points near its box once, each of its
points ranks those candidates, and a row is proven where k of them lie nearer than the
borders of what was gathered; its other rows walk the rings on their own.

Both searches split their rows into runs of consecutive rows, fixed by the row count,
that threads take in turn (one thread: one run; `row_runs`, `side_by_side`): each run
starts as a cloud of its own would, and every row's answer is the exact one whichever run
searched it, so the thread count never changes the output.

A query that needs more than `rings` rings (isolated points, queries far outside the
cloud) is returned as not proven; the caller answers it with the KD-tree instead.

The order is the one `preprocess.nearest` states: squared float64 distance computed
((dx² + dy²) + dz², as the KD-tree computes it), then the query's own index, then
ascending index.
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass
from functools import partial

import numpy as np

from harness.compiled import inline, jit

# Column width in metres: 0.3 to 0.5 measured alike on the real frame (77-79 ms for the
# 17-NN; narrower columns visit more empty ones, wider ones more points each).
CELL = 0.4
# Rings of columns searched before a query is handed to the KD-tree (3.2 m at 0.4 m):
# about 1 % of the real frame's points are farther from their 17th neighbour.
RINGS = 8
# The column table, and the count of height bands, stay within this many per point (a
# cloud spread over a huge area or height gets wider columns or taller bands instead of
# tables larger than the cloud).
COLUMNS_PER_POINT = 4
# Height bands sort each column bottom to top (nearer points first into the list) and
# let a query skip the parts of a column out of its reach; 0.05 to 0.2 m measured alike.
BAND = 0.1
# Columns with more points than this are entered by binary search on their bands (0 to
# 16 measured alike).
TALL = 16
# A query's k-th neighbour is first looked for within 1.25 times the previous query's
# k-th distance (squared here; 1.15 to 1.35 measured alike).
GUESS = 1.25**2
# The cloud's own points are searched in tiles of TILE consecutive ones (Morton order keeps
# them close), sharing one gathered set of candidates: the points within MARGIN times the
# largest k-th distance of the latest tile that proved rows, of the tile's box. A point
# keeps the candidates within TILE_GUESS times the latest proven row's squared k-th
# distance (about 1.14 times in distance). Tiles of 4 to 8, margins 1.1 to 1.35 and
# guesses 1.2 to 1.45 measured alike.
TILE = 6
MARGIN = 1.2
TILE_GUESS = 1.3
# A tile whose box spans more columns, or that meets more candidates, than these (a jump in
# the order, or points in no order at all) stops gathering and has its rows searched one by
# one instead (the real frame's tiles gather 146 candidates on average; 20,000 points in
# random order took 1.8x the query-by-query search's time with caps of 256 and 2,048,
# 1.07x with 100 and 1,024). Since the gathering stops at the candidates' cap, 256
# columns: the sparse far tiles (a reach of metres) gather instead of each row walking
# its rings (real frame: the tiled search 0.95x, one thread; 20,000 points in random
# order 1.08x, copies 1.1x; 1,024 columns 0.94x, but 1.17x and 1.8x).
TILE_COLUMNS = 256
TILE_CANDIDATES = 1024
# The searches split their rows into runs of RUN_ROWS consecutive rows (the count of rows
# alone fixes them), each searched as a cloud of its own would be (a run's first tile
# unbounded), and the threads take the next run as each finishes one: every row's answer
# is the exact one whichever run searched it, and the runs are the same for any count of
# threads above one (one thread takes all rows in one run). Runs of a thread's half, as
# before, left the thread that finished first idle while the KD-tree was built after both;
# 2,048 to 4,096 rows measured alike.
RUN_ROWS = 2048
# At most this many threads (the cores this process may run on, if fewer).
MAX_THREADS = 4


@dataclass(frozen=True)
class ColumnGrid:
    """Points sorted by (column, height band); column c holds rows start[c]:start[c + 1]."""

    points: np.ndarray  # (N, 3) float64, the input order (the seeds are read from it)
    xyz: np.ndarray  # (N, 3) float64, sorted
    band: np.ndarray  # (N,) int64 height band of each sorted point, ascending per column
    index: np.ndarray  # (N,) int64 input index of each sorted point
    start: np.ndarray  # (nx * ny + 1,) int64
    shape: tuple[int, int]  # nx, ny
    low: np.ndarray  # (3,) float64, the grid's minimum corner
    high: np.ndarray  # (3,) float64, its maximum corner
    cell: float  # column width
    inverse: np.ndarray  # (3,) 1 / (cell, cell, band height): the cell coordinates' factors
    bands: int  # number of height bands
    slack: float  # absolute distance margin covering float64 rounding in the bounds

    def __len__(self) -> int:
        return len(self.points)


def column_grid(points: np.ndarray, cell: float = CELL) -> ColumnGrid:
    """The grid over `points` (N >= 1, finite)."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    if not len(points):  # the compiled pass below reads a first row
        raise ValueError("neighbour search: the cloud holds no points")
    finite, low, high = _finite_bounds(points)
    if not finite:
        raise ValueError("neighbour search: the cloud holds non-finite coordinates")
    with np.errstate(over="ignore"):
        if not np.isfinite(high - low).all():
            raise ValueError("neighbour search: the cloud's extent overflows float64")
    cell = column_width(high - low, len(points), cell)
    # Cell coordinates by multiplying with the inverse sizes and truncating (p - low >= 0),
    # the kernel bounds its bands by the same formula: monotone, so never off by one.
    inverse = 1.0 / np.array([cell, cell, band_height(high[2] - low[2], len(points))])
    # The farthest corner's cells by the same formula: the table's extent.
    nx, ny, nz = (int(extent) + 1 for extent in (high - low) * inverse)
    order, start, xyz, band = _sorted_columns(points, low, inverse, nx, ny, nz)
    # Rounding in (p - low) * inverse is below 1e-15 of the coordinates' magnitude.
    slack = 1e-9 * (float(max(np.abs(low).max(), np.abs(high).max())) + cell)
    return ColumnGrid(points, xyz, band, order, start,
                      (nx, ny), low, high, cell, inverse, nz, slack)  # fmt: skip


@jit
def _finite_bounds(points):
    """Whether every coordinate is finite, and each axis's minimum and maximum: one pass
    where NumPy took one for the test and six strided reductions."""
    finite = True
    low, high = points[0].copy(), points[0].copy()
    for i in range(len(points)):
        for axis in range(3):
            value = points[i, axis]
            finite = finite and np.isfinite(value)
            low[axis] = min(low[axis], value)
            high[axis] = max(high[axis], value)
    return finite, low, high


@jit
def _sorted_columns(points, low, inverse, nx, ny, bands):
    """The permutation sorting points by (column, height band), each column's first row
    (nx * ny + 1 entries), and the sorted points and bands: counting passes, in half the
    time numpy's cell arithmetic and argsort took (real frame: 9.2 -> 4.4 ms)."""
    column, band = _cells(points, low, inverse, nx, ny, bands)
    order, start = _counting_order(column, band, nx * ny, bands)
    xyz = np.empty((len(points), 3))
    sorted_band = np.empty(len(points), np.int64)
    for row in range(len(points)):
        i = order[row]
        xyz[row, 0], xyz[row, 1], xyz[row, 2] = points[i, 0], points[i, 1], points[i, 2]
        sorted_band[row] = band[i]
    return order, start, xyz, sorted_band


@inline
def _cell(value, low, inverse, size):
    """Truncation of (value - low) * inverse, the formula the search bounds bands by,
    clipped to 0 .. size - 1 before it becomes an integer (a far or non-finite query
    gets a border cell, not an overflow)."""
    v = (value - low) * inverse
    if not v >= 0.0:
        return 0
    return int(min(v, size - 1.0))


@jit
def _cells(points, low, inverse, nx, ny, bands):
    column = np.empty(len(points), np.int64)
    band = np.empty(len(points), np.int64)
    for i in range(len(points)):
        column[i] = _cell(points[i, 0], low[0], inverse[0], nx) * ny + _cell(
            points[i, 1], low[1], inverse[1], ny
        )
        band[i] = _cell(points[i, 2], low[2], inverse[2], bands)
    return column, band


@jit
def _counting_order(column, band, columns, bands):
    """The stable permutation sorting by (column, band), and each column's first row."""
    n = len(column)
    first = np.zeros(bands + 1, np.int64)
    for i in range(n):
        first[band[i] + 1] += 1
    for b in range(bands):
        first[b + 1] += first[b]
    by_band = np.empty(n, np.int64)
    for i in range(n):
        by_band[first[band[i]]] = i
        first[band[i]] += 1
    start = np.zeros(columns + 1, np.int64)
    for i in range(n):
        start[column[i] + 1] += 1
    for c in range(columns):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, np.int64)
    for i in by_band:  # stable: within a column, bands stay ascending
        order[fill[column[i]]] = i
        fill[column[i]] += 1
    return order, start


def band_height(span: float, points: int) -> float:
    """BAND, or taller where the cloud's height would need more than COLUMNS_PER_POINT
    bands a point (the build counts points per band)."""
    band = max(BAND, float(span) / (COLUMNS_PER_POINT * points))
    while int(span * (1.0 / band)) + 1 > COLUMNS_PER_POINT * points:  # the build's count
        band *= 1.25
    return band


def column_width(span: np.ndarray, points: int, cell: float = CELL) -> float:
    """`cell`, or wider where the cloud's x-y span would need more than
    COLUMNS_PER_POINT columns a point (a thin cloud as well as a wide one)."""
    cell = max(cell, float(np.sqrt(span[0] * span[1] / (COLUMNS_PER_POINT * points))))
    while (int(span[0] * (1.0 / cell)) + 1) * (int(span[1] * (1.0 / cell)) + 1) > (
        COLUMNS_PER_POINT * points
    ):  # the build's count
        cell *= 1.25
    return cell


def grid_order(grid: ColumnGrid, points: np.ndarray) -> np.ndarray:
    """The permutation visiting `points` column by column, bottom to top (points beyond
    the grid with its border columns). Queries in this order start each search bounded by
    a near predecessor's answer."""
    nx, ny = grid.shape
    points = np.ascontiguousarray(points, dtype=np.float64)
    column, band = _cells(points, grid.low, grid.inverse, nx, ny, grid.bands)
    return _counting_order(column, band, nx * ny, grid.bands)[0]


def grid_nearest(
    grid: ColumnGrid, queries: np.ndarray, count: int, own: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(M, count) indices of each query's nearest grid points and (M,) whether the row is
    proven exact; rows not proven hold garbage. count <= len(grid). `own` is each query's
    own index among the grid points (first among equal distances), or none. Queries
    farther from the cloud's box than the rings reach are left unproven without a search
    (their cell coordinates could overflow the kernel's integers)."""
    queries = np.ascontiguousarray(queries, dtype=np.float64)
    if not np.isfinite(queries).all():
        raise ValueError("neighbour search: a query holds non-finite coordinates")
    own = np.full(len(queries), -1, dtype=np.int64) if own is None else own.astype(np.int64)
    result = np.empty((len(queries), count), dtype=np.int64)
    if count == 0:
        return result, np.ones(len(queries), dtype=bool)
    outside = np.maximum(np.maximum(grid.low - queries, queries - grid.high), 0.0)
    rings = RINGS * grid.cell
    near = np.einsum("ij,ij->i", outside, outside) <= rings * rings  # inf, not an error
    proven = np.zeros(len(queries), dtype=bool)
    if not near.any():
        return result, proven
    # The searched queries lie within the rings of the box: their coordinates' rounding
    # is bounded as the grid's own.
    slack = 2 * grid.slack + 1e-9 * RINGS * grid.cell
    search = partial(_search, grid.points, grid.xyz, grid.band, grid.index, grid.start,
                     grid.shape[0], grid.shape[1], grid.low, grid.cell, grid.inverse, slack,
                     queries, own, near, RINGS, result, proven)  # fmt: skip
    threads = search_threads()
    side_by_side(search, row_runs(len(queries), threads), threads)
    return result, proven


def grid_self_nearest(
    grid: ColumnGrid,
    count: int,
    margin: float = MARGIN,
    threads: int | None = None,
    unproven=None,
) -> tuple[np.ndarray, np.ndarray]:
    """`grid_nearest(grid, grid.points, count, own=arange(N))`, each point its own first
    neighbour, searched in tiles of consecutive points: the real frame's 17-NN in about
    0.75 times the time of the query-by-query search. A tile's candidates lie within
    `margin` times the latest tile's largest k-th distance of its box; rows it cannot
    prove are searched on their own, and those beyond the rings left unproven. The speed
    needs points near each other in the order (Morton order): in no order at all every
    tile spans the cloud, and each row is searched on its own. `threads` (default
    `search_threads()`) search the runs of consecutive rows side by side; the answer does
    not depend on their number. `unproven()`, where given, is called once, in a search
    thread, after the first run that leaves a row unproven: the caller builds its
    fallback for those rows there, while the other threads search on."""
    result = np.empty((len(grid), count), dtype=np.int64)
    proven = np.zeros(len(grid), dtype=bool)
    if count == 0:
        return result, ~proven
    slack = 2 * grid.slack + 1e-9 * RINGS * grid.cell
    search = partial(_tiled_search, grid.points, grid.xyz, grid.band, grid.index, grid.start,
                     grid.shape[0], grid.shape[1], grid.low, grid.cell, grid.inverse,
                     grid.bands, slack, RINGS, margin, result, proven)  # fmt: skip
    then = None
    if unproven is not None:
        claimed = threading.Lock()  # taken for good by the first run with a row left

        def then(lo: int, hi: int) -> None:
            if not proven[lo:hi].all() and claimed.acquire(blocking=False):
                unproven()

    threads = search_threads() if threads is None else threads
    side_by_side(search, row_runs(len(grid), threads), threads, then)
    return result, proven


def search_threads() -> int:
    """The cores this process may run on, at most MAX_THREADS."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # no affinity on this platform
        cores = os.cpu_count() or 1
    return max(1, min(cores, MAX_THREADS))


def row_runs(n: int, threads: int) -> list[tuple[int, int]]:
    """Runs of RUN_ROWS consecutive rows (the last one shorter) covering 0 .. n, each
    starting on a tile's first row, the same for any count of threads above one; one
    thread takes one run (it has nothing to balance, and each run starts unbounded)."""
    if threads <= 1:
        return [(0, n)] if n else []
    size = max(TILE, RUN_ROWS - RUN_ROWS % TILE)
    return [(lo, min(lo + size, n)) for lo in range(0, n, size)]


def side_by_side(search, runs: list[tuple[int, int]], threads: int, then=None) -> None:
    """search(lo, hi) for every run, by `threads` threads (this one and threads - 1
    started here; the compiled searches release the GIL), each taking the next run as it
    finishes one. `then(lo, hi)`, where given, follows each run in the thread that
    searched it. Threads are started per call, not kept in a pool: a data-loader worker
    forked later inherits no idle pool. An error in any thread is raised here."""
    queue, lock, errors = iter(runs), threading.Lock(), []

    def work() -> None:
        try:
            while not errors:
                with lock:
                    run = next(queue, None)
                if run is None:
                    return
                search(*run)
                if then is not None:
                    then(*run)
        except BaseException as error:  # noqa: BLE001 -- handed to the calling thread
            errors.append(error)

    others = [threading.Thread(target=work) for _ in range(min(threads, len(runs)) - 1)]
    for thread in others:
        thread.start()
    work()
    for thread in others:
        thread.join()
    if errors:
        raise errors[0]


@inline
def squared_distance(ax, ay, az, bx, by, bz):
    dx, dy, dz = ax - bx, ay - by, az - bz
    return dx * dx + dy * dy + dz * dz  # left to right, as the KD-tree sums


@inline
def _before(d1, i1, d2, i2, own):
    """Whether (d1, i1) comes before (d2, i2): distance, then `own`, then index."""
    if d1 != d2:
        return d1 < d2
    if i1 == own or i2 == own:
        return i1 == own
    return i1 < i2


@inline
def _first_band(band, lo, hi, wanted):
    """First row in lo:hi whose band is >= wanted (bands ascend within a column)."""
    while lo < hi:
        mid = (lo + hi) >> 1
        if band[mid] < wanted:
            lo = mid + 1
        else:
            hi = mid
    return lo


@inline
def _reach(bound, pz, bottom_z, per_band, slack):
    """How far a point may be and still enter the list (`bound` is its squared distance),
    and the height bands that distance spans: the build's formula, so that a point within
    reach never lies in a band outside them."""
    if bound == np.inf:
        return np.inf, -(1 << 62), 1 << 62
    reach = np.sqrt(bound) + slack
    return (
        reach,
        _band_floor((pz - reach - bottom_z) * per_band),
        _band_floor((pz + reach - bottom_z) * per_band),
    )


@inline
def _band_floor(value):
    """floor(value) as an integer, clipped to +-4e18 first: a reach of 1e18 m would
    otherwise overflow to a band below every point and skip the columns it must read."""
    return int(np.floor(min(max(value, -4.0e18), 4.0e18)))


@inline
def _shift_in(d, i, m, dist, best, mine):
    """(d, i) into the list dist/best sorted in `_before`'s order, at or before place m:
    the entries it comes before shift one place on (the one at m, if any, is dropped).
    Its callers test first whether a full list takes the row at all: with that test in
    here as well, returning whether it entered or the new count, numba's code took 1.12x
    (the rings) and 1.15x (the tiles) the time."""
    while m > 0 and (d < dist[m - 1] or (d == dist[m - 1] and _before(d, i, d, best[m - 1], mine))):
        dist[m], best[m] = dist[m - 1], best[m - 1]
        m -= 1
    dist[m], best[m] = d, i


@inline
def _rings(xyz, band, index, start, nx, ny, low, cell, inverse, slack, rings, px, py, pz, cx,
           cy, mine, limit, dist, best, near_d, near_j):  # fmt: skip
    """One query's search of the rings around its column (cx, cy), only points at most
    `limit` away entering its list dist/best; returns how many it filled and whether the
    rings it searched hold every point within reach."""
    count = len(dist)
    reach, bottom, top = _reach(limit, pz, low[2], inverse[2], slack)
    filled = 0
    stale = False  # the list's last entry moved since `reach` was computed
    done = False
    for r in range(rings + 1):
        if stale:
            reach, bottom, top = _reach(dist[count - 1], pz, low[2], inverse[2], slack)
            stale = False
        if r > 0:
            if cx - r < 0 and cy - r < 0 and cx + r >= nx and cy + r >= ny:
                done = True  # rings 0 .. r-1 covered the whole grid
                break
            # No column of ring r or beyond is nearer than `gap` in x-y.
            gap = min(
                px - (low[0] + (cx - r + 1) * cell),
                low[0] + (cx + r) * cell - px,
                py - (low[1] + (cy - r + 1) * cell),
                low[1] + (cy + r) * cell - py,
            )
            if gap > reach:
                done = True
                break
        for x in range(max(cx - r, 0), min(cx + r, nx - 1) + 1):
            side = x == cx - r or x == cx + r  # a full row of the ring, else its ends
            bx = max(low[0] + x * cell - px, px - (low[0] + (x + 1) * cell), 0.0)
            y = cy - r
            while y <= cy + r:
                c = x * ny + y
                if 0 <= y < ny and start[c] < start[c + 1]:
                    if stale:
                        reach, bottom, top = _reach(dist[count - 1], pz, low[2], inverse[2],
                                                    slack)  # fmt: skip
                        stale = False
                    by = max(low[1] + y * cell - py, py - (low[1] + (y + 1) * cell), 0.0)
                    j, stop = start[c], start[c + 1]
                    if bx * bx + by * by > reach * reach:
                        stop = j  # the whole column is out of reach
                    elif stop - j > TALL:
                        j = _first_band(band, j, stop, bottom)
                    # The distances first, keeping the rows that can enter (a loop
                    # without branches on them), then the insertions: 0.87x the time
                    # of testing each row in turn on the real frame.
                    bound = dist[count - 1] if filled == count else limit
                    within = 0
                    while j < stop and band[j] <= top:
                        d = squared_distance(xyz[j, 0], xyz[j, 1], xyz[j, 2], px, py, pz)
                        near_d[within], near_j[within] = d, j
                        within += d <= bound
                        j += 1
                    for u in range(within):
                        d, i = near_d[u], index[near_j[u]]
                        if filled == count and (
                            d > dist[count - 1]
                            or not _before(d, i, dist[count - 1], best[count - 1], mine)
                        ):
                            continue
                        _shift_in(d, i, min(filled, count - 1), dist, best, mine)
                        filled = min(filled + 1, count)
                        stale = filled == count
                y += 1 if side or r == 0 else 2 * r
    return filled, done


@inline
def _seed_bound(points, result, last, px, py, pz):
    """A squared distance within which the query has as many points as a list holds: that
    of the farthest of the neighbours of `last`, a proven query before it (inf if -1)."""
    if last < 0:
        return np.inf
    bound = 0.0
    for m in range(result.shape[1]):
        s = result[last, m]
        bound = max(bound, squared_distance(points[s, 0], points[s, 1], points[s, 2], px, py, pz))
    return bound


@inline
def _guessed_rings(xyz, band, index, start, nx, ny, low, cell, inverse, slack, rings, px, py,
                   pz, mine, limit, last_radius, dist, best, near_d, near_j):  # fmt: skip
    """`_rings` around the query's own column, bounded by `limit` (a proven bound) and
    first tighter, by a guess from the previous answer's radius `last_radius`: where fewer
    than len(dist) points lie within the guess, searched again with `limit` (real frame:
    5.6 % of the queries; the loop 0.93-0.97x the time, interleaved)."""
    cx = int(np.floor((px - low[0]) * inverse[0]))
    cy = int(np.floor((py - low[1]) * inverse[1]))
    bound = min(limit, last_radius * GUESS)
    while True:
        filled, done = _rings(xyz, band, index, start, nx, ny, low, cell, inverse, slack,
                              rings, px, py, pz, cx, cy, mine, bound, dist, best, near_d,
                              near_j)  # fmt: skip
        if not (done and filled < len(dist) and bound < limit):
            return filled, done
        bound = limit


@partial(jit, nogil=True)
def _search(points, xyz, band, index, start, nx, ny, low, cell, inverse, slack, queries, own,
            near, rings, result, proven, lo, hi):  # fmt: skip
    """The queries lo .. hi, reading and writing no other rows of `result` and `proven`."""
    count = result.shape[1]
    dist = np.empty(count)
    best = np.empty(count, np.int64)
    near_d = np.empty(len(xyz))  # a column's rows within the list's bound
    near_j = np.empty(len(xyz), np.int64)
    last = -1  # the latest proven query: its neighbours bound the next query's list
    last_radius = np.inf  # the squared distance of its last neighbour
    for q in range(lo, hi):
        if not near[q]:
            continue  # beyond the rings: left unproven, its cell never computed
        px, py, pz = queries[q, 0], queries[q, 1], queries[q, 2]
        mine = own[q]
        filled, done = _guessed_rings(xyz, band, index, start, nx, ny, low, cell, inverse,
                                      slack, rings, px, py, pz, mine,
                                      _seed_bound(points, result, last, px, py, pz),
                                      last_radius, dist, best, near_d, near_j)  # fmt: skip
        proven[q] = done and filled == count
        if proven[q]:
            result[q] = best
            last = q
            last_radius = dist[count - 1]


@inline
def _tile_proof(cx, cy, cz, ci, cd, within, c, px, py, pz, proof, guess, q, dist, best):
    """Whether the tile's `c` candidates prove the query's k nearest, every point nearer
    than sqrt(`proof`) being among them (tried first within the bound `guess`); if so
    they are in dist / best, nearest first."""
    count = len(dist)
    for j in range(c):
        cd[j] = squared_distance(cx[j], cy[j], cz[j], px, py, pz)
    bound = min(proof, guess)
    while True:
        w = 0
        for j in range(c):  # without branches: the rows within the bound
            within[w] = j
            w += cd[j] <= bound
        if w >= count or bound >= proof:
            break
        bound = proof
    if w < count:
        return False
    filled = 0
    for u in range(w):
        j = within[u]
        d, i = cd[j], ci[j]
        if filled == count and (
            d > dist[count - 1] or not _before(d, i, dist[count - 1], best[count - 1], q)
        ):
            continue
        _shift_in(d, i, min(filled, count - 1), dist, best, q)
        filled = min(filled + 1, count)
    return True


@partial(jit, nogil=True)
def _tiled_search(points, xyz, band, index, start, nx, ny, low, cell, inverse, bands, slack,
                  rings, margin, result, proven, lo, hi):  # fmt: skip
    """Rows lo .. hi (lo a tile's first row); no other rows of `result`, `proven` touched."""
    n, count = result.shape
    cx, cy, cz = np.empty(n), np.empty(n), np.empty(n)  # tile candidates, an array a coordinate
    ci = np.empty(n, np.int64)
    cd = np.empty(n)
    within = np.empty(n, np.int64)  # the candidates within a query's bound
    dist = np.empty(count)
    best = np.empty(count, np.int64)
    near_d = np.empty(n)  # the rings' buffers, for the rows searched on their own
    near_j = np.empty(n, np.int64)
    radius = np.inf  # the largest k-th distance (squared) of the latest tile that proved rows
    last = -1  # the latest proven row
    last_radius = np.inf  # its k-th distance
    for t0 in range(lo, hi, TILE):
        t1 = min(t0 + TILE, hi)
        x_lo = x_hi = points[t0, 0]
        y_lo = y_hi = points[t0, 1]
        z_lo = z_hi = points[t0, 2]
        for q in range(t0 + 1, t1):
            x_lo, x_hi = min(x_lo, points[q, 0]), max(x_hi, points[q, 0])
            y_lo, y_hi = min(y_lo, points[q, 1]), max(y_hi, points[q, 1])
            z_lo, z_hi = min(z_lo, points[q, 2]), max(z_hi, points[q, 2])
        reach = rings * cell if radius == np.inf else min(margin * np.sqrt(radius), rings * cell)
        # The columns and bands the tile's box widened by `reach` touches, and the box
        # they cover: no point outside it is a candidate.
        x0 = _cell(x_lo - reach, low[0], inverse[0], nx)
        x1 = _cell(x_hi + reach, low[0], inverse[0], nx)
        y0 = _cell(y_lo - reach, low[1], inverse[1], ny)
        y1 = _cell(y_hi + reach, low[1], inverse[1], ny)
        bottom = _band_floor((z_lo - reach - low[2]) * inverse[2])
        top = _band_floor((z_hi + reach - low[2]) * inverse[2])
        left = low[0] + x0 * cell if x0 > 0 else -np.inf
        right = low[0] + (x1 + 1) * cell if x1 < nx - 1 else np.inf
        front = low[1] + y0 * cell if y0 > 0 else -np.inf
        back = low[1] + (y1 + 1) * cell if y1 < ny - 1 else np.inf
        floor = low[2] + bottom / inverse[2] if bottom > 0 else -np.inf
        ceiling = low[2] + (top + 1) / inverse[2] if top < bands - 1 else np.inf
        c = 0
        tiled = (x1 - x0 + 1) * (y1 - y0 + 1) <= TILE_COLUMNS
        for x in range(x0, x1 + 1 if tiled else x0):  # none if the box spans too many
            for y in range(y0, y1 + 1):
                if c > TILE_CANDIDATES:
                    break  # no tile: the columns left need not be read
                j, stop = start[x * ny + y], start[x * ny + y + 1]
                if stop - j > TALL:
                    j = _first_band(band, j, stop, bottom)
                while j < stop and band[j] <= top and c <= TILE_CANDIDATES:
                    if band[j] >= bottom:
                        cx[c], cy[c], cz[c], ci[c] = xyz[j, 0], xyz[j, 1], xyz[j, 2], index[j]
                        c += 1
                    j += 1
        tiled = tiled and c <= TILE_CANDIDATES
        tile_radius = -1.0  # no row proven yet
        for q in range(t0, t1):
            px, py, pz = points[q, 0], points[q, 1], points[q, 2]
            # Every point nearer than `gap` to the query is a candidate, so where `count`
            # candidates lie within `proof` (the rounding of borders and distances allowed
            # for; strictly nearer, as a point outside may tie), they are the answer.
            gap = min(px - left, right - px, py - front, back - py, pz - floor, ceiling - pz)
            done = tiled and gap > slack and _tile_proof(
                cx, cy, cz, ci, cd, within, c, px, py, pz, (gap - slack) * (gap - slack),
                last_radius * TILE_GUESS, q, dist, best,
            )  # fmt: skip
            if not done:
                filled, done = _guessed_rings(xyz, band, index, start, nx, ny, low, cell, inverse,
                                              slack, rings, px, py, pz, q,
                                              _seed_bound(points, result, last, px, py, pz),
                                              last_radius, dist, best, near_d,
                                              near_j)  # fmt: skip
                done = done and filled == count
            proven[q] = done
            if done:
                result[q] = best
                last = q
                last_radius = dist[count - 1]
                tile_radius = max(tile_radius, last_radius)
        if tile_radius >= 0.0:
            radius = tile_radius
