"""Preprocessing time per scan at real scale, split by step, and toy generation time.

Run: python benchmarks/bench_preprocess.py [--repeats 7]
Uses the real PandaSet sample frame from ../shared/data (106,169 Pandar64 points) and
one core (thread pools pinned to 1). Prints the median over repeats of each step.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

from harness.data import pandaset, toy  # noqa: E402
from harness.data.preprocess import (  # noqa: E402
    PreprocessConfig,
    crop_mask,
    morton_order,
    neighbor_indices,
    point_features,
    preprocess,
    upsample_index,
    voxel_downsample,
    voxel_keys,
)
from harness.data.projections import PlaneSpec, cartesian_plane, cell_index  # noqa: E402
from harness.data.splits import load_split  # noqa: E402

SAMPLE = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "pandaset-sample"


def planes_for(split) -> tuple[PlaneSpec, ...]:
    lo, hi = split.crop_min, split.crop_max
    return (
        PlaneSpec("polar", (64, 1024)),
        cartesian_plane("xy", (250, 250), lo, hi),
        cartesian_plane("xz", (250, 12), lo, hi),
        cartesian_plane("yz", (250, 12), lo, hi),
        PlaneSpec("range", (64, 1024), fov_up=split.range_fov_up, fov_down=split.range_fov_down),
    )


def timed(fn, repeats: int):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return result, 1000 * statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    split = load_split("pandaset_small")
    scan = pandaset.read_scan(SAMPLE, "002", 0)
    planes = planes_for(split)
    r = args.repeats
    print(f"PandaSet sample frame 002/00: {len(scan)} Pandar64 points, one core, median of {r}")

    kept, t_vox = timed(lambda: voxel_downsample(scan.points, split.voxel_size), r)
    inside, t_crop = timed(
        lambda: kept[crop_mask(scan.points[kept], split.crop_min, split.crop_max)], r
    )
    ordered, t_order = timed(lambda: inside[morton_order(voxel_keys(scan.points[inside], 0.1))], r)
    xyz = scan.points[ordered]
    _, t_feat = timed(lambda: point_features(xyz, scan.intensity[ordered]), r)
    _, t_knn = timed(lambda: neighbor_indices(xyz, 16), r)
    tree, t_tree = timed(lambda: cKDTree(xyz, balanced_tree=False, compact_nodes=False), r)
    _, t_knn_scipy = timed(lambda: tree.query(xyz, k=17), r)
    plane_times = {p.kind: timed(lambda p=p: cell_index(xyz, p), r)[1] for p in planes}
    _, t_up = timed(lambda: upsample_index(tree, scan.points, ordered), r)
    _, t_knn_file_order = timed(
        lambda: cKDTree(scan.points[inside]).query(scan.points[inside], k=17), max(1, r // 2)
    )

    rows = [("voxelise (0.1 m)", t_vox), ("crop", t_crop), ("Morton order", t_order), ("features", t_feat),
            ("16-NN + self (pykdtree)", t_knn)]  # fmt: skip
    rows += [(f"cells: {kind}", t) for kind, t in plane_times.items()]
    rows += [("KD-tree build (upsampling)", t_tree), ("upsampling index (all points)", t_up)]
    for name, t in rows:
        print(f"  {name:<32} {t:8.1f} ms")
    print(f"  {'sum of steps':<32} {sum(t for _, t in rows):8.1f} ms  ({len(ordered)} points kept)")
    config = PreprocessConfig(split.voxel_size, split.crop_min, split.crop_max, planes)
    _, t_total = timed(lambda: preprocess(scan, config, with_upsample=True), r)
    print(f"  {'preprocess() end to end':<32} {t_total:8.1f} ms   (target: 300 ms)")
    print(f"  for comparison, cKDTree 17-NN on the same order: {t_tree + t_knn_scipy:.1f} ms "
          f"(build + query), in file order: {t_knn_file_order:.1f} ms")  # fmt: skip

    sensor = toy.Sensor()
    scene = toy.generate_scene(np.random.default_rng(0), -60, 100)
    _, t_toy = timed(
        lambda: toy.simulate_scan(scene, sensor, np.array([20.0, -2.0]), np.random.default_rng(1)),
        r,
    )
    _, t_scene = timed(lambda: toy.generate_scene(np.random.default_rng(0), -60, 100), r)
    print(f"toy LiDAR ({sensor.beams} beams x {sensor.azimuth_steps} steps): {t_toy:.1f} ms per scan, "
          f"{t_scene:.1f} ms per street")  # fmt: skip


if __name__ == "__main__":
    main()
