"""Run records: one JSON file per finished run, written atomically, never overwritten.

Layout under the results folder:

    runs/<method>/<split>/<variant>-<run set digest>/seed-<seed>/record.json   the finished run
                                                              /last.pt, best.pt   checkpoints
                                                              /lock    held while training

A changed configuration, split content or dataset has another run set digest
(harness/identity.py), hence another folder: nothing finished is ever replaced. A corrupt record is reported by name and skipped, never deleted.
"""

from __future__ import annotations

import json
import os
import socket
import warnings
from dataclasses import dataclass
from pathlib import Path

from harness import atomic
from harness.errors import HarnessError

RECORD = "record.json"
LOCK = "lock"
SCHEMA = 2  # 2: run sets (variant, run_set), scores of every labelled part


def run_dir(results: Path, method: str, split: str, run_set: str, seed: int) -> Path:
    """A run's folder, every component sanitised: it always lies inside `results`."""
    from harness.identity import sanitise

    names = (sanitise(method), sanitise(split), sanitise(run_set), f"seed-{int(seed)}")
    return Path(results).joinpath("runs", *names)


def ensure_writable(results: Path) -> None:
    try:
        results.mkdir(parents=True, exist_ok=True)
        probe = results / f".write-test-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise HarnessError(
            f"{results}: results folder is not writable ({exc.strerror or exc})"
        ) from exc


def write_record(folder: Path, record: dict) -> Path:
    """Write record.json once; a finished record is never replaced."""
    path = folder / RECORD
    if path.exists():
        raise HarnessError(f"{path}: a finished record exists and is never overwritten")
    atomic.write_text(
        path, json.dumps({"schema": SCHEMA, **record}, indent=1, sort_keys=True) + "\n"
    )
    return path


def read_record(path: Path) -> dict:
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise HarnessError(f"{path}: corrupt run record ({exc})") from exc
    if not isinstance(data, dict) or "method" not in data or "miou_all" not in data:
        raise HarnessError(f"{path}: corrupt run record (missing method or miou_all)")
    return data


def load_records(results: Path) -> list[dict]:
    """Every readable record under `results`; corrupt ones are named in a warning and skipped."""
    records = []
    for path in sorted(Path(results).glob(f"runs/*/*/*/*/{RECORD}")):
        try:
            record = read_record(path)
        except HarnessError as exc:
            warnings.warn(f"skipped: {exc}", stacklevel=2)
            continue
        record["record_path"] = str(path)
        records.append(record)
    return records


@dataclass
class RunLock:
    """An exclusive lock file per run folder, so two processes never train the same run."""

    path: Path
    held: bool = False

    def acquire(self) -> bool:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        owner = f"{socket.gethostname()} {os.getpid()}\n"
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                if not self._stale():
                    return False
                self.path.unlink(missing_ok=True)
                continue
            with os.fdopen(fd, "w") as handle:
                handle.write(owner)
            self.held = True
            return True
        return False

    def release(self) -> None:
        if self.held:
            self.path.unlink(missing_ok=True)
            self.held = False

    def _stale(self) -> bool:
        """A lock left by a dead process on this host."""
        try:
            host, pid = self.path.read_text().split()
        except (OSError, ValueError):
            return False
        if host != socket.gethostname():
            return False
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            return True
        except PermissionError:
            return False
        return False

    def __enter__(self) -> RunLock:
        return self

    def __exit__(self, *exc) -> None:
        self.release()
