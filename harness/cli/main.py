"""The `harness` command: assembles the command groups' parsers, dispatches, maps errors.

Each command group (harness/cli/<group>.py) adds its own subparser and handler. Handlers
import the layer they call inside the function, so that `harness --help` and a usage
error never pay for importing torch.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings

from harness import __version__, numerics
from harness.allocator import retain_freed_memory
from harness.cli import bench, curve, data, export, methods, report, reproduce, rerun, run, splits
from harness.cli import tune as tuning
from harness.errors import DataWarning, HarnessError, SkippedRecord

# In the order `harness --help` lists them.
COMMANDS = (
    splits.add_splits, run.add_run, report.add_results, bench.add_bench, export.add_export,
    report.add_tables, report.add_report, reproduce.add_reproduce, rerun.add_rerun, curve.add_curve,
    tuning.add_tune,
    methods.add_methods, data.add_data,
)  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="harness",
        description="Reproducibility benchmark harness for LiDAR semantic segmentation with little "
        "training data: 3PNet, WaffleIron, WaffleAndRange, FRNet, CENet, Cylinder3D and 2DPASS* "
        "under one protocol.",
    )
    parser.add_argument("--version", action="version", version=f"harness {__version__}")
    parser.add_argument(
        "--numerics",
        choices=numerics.MODES,
        default=None,
        help="portable (default; also HARNESS_NUMERICS): CPU kernels pinned at AVX2, MKL's "
        f"reproducible branch, oneDNN off, {numerics.PORTABLE_THREADS} compute threads, so a "
        "run gives the same numbers on any x86-64 CPU with AVX2; native: this CPU's fastest "
        "kernels (the record and the run-set digest say so). See docs/concepts.md",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add_command in COMMANDS:
        add_command(commands)
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A skipped record or a data warning as one line naming its file; other warnings as
    Python prints them."""
    if issubclass(category, SkippedRecord):
        print(f"harness: {message}", file=sys.stderr)
    elif issubclass(category, DataWarning):
        print(f"harness: warning: {message}", file=sys.stderr)
    else:
        sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    retain_freed_memory()
    try:
        # Before any handler imports torch or numba: they read these variables once.
        numerics.pin_environment(args.numerics)
        with warnings.catch_warnings():
            # once per record and command (reproduce --list reads the records twice)
            warnings.filterwarnings("default", category=SkippedRecord)
            warnings.filterwarnings("default", category=DataWarning)
            warnings.showwarning = _show_warning
            return args.func(args)
    except HarnessError as exc:
        print(f"harness: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("harness: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader went away (`harness results | head -1`): end quietly as Unix tools do;
        # stdout points at /dev/null so the interpreter's last flush cannot fail again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141  # 128 + SIGPIPE, what a shell reports for a tool the pipe ended
