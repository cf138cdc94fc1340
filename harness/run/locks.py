"""Run locks: one lock file per run folder, so two processes never train the same run.

A lock names its owner (user, host, pid, the process's start time) and is judged stale when
that process is gone; harness/run/runner.py takes it around each repeat.
"""

from __future__ import annotations

import getpass
import json
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path

from harness import atomic
from harness.errors import HarnessError
from harness.processes import alive


def live_draft(path: Path, lock: str) -> bool:
    """Whether `path` is the draft of lock file `lock` that a live process is writing now
    (drafts are named .<lock>.<pid>.tmp), which no clean-up may remove."""
    pid = path.name.removeprefix(f".{lock}.").removesuffix(".tmp")
    return path.name.startswith(f".{lock}.") and pid.isdigit() and alive(int(pid))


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

    def in_use(self) -> bool:
        """Whether acquire() would refuse the lock now (a live process or another host holds
        it), judged without taking it: a look that costs a file read."""
        stale, _ = self._stale()
        return not stale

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
        if not alive(pid):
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


def _user() -> str:
    try:
        return getpass.getuser()
    except (KeyError, OSError):
        return str(os.getuid())
