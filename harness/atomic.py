"""Atomic writes: a reader never sees a half-written file or a half-rewritten output folder, a
crash never leaves one."""

from __future__ import annotations

import contextlib
import fcntl
import glob
import os
import shutil
import signal
import socket
import tempfile
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path

from harness.errors import HarnessError
from harness.processes import alive


def write_bytes(path: str | Path, payload: bytes) -> None:
    """Write `path` whole or not at all; a full disk or a read-only folder is a one-line error."""
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        with os.fdopen(fd, "wb") as handle:
            handle.write(payload)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise HarnessError(f"{path}: cannot be written ({exc.strerror or exc})") from exc
        raise


def write_text(path: str | Path, text: str) -> None:
    write_bytes(path, text.encode("utf-8"))


OUTPUT_MARK = ".harness-output"  # lists the files the harness wrote, so it may replace them
MARK_HEADER = "# written by the harness, replaced whole on rewrite; the files it wrote:"


def check_replaceable(out: str | Path) -> Path:
    """`out` resolved, refused (one line) where replacing it whole would lose something: a
    file, or a folder holding a file the harness did not write there. Call it before long
    work, so the refusal comes before hours of training."""
    out = Path(out).resolve()
    if out.exists() and not out.is_dir():
        raise HarnessError(f"{out}: --out is a file, not a folder")
    if not out.is_dir():
        return out
    mark = out / OUTPUT_MARK
    ours = set(mark.read_text().splitlines()[1:]) if mark.is_file() else set()
    ours.add(OUTPUT_MARK)
    for path in sorted(out.rglob("*")):
        if (path.is_file() or path.is_symlink()) and str(path.relative_to(out)) not in ours:
            raise HarnessError(
                f"{out}: --out holds {path.relative_to(out)}, which the harness did not write "
                "there; it replaces its output folder whole, so give a new or empty folder"
            )
    return out


def _host() -> str:
    """This host's name without the '-' and '.' that separate a staging folder's fields."""
    return socket.gethostname().replace("-", "_").replace(".", "_")


def _owner() -> str:
    """Host and pid of this process, as staging folders are named: a pid alone could be
    another host's live writer on a shared filesystem."""
    return f"{_host()}_{os.getpid()}"


def moved_into(paths: list[Path], staging: Path, out: Path) -> list[Path]:
    """Where files written into a staging folder lie once it has become `out`."""
    return [out / Path(p).relative_to(staging) for p in paths]


@contextlib.contextmanager
def replaced_folder(out: str | Path) -> Iterator[Path]:
    """Write a whole output folder or nothing: yields a staging folder beside `out`; when the
    block ends normally the staging folder takes the place of `out` (the old one is removed),
    so a reader sees the previous set complete or the new one, never a mixture. An exception,
    Ctrl-C or SIGTERM removes the staging folder and leaves `out` as it was; staging folders
    of killed processes are removed by the next writer. Two writers of one folder each stage
    their own and swap in turn under a lock: the last one's set stands, complete.

    A folder holding anything the harness did not write there (OUTPUT_MARK lists every file
    it wrote) is refused rather than replaced, so neither `--out .` nor a paper's main.tex put
    beside the tables is ever deleted. A symlinked `--out` has its target replaced, never the
    link."""
    out = check_replaceable(out)
    _remove_dead_staging(out)
    staging = out.with_name(f".{out.name}.staging-{_owner()}-{uuid.uuid4().hex[:8]}")
    try:
        staging.mkdir(parents=True)
    except OSError as exc:
        raise HarnessError(f"{out.parent}: cannot write there ({exc.strerror or exc})") from exc
    previous = _terminate_as_exit()
    try:
        yield staging
        written = sorted(str(p.relative_to(staging)) for p in staging.rglob("*") if p.is_file())
        (staging / OUTPUT_MARK).write_text("\n".join([MARK_HEADER, *written]) + "\n")
        _swap_in(staging, out)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        shutil.rmtree(staging, ignore_errors=True)


def _terminate_as_exit():
    """Let SIGTERM unwind like Ctrl-C (so `finally` cleans up); None off the main thread."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def stop(signum, frame):
        raise SystemExit(128 + signum)

    return signal.signal(signal.SIGTERM, stop)


def _swap_in(staging: Path, out: Path) -> None:
    # One swap at a time in a folder, so each writer's set lands whole: the lock is on the
    # parent folder itself, which leaves no lock file beside the output.
    parent = os.open(out.parent, os.O_RDONLY)
    try:
        fcntl.flock(parent, fcntl.LOCK_EX)
        old = out.with_name(f".{out.name}.old-{_owner()}-{uuid.uuid4().hex[:8]}")
        # No SIGTERM between the two renames: `out` is never missing when one lands.
        blocked = threading.current_thread() is threading.main_thread()
        if blocked:
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
        try:
            if out.exists():
                os.replace(out, old)
            os.replace(staging, out)
        finally:
            if blocked:
                signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})
        shutil.rmtree(old, ignore_errors=True)
    finally:
        os.close(parent)


def _remove_dead_staging(out: Path) -> None:
    host = _host()
    for path in out.parent.glob(f".{glob.escape(out.name)}.*-*-*"):
        kind, owner = path.name[len(out.name) + 2 :].split("-")[:2]
        writer_host, _, pid = owner.rpartition("_")
        if kind in ("staging", "old") and writer_host == host and pid.isdigit():
            if not alive(int(pid)):
                shutil.rmtree(path, ignore_errors=True)
