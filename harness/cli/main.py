"""The `harness` command: parses arguments, calls one library function, prints the result."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from harness import __version__
from harness.data.readers import known_datasets
from harness.errors import HarnessError

SET_HELP = (
    "override one configuration value, e.g. optim.lr=0.001 or model.planes=xy,xz,yz; repeatable. "
    "Sections: model, data, optim, train, augment, eval, external (see `harness methods show`)"
)


def _count(low: int):
    """An argparse type: a whole number of at least `low` (argparse names the flag)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be at least {low}, got {value}")
        return value

    return parse


def _writable_out(folder: Path) -> Path:
    from harness.run.records import ensure_writable

    ensure_writable(folder, "--out folder")
    return folder


def _splits_list(args) -> int:
    from harness.data.splits import known_splits, load_split

    for name in known_splits():
        split = load_split(name)
        print(f"{name:<20} {split.dataset:<14} {split.description}")
    return 0


def _splits_show(args) -> int:
    from harness.data.splits import load_split

    split = load_split(args.name)
    if args.json:
        print(json.dumps(_split_dict(split), indent=2))
        return 0
    print(f"{split.name} ({split.dataset}) — {split.source}")
    print(f"  {split.description}")
    for part in split.parts.values():
        scans = f"{part.scans} scans" if part.scans is not None else "scan count not given"
        labelled = "" if part.labelled else ", unlabelled"
        frames = f" (frames {_shorten(list(part.frames))})" if part.frames is not None else ""
        print(f"  {part.name:<6} {scans}{labelled}: {' '.join(part.sequences)}{frames}")
    print(f"  classes ({len(split.classes)}): {', '.join(split.classes)}")
    print(
        f"  crop box: {split.crop_min} .. {split.crop_max} m (strictly inside); voxel {split.voxel_size} m"
    )
    print(f"  range image field of view: {split.range_fov_up}° .. {split.range_fov_down}°")
    for note in split.notes:
        print(f"  note: {note}")
    return 0


def _split_dict(split) -> dict:
    from dataclasses import asdict

    data = asdict(split)
    data["parts"] = {k: asdict(v) for k, v in split.parts.items()}
    return data


def _splits_check(args) -> int:
    from harness.data.inventory import check_split
    from harness.data.splits import load_split

    split = load_split(args.name)
    laser_root = str(args.laser_root) if args.laser_root else None
    report = check_split(split, args.root, progress=not args.quiet, laser_root=laser_root)
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
        return 0 if report.ok else 1
    print(f"split {split.name} at {args.root}")
    for part in report.parts:
        expected = f" (expected {part.expected_scans})" if part.expected_scans is not None else ""
        print(f"  {part.part:<6} {part.scans} scans{expected} — {'ok' if part.ok else 'PROBLEMS'}")
        for seq in part.sequences:
            if seq.problem:
                print(f"    {seq.sequence}: {seq.problem}")
                continue
            print(f"    {seq.sequence}: {seq.scans} scans, {seq.labels} label files")
            if seq.missing_labels:
                print(f"      scans without labels: {_shorten(seq.missing_labels)}")
            if seq.unexpected_labels:
                print(f"      label files without a scan: {_shorten(seq.unexpected_labels)}")
            for problem in seq.bad_scans[:8]:
                print(f"      refused: {problem}")
            if len(seq.bad_scans) > 8:
                print(f"      ... {len(seq.bad_scans)} refused scans in all")
    absent = ", ".join(report.absent_from_train) or "none"
    print(f"  classes absent from the training part: {absent}")
    for note in split.notes:
        print(f"  note: {note}")
    return 0 if report.ok else 1


def _shorten(items: list[str], limit: int = 8) -> str:
    return " ".join(items[:limit]) + (f" ... ({len(items)} in all)" if len(items) > limit else "")


def _make_toy(args) -> int:
    from harness.data.splits import load_split
    from harness.data.toy import make_toy, toy_config

    split = load_split(args.split)
    if split.toy is None:
        raise HarnessError(f"split {split.name} has no 'toy' section: it is not a simulated split")
    config = toy_config(
        split.toy, seed=args.seed, beams=args.beams, azimuth_steps=args.azimuth_steps,
        fov_up=args.fov_up, fov_down=args.fov_down,
    )  # fmt: skip
    make_toy(args.out, config, progress=not args.quiet)
    scans = sum(s.scans for s in config.sequences)
    print(f"wrote {scans} toy scans (seed {config.seed}) in SemanticKITTI format to {args.out}")
    return 0


def _inspect(args) -> int:
    from harness.data.inventory import describe_scan
    from harness.data.readers import reader_for

    if not str(args.frame).isdigit():
        raise HarnessError(f"--frame {args.frame}: expected a frame number, e.g. 0 or 000123")
    reader = reader_for(args.dataset)
    scan = reader.read(args.root, args.sequence, args.frame, args.laser_root)
    info = describe_scan(scan, reader.label_map().class_names)
    if args.json:
        from harness import jsontext

        print(jsontext.dumps(info, indent=2))
        return 0
    print(f"{info['source']}: {info['points']} points")
    for axis, bounds in info["bounds"].items():
        if bounds:
            print(f"  {axis}: {bounds[0]:.2f} .. {bounds[1]:.2f} m")
    if "class_points" in info:
        print(f"  ignored points: {info['ignored_points']}")
        for name, n in info["class_points"].items():
            print(f"  {name:<16} {n}")
    else:
        print("  no labels")
    return 0


def _methods_list(args) -> int:
    from harness.train.method import get_method, known_methods

    broken = []
    for name in known_methods():
        try:
            print(f"{name:<18} {get_method(name).summary}")
        except HarnessError as exc:  # a broken plug-in: list the others, then name it
            broken.append(exc)
    for exc in broken:
        print(f"harness: error: {exc}", file=sys.stderr)
    return 2 if broken else 0


def _methods_show(args) -> int:
    from harness.data.splits import load_split
    from harness.train.method import get_method, resolve_config

    method, split = get_method(args.name), load_split(args.split)
    config = resolve_config(method, split, args.set)
    parameters = None
    if not method.runs_itself:
        parameters = sum(p.numel() for p in method.build_model(config, split).parameters())
    if args.json:
        print(
            json.dumps(
                {
                    "config": config.to_dict(),
                    "config_hash": config.digest(),
                    "parameters": parameters,
                },
                indent=2,
            )
        )
        return 0
    counted = "no model in the harness" if parameters is None else f"{parameters:,} parameters"
    print(f"{method.name} on {split.name}: {counted}, config {config.digest()}")
    for section, values in config.to_dict().items():
        if isinstance(values, dict):
            print(f"  {section}:")
            for key, value in values.items():
                print(f"    {key}: {value}")
    return 0


def _print_outcome(o) -> None:
    if o.status == "finished" and o.record is not None:
        scores = ", ".join(
            f"{part} {p['miou_all']:.1f} ({p['miou_present']:.1f} present)"
            for part, p in o.record["parts"].items()
        )
        print(
            f"repeat {o.repeat} (seed {o.seed}), variant {o.record['variant']}: "
            f"mIoU over all classes {scores} -> {o.folder}",
            flush=True,
        )
    elif o.status == "skipped":
        how = o.note or "already finished"
        print(f"repeat {o.repeat} (seed {o.seed}): {how}, kept as it is -> {o.folder}", flush=True)
    elif o.status == "busy":
        print(
            f"repeat {o.repeat} (seed {o.seed}): another process is running it, left alone -> {o.folder}"
            + (f" ({o.note})" if o.note else ""),
            flush=True,
        )


def _run(args) -> int:
    from harness.run.runner import RunRequest, init_distributed_from_env, run_repeats

    request = RunRequest(
        method=args.method, split=args.split, root=args.root, results=args.results,
        repeats=args.repeats, base_seed=args.seed, overrides=args.set, device=args.device,
        progress=not args.quiet, track=args.track, track_uri=args.track_uri, eval_part=args.eval_part,
        variant=args.variant,
    )  # fmt: skip
    if args.launcher == "submitit":
        from harness.run.launch import submit_repeats

        jobs = submit_repeats(request, partition=args.slurm_partition, timeout_min=args.slurm_minutes,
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
    init_distributed_from_env(args.device)
    run_repeats(request, on_outcome=_print_outcome)
    return 0


def _results(args) -> int:
    from harness.report.stats import group_summary, pairwise, runs_table

    records = _require_records(args.results)
    table = runs_table(records)
    if args.csv:
        table.to_csv(sys.stdout, index=False)
        return 0
    if args.json:
        print(table.to_json(orient="records", indent=1))
        return 0
    if args.parquet:
        try:
            table.to_parquet(args.parquet, index=False)
        except ImportError as exc:
            raise HarnessError("--parquet needs pyarrow: pip install pyarrow") from exc
        except OSError as exc:
            raise HarnessError(f"--parquet {args.parquet}: cannot be written ({exc})") from exc
        print(f"wrote {len(table)} runs to {args.parquet}")
        return 0
    import pandas as pd

    with pd.option_context("display.width", 160, "display.max_columns", 20, "display.precision", 2):
        print("per method and split (mIoU over all classes, %):")
        print(group_summary(table).drop(columns=["runs"]).to_string(index=False))
        pairs = pairwise(table)
        if len(pairs):
            print("\nbetween methods (Welch's t-test, exact Mann-Whitney U, P(improvement)):")
            print(pairs.to_string(index=False))
    return 0


def _load_records_reporting(results: Path) -> list[dict]:
    """Every readable record; corrupt ones are named on stderr and skipped."""
    import warnings

    from harness.run.records import load_records

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        records = load_records(results)
    for warning in caught:
        print(f"harness: {warning.message}", file=sys.stderr)
    return records


def _require_records(results: Path) -> list[dict]:
    records = _load_records_reporting(results)
    if not records:
        raise HarnessError(
            f"{results}: no finished run records under runs/ (run `harness run` first)"
        )
    return records


def _tables(args) -> int:
    from harness.report.table_files import write_tables
    from harness.report.tables import load_reported

    records = [] if args.reported else _load_records_reporting(args.results)
    if not args.reported and not records:
        raise HarnessError(
            f"{args.results}: no finished run records under runs/ (use --reported for the paper's numbers)"
        )
    from harness.run.bench import load_bench_records

    bench = [] if args.reported else load_bench_records(args.results)
    _writable_out(args.out)
    written = write_tables(
        args.out, records, load_reported(), reported_only=args.reported, bench_records=bench,
        choose=args.choose,
    )  # fmt: skip
    print(
        f"wrote {len(written)} files to {args.out} (compile all with: cd {args.out} && pdflatex tables.tex)"
    )
    return 0


def _report(args) -> int:
    from harness.report.summary import write_report

    records = _require_records(args.results)
    from harness.run.bench import load_bench_records

    _writable_out(args.out)
    summary = write_report(args.out, records, load_bench_records(args.results), args.choose)
    print(
        f"wrote the report to {summary} (tables in {args.out / 'tables'}, figures in {args.out / 'figures'})"
    )
    return 0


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


def _export(args) -> int:
    from harness.run.export import export_predictions

    done = export_predictions(
        args.results, args.method, args.split, args.part, args.out, seed=args.seed,
        device_name=args.device, root=args.root, progress=not args.quiet,
        variant=args.variant, choose=args.choose,
    )  # fmt: skip
    print(
        f"exported {done['scans']} scans of run seed {done['seed']} ({done['run']}) to {args.out}; zip: {done['zip']}"
    )
    return 0


def _reproduce(args) -> int:
    from harness.run.reproduce import reproduce, status_lines

    if args.list or args.table is None:
        from harness.variants import known_variants

        print("\n".join(status_lines(args.results, args.choose)))
        print("\nvariants (harness/variants.yaml):")
        for variant in known_variants().values():
            print(f"  {variant.name:<20} {' '.join(variant.overrides)}: {variant.description}")
        return 0
    out = _writable_out(args.out or Path("reports") / f"reproduce-{args.table}")  # before training
    slurm = {"partition": args.slurm_partition, "timeout_min": args.slurm_minutes,
             "gpus": 1 if args.device.startswith("cuda") else 0}  # fmt: skip
    written = reproduce(
        args.table, args.root, args.results, out, repeats=args.repeats, device=args.device,
        progress=not args.quiet, on_outcome=_print_outcome, launcher=args.launcher, slurm=slurm,
        choose=args.choose,
    )  # fmt: skip
    print(
        f"wrote {len(written)} files to {out} (the {args.table} table and reproduction.md among them)"
    )
    return 0


COMMON_ARGUMENTS = {
    "method": (("--method",), {"required": True, "help": "method name (see `harness methods list`)"}),
    "split": (("--split",), {"required": True, "help": "split name (see `harness splits list`) or split YAML file"}),
    "results": (("--results",), {"type": Path, "default": Path("results"), "help": "results folder (default: results)"}),
    "device": (("--device",), {"default": "cpu", "help": "cpu, cuda or cuda:N (default cpu)"}),
    "set": (("--set",), {"action": "append", "default": [], "metavar": "KEY=VALUE", "help": SET_HELP}),
    "quiet": (("--quiet",), {"action": "store_true", "help": "no progress bars"}),
    "variant": (("--variant",), {"default": None, "metavar": "NAME", "help": "a named variant (harness/variants.yaml; `harness reproduce --list` shows them): its overrides first, then --set; the name is recorded"}),
    "choose": (("--choose",), {"action": "append", "default": [], "metavar": "DIGEST", "help": "where several run sets fit one row, the one whose digest starts with DIGEST (repeatable; the error lists the candidates)"}),
}  # fmt: skip


def _add(parser: argparse.ArgumentParser, *names: str) -> None:
    for name in names:
        flags, options = COMMON_ARGUMENTS[name]
        parser.add_argument(*flags, **options)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="harness",
        description="Reproducibility benchmark harness for LiDAR semantic segmentation with little "
        "training data: 3PNet, WaffleIron and WaffleAndRange under one protocol.",
    )
    parser.add_argument("--version", action="version", version=f"harness {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    splits = commands.add_parser("splits", help="list, show and check the named splits")
    splits_cmd = splits.add_subparsers(dest="splits_command", required=True, metavar="ACTION")
    splits_cmd.add_parser("list", help="the bundled splits, one per line").set_defaults(
        func=_splits_list
    )
    show = splits_cmd.add_parser("show", help="sequences, classes, crop box and notes of one split")
    show.add_argument(
        "name", help="split name (see `harness splits list`) or path to a split YAML file"
    )
    show.add_argument("--json", action="store_true", help="print JSON")
    show.set_defaults(func=_splits_show)
    check = splits_cmd.add_parser(
        "check",
        help="count scans and labels on disk, report missing files and classes absent from training",
    )
    check.add_argument("name", help="split name or path to a split YAML file")
    check.add_argument("--root", required=True, type=Path, help="dataset root folder")
    check.add_argument(
        "--laser-root", type=Path, default=None,
        help="PandaSet only: the laser-id folder a run would get as data.laser_root, checked too",
    )  # fmt: skip
    check.add_argument("--json", action="store_true", help="print JSON")
    _add(check, "quiet")
    check.set_defaults(func=_splits_check)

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
    _add(run, "method")
    _add(run, "split")
    run.add_argument(
        "--repeats", type=_count(1), default=1, help="number of seeds to run (default 1)"
    )
    run.add_argument(
        "--root", type=Path, default=None,
        help="dataset root; a toy split without it is generated into the user cache on first use",
    )  # fmt: skip
    _add(run, "results")
    run.add_argument(
        "--seed", type=int, default=0, help="base seed the repeat seeds derive from (default 0)"
    )
    _add(run, "variant")
    _add(run, "set")
    _add(run, "device")
    run.add_argument(
        "--eval-part", default="val",
        help="a part the run must score (default val); every labelled part is scored and stored "
        "anyway, and an unlabelled one is refused (predict it with `harness export`)",
    )  # fmt: skip
    run.add_argument(
        "--track", choices=["mlflow", "tensorboard"], default=None,
        help="also log each finished run to MLflow (nested runs; SQLite store in the results folder) "
        "or TensorBoard (event files in the run folder); needs the 'tracking' extra",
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
        type=_count(1),
        default=24 * 60,
        help="time limit per task (default 1440)",
    )
    run.add_argument(
        "--wait", action="store_true", help="with --launcher submitit: wait for every task"
    )
    run.add_argument(
        "--track-uri",
        default=None,
        help="MLflow tracking URI (default: sqlite in the results folder)",
    )
    run.add_argument(
        "--processes", type=_count(1), default=1,
        help="data-parallel processes on this machine (one per GPU with --device cuda; gloo on the CPU)",
    )  # fmt: skip
    run.add_argument("--quiet", action="store_true", help="no progress bars or per-epoch lines")
    run.set_defaults(func=_run)

    results = commands.add_parser(
        "results",
        help="every stored run as one long table, summaries over seeds, tests between methods",
        description="Read every run record under RESULTS/runs. Without an option: per method and "
        "split the best of N (the paper's convention), mean ± std, median, min, max and a 95%% "
        "confidence interval of the mean; between methods Welch's t-test, the exact Mann-Whitney "
        "U test, the probability of improvement and a verdict ('inconclusive' when the difference "
        "is within seed noise). The options print the long table of runs instead.",
    )
    _add(results, "results")
    fmt = results.add_mutually_exclusive_group()
    fmt.add_argument("--json", action="store_true", help="the long table as JSON records")
    fmt.add_argument("--csv", action="store_true", help="the long table as CSV")
    fmt.add_argument(
        "--parquet",
        type=Path,
        metavar="FILE",
        help="write the long table as Parquet (needs pyarrow)",
    )
    results.set_defaults(func=_results)

    bench = commands.add_parser(
        "bench",
        help="inference milliseconds per scan (Tab. 7), preprocessing and model timed apart",
        description="Time the model (batch of one, eval mode) and the preprocessing on the scans of "
        "the validation part, after warm-up; the medians are stored under RESULTS/bench and "
        "rendered into Tab. 7 by harness tables.",
    )
    _add(bench, "method")
    _add(bench, "split")
    bench.add_argument(
        "--root", type=Path, default=None, help="dataset root (a toy split is generated if omitted)"
    )
    _add(bench, "results")
    _add(bench, "device")
    bench.add_argument("--scans", type=_count(1), default=50, help="timed scans (default 50)")
    bench.add_argument(
        "--warmup", type=_count(0), default=5, help="untimed warm-up scans (default 5)"
    )
    _add(bench, "variant")
    _add(bench, "set")
    _add(bench, "quiet")
    bench.set_defaults(func=_bench)

    export = commands.add_parser(
        "export",
        help="write a run's predictions in the official server layout (sequences/SS/predictions) and zip them",
        description="Predict every scan of PART with a stored run of one run set (--variant; "
        "without it, the method's only run set on SPLIT), by --seed, else the best on validation, and write raw-id .label files as OUT/sequences/SS/predictions/FFFFFF.label, "
        "checked against the split's scans, plus OUT-predictions.zip for the evaluation server.",
    )
    _add(export, "method")
    _add(export, "split")
    export.add_argument("--part", default="test", help="split part to predict (default: test)")
    export.add_argument("--out", type=Path, required=True, help="output folder")
    _add(export, "results")
    export.add_argument("--seed", type=int, default=None, help="the run's seed (default: best run)")
    _add(export, "variant", "choose")
    export.add_argument("--root", type=Path, default=None, help="dataset root (default: the run's)")
    _add(export, "device")
    _add(export, "quiet")
    export.set_defaults(func=_export)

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
    _add(tables, "results")
    tables.add_argument(
        "--out", type=Path, required=True, help="output folder, e.g. reports/tables"
    )
    tables.add_argument("--reported", action="store_true", help="only the paper's reported numbers")
    _add(tables, "choose")
    tables.set_defaults(func=_tables)

    report = commands.add_parser(
        "report", help="tables, figures and a Markdown summary of every stored run, in one folder"
    )
    _add(report, "results")
    report.add_argument(
        "--out", type=Path, required=True, help="output folder, e.g. reports/latest"
    )
    _add(report, "choose")
    report.set_defaults(func=_report)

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
    _add(reproduce, "results", "device", "quiet", "choose")
    reproduce.add_argument(
        "--repeats",
        type=_count(1),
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
    reproduce.add_argument("--slurm-partition", default=None, help="SLURM partition for submitit")
    reproduce.add_argument(
        "--slurm-minutes",
        type=_count(1),
        default=24 * 60,
        help="time limit per task (default 1440)",
    )
    reproduce.set_defaults(func=_reproduce)

    methods = commands.add_parser("methods", help="list the methods, show a resolved configuration")
    methods_cmd = methods.add_subparsers(dest="methods_command", required=True, metavar="ACTION")
    methods_cmd.add_parser("list", help="the registered methods").set_defaults(func=_methods_list)
    mshow = methods_cmd.add_parser(
        "show", help="the resolved configuration of a method on a split, and its parameter count"
    )
    mshow.add_argument("name", help="method name (see `harness methods list`)")
    _add(mshow, "split")
    _add(mshow, "set")
    mshow.add_argument(
        "--json", action="store_true", help="print JSON (parameter count under 'parameters')"
    )
    mshow.set_defaults(func=_methods_show)

    data = commands.add_parser("data", help="make the toy dataset, inspect a scan")
    data_cmd = data.add_subparsers(dest="data_command", required=True, metavar="ACTION")
    toy = data_cmd.add_parser(
        "make-toy",
        help="simulate a spinning LiDAR in procedural streets and write SemanticKITTI-format files",
        description="Ray-cast a simulated spinning LiDAR into generated street scenes and write the "
        "scans with raw semantic and instance ids in SemanticKITTI format. The same seed "
        "gives byte-identical files. Sequences and scan counts come from the split's 'toy' section.",
    )
    toy.add_argument(
        "--out", required=True, type=Path, help="output root (sequences/ is created in it)"
    )
    toy.add_argument(
        "--seed", type=int, default=None, help="generator seed (default: the split's, 0)"
    )
    toy.add_argument(
        "--split", default="toy", help="simulated split whose sequences to write (default: toy)"
    )
    toy.add_argument("--beams", type=int, default=None, help="laser beams (default 32)")
    toy.add_argument(
        "--azimuth-steps", type=int, default=None, help="firings per revolution (default 512)"
    )
    toy.add_argument(
        "--fov-up",
        type=float,
        default=None,
        help="upper field-of-view limit, degrees (default 2.0)",
    )
    toy.add_argument(
        "--fov-down",
        type=float,
        default=None,
        help="lower field-of-view limit, degrees (default -24.8)",
    )
    _add(toy, "quiet")
    toy.set_defaults(func=_make_toy)
    inspect = data_cmd.add_parser(
        "inspect",
        help="points, per-class counts, ignored points and bounds of one scan",
        description="Read one scan exactly as training does (for PandaSet: Pandar64 points only, in "
        "the ego frame) and summarise it.",
    )
    inspect.add_argument("--dataset", required=True, choices=known_datasets())
    inspect.add_argument("--root", required=True, type=Path, help="dataset root folder")
    inspect.add_argument("--sequence", required=True, help="sequence folder name, e.g. 08 or 002")
    inspect.add_argument("--frame", required=True, help="frame number, e.g. 0 or 000123")
    inspect.add_argument(
        "--laser-root", type=Path, default=None, help="PandaSet only: folder with laser ids"
    )
    inspect.add_argument("--json", action="store_true", help="print JSON")
    inspect.set_defaults(func=_inspect)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except HarnessError as exc:
        print(f"harness: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("harness: interrupted", file=sys.stderr)
        return 130
