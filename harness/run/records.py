"""Run records: one JSON file per finished run, written atomically, never overwritten.

Layout under the results folder:

    runs/<method>/<split>/<variant>-<run set digest>/seed-<seed>/record.json   the finished run
                                                              /last.pt, best.pt   checkpoints
                                                              /lock    held while training

A changed configuration, split content or dataset has another run set digest
(harness/run/identity.py), hence another folder: nothing finished is ever replaced. A corrupt record is reported by name and skipped, never deleted.
"""

from __future__ import annotations

import getpass
import json
import os
import socket
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

from harness import atomic, jsontext
from harness.errors import HarnessError
from harness.names import sanitise

RECORD = "record.json"
LOCK = "lock"
SCHEMA = 2  # 2: run sets (variant, run_set), scores of every labelled part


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
        draft_pid = path.name.removeprefix(f".{LOCK}.").removesuffix(".tmp")
        if path.name.startswith(f".{LOCK}.") and draft_pid.isdigit() and _alive(int(draft_pid)):
            continue
        path.unlink(missing_ok=True)
        orphans.append(path)
    return orphans


def write_record(folder: Path, record: dict) -> Path:
    """Write record.json once; a finished record is never replaced."""
    path = folder / RECORD
    if path.exists():
        raise HarnessError(f"{path}: a finished record exists and is never overwritten")
    atomic.write_text(
        path, jsontext.dumps({"schema": SCHEMA, **record}, indent=1, sort_keys=True) + "\n"
    )
    return path


# The keys every reader of records relies on, with the JSON types they must have.
REQUIRED_KEYS: dict[str, tuple[type, ...]] = {
    "method": (str,),
    "split": (str,),
    "seed": (int,),
    "config_hash": (str,),
    "config": (dict,),
    "miou_all": (int, float),
    "miou_present": (int, float, type(None)),
    "classes": (list,),
    "iou": (dict,),
    "class_flags": (dict,),
}


# Written by every run since run sets; older records may lack them.
RUN_SET_KEYS: dict[str, tuple[type, ...]] = {
    "variant": (str,),
    "run_set": (dict,),
    "parts": (dict,),
}
PART_KEYS = ("miou_all", "iou", "class_flags")


def read_record(path: Path) -> dict:
    try:
        data = json.loads(Path(path).read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise HarnessError(f"{path}: corrupt run record ({exc})") from exc
    if not isinstance(data, dict):
        raise HarnessError(f"{path}: corrupt run record (not a JSON object)")
    for key, types in REQUIRED_KEYS.items():
        value = data.get(key)
        if key not in data or not isinstance(value, types) or isinstance(value, bool):
            raise HarnessError(
                f"{path}: corrupt run record (key {key!r} missing or of the wrong type)"
            )
    for key, types in RUN_SET_KEYS.items():  # what selection and tables read
        if key in data and not isinstance(data[key], types):
            raise HarnessError(f"{path}: corrupt run record (key {key!r} of the wrong type)")
    for part, scores in data.get("parts", {}).items():
        if not isinstance(scores, dict) or any(
            not isinstance(scores.get(k), REQUIRED_KEYS[k]) for k in PART_KEYS
        ):
            raise HarnessError(f"{path}: corrupt run record (scores of part {part!r})")
    return data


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
    return path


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
    """An exclusive lock file per run folder, so two processes never train the same run.

    The file is created complete (written beside it, then hard-linked into place), so it
    is never seen empty or half-written. It names its owner: user, host, pid, the
    process's start time (a reused pid has another) and when it was taken. A lock that
    is unreadable, of a dead process or of a reused pid on this host is stale and taken
    over; one of another host is left alone, and `holder` says how to remove it.
    """

    path: Path
    held: bool = False
    holder: str = ""  # who holds it, when acquire() failed

    def acquire(self) -> bool:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        owner = {
            "user": _user(), "host": socket.gethostname(), "pid": os.getpid(),
            "process_start": process_start(os.getpid()), "since": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }  # fmt: skip
        draft = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        try:
            atomic.write_text(draft, json.dumps(owner) + "\n")
            for _ in range(2):
                try:
                    os.link(draft, self.path)
                except FileExistsError:
                    stale, content = self._stale()
                    if not stale or not self._remove_if_unchanged(content):
                        return False
                    continue
                self.held = True
                return True
            return False
        except (OSError, HarnessError) as exc:
            raise HarnessError(f"{self.path}: cannot take the lock ({exc})") from exc
        finally:
            draft.unlink(missing_ok=True)

    def release(self) -> None:
        if self.held:
            self.path.unlink(missing_ok=True)
            self.held = False

    def _stale(self) -> tuple[bool, bytes | None]:
        """(stale?, the bytes judged; None where the lock is gone)."""
        try:
            content = self.path.read_bytes()
        except FileNotFoundError:
            return True, None  # released meanwhile
        except OSError:
            return True, b""
        try:
            owner = json.loads(content.decode("utf-8"))
            host, pid = str(owner["host"]), int(owner["pid"])
            started = owner.get("process_start")
        except (ValueError, KeyError, TypeError, AttributeError):
            return True, content  # empty, truncated or foreign: no process can be holding it
        described = f"{owner.get('user', '?')}@{host} pid {pid} since {owner.get('since', '?')}"
        if host != socket.gethostname():
            self.holder = (
                f"held by {described} on another host; if no run is going on there, "
                f"remove {self.path}"
            )
            return False, content
        if not _alive(pid):
            return True, content
        now = process_start(pid)
        if started is not None and now is not None and now != started:
            return True, content  # the pid now belongs to another process
        self.holder = f"held by {described}"
        return False, content

    def _remove_if_unchanged(self, content: bytes | None) -> bool:
        """Remove the stale lock, unless another process took it over since it was judged
        (then its fresh lock is put back and the run is busy). The lock is moved aside
        atomically first, so what is removed is exactly what was looked at."""
        if content is None:
            return True
        aside = self.path.with_name(f".{self.path.name}.stale.{os.getpid()}.tmp")
        try:
            os.rename(self.path, aside)
        except FileNotFoundError:
            return True  # removed meanwhile
        try:
            if aside.read_bytes() == content:
                return True
            try:
                os.link(aside, self.path)  # another process's lock: give it back
            except FileExistsError:
                pass
            self.holder = "taken over by another process meanwhile"
            return False
        finally:
            aside.unlink(missing_ok=True)

    def __enter__(self) -> RunLock:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def process_start(pid: int) -> int | None:
    """The start time of process `pid` in clock ticks since boot (Linux), else None."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    # The command name (field 2) may hold spaces; the fields after it are plain numbers.
    return int(stat.rsplit(")", 1)[1].split()[19])


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # exists, owned by someone else
    return True


def _user() -> str:
    try:
        return getpass.getuser()
    except (KeyError, OSError):
        return str(os.getuid())
