"""Preprocessing time per scan at real scale, split by step, and toy generation time.

Run on one core:  taskset -c 0 python benchmarks/bench_preprocess.py [--repeats 7]
Uses the real PandaSet sample frame from ../shared/data (106,169 Pandar64 points); the
thread pools are pinned to 1, the neighbour searches run on `--threads` (default: the
cores the process may use, at most grid_search.MAX_THREADS; their answer is the same for
any count). `--rounds R` then times preprocess() end to end at 1 thread and at
`--threads`, alternately, R rounds of `--repeats` each, and prints each side's median and
range over the rounds. Prints the time numba's first call took (compiling the
preprocessing loops, or loading them from its disk cache), then the median over repeats of each step, in
the order preprocess() runs them, and of preprocess() end to end (evaluation: with the
upsampling index). The neighbour steps are the column grid (harness/data/grid_search.py;
the k-NN in tiles of consecutive points) with pykdtree for the rows the grid cannot prove,
the KD-tree's build included.
`--verify` also checks, on every real frame in ../shared/data, that the k-NN and
upsampling indices equal an independent exact search (scipy's cKDTree, ties by index).
Against an older revision, side by side: benchmarks/compare_preprocess.sh REV.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

from harness.allocator import retain_freed_memory  # noqa: E402
from harness.data import grid_search, pandaset, semantickitti, toy  # noqa: E402
from harness.data.preprocess import (  # noqa: E402
    NeighbourSearch,
    PreprocessConfig,
    kept_inside,
    neighbor_indices,
    point_features,
    preprocess,
    rows,
    upsample_index,
    voxel_morton_order,
    voxels,
    warm_up,
)
from harness.data.projections import PlaneSpec, cartesian_plane, cell_index  # noqa: E402
from harness.data.splits import load_split  # noqa: E402

# The shared folder beside the checkout, or HARNESS_SHARED (as the tests read it).
DATA = (
    Path(os.environ.get("HARNESS_SHARED") or Path(__file__).resolve().parents[1].parent / "shared")
    / "data"
)
SAMPLE = DATA / "pandaset-sample"
TARGET_MS = 50  # issue 41.6 (issue 14 asked 100 ms on one core)


def planes_for(split) -> tuple[PlaneSpec, ...]:
    lo, hi = split.crop_min, split.crop_max
    return (
        PlaneSpec("polar", (64, 1024)),
        cartesian_plane("xy", (250, 250), lo, hi),
        cartesian_plane("xz", (250, 12), lo, hi),
        cartesian_plane("yz", (250, 12), lo, hi),
        PlaneSpec("range", (64, 1024), fov_up=split.range_fov_up, fov_down=split.range_fov_down),
    )


@dataclass(frozen=True)
class Timing:
    """Median wall and CPU time in ms; on a shared machine the CPU time leaves out the
    time another process held the core."""

    wall: float
    cpu: float

    def __str__(self) -> str:
        return f"{self.wall:8.1f} ms wall {self.cpu:8.1f} ms CPU"


def timed(fn, repeats: int):
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        result = fn()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return result, Timing(1000 * statistics.median(wall), 1000 * statistics.median(cpu))


def steps(scan, split, planes, r: int) -> list[tuple[str, Timing]]:
    """Each step of preprocess() on its own, on the previous step's output."""
    (kept, representative), t_vox = timed(lambda: voxels(scan.points, split.voxel_size), r)
    inside, t_crop = timed(
        lambda: kept_inside(scan.points, kept, split.crop_min, split.crop_max), r
    )

    def morton():
        xyz = rows(scan.points, inside)
        order = voxel_morton_order(xyz, split.voxel_size)
        return inside[order], rows(xyz, order)

    (ordered, xyz), t_order = timed(morton, r)
    _, t_feat = timed(lambda: point_features(xyz, scan.intensity[ordered]), r)
    plane_times = [
        (f"cells: {p.kind}", timed(lambda p=p: cell_index(xyz, p), r)[1]) for p in planes
    ]
    _, t_grid = timed(lambda: NeighbourSearch(xyz), r)
    # One search per repeat, as preprocess() builds one per scan: the k-NN builds its
    # KD-tree for the rows the grid cannot prove, the upsampling index reuses it.
    searches = [NeighbourSearch(xyz) for _ in range(r)]
    knn, t_knn = timed(lambda: neighbor_indices(xyz, 16, searches.pop()), r)
    searches = [NeighbourSearch(xyz) for _ in range(r)]
    for search in searches:
        search.tree  # noqa: B018 -- built here, outside the timing
    _, t_up = timed(
        lambda: upsample_index(searches.pop(), scan.points, ordered, representative, knn), r
    )
    left = _tree_rows(xyz, knn.shape[1])
    return [("voxelise (0.1 m)", t_vox), ("crop", t_crop), ("Morton order", t_order),
            ("features", t_feat), *plane_times, ("neighbour grid build (numba)", t_grid),
            (f"16-NN + self ({left} rows to pykdtree)", t_knn),
            ("upsampling index (all points)", t_up)]  # fmt: skip


def _tree_rows(xyz, count: int) -> int:
    """How many k-NN rows the grid leaves to the KD-tree."""
    return int((~grid_search.grid_self_nearest(grid_search.column_grid(xyz), count)[1]).sum())


def verify(config_for) -> None:
    """The k-NN and upsampling indices of every real frame against cKDTree + index ties."""
    frames = [("pandaset_small", lambda: pandaset.read_scan(SAMPLE, "002", 0))]
    root = DATA / "pandaset-002"
    frames += [("pandaset_small", lambda f=f: pandaset.read_scan(root, "002", f))
               for f in pandaset.list_frames(root, "002")]  # fmt: skip
    frames.append(
        ("kitti_small", lambda: semantickitti.read_scan(DATA / "semantickitti-sample", "00", 0))
    )
    rows = wrong = up_wrong = 0
    for split_name, read in frames:
        scan = read()
        sample = preprocess(scan, config_for(split_name), with_upsample=True)
        xyz = np.asarray(scan.points[sample.kept], dtype=np.float64)
        k = sample.neighbors.shape[1]
        wrong += int((sample.neighbors != exact_by_index(xyz, xyz, k, own=True)).any(axis=1).sum())
        up = exact_by_index(xyz, np.asarray(scan.points, dtype=np.float64), 1, own=False)[:, 0]
        up[sample.kept] = np.arange(len(sample.kept))
        up_wrong += int((sample.upsample != up).sum())
        rows += len(xyz)
    print(f"verify: {len(frames)} real frames, {rows} points: {wrong} neighbour rows and "
          f"{up_wrong} upsampling indices differ from cKDTree with ties by index")  # fmt: skip


def exact_by_index(points, queries, count, own: bool) -> np.ndarray:
    """`count` nearest by (squared distance, self first, index) from a generous cKDTree
    query, re-ranked on distances recomputed here; asserts the margin held."""
    extra = min(count + 8, len(points))
    _, cand = cKDTree(points).query(queries, k=extra)
    cand = cand.reshape(len(queries), extra)
    d = np.sum((points[cand] - queries[:, None]) ** 2, axis=2)
    mine = np.arange(len(queries))[:, None] if own else np.full((len(queries), 1), -1)
    order = np.lexsort((cand, cand != mine, d), axis=-1)
    ranked_d = np.take_along_axis(d, order, axis=1)
    whole = extra == len(points)
    assert whole or (ranked_d[:, count - 1] < ranked_d[:, -1]).all(), "widen the reference"
    return np.take_along_axis(cand, order, axis=1)[:, :count]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--verify", action="store_true", help="check every real frame too")
    parser.add_argument(
        "--threads", type=int, default=None,
        help="threads of the neighbour searches (default: the usable cores, at most "
        f"{grid_search.MAX_THREADS})",
    )  # fmt: skip
    parser.add_argument(
        "--rounds", type=int, default=0,
        help="then this many rounds of end to end, 1 thread and --threads alternately",
    )  # fmt: skip
    args = parser.parse_args()
    if args.threads is not None:
        grid_search.MAX_THREADS = args.threads  # search_threads() reads it on each call
    retain_freed_memory()  # as the `harness` command does (harness/allocator.py)
    start = time.perf_counter()
    warm_up()  # numba compiles the preprocessing loops, or loads them from its disk cache
    kernels = (grid_search._search, grid_search._tiled_search)
    hits = all(sum(kernel.stats.cache_hits.values()) for kernel in kernels)
    print(f"numba preprocessing loops, first call in this process: {time.perf_counter() - start:.2f} s "
          f"({'loaded from the disk cache' if hits else 'compiled'}; once per process)")  # fmt: skip
    split = load_split("pandaset_small")
    scan, t_read = timed(lambda: pandaset.read_scan(SAMPLE, "002", 0), args.repeats)
    planes = planes_for(split)
    r = args.repeats
    print(f"PandaSet sample frame 002/00: {len(scan)} Pandar64 points, "
          f"{grid_search.search_threads()} search thread(s), median of {r}")  # fmt: skip
    print(f"  {'read (pandas pickle, to ego frame)':<34} {t_read}   (not in the total)")
    rows = steps(scan, split, planes, r)
    for name, t in rows:
        print(f"  {name:<34} {t}")
    total = Timing(sum(t.wall for _, t in rows), sum(t.cpu for _, t in rows))
    config = PreprocessConfig(split.voxel_size, split.crop_min, split.crop_max, planes)
    sample, t_total = timed(lambda: preprocess(scan, config, with_upsample=True), r)
    print(f"  {'sum of steps':<34} {total}  ({len(sample)} points kept)")
    print(f"  {'preprocess() end to end':<34} {t_total}   (target: {TARGET_MS} ms)")
    _, t_train = timed(lambda: preprocess(scan, config, rng=np.random.default_rng(0)), r)
    print(f"  {'  training path (no upsampling)':<34} {t_train}")
    xyz = scan.points[sample.kept]
    _, t_ckd = timed(lambda: cKDTree(xyz).query(xyz, k=17), max(1, r // 2))
    print(f"  for comparison, scipy cKDTree 17-NN (build + query): {t_ckd}")

    if args.rounds:
        interleaved(lambda: preprocess(scan, config, with_upsample=True), r, args.rounds)
    if args.verify:
        verify(lambda name: _config(load_split(name)))

    sensor = toy.Sensor()
    scene = toy.generate_scene(np.random.default_rng(0), -60, 100)
    _, t_toy = timed(
        lambda: toy.simulate_scan(scene, sensor, np.array([20.0, -2.0]), np.random.default_rng(1)),
        r,
    )
    _, t_scene = timed(lambda: toy.generate_scene(np.random.default_rng(0), -60, 100), r)
    print(f"toy LiDAR ({sensor.beams} beams x {sensor.azimuth_steps} steps): {t_toy.wall:.1f} ms "
          f"per scan, {t_scene.wall:.1f} ms per street")  # fmt: skip


def interleaved(run, repeats: int, rounds: int) -> None:
    """End-to-end medians at 1 search thread and at the chosen count, alternately."""
    chosen = grid_search.MAX_THREADS
    walls: dict[int, list[float]] = {1: [], chosen: []}
    for _ in range(rounds):
        for threads in dict.fromkeys((1, chosen)):
            grid_search.MAX_THREADS = threads
            walls[threads].append(timed(run, repeats)[1].wall)
    grid_search.MAX_THREADS = chosen
    for threads, wall in walls.items():
        print(f"  end to end, {grid_search.search_threads()  if threads == chosen else 1} "
              f"search thread(s), {rounds} rounds of {repeats}: median "
              f"{statistics.median(wall):.1f} ms, range {min(wall):.1f}-{max(wall):.1f}")  # fmt: skip


def _config(split) -> PreprocessConfig:
    return PreprocessConfig(split.voxel_size, split.crop_min, split.crop_max, planes_for(split))


if __name__ == "__main__":
    main()
