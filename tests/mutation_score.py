"""Mutation testing of the modules that decide numbers (`tox -e mutation`, issue 25 item 4).

Runs mutmut (configured in pyproject.toml, [tool.mutmut]) on the mutants of SCOPE, one worker,
then prints killed / total per module and lists every survivor. `--score` prints the score of
the last run without running. `--only GLOB` (repeatable) narrows SCOPE to the mutants whose
mutmut name matches one of the globs, for a run and for the score (a module:
"harness.report.stats.*"; a function: "harness.report.stats.x_best_of_n__mutmut_*").
`--pending` runs only the mutants in scope that have no result yet: mutmut reruns every mutant
it is named, so a long run cut into chunks resumes with it instead of starting over.
The "Mutation testing" section of docs/testing.md explains the survivors.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import os
import subprocess
import sys
from collections import Counter, defaultdict
from pathlib import Path

# mutmut's names: module.x_function__mutmut_N (methods: module.xǁClassǁmethod__mutmut_N).
SCOPE = (
    "harness.train.metrics.*",
    "harness.train.losses.*",
    "harness.data.labels.*",
    "harness.report.stats.*",
    "harness.report.distributions.*",  # the verdicts' null laws and power
    "harness.report.selection.*",
    "harness.report.convention.*",  # the per-class values and the mIoU a table prints
    # tables.py: the cell logic only (marks, cell text)
    "harness.report.tables.x_column_marks__mutmut_*",
    "harness.report.tables.x__format__mutmut_*",
)
KILLED = {1, 3, 36, 24, -24, 152, 255}  # a failing test, pytest's internal error, a timeout
SURVIVED = {0}
MUTANTS = Path("mutants")


def in_scope(name: str, only: list[str]) -> bool:
    return any(fnmatch.fnmatch(name, p) for p in SCOPE) and (
        not only or any(fnmatch.fnmatch(name, p) for p in only)
    )


def results(only: list[str]) -> dict[str, int | None]:
    """Exit code (None: not run yet) of every mutant in scope, from mutmut's .meta files."""
    found = {}
    for meta in MUTANTS.glob("harness/**/*.py.meta"):
        for name, code in json.loads(meta.read_text())["exit_code_by_key"].items():
            if in_scope(name, only):
                found[name] = code
    return found


def module_of(name: str) -> str:
    return name.split(".x", 1)[0]


def report(only: list[str]) -> int:
    codes = results(only)
    if not codes:
        print("no mutants: run `tox -e mutation` (or this script without --score) first")
        return 1
    per_module: dict[str, Counter] = defaultdict(Counter)
    survivors = []
    for name, code in sorted(codes.items()):
        status = (
            "killed" if code in KILLED else "survived" if code in SURVIVED
            else "not run" if code is None else "other"
        )  # fmt: skip
        per_module[module_of(name)][status] += 1
        if status not in ("killed", "not run"):
            survivors.append(f"  {status}: {name} (exit code {code})")
    total = Counter()
    for module, counts in sorted(per_module.items()):
        total.update(counts)
        print(f"{module:32s} {_counts(counts)}")
    run = sum(total.values()) - total["not run"]
    score = f" = {100 * total['killed'] / run:.1f} %" if run else ""
    print(f"{'mutation score':32s} {_counts(total)}{score}")
    if survivors:
        print("not killed (see docs/testing.md, Mutation testing; `mutmut show NAME`):")
        print("\n".join(survivors))
    return 0


def _counts(counts: Counter) -> str:
    """killed / run, and how many in scope have not run (a run cut short)."""
    run = sum(counts.values()) - counts["not run"]
    pending = f" ({counts['not run']} not run)" if counts["not run"] else ""
    return f"{counts['killed']:4d} / {run:4d} killed{pending}"


def arguments(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", action="append", default=[], metavar="GLOB",
                        help="mutant names to keep, e.g. 'harness.report.stats.*' (repeatable)")  # fmt: skip
    parser.add_argument("--pending", action="store_true", help="run only mutants without a result")
    parser.add_argument("--score", action="store_true", help="print the last run's score only")
    return parser.parse_args(argv)  # `--only --pending` is refused: --only needs its glob


def main(argv: list[str]) -> int:
    args = arguments(argv)
    only = args.only
    if not args.score:
        names = only or list(SCOPE)
        known = results(only)
        if args.pending and known:  # (none known: no mutants generated yet, run all)
            names = sorted(n for n, code in known.items() if code is None)
            if not names:
                print("nothing pending in scope")
                return report(only)
        # The tests run in mutants/: they find ../shared (the official label configs, the
        # paper) through HARNESS_SHARED.
        env = {"HARNESS_SHARED": str(Path.cwd().parent / "shared")} | dict(os.environ)
        run = subprocess.run(["mutmut", "run", "--max-children", "1", *names], env=env)
        if run.returncode not in (0,):
            print(f"mutmut run exited with {run.returncode}")
            return run.returncode
    return report(only)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
