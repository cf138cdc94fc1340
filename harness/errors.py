"""Errors the harness reports to a user as one clear line (the CLI prints them without a traceback)."""

from __future__ import annotations

from pathlib import Path


class HarnessError(Exception):
    """A problem with the user's input or environment, explained in the message."""


class DataError(HarnessError):
    """A data file or folder that is missing or not in the expected format."""

    def __init__(self, path: str | Path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class ConfigError(HarnessError):
    """A configuration file or value that is invalid; the message names the file and key."""


class SkippedRecord(UserWarning):
    """A stored record refused on read and left out (harness/run/records.py): every command
    prints it as one `harness:` line, whatever PYTHONWARNINGS says (harness/cli/main.py)."""


class DataWarning(UserWarning):
    """Data a run accepts but its user should look at (two parts' scans with most points in
    common): every command prints it as one `harness:` line (harness/cli/main.py)."""
