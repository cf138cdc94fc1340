"""`harness curve`: label-efficiency curves over nested random subsets of a training part."""

from __future__ import annotations

import argparse
from pathlib import Path

from harness.cli.common import add, count, results_folder, writable_out
from harness.cli.run import print_waited_outcome


def _curve(args) -> int:
    from harness.budget import parse_budget
    from harness.run.curve import CurveRequest, plan_curve, run_curve
    from harness.variants import DEFAULT_VARIANT

    results_folder(args.results)
    request = CurveRequest(
        split=args.split, methods=tuple(dict.fromkeys(args.methods)), sizes=tuple(args.sizes),
        draws=args.draws, root=args.root, results=args.results, by=args.by, part=args.part,
        variant=args.variant or DEFAULT_VARIANT, schedule=args.schedule, repeats=args.repeats or 1, base_seed=args.seed,
        device=args.device, progress=not args.quiet, allow_dirty=args.allow_dirty,
        budget=parse_budget(args.budget) if args.budget else None, tuning=args.tuning,
    )  # fmt: skip
    spec, runs, root = plan_curve(request)  # bad sizes are refused before any folder is made
    out = writable_out(args.out or Path("reports") / f"{Path(args.split).stem}_curve", args.results)
    written = run_curve(
        request, spec, runs, root, out, on_outcome=print_waited_outcome, choose=args.choose
    )
    print(
        f"wrote {len(written)} files to {out} (curve.png, curve.md, curve-classes.md, draws.md, .tex beside)"
    )
    return 0


def add_curve(commands) -> None:
    curve = commands.add_parser(
        "curve",
        help="label-efficiency curve: train on nested random subsets of the training part",
        description="Draws nested random subsets of a split's training part (by frames or by "
        "whole sequences; sizes as counts or fractions), DRAWS draws per size, the same draws "
        "for every method, each size x draw a run set of its own (its frames and draw seed in "
        "every record). Trains what is missing (finished runs are skipped), then writes OUT: "
        "curve.png (mIoU against training scans, log axis), curve.md/.tex, curve-classes.md/.tex "
        "(the classes that appear or vanish with the size) and draws.md (every draw's frames).",
    )
    add(curve, "split", "results", "device", "quiet", "variant", "choose", "budget", "tuning")
    curve.add_argument(
        "--methods", nargs="+", required=True, metavar="METHOD",
        help="methods to train (see `harness methods list`)",
    )  # fmt: skip
    curve.add_argument(
        "--sizes", nargs="+", required=True, metavar="SIZE",
        help="subset sizes: counts (6 12 24) or fractions of the part (0.125 0.25 0.5 1.0)",
    )  # fmt: skip
    curve.add_argument(
        "--by", choices=["frames", "sequences"], default="frames",
        help="what a size counts: frames, or whole sequences (default frames)",
    )  # fmt: skip
    curve.add_argument(
        "--schedule", choices=["epochs", "steps"], default="epochs",
        help="epochs: the recipe's epochs on every subset (fewer steps on fewer scans); steps: "
        "as many optimiser steps as the whole part, epochs scaled by part / subset and recorded "
        "as train.epochs (default epochs)",
    )  # fmt: skip
    curve.add_argument(
        "--draws", type=count(1), default=3, help="random draws per size (default 3)"
    )
    curve.add_argument(
        "--part", default="train", help="the part subsets are drawn from (default train)"
    )
    seeds = curve.add_mutually_exclusive_group()  # one value: given twice, the last won
    seeds.add_argument(
        "--seeds", dest="repeats", type=count(1), default=argparse.SUPPRESS, metavar="K",
        help="training seeds per method, size and draw, derived as `harness run` derives a "
        "repeat's (harness/seeding.py); with K >= 2 every point has a spread over seeds as well "
        "as draws (default 1; the same as --repeats)",
    )  # fmt: skip
    seeds.add_argument(  # no default here: argparse sees a clash only with a non-default value
        "--repeats", type=count(1), default=None, help="seeds per method, size and draw (default 1)"
    )
    curve.add_argument(
        "--seed", type=int, default=0,
        help="base seed of the training runs and of the draws (default 0)",
    )  # fmt: skip
    curve.add_argument(
        "--root", type=Path, default=None, help="dataset root (a toy split is generated if omitted)"
    )
    curve.add_argument(
        "--out", type=Path, default=None, help="output folder (default reports/SPLIT_curve)"
    )
    curve.add_argument(
        "--allow-dirty", action="store_true",
        help="run from a checkout with uncommitted changes (refused otherwise); every record says so",
    )  # fmt: skip
    curve.set_defaults(func=_curve)
