"""`harness results`, `tables` and `report`: what the stored run records say."""

from __future__ import annotations

import sys
from pathlib import Path

from harness.atomic import replaced_folder
from harness.cli.common import add, resolved, results_folder, writable_out
from harness.errors import HarnessError
from harness.report.selection import check_choices


def _results(args) -> int:
    from harness.report.stats import (
        MAX_SEEDS,
        class_table,
        group_summary,
        pairwise,
        per_class_pairwise,
        runs_table,
    )

    formats = [f for f in ("environment", "json", "csv", "parquet") if getattr(args, f)]
    if args.power and formats:  # was silently dropped
        raise HarnessError(f"--power adds to the default tables; --{formats[0]} prints none")
    records = require_records(args.results)
    if args.environment:
        from harness.report.environment import environment_lines

        print("\n".join(environment_lines(records)))
        return 0
    table = runs_table(records)
    if args.csv:
        table.to_csv(sys.stdout, index=False)
        return 0
    if args.json:
        print(table.to_json(orient="records", indent=1))
        return 0
    if args.parquet:
        _write_parquet(table, args.parquet)
        print(f"wrote {len(table)} runs to {args.parquet}")
        return 0
    import pandas as pd

    with pd.option_context("display.width", 160, "display.max_columns", 20, "display.precision", 2):
        print("per method and split (mIoU as the tables print it, absent classes counting 0, %):")
        groups = group_summary(table).drop(columns=["runs"])
        late = table.groupby(["method", "split", "variant", "run_set"], sort=True)["unconverged"]
        groups["unconverged"] = late.sum().astype(int).to_numpy()  # the same sorted groups
        print(groups.to_string(index=False))
        pairs = pairwise(table)
        power = ["detectable_difference", "seeds_for_1"]
        if len(pairs):
            print("\nbetween methods, one Holm family over every pair below (the test named: "
                  "Welch with Hsu's df; Mann-Whitney shown beside):")  # fmt: skip
            shown = pairs if args.power else pairs.drop(columns=power)
            print(shown.to_string(index=False))
        if args.power and len(pairs):
            print(f"\npower: detectable_difference is the difference of mean mIoU the verdict's "
                  f"test finds with 80 % power at alpha/{len(pairs)} with these seeds and each side's "
                  f"spread; "
                  f"seeds_for_1 the seeds per method that would find 1 mIoU ({MAX_SEEDS + 1}: "
                  f"more than {MAX_SEEDS})")  # fmt: skip
        per_class = per_class_pairwise(class_table(records))
        if len(per_class):
            print("\nbetween methods, class by class (one Holm family over every row below):")
            print(per_class.to_string(index=False))
    return 0


def _load_records_reporting(results: Path) -> list[dict]:
    """Every readable record; corrupt ones are named on stderr and skipped (as one line each,
    printed by harness/cli/main.py)."""
    from harness.run.records import load_records

    return load_records(results_folder(results))


def require_records(results: Path) -> list[dict]:
    records = _load_records_reporting(results)
    if not records:
        raise HarnessError(
            f"{results}: no finished run records under runs/ (run `harness run` first)"
        )
    return records


def _tables(args) -> int:
    from harness.report.table_files import write_tables
    from harness.report.tables import load_reported

    best_of, delta = verdict_options(args)
    if args.check:
        return _check_reported(load_reported())
    if args.out is None:
        raise HarnessError("tables: --out FOLDER is needed (only --check writes nothing)")

    records = [] if args.reported else _load_records_reporting(args.results)
    if not args.reported and not records:
        raise HarnessError(
            f"{args.results}: no finished run records under runs/ (use --reported for the paper's numbers)"
        )
    from harness.run.bench import load_bench_records

    bench = [] if args.reported else load_bench_records(args.results)
    check_choices(args.choose, records + bench, args.results)
    writable_out(args.out, args.results)
    with replaced_folder(args.out) as staging:  # the previous set stays whole until the end
        written = write_tables(
            staging, records, load_reported(), reported_only=args.reported, bench_records=bench,
            choose=args.choose, best_of=best_of, delta=delta,
        )  # fmt: skip
    print(
        f"wrote {len(written)} files to {args.out} (compile all with: cd {args.out} && pdflatex tables.tex)"
    )
    return 0


def _check_reported(reported: dict) -> int:
    """Print every reported row the paper's own numbers contradict; exit 1 when there is one."""
    from harness.report.reported_check import WHAT, check

    findings = check(reported)
    for finding in findings:
        print(finding.line())
    print(f"{len(findings)} reported rows flagged ({WHAT})")
    return 1 if findings else 0


def add_verdict_flags(parser) -> None:
    """The reproduction table's N and equivalence margin (harness/report/stats.py)."""
    parser.add_argument(
        "--best-of", type=int, default=None, metavar="N",
        help="the reported rows are the best of N runs (default: the paper plan's best_of, 5)",
    )  # fmt: skip
    parser.add_argument(
        "--delta", type=float, default=1.0, metavar="MIOU",
        help="reproduced within ±MIOU points: the equivalence test's margin (default 1)",
    )  # fmt: skip


def verdict_options(args) -> tuple[int | None, float]:
    """--best-of and --delta, checked before anything is read or written: one line naming the
    flag (exit 2) for an N below 1 or a margin that is not above 0 (nan included)."""
    if args.best_of is not None and args.best_of < 1:
        raise HarnessError(f"--best-of {args.best_of}: must be at least 1 (the paper's N is 5)")
    if not 0 < args.delta < float("inf"):  # an infinite margin makes any two equivalent
        raise HarnessError(f"--delta {args.delta:g}: must be a finite number above 0 (mIoU points)")
    return args.best_of, args.delta


def _report(args) -> int:
    from harness.report.summary import write_report

    best_of, delta = verdict_options(args)
    if args.root is not None and not args.html:  # it would render nothing, silently
        raise HarnessError(f"--root {args.root}: read by --html's scan renders; add --html")
    records = require_records(args.results)
    from harness.run.bench import load_bench_records

    bench = load_bench_records(args.results)
    check_choices(args.choose, records + bench, args.results)
    writable_out(args.out, args.results)
    if args.keep_checkpoints:  # after the checks: a refused command writes nothing
        _keep_checkpoints(records)
    with replaced_folder(args.out) as staging:  # the previous report stays whole until the end
        written = write_report(staging, records, bench, args.choose, best_of, delta)
        summary = args.out / written.relative_to(staging)
        if args.html:
            index = args.out / _html(args, records, staging / "html").relative_to(staging)
    print(
        f"wrote the report to {summary} (tables in {args.out / 'tables'}, figures in {args.out / 'figures'})"
    )
    if args.html:
        print(f"wrote the HTML report to {index} (open it in a browser; it needs no network)")
    return 0


def _keep_checkpoints(records: list[dict]) -> None:
    """--keep-checkpoints: each run set's best run's weights into RESULTS/checkpoints."""
    from harness.report.selection import run_sets
    from harness.run.kept import keep_weights, weights_file
    from harness.run.records import checkpoint_file

    for run_set in run_sets(records):
        run = run_set.best_run()
        if not checkpoint_file(run).is_file():
            weights_file(run)  # kept already (fine), else refused with the recreate command
            continue
        path = keep_weights(run)  # a folder it cannot write is an error, not a silence
        print(f"kept {path} ({path.stat().st_size / 1e6:.2f} MB): {run_set.describe()}")


def _method_defaults(records: list[dict]) -> dict:
    """(method, split) -> the method's resolved default configuration for that split, None
    where the method or split is not installed here (a record from elsewhere)."""
    from harness.data.splits import load_split
    from harness.train.method import get_method, resolve_config

    defaults = {}
    for key in sorted({(r["method"], r["split"]) for r in records}):
        try:
            defaults[key] = resolve_config(get_method(key[0]), load_split(key[1]), []).to_dict()
        except HarnessError:
            defaults[key] = None
    return defaults


def _scan_renders(args, records: list[dict], folder) -> dict:
    """Run set digest -> its renders, or a note saying why it has none."""
    from harness.report.selection import run_sets
    from harness.run.kept import weights_file
    from harness.run.scan_renders import render_run

    if args.root is None:
        note = "renders need the data: rerun with --root DATA (the dataset the runs used)"
        return {s.digest: note for s in run_sets(records)}
    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    for index, run_set in enumerate(run_sets(records)):
        try:
            run = run_set.best_run()
            weights_file(run)  # refused, with the command that recreates it, where not stored
            # a part of real scans takes a while to predict: say which run set is rendering
            print(f"rendering scans of {run_set.describe()}", file=sys.stderr)
            out[run_set.digest] = render_run(
                run, args.root, folder, f"run-set-{index}", args.device
            )
        except HarnessError as exc:
            out[run_set.digest] = str(exc)
            print(f"no renders of {run_set.describe()}: {exc}", file=sys.stderr)
    return out


def _html(args, records: list[dict], folder: Path) -> Path:
    from harness.report.html import SCANS, write_html
    from harness.report.tables import load_reported

    renders = _scan_renders(args, records, folder / SCANS)
    return write_html(
        folder, records, load_reported(), args.choose, _method_defaults(records), renders
    )


def add_results(commands) -> None:
    results = commands.add_parser(
        "results",
        help="every stored run as one long table, summaries over seeds, tests between methods",
        description="Read every run record under RESULTS/runs. Without an option: per method and "
        "split the best of N (the paper's convention), mean ± std, median, min, max and a 95 % "
        "confidence interval of the mean; between methods Welch's t-test (Hsu's degrees of "
        "freedom), the exact Mann-Whitney U test (ties included), the probability of improvement "
        "and a verdict from Welch's p, Holm-adjusted over every pair printed ('inconclusive': "
        "the test could have found a difference and did not; 'not testable': one run on a side, "
        "or no spread), then the same class by class, one family over every row. "
        "docs/concepts.md explains the tests. The format options print the long table of runs "
        "instead.",
    )
    add(results, "results")
    results.add_argument(
        "--power", action="store_true",
        help="also print, per pair of methods, the smallest mIoU difference detectable at 80 %% "
        "power with the seeds at hand and the seeds per method needed to detect 1 mIoU at the "
        "pair's observed spread",
    )  # fmt: skip
    fmt = results.add_mutually_exclusive_group()
    fmt.add_argument("--json", action="store_true", help="the long table as JSON records")
    fmt.add_argument(
        "--environment",
        action="store_true",
        help="how the run sets' recorded environments differ (CPU, instruction set, numerics "
        "mode, threads, library builds): one row per run set and environment",
    )
    fmt.add_argument("--csv", action="store_true", help="the long table as CSV")
    fmt.add_argument(
        "--parquet",
        type=Path,
        metavar="FILE",
        help="write the long table as Parquet (needs pyarrow)",
    )
    results.set_defaults(func=_results)


PARQUET_MAGIC = b"PAR1"  # the first bytes of every Parquet file


def _write_parquet(table, path: Path) -> None:
    """The long table to `path` whole or not at all, replacing only an earlier Parquet file
    (or an empty one, a mktemp's): any other file there (a run's record.json, a user's notes)
    is refused, not overwritten. Through a symbolic link, the file it names is replaced."""
    import io

    from harness.atomic import write_bytes

    target = resolved(path, "--parquet")
    if target.exists() and not target.is_file():
        raise HarnessError(f"--parquet {path}: not a regular file (a folder, a device, a pipe)")
    if not target.parent.is_dir():
        raise HarnessError(f"--parquet {path}: there is no folder {target.parent}")
    if target.is_file() and target.stat().st_size:
        with target.open("rb") as existing:
            if existing.read(len(PARQUET_MAGIC)) != PARQUET_MAGIC:
                raise HarnessError(
                    f"--parquet {path}: exists and is not a Parquet file; not replaced "
                    "(name another file, or remove it)"
                )
    buffer = io.BytesIO()
    try:
        table.to_parquet(buffer, index=False)
    except ImportError as exc:
        raise HarnessError("--parquet needs pyarrow: pip install pyarrow") from exc
    try:
        write_bytes(target, buffer.getvalue())
    except HarnessError as exc:
        raise HarnessError(f"--parquet {exc}") from exc


def add_tables(commands) -> None:
    tables = commands.add_parser(
        "tables",
        help="regenerate the paper's LaTeX (and Markdown) tables from stored runs",
        description="Render Tab. 1 (val-semantickitti-sdata), Tab. 2 (pandaset-smalldata), Tab. 3-4 "
        "(test-semantickitti, test-pandaset), Tab. 5-7 and one table per split with runs, each as "
        ".tex and .md, plus the reproduction table and tables.tex that compiles them all. After each "
        "reported row the harness reruns (harness/report/experiments/paper.yaml) comes the harness's row "
        "from exactly one run set (best of N on validation; the -mean-std files give mean ± std); "
        "the note under each table names the run sets. With --reported, Tab. 1-4 from the "
        "paper's numbers alone.",
    )
    add(tables, "results")
    tables.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output folder, e.g. reports/tables (needed unless --check)",
    )
    tables.add_argument("--reported", action="store_true", help="only the paper's reported numbers")
    tables.add_argument(
        "--check", action="store_true",
        help="with --reported: list every reported row whose printed mIoU is not the mean of its "
        "printed cells (✗ = 0) within rounding, and every setup reported with two numbers; exit 1 "
        "if any (writes nothing)",
    )  # fmt: skip
    add(tables, "choose")
    add_verdict_flags(tables)
    tables.set_defaults(func=_tables)


def add_report(commands) -> None:
    report = commands.add_parser(
        "report", help="tables, figures and a Markdown summary of every stored run, in one folder"
    )
    add(report, "results")
    report.add_argument(
        "--out", type=Path, required=True, help="output folder, e.g. reports/latest"
    )
    add(report, "choose")
    add_verdict_flags(report)
    report.add_argument(
        "--html",
        action="store_true",
        help="also write OUT/html: a self-contained HTML report (index.html) with tables, "
        "provenance, per-class IoU, confusion matrices and, with --root, scan renders",
    )
    report.add_argument(
        "--root",
        type=Path,
        default=None,
        help="with --html: the dataset the runs used; each run set's best run then predicts "
        "its evaluation scans from its checkpoint for the scan renders (without it: none)",
    )
    report.add_argument(
        "--keep-checkpoints", action="store_true",
        help="first copy each run set's best run's model weights (without the optimiser state, "
        "with their SHA-256) to RESULTS/checkpoints, small enough to commit: --html --root then "
        "renders scans where the full checkpoints are absent (a fresh clone)",
    )  # fmt: skip
    add(report, "device")
    report.set_defaults(func=_report)
