"""Forward and forward+backward time and peak memory per method, ours and the official.

Run: python benchmarks/bench_models.py [--depth 10] [--channels 64] [--device cpu|cuda]
Input: the real PandaSet sample frame from ../shared/data, preprocessed as at evaluation
(about 71 k points after voxelisation), batch of one, the paper's five planes. The
official models are measured when HARNESS_OFFICIAL_3PNET / _WAFFLEIRON / _WAFFLEANDRANGE
point at checkouts. Each measurement runs in its own process; memory is the peak
resident set size above the one before the first forward (CPU) or torch's peak
allocation (CUDA). Times are the fastest of --repeats runs after one warm-up.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

SAMPLE = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "pandaset-sample"


def _rss_mb() -> float:
    with open("/proc/self/statm") as handle:
        return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def measure(
    method_name: str, impl: str, depth: int, channels: int, device_name: str, repeats: int
) -> dict:
    import torch

    from harness.batch import collate
    from harness.data import pandaset
    from harness.method import get_method, resolve_config
    from harness.preprocess import preprocess
    from harness.splits import load_split

    split = load_split("pandaset_small")
    method = get_method(method_name)
    config = resolve_config(method, split, [f"model.depth={depth}", f"model.channels={channels}"])
    sample = preprocess(
        pandaset.read_scan(SAMPLE, "002", 0), method.preprocess_config(config, split)
    )
    device = torch.device(device_name)
    batch = collate([sample]).to(device)
    torch.manual_seed(0)
    if impl == "official":
        from methods.official import build_official_model, checkout_for

        model = build_official_model(method_name, checkout_for(method_name), config, split)
    else:
        model = method.build_model(config, split)
    model = model.to(device)
    args = (batch.features, batch.cells, batch.occupied, batch.neighbors)

    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize()

    def forward():
        model.eval()
        with torch.no_grad():
            model(*args)

    def forward_backward():
        model.train()
        model.zero_grad(set_to_none=True)
        model(*args).float().mean().backward()

    results = {"method": method_name, "impl": impl, "points": len(sample)}
    for name, fn in (("forward", forward), ("forward_backward", forward_backward)):
        base = _rss_mb()
        if device.type == "cuda":
            torch.cuda.reset_peak_memory_stats()
            base_cuda = torch.cuda.memory_allocated()
        fn()
        sync()
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            fn()
            sync()
            times.append(time.perf_counter() - start)
        results[f"{name}_ms"] = 1000 * min(times)  # the least disturbed run
        if device.type == "cuda":
            results[f"{name}_peak_mb"] = (torch.cuda.max_memory_allocated() - base_cuda) / 2**20
        else:
            results[f"{name}_peak_mb"] = (
                resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - base
            )
    return results


def interleaved(
    method_name: str, depth: int, channels: int, device_name: str, rounds: int = 4
) -> dict:
    """Ours and the official model in one process, measured in alternation with DropPath
    off (no random branch drops): the fairest time ratio on a noisy machine."""
    import torch

    from harness.batch import collate
    from harness.data import pandaset
    from harness.method import get_method, resolve_config
    from harness.preprocess import preprocess
    from harness.splits import load_split
    from methods.official import build_official_model, checkout_for

    split, method = load_split("pandaset_small"), get_method(method_name)
    overrides = [f"model.depth={depth}", f"model.channels={channels}", "model.drop_path=0.0"]
    config = resolve_config(method, split, overrides)
    sample = preprocess(
        pandaset.read_scan(SAMPLE, "002", 0), method.preprocess_config(config, split)
    )
    device = torch.device(device_name)
    batch = collate([sample]).to(device)
    args = (batch.features, batch.cells, batch.occupied, batch.neighbors)
    torch.manual_seed(0)
    models = {
        "ours": method.build_model(config, split).to(device).train(),
        "official": build_official_model(method_name, checkout_for(method_name), config, split)
        .to(device)
        .train(),
    }
    best = {name: float("inf") for name in models}
    for round_ in range(rounds + 1):
        for name, model in models.items():
            start = time.perf_counter()
            model.zero_grad(set_to_none=True)
            model(*args).float().mean().backward()
            if device.type == "cuda":
                torch.cuda.synchronize()
            if round_:  # the first round warms up
                best[name] = min(best[name], time.perf_counter() - start)
    return {
        "method": method_name,
        "ours_ms": 1000 * best["ours"],
        "official_ms": 1000 * best["official"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--depth", type=int, default=10)
    parser.add_argument("--channels", type=int, default=64)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--one", nargs=2, metavar=("METHOD", "IMPL"), help=argparse.SUPPRESS)
    parser.add_argument("--interleaved", metavar="METHOD", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(measure(*args.one, args.depth, args.channels, args.device, args.repeats)))
        return
    if args.interleaved:
        print(json.dumps(interleaved(args.interleaved, args.depth, args.channels, args.device)))
        return
    envs = {"3pnet": "HARNESS_OFFICIAL_3PNET", "waffleiron": "HARNESS_OFFICIAL_WAFFLEIRON",
            "waffleandrange": "HARNESS_OFFICIAL_WAFFLEANDRANGE"}  # fmt: skip
    rows = []
    for method, env in envs.items():
        for impl in ("ours", "official") if os.environ.get(env) else ("ours",):
            command = [sys.executable, __file__, "--one", method, impl, "--depth", str(args.depth),
                       "--channels", str(args.channels), "--device", args.device, "--repeats", str(args.repeats)]  # fmt: skip
            done = subprocess.run(command, capture_output=True, text=True, check=True)
            rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
    print(
        f"L = {args.depth}, C = {args.channels}, device {args.device}, PandaSet sample frame, batch 1"
    )
    print(
        f"{'method':<16}{'impl':<10}{'points':>8}{'fwd ms':>10}{'fwd MB':>9}{'fwd+bwd ms':>12}{'fwd+bwd MB':>12}"
    )
    for r in rows:
        print(f"{r['method']:<16}{r['impl']:<10}{r['points']:>8}{r['forward_ms']:>10.1f}{r['forward_peak_mb']:>9.0f}"
              f"{r['forward_backward_ms']:>12.1f}{r['forward_backward_peak_mb']:>12.0f}")  # fmt: skip
    by = {(r["method"], r["impl"]): r for r in rows}
    for method in envs:
        if (method, "official") in by:
            command = [sys.executable, __file__, "--interleaved", method, "--depth", str(args.depth),
                       "--channels", str(args.channels), "--device", args.device]  # fmt: skip
            done = json.loads(
                subprocess.run(command, capture_output=True, text=True, check=True)
                .stdout.strip()
                .splitlines()[-1]
            )
            print(
                f"{method}: interleaved forward+backward, DropPath off: ours {done['ours_ms']:.0f} ms, "
                f"official {done['official_ms']:.0f} ms, ratio {done['ours_ms'] / done['official_ms']:.2f}"
            )
            ours, theirs = by[(method, "ours")], by[(method, "official")]
            print(f"{method}: time ratio ours/official forward {ours['forward_ms'] / theirs['forward_ms']:.2f}, "
                  f"forward+backward {ours['forward_backward_ms'] / theirs['forward_backward_ms']:.2f}; "
                  f"peak memory ratio {ours['forward_backward_peak_mb'] / max(theirs['forward_backward_peak_mb'], 1):.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
