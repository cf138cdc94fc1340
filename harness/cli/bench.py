"""`harness bench`: inference milliseconds per scan (Tab. 7)."""

from __future__ import annotations

from pathlib import Path

from harness.cli.common import add, count


def _bench(args) -> int:
    from harness.run.bench import run_bench
    from harness.run.runner import RunRequest

    request = RunRequest(
        method=args.method, split=args.split, root=args.root, results=args.results,
        overrides=args.set, device=args.device, progress=not args.quiet, variant=args.variant,
    )  # fmt: skip
    record = run_bench(request, scans=args.scans, warmup=args.warmup)
    print(
        f"{record['method']} on {record['split']} ({record['environment']['device']}): model "
        f"{record['model_ms_median']:.1f} ms, preprocessing {record['preprocess_ms_median']:.1f} ms per scan "
        f"(median of {record['scans']} scans, {record['points_median']:.0f} points) -> {record['record_path']}"
    )
    return 0


def add_bench(commands) -> None:
    bench = commands.add_parser(
        "bench",
        help="inference milliseconds per scan (Tab. 7), preprocessing and model timed apart",
        description="Time the model (batch of one, eval mode) and the preprocessing on the scans of "
        "the validation part, after warm-up; the medians are stored under RESULTS/bench and "
        "rendered into Tab. 7 by harness tables.",
    )
    add(bench, "method")
    add(bench, "split")
    bench.add_argument(
        "--root", type=Path, default=None, help="dataset root (a toy split is generated if omitted)"
    )
    add(bench, "results")
    add(bench, "device")
    bench.add_argument("--scans", type=count(1), default=50, help="timed scans (default 50)")
    bench.add_argument(
        "--warmup", type=count(0), default=5, help="untimed warm-up scans (default 5)"
    )
    add(bench, "variant")
    add(bench, "set")
    add(bench, "quiet")
    bench.set_defaults(func=_bench)
