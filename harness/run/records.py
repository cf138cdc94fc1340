"""Storage of run records: one JSON file per finished run, written atomically, never
overwritten, read back checked (what a record holds: harness/run/schema.py).

Layout under the results folder:

    runs/<method>/<split>/<variant>-<run set digest>/seed-<seed>/record.json   the finished run
                                                              /last.pt, best.pt   checkpoints
                                                              /lock    held while training

A changed configuration, split content or dataset has another run set digest
(harness/run/identity.py), hence another folder: nothing finished is ever replaced. A corrupt
record is reported by name and skipped, never deleted. The lock: harness/run/locks.py.
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

from harness import atomic, jsontext
from harness.data.content import file_digest
from harness.errors import HarnessError, SkippedRecord
from harness.names import sanitise
from harness.report.selection import run_set_key
from harness.run.locks import live_draft
from harness.run.schema import SCHEMA
from harness.run.verify import check_record, content_digest, refuse

RECORD = "record.json"
LOCK = "lock"


def run_dir(results: Path, method: str, split: str, run_set: str, seed: int) -> Path:
    """A run's folder, every component sanitised: it always lies inside `results`."""
    names = (sanitise(method), sanitise(split), sanitise(run_set), f"seed-{int(seed)}")
    return Path(results).joinpath("runs", *names)


def ensure_writable(folder: Path, what: str = "results folder") -> None:
    """Create `folder` and write a probe file in it, or say why that is impossible."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".write-test-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise HarnessError(f"{folder}: {what} is not writable ({exc.strerror or exc})") from exc


def remove_orphaned_temporaries(folder: Path) -> list[Path]:
    """Delete the temporary files of atomic writes a killed process left in a run folder.

    Called with the folder's lock held, so no live writer owns them, except the lock
    drafts of processes trying to take the lock now (named by their pid)."""
    orphans = []
    for path in sorted(Path(folder).glob(".*.tmp")):
        if live_draft(path, LOCK):
            continue
        path.unlink(missing_ok=True)
        orphans.append(path)
    return orphans


def write_record(folder: Path, record: dict) -> Path:
    """Write record.json once, with the digest of its content; a finished record is never
    replaced."""
    path = folder / RECORD
    if path.exists():
        raise HarnessError(f"{path}: a finished record exists and is never overwritten")
    # The digest is of the values as JSON stores them (NaN as null), what a reader recomputes.
    stored = json.loads(jsontext.dumps({"schema": SCHEMA, **record}))
    stored["content_digest"] = content_digest(stored)
    atomic.write_text(path, jsontext.dumps(stored, indent=1, sort_keys=True) + "\n")
    return path


def read_json(path: Path, what: str):
    """A stored JSON file's value; an unreadable, non-UTF-8, malformed or absurdly nested one
    is a HarnessError naming it as a corrupt `what` (run record, bench record)."""
    try:
        return json.loads(Path(path).read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise HarnessError(f"{path}: corrupt {what} ({exc})") from exc
    except (RecursionError, MemoryError) as exc:  # a crafted file nested beyond reason
        raise HarnessError(f"{path}: corrupt {what} (nested too deeply)") from exc


def read_record(path: Path) -> dict:
    data = read_json(path, "run record")
    if not isinstance(data, dict):
        raise HarnessError(f"{path}: corrupt run record (not a JSON object)")
    check_record(path, data)
    return data


def verify_location(path: Path, record: dict) -> None:
    """A record lies in the folder `harness run` gives its own method, split, run set and
    seed, so a folder copied or moved under another seed's name is refused rather than
    counted as another seed."""
    folder = Path(path).parent
    run_set = record.get("run_set")
    if isinstance(run_set, dict) and "digest" in run_set:
        named = f"{sanitise(record.get('variant', ''))}-{run_set['digest']}"
    else:  # records before run sets: any run-set folder
        named = folder.parent.name
    expected = run_dir(Path(), record["method"], record["split"], named, record["seed"])
    found = Path(*folder.parts[-5:])
    if found != expected:
        raise refuse(path, f"it describes {expected} but lies in {found}: a copied folder?")


def checkpoint_file(record: dict) -> Path:
    """The checkpoint a loaded record names, which must lie inside its run folder.

    Records store it relative to the run folder (older ones: an absolute path); a path
    leading elsewhere is refused, so a planted record cannot point at any file."""
    folder = Path(record["record_path"]).parent.resolve()
    named = record.get("checkpoint")
    if not isinstance(named, str) or not named:
        raise HarnessError(f"{record['record_path']}: names no checkpoint")
    path = (folder / named).resolve()
    if not path.is_relative_to(folder):
        raise HarnessError(
            f"{record['record_path']}: checkpoint {named} lies outside the run folder; refused"
        )
    expected = record.get("checkpoint_sha256")
    if path.is_file() and expected is not None and file_digest(path) != expected:
        raise HarnessError(
            f"{path}: not the checkpoint of {record['record_path']} (its SHA-256 differs from "
            "the one the record holds: another run's weights?); refused"
        )
    return path


def truth_per_class(scores: dict) -> list[int]:
    """The labelled points per class a part scores: its confusion rows plus its misses."""
    misses = scores.get("misses") or [0] * len(scores["confusion"])
    return [sum(row) + m for row, m in zip(scores["confusion"], misses)]


def load_records(results: Path) -> list[dict]:
    """Every readable record under `results`; corrupt ones (unreadable, numbers that disagree
    with their confusion matrices, lying in another run's folder) are named in a warning and
    skipped; a copy in another seed's folder is one of these, so each seed of a run set is
    read once. Two records of one run set whose ground truth differs (the rows of their
    confusion matrices plus their misses: one run set scores one data set) are an error
    naming both."""
    records = []
    truth: dict[tuple, tuple[Path, list]] = {}
    # Every seed folder's record.json, a link included whose target is gone (git-annex, a
    # moved disk), which a glob for existing files passes over without a word.
    found = (folder / RECORD for folder in Path(results).glob("runs/*/*/*/*"))
    for path in sorted(p for p in found if p.exists() or p.is_symlink()):
        try:
            if not path.exists():
                raise HarnessError(f"{path}: a symbolic link that leads to no file")
            record = read_record(path)
            verify_location(path, record)
        except HarnessError as exc:
            # stacklevel 1, this line: one site for every caller, so a record read twice in
            # one command is printed once
            warnings.warn(f"skipped: {exc}", SkippedRecord, stacklevel=1)
            continue
        rows = {p: truth_per_class(s) for p, s in record.get("parts", {}).items()}
        first = truth.setdefault(run_set_key(record), (path, rows))
        if any(first[1].get(p, r) != r for p, r in rows.items()):
            raise HarnessError(
                f"{first[0]} and {path}: one run set, but their confusion matrices score other "
                "ground truth (row sums differ); one of them was edited or comes from other data"
            )
        record["record_path"] = str(path)
        records.append(record)
    return records
