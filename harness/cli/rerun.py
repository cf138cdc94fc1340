"""`harness rerun RECORD`: retrain one record and say whether it is reproduced."""

from __future__ import annotations

from pathlib import Path


def _rerun(args) -> int:
    from harness.errors import HarnessError
    from harness.run.rerun import rerun

    if not args.record.is_file():  # missing is not corrupt: say which
        what = "a folder, not a record.json" if args.record.is_dir() else "no such file"
        raise HarnessError(f"{args.record}: {what} (a record.json under RESULTS/runs/...)")
    _, comparison, folder = rerun(args.record, args.results, args.root, args.device)
    print("\n".join(comparison.lines()))
    print(f"the rerun's record: {folder}")
    return 0 if comparison.identical else 1


def add_rerun(commands) -> None:
    rerun = commands.add_parser(
        "rerun",
        help="retrain one run record from its own configuration, seed and data, and compare",
        description="Train RECORD's run again (its configuration, overrides, seed, repeat and data) "
        "into another results folder (a new temporary folder unless --results names one; never "
        "RECORD's own), then print: identical, or the confusion cells that differ per part with "
        "the mIoU change; the environment entries that differ (CPU, instruction set, numerics "
        "mode, threads, library builds); and the first epoch whose training loss parts. Exit "
        "status 0 when identical, 1 when not. The way to check a committed or published result.",
    )
    rerun.add_argument("record", type=Path, help="a record.json under RESULTS/runs/...")
    rerun.add_argument("--results", type=Path, default=None,
                       help="where the rerun's record goes (default: a new temporary folder)")  # fmt: skip
    rerun.add_argument("--root", type=Path, default=None,
                       help="the dataset folder, where it lies elsewhere than the record says")  # fmt: skip
    rerun.add_argument("--device", default=None, help="default: the record's device")
    rerun.set_defaults(func=_rerun)
