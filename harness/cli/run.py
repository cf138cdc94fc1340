"""`harness run`: train and evaluate a method on a split, one record per seed."""

from __future__ import annotations

import time
from pathlib import Path

from harness.cli.common import add, count


def print_outcome(o, held: str = "left alone") -> None:
    """One line per repeat, numbered from 1 as the progress line counts them (the record's
    `repeat` field counts from 0); `held` says what becomes of a repeat another process
    holds."""
    number = o.repeat + 1
    if o.status == "finished" and o.record is not None:
        from harness.report.convention import scores_miou

        classes = o.record["classes"]
        # one class set: every class of the split, absent ones counting 0 (docs/concepts.md)
        scores = ", ".join(
            f"{part} {scores_miou(p, classes):.1f}" for part, p in o.record["parts"].items()
        )
        print(
            f"repeat {number} (seed {o.seed}), variant {o.record['variant']}: "
            f"mIoU (absent classes counting 0) {scores} -> {o.folder}",
            flush=True,
        )
    elif o.status == "skipped":
        how = o.note or "already finished"
        print(f"repeat {number} (seed {o.seed}): {how}, kept as it is -> {o.folder}", flush=True)
    elif o.status == "busy":
        print(
            f"repeat {number} (seed {o.seed}): another process is running it, {held} -> {o.folder}"
            + (f" ({o.note})" if o.note else ""),
            flush=True,
        )


def print_waited_outcome(o) -> None:
    """print_outcome for tune and curve, which wait for the runs another process holds
    (harness/run/sharing.py) and report each again once it is freed."""
    from harness.run.sharing import BUSY_POLL_SECONDS

    every = f"every {BUSY_POLL_SECONDS:g} s"
    print_outcome(o, held=f"waited for ({every}; Ctrl-C stops the wait, finished runs stay)")


class Progress:
    """After each repeat: "repeat 3/5, seed S, ~40 s left", numbered as the repeat's own line
    (side by side they end in any order), the time left being the mean time between the
    repeats trained so far times those still to come (skipped ones take no time)."""

    def __init__(self, repeats: int):
        self.repeats, self.done, self.trained = repeats, 0, []
        self.started = time.monotonic()

    def __call__(self, outcome) -> None:
        now = time.monotonic()
        if outcome.status == "finished":
            self.trained.append(now - self.started)
        self.started, self.done = now, self.done + 1
        print_outcome(outcome)
        left = self.repeats - self.done
        mean = sum(self.trained) / len(self.trained) if self.trained else 0.0
        eta = f", ~{mean * left:.0f} s left" if left and self.trained else ""
        number = outcome.repeat + 1
        print(f"repeat {number}/{self.repeats}, seed {outcome.seed}{eta}", flush=True)


def run_set_summary(records: list[dict]) -> str:
    """The closing line over every seed the results hold of one run set: the tables' mIoU on
    validation, mean ± std, best (its seed), median."""
    from harness.report.convention import TABLE_MIOU
    from harness.report.stats import group_summary, runs_table

    table = runs_table(records)
    (row,) = group_summary(table).to_dict("records")
    best_seed = int(table.loc[table[TABLE_MIOU].idxmax(), "seed"])
    spread = f"{row['mean']:.1f} ± {row['std']:.1f}" if row["n"] > 1 else f"{row['mean']:.1f}"
    return (
        f"run set {row['method']}/{row['split']}/{row['variant']} [{row['run_set'][:12]}], "
        f"{row['n']} seed{'s' if row['n'] > 1 else ''}: mIoU (validation, absent classes "
        f"counting 0) mean ± std {spread}, best {row['best']:.1f} (seed {best_seed}), "
        f"median {row['median']:.1f}"
    )


def print_summary(results: Path, outcomes) -> None:
    """run_set_summary of each run set the repeats ran in (its folder), over all its seeds."""
    from harness.run.records import load_records

    folders = {o.folder.parent.resolve() for o in outcomes if o.status != "busy"}
    if not folders:
        return
    records = load_records(results)
    for folder in sorted(folders):
        own = [r for r in records if Path(r["record_path"]).parent.parent.resolve() == folder]
        if own:
            print(run_set_summary(own), flush=True)


def _run(args) -> int:
    from harness.budget import parse_budget
    from harness.run.runner import RunRequest, run_repeats

    request = RunRequest(
        method=args.method, split=args.split, root=args.root, results=args.results,
        repeats=args.repeats, base_seed=args.seed, overrides=args.set, device=args.device,
        progress=not args.quiet, track=args.track, track_uri=args.track_uri, eval_part=args.eval_part,
        variant=args.variant, budget=parse_budget(args.budget) if args.budget else None,
        tuning=args.tuning,
    )  # fmt: skip
    _check_flags_apply(args)
    if args.jobs > 1:
        _check_side_by_side(args)
    if args.launcher == "submitit" or args.processes > 1:
        _check_before_launch(request)
    if args.launcher == "submitit":
        from harness.run.launch import submit_repeats

        minutes = args.slurm_minutes or SLURM_MINUTES
        jobs = submit_repeats(request, partition=args.slurm_partition, timeout_min=minutes,
                              gpus=1 if args.device.startswith("cuda") else 0)  # fmt: skip
        print(
            f"submitted {len(jobs)} repeats as a job array: {', '.join(str(j.job_id) for j in jobs)}"
        )
        if args.wait:
            for job in jobs:
                job.result()
            print("all repeats finished")
        return 0
    if args.processes > 1:
        from harness.run.launch import spawn_local
        from harness.run.records import load_records

        spawn_local(request, args.processes)
        done = [
            r
            for r in load_records(args.results)
            if r["method"] == args.method and r["split"] == args.split
        ]
        print(f"{len(done)} finished runs of {args.method} on {args.split} in {args.results}")
        return 0
    if args.jobs > 1:
        from harness.run.side_by_side import run_side_by_side

        outcomes = run_side_by_side(request, args.jobs, on_outcome=Progress(args.repeats))
    else:  # joins torchrun's process group first
        outcomes = run_repeats(request, on_outcome=Progress(args.repeats))
    print_summary(args.results, outcomes)
    return 0


SLURM_MINUTES = 24 * 60  # a task's time limit unless --slurm-minutes says


def refuse_slurm_flags_without_submitit(args, more: dict[str, bool] | None = None) -> None:
    """--slurm-partition, --slurm-minutes (and `more`, flag name -> given) refused in one
    line without --launcher submitit, which alone reads them: a job's time limit that would
    not happen."""
    from harness.errors import HarnessError

    given = {"--slurm-partition": args.slurm_partition is not None,
             "--slurm-minutes": args.slurm_minutes is not None, **(more or {})}  # fmt: skip
    for flag in (f for f, on in given.items() if on and args.launcher != "submitit"):
        raise HarnessError(f"{flag} applies to --launcher submitit only: add it, or drop {flag}")


def _check_flags_apply(args) -> None:
    """A flag that the rest of the command would ignore is refused in one line: the user
    meant something by it (a tracking server) that would not happen."""
    from harness.errors import HarnessError

    refuse_slurm_flags_without_submitit(args, {"--wait": args.wait})
    if args.track_uri is not None and args.track not in ("mlflow", "wandb"):
        raise HarnessError(
            f"--track-uri {args.track_uri}: names --track mlflow's store or --track wandb's "
            f"project, and the run tracks {'nothing' if args.track is None else 'to ' + args.track}"
        )


def _check_before_launch(request) -> None:
    """The settings' refusals of a plain `harness run`, here where the repeats run elsewhere
    (a job array, spawned ranks): there a bad value surfaced as a traceback in a job's log,
    after the queue, or in every rank. Nothing here reads the data, which may lie only where
    the jobs run: the data, and a budget (resolved on the training part's scans), are checked
    there."""
    import dataclasses

    from harness.data.splits import load_split
    from harness.run.preflight import check_request
    from harness.run.tuning import tuned
    from harness.train.method import get_method, resolve_config

    chosen, _ = tuned(request)
    settings = dataclasses.replace(request, tuning_assignments=tuple(chosen)).applied_overrides()
    method, split = get_method(request.method), load_split(request.split)
    check_request(
        split, resolve_config(method, split, settings, request.variant), request.eval_part
    )


def _check_side_by_side(args) -> None:
    """--jobs N beside another launcher is refused in one line, before any work: it runs
    whole repeats side by side on this machine's CPU, which none of them do. A note says
    where the processes' threads outnumber the cores."""
    import os
    import sys

    from harness import numerics
    from harness.errors import HarnessError

    other = (
        "--processes" if args.processes > 1
        else "--launcher submitit" if args.launcher != "local"
        else "torchrun" if "WORLD_SIZE" in os.environ
        else f"--device {args.device}" if args.device != "cpu"
        else None
    )  # fmt: skip
    if other is not None:
        raise HarnessError(
            f"--jobs {args.jobs} runs repeats side by side on this machine's CPU, not with "
            f"{other}: give one or the other"
        )
    affinity = getattr(os, "sched_getaffinity", None)
    cores = len(affinity(0)) if affinity else os.cpu_count() or 1
    portable = numerics.requested_mode() == numerics.PORTABLE
    threads = numerics.PORTABLE_THREADS if portable else cores
    if (jobs := min(args.jobs, args.repeats)) * threads > cores:
        print(
            f"harness: note: --jobs {args.jobs}: {jobs} processes of {threads} threads share "
            f"{cores} cores, which gains little over one repeat after the other "
            "(docs/performance.md, Repeats side by side)",
            file=sys.stderr,
        )


def add_run(commands) -> None:
    from harness.run.tracking import SINKS  # the one list of sinks (the runner makes them)

    run = commands.add_parser(
        "run",
        help="train and evaluate a method on a split, several seeds, storing a record per run",
        description="Train and evaluate METHOD on SPLIT REPEATS times. Repeat r uses the seed derived "
        "from (--seed, method, split, r). Each finished run is stored as "
        "RESULTS/runs/METHOD/SPLIT/VARIANT-DIGEST/seed-SEED/record.json, DIGEST covering the "
        "configuration, the split's content and a fingerprint of the data; finished runs are "
        "skipped, an interrupted run resumes from its last checkpoint. Every labelled part but "
        "train is scored with the same weights; checkpoints are selected on val only. Under "
        "torchrun, each process trains its share of every batch.",
    )
    add(run, "method")
    add(run, "split")
    run.add_argument(
        "--repeats", type=count(1), default=1, help="number of seeds to run (default 1)"
    )
    run.add_argument(
        "--root", type=Path, default=None,
        help="dataset root; a toy split without it is generated into the user cache on first use",
    )  # fmt: skip
    add(run, "results")
    run.add_argument(
        "--seed", type=int, default=0, help="base seed the repeat seeds derive from (default 0)"
    )
    add(run, "variant")
    add(run, "set")
    add(run, "budget", "tuning")
    add(run, "device")
    run.add_argument(
        "--eval-part", default="val",
        help="a part the run must score (default val); every labelled part is scored and stored "
        "anyway, and an unlabelled one is refused (predict it with `harness export`)",
    )  # fmt: skip
    run.add_argument(
        "--track", choices=list(SINKS), default=None,
        help="also log each finished run to MLflow (nested runs; SQLite store in the results folder), "
        "TensorBoard (event files in the run folder; both need the 'tracking' extra) or W&B "
        "(runs grouped by run set in RESULTS/wandb, offline unless WANDB_MODE is set; the 'wandb' extra)",
    )  # fmt: skip
    run.add_argument(
        "--launcher", choices=["local", "submitit"], default="local",
        help="local: repeats one after the other here; submitit: one SLURM job-array task per repeat "
        "(submitit's local executor where SLURM is absent); needs the 'slurm' extra",
    )  # fmt: skip
    run.add_argument(
        "--slurm-partition", default=None, help="SLURM partition for --launcher submitit"
    )
    run.add_argument(
        "--slurm-minutes",
        type=count(1),
        default=None,
        help=f"time limit per task for --launcher submitit (default {SLURM_MINUTES})",
    )
    run.add_argument(
        "--wait", action="store_true", help="with --launcher submitit: wait for every task"
    )
    run.add_argument(
        "--track-uri",
        default=None,
        help="MLflow tracking URI (default: sqlite in the results folder); with --track wandb, the W&B project (default harness)",
    )
    run.add_argument(
        "--processes", type=count(1), default=1,
        help="data-parallel processes on this machine (one per GPU with --device cuda; gloo on the CPU)",
    )  # fmt: skip
    run.add_argument(
        "--jobs", type=count(1), default=1,
        help="repeats trained at once on the CPU, each in a process of its own with the threads it "
        "would have alone (default 1): the same records as one after the other, a line per repeat "
        "as it ends, no progress bars; for a machine whose cores hold every process's threads (2 "
        "each in the portable numerics); on 2 cores, two took 0.7-0.93 of the time",
    )  # fmt: skip
    run.add_argument("--quiet", action="store_true", help="no progress bars or per-epoch lines")
    run.set_defaults(func=_run)
