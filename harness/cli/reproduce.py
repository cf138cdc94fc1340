"""`harness reproduce`: run what a table of the experiment plan is missing, then render it."""

from __future__ import annotations

from pathlib import Path

from harness.cli.common import add, count, results_folder, writable_out
from harness.cli.report import add_verdict_flags, verdict_options
from harness.cli.run import SLURM_MINUTES, print_outcome, refuse_slurm_flags_without_submitit
from harness.report.selection import check_choices


def _reproduce(args) -> int:
    from harness.report.plan import plan_table
    from harness.run.reproduce import reproduce, status_lines

    results_folder(args.results)
    if args.list or args.table is None:
        from harness.run.bench import load_bench_records
        from harness.run.records import load_records
        from harness.variants import known_variants

        found = []  # no results folder yet: nothing run, nothing to choose
        if args.results.is_dir():
            found = load_records(args.results) + load_bench_records(args.results)
        check_choices(args.choose, found, args.results)
        print("\n".join(status_lines(args.results, args.choose)))
        print("\nvariants (harness/variants.yaml):")
        for variant in known_variants().values():
            print(f"  {variant.name:<20} {' '.join(variant.overrides)}: {variant.description}")
        return 0
    from harness.budget import parse_budget

    best_of, delta = verdict_options(args)  # checked before anything is made
    refuse_slurm_flags_without_submitit(args)
    budget = parse_budget(args.budget) if args.budget else None
    plan_table(args.table)  # an unknown table is refused before any folder is made
    # checked before training: a refusal after hours of it would come too late
    out = writable_out(args.out or Path("reports") / f"reproduce-{args.table}", args.results)
    slurm = {"partition": args.slurm_partition, "timeout_min": args.slurm_minutes or SLURM_MINUTES,
             "gpus": 1 if args.device.startswith("cuda") else 0}  # fmt: skip
    written = reproduce(
        args.table, args.root, args.results, out, repeats=args.repeats, device=args.device,
        progress=not args.quiet, on_outcome=print_outcome, launcher=args.launcher, slurm=slurm,
        choose=args.choose, allow_dirty=args.allow_dirty, best_of=best_of, delta=delta,
        budget=budget, tuning=args.tuning,
    )  # fmt: skip
    print(
        f"wrote {len(written)} files to {out} (the {args.table} table and reproduction.md among them)"
    )
    return 0


def add_reproduce(commands) -> None:
    reproduce = commands.add_parser(
        "reproduce",
        help="run whatever a table of the experiment plan is missing, then render the tables",
        description="The plans (harness/report/experiments/paper.yaml, toy.yaml) give, for every table row "
        "the harness can rerun, the method, split and variant. `harness reproduce TABLE` runs the "
        "missing seeds of each row (finished runs are skipped), or benches them for Tab. 7, and "
        "renders every table into OUT, the reproduction table among them (paper vs harness, "
        "verdict). `harness reproduce --list` prints the plans, what is done and the variants.",
    )
    reproduce.add_argument(
        "table", nargs="?", help="a plan table, e.g. val-semantickitti-sdata or toy"
    )
    reproduce.add_argument("--list", action="store_true", help="print the plans and what is done")
    reproduce.add_argument(
        "--root", type=Path, default=None, help="dataset root (a toy split is generated if omitted)"
    )
    add(reproduce, "results", "device", "quiet", "choose", "budget", "tuning")
    add_verdict_flags(reproduce)
    reproduce.add_argument(
        "--repeats",
        type=count(1),
        default=None,
        help="seeds per row (default: the plan's, 5 for the paper)",
    )
    reproduce.add_argument(
        "--out", type=Path, default=None, help="output folder (default reports/reproduce-TABLE)"
    )
    reproduce.add_argument(
        "--launcher", choices=["local", "submitit"], default="local",
        help="local: one run after the other here; submitit: one SLURM job-array task per seed, waited for",
    )  # fmt: skip
    reproduce.add_argument(
        "--allow-dirty", action="store_true",
        help="run from a checkout with uncommitted changes (refused otherwise); every record says so",
    )  # fmt: skip
    reproduce.add_argument("--slurm-partition", default=None, help="SLURM partition for submitit")
    reproduce.add_argument(
        "--slurm-minutes",
        type=count(1),
        default=None,
        help=f"time limit per task for --launcher submitit (default {SLURM_MINUTES})",
    )
    reproduce.set_defaults(func=_reproduce)
