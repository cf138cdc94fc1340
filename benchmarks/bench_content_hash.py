"""What hashing the data's content costs a run: the data fingerprint of a split, cold and cached.

Run: python benchmarks/bench_content_hash.py [--split pandaset_002] [--root DIR] [--repeats 3]
Input: the real PandaSet frames of ../shared/data/pandaset-002 by default.

Prints, as medians over the repeats: the fingerprint of every part with an empty digest cache
(every file read and hashed: seconds, MB/s, seconds per GB), with a warm cache (one stat and one
SQLite lookup per file) and the raw SHA-256 rate of this machine on data in memory (what bounds
the cold case once files are in the page cache). The page cache is not dropped between repeats
(that needs root): the cold figure is the hashing cost, not the disk's.
"""

from __future__ import annotations

import argparse
import hashlib
import statistics
import tempfile
import time
from pathlib import Path

from harness.data.splits import load_split
from harness.run.identity import data_fingerprint

ROOT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "pandaset-002"


def _timed(function) -> tuple[float, object]:
    start = time.perf_counter()
    value = function()
    return time.perf_counter() - start, value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", default="pandaset_002")
    parser.add_argument("--root", type=Path, default=ROOT)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    split = load_split(args.split)
    parts = tuple(split.parts)
    cold, warm = [], []
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory() as cache:
            seconds, data = _timed(lambda: data_fingerprint(split, args.root, parts, Path(cache)))
            cold.append(seconds)
            warm.append(_timed(lambda: data_fingerprint(split, args.root, parts, Path(cache)))[0])
    total = sum(part["bytes"] for part in data.values())
    frames = sum(part["scans"] for part in data.values())
    block = bytes(64 << 20)
    raw = statistics.median(_timed(lambda: hashlib.sha256(block).digest())[0] for _ in range(3))
    raw_mb = len(block) / 1e6
    median_cold, median_warm = statistics.median(cold), statistics.median(warm)
    print(f"{args.split}: {frames} frames, {total / 1e6:.1f} MB over parts {', '.join(parts)}")
    print(f"cold cache: {median_cold:.3f} s ({total / 1e6 / median_cold:.0f} MB/s, "
          f"{median_cold / total * 1e9:.1f} s per GB)")  # fmt: skip
    print(f"warm cache: {median_warm * 1e3:.1f} ms ({median_warm / frames * 1e6:.0f} µs per frame)")
    print(f"SHA-256 in memory: {raw_mb / raw:.0f} MB/s ({raw / raw_mb * 1e3:.2f} s per GB)")


if __name__ == "__main__":
    main()
