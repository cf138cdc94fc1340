"""Mutation testing of the modules that decide numbers (`tox -e mutation`, issue 25 item 4).

Runs mutmut (configured in pyproject.toml, [tool.mutmut]) on the mutants of SCOPE, one worker,
then prints killed / total per module and lists every survivor. `--score` prints the score of
the last run without running. The "Mutation testing" section of docs/testing.md explains the survivors.
"""

from __future__ import annotations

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


def results() -> dict[str, int | None]:
    """Exit code of every mutant in SCOPE, from mutmut's .meta files."""
    found = {}
    for meta in MUTANTS.glob("harness/**/*.py.meta"):
        for name, code in json.loads(meta.read_text())["exit_code_by_key"].items():
            if any(fnmatch.fnmatch(name, pattern) for pattern in SCOPE):
                found[name] = code
    return found


def module_of(name: str) -> str:
    return name.split(".x", 1)[0]


def report() -> int:
    codes = results()
    if not codes:
        print("no mutants: run `tox -e mutation` (or this script without --score) first")
        return 1
    per_module: dict[str, Counter] = defaultdict(Counter)
    survivors = []
    for name, code in sorted(codes.items()):
        status = "killed" if code in KILLED else "survived" if code in SURVIVED else "other"
        per_module[module_of(name)][status] += 1
        if status != "killed":
            survivors.append(f"  {status}: {name} (exit code {code})")
    total = Counter()
    for module, counts in sorted(per_module.items()):
        total.update(counts)
        n = sum(counts.values())
        print(f"{module:32s} {counts['killed']:4d} / {n:4d} killed")
    n = sum(total.values())
    print(
        f"{'mutation score':32s} {total['killed']:4d} / {n:4d} = {100 * total['killed'] / n:.1f} %"
    )
    if survivors:
        print("not killed (see docs/testing.md, Mutation testing; `mutmut show NAME`):")
        print("\n".join(survivors))
    return 0


def main(argv: list[str]) -> int:
    if "--score" not in argv:
        # The tests run in mutants/: they find ../shared (the official label configs, the
        # paper) through HARNESS_SHARED.
        env = {"HARNESS_SHARED": str(Path.cwd().parent / "shared")} | dict(os.environ)
        run = subprocess.run(["mutmut", "run", "--max-children", "1", *SCOPE], env=env)
        if run.returncode not in (0,):
            print(f"mutmut run exited with {run.returncode}")
            return run.returncode
    return report()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
