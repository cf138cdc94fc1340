"""`harness tune`: choose a method's setting on a split's tuning part, the same grid for all."""

from __future__ import annotations

import sys
from pathlib import Path

from harness.cli.common import add, results_folder
from harness.cli.run import print_waited_outcome
from harness.errors import ConfigError


def _tune(args) -> int:
    from harness.budget import parse_budget
    from harness.run.runner import RunRequest
    from harness.run.tune import parse_grid, tune

    results_folder(args.results)
    grid = parse_grid(args.grid)  # refused before any run
    if args.extend < 0:
        raise ConfigError(f"--extend {args.extend}: must be 0 or more")
    request = RunRequest(
        method=args.method, split=args.split, root=args.root, results=args.results,
        base_seed=args.seed, overrides=args.set, device=args.device, progress=not args.quiet,
        variant=args.variant, budget=parse_budget(args.budget) if args.budget else None,
    )  # fmt: skip
    result = tune(
        request, grid, on_outcome=print_waited_outcome, extend=args.extend, seeds=args.seeds
    )
    listed = ", ".join(f"{p['value']}: {p['miou']:.1f}" for p in result["points"])
    if args.seeds > 1:
        listed += f"; means of {args.seeds} seeds"
    print(f"{args.method} on {result['tuned_on']} ({listed}): chose {result['choice']}")
    if result["extension_refused"]:
        print(
            f"harness tune: no point past the edge: {result['extension_refused']}", file=sys.stderr
        )
    if result["at_edge"]:
        tried = (f"after {len(result['extended'])} points past the grid" if args.extend
                 else "--extend N tries up to N points past it")  # fmt: skip
        print(f"harness tune: {args.method}'s choice lies at the edge of the values tried: the "
              f"best may lie beyond ({tried})", file=sys.stderr)  # fmt: skip
    return 0


def add_tune(commands) -> None:
    tune = commands.add_parser(
        "tune",
        help="choose a method's learning rate (any --set key) on a split's tuning part",
        description="Trains METHOD once per value of --grid (one seed a point, the same seed "
        "for every point; --seeds K: K seeds, the same K at every point, scored by their "
        "mean), on the split's training part, and scores each on the split's "
        "'tune' part, never on val or test. Writes RESULTS/tuning/METHOD/SPLIT/VARIANT-BUDGET.json "
        "(the grid, every point's score and record, the choice); `harness run --tuning "
        "RESULTS/tuning` then trains with the choice and names the file in each record. Give "
        "every method of a comparison the same grid and --budget.",
    )
    add(tune, "method", "split", "results", "device", "quiet", "variant", "set", "budget")
    tune.add_argument(
        "--grid", required=True, metavar="KEY=A,B,C",
        help="the setting and its values, e.g. optim.lr=0.003,0.01,0.03 (at least two)",
    )  # fmt: skip
    tune.add_argument(
        "--extend", type=int, default=0, metavar="N",
        help="while the best point lies at the grid's lowest or highest value, train up to N "
        "more points past that edge, each one step further: times the ratio of the edge to "
        "its neighbour (0.01,0.03 -> 0.09), or plus their difference where a value is not "
        "positive; whole numbers stay whole. The same rule for every method; a point that "
        "cannot train or diverges ends it. The choice is flagged when it is still at the "
        "edge (default 0: flagged only)",
    )  # fmt: skip
    tune.add_argument(
        "--root", type=Path, default=None, help="dataset root (a toy split is generated if omitted)"
    )
    tune.add_argument(
        "--seed", type=int, default=0, help="base seed the seeds derive from (default 0)"
    )
    tune.add_argument(
        "--seeds", type=int, default=1, metavar="K",
        help="seeds per point (repeats 0 to K-1 of each point's run set, the same K seeds at "
        "every point); a point scores the mean of its seeds' tuning mIoU, so one lucky seed "
        "decides less. Tuning again with a larger K reuses the seeds already trained "
        "(default 1)",
    )  # fmt: skip
    tune.set_defaults(func=_tune)
