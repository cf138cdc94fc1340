"""`harness export`: a run's predictions in the official server layout."""

from __future__ import annotations

from pathlib import Path

from harness.cli.common import add, results_folder, writable_out
from harness.report.selection import check_choices


def _export(args) -> int:
    from harness.run.export import export_predictions
    from harness.run.records import load_records

    check_choices(args.choose, load_records(results_folder(args.results)), args.results)
    done = export_predictions(
        args.results, args.method, args.split, args.part, args.out, seed=args.seed,
        device_name=args.device, root=args.root, progress=not args.quiet,
        variant=args.variant, choose=args.choose, description=args.description,
        check_out=lambda out: writable_out(out, args.results),  # as every command checks it
    )  # fmt: skip
    print(
        f"exported {done['scans']} scans of run seed {done['seed']} ({done['run']}) to {args.out}; zip: {done['zip']}"
    )
    return 0


def add_export(commands) -> None:
    export = commands.add_parser(
        "export",
        help="write a run's predictions in the official server layout (sequences/SS/predictions) and zip them",
        description="Predict every scan of PART with a stored run of one run set (--variant; "
        "without it, the method's only run set on SPLIT), by --seed, else the best on validation, and write raw-id .label files as OUT/sequences/SS/predictions/FFFFFF.label, "
        "checked against the split's scans, plus OUT-predictions.zip for the evaluation server "
        "(SemanticKITTI: Codabench competition 12448), checked as the server reads it: sequences/ at "
        "its root, every scan's file, 4 bytes a point, raw ids, no other file.",
    )
    add(export, "method")
    add(export, "split")
    export.add_argument("--part", default="test", help="split part to predict (default: test)")
    export.add_argument("--out", type=Path, required=True, help="output folder")
    add(export, "results")
    export.add_argument("--seed", type=int, default=None, help="the run's seed (default: best run)")
    add(export, "variant", "choose")
    export.add_argument("--root", type=Path, default=None, help="dataset root (default: the run's)")
    export.add_argument(
        "--description", type=Path, default=None, metavar="FILE",
        help="a description.txt for the zip's root (lines 'name: ...', 'pdf url: ...', "
        "'code url: ...': the method as the leaderboard names it; without it: Anonymous)",
    )  # fmt: skip
    add(export, "device")
    add(export, "quiet")
    export.set_defaults(func=_export)
