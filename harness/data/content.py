"""What a dataset file holds, as a digest: the data half of a run set's identity.

Every file a run reads is hashed whole (SHA-256, streamed in 1 MiB blocks), so two copies of a
dataset that differ in one label differ in their digest however equal their names and sizes.
Hashing terabytes on every `harness run` would cost minutes, so each digest is kept in a small
SQLite table of the cache folder, keyed by the file's resolved path, size, modification time
(ns) and inode: a file rewritten in place gets a new mtime and is read again. SQLite, not a
JSON file, because several `harness run` processes may hash at once and must not lose each
other's entries.
"""

from __future__ import annotations

import hashlib
import sqlite3
from collections.abc import Iterable
from pathlib import Path

from harness.errors import DataError

BLOCK = 1 << 20
CACHE_FILE = "file-digests.sqlite"
# New digests are committed in batches: one transaction (and fsync) per file would cost more
# than hashing a small file; a crash loses at most a batch, which is hashed again.
COMMIT_EVERY = 1000


def file_digest(path: Path) -> str:
    """SHA-256 of a file's bytes, read once in blocks (memory stays flat for any size)."""
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as handle:
            while block := handle.read(BLOCK):
                digest.update(block)
    except OSError as exc:
        raise DataError(path, f"cannot be read ({exc.strerror or exc})") from exc
    return digest.hexdigest()


class DigestCache:
    """Digests of files already hashed, valid while path, size, mtime and inode are unchanged.

    A cache that cannot be opened or written (read-only home, full disk) only costs time:
    every file is then hashed again, never trusted unread."""

    def __init__(self, folder: Path | None):
        self._db = None
        self._pending = 0
        if folder is None:
            return
        try:
            Path(folder).mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(Path(folder) / CACHE_FILE, timeout=30)
            self._db.execute(
                "CREATE TABLE IF NOT EXISTS digests (path TEXT PRIMARY KEY, size INTEGER, "
                "mtime_ns INTEGER, inode INTEGER, sha256 TEXT)"
            )
            # Point fingerprints (harness/data/fingerprint.py), keyed by the content digest
            # of the files a scan is read from: the same bytes give the same points.
            self._db.execute(
                "CREATE TABLE IF NOT EXISTS point_fingerprints (key TEXT PRIMARY KEY, "
                "points INTEGER, digest TEXT, sketch BLOB)"
            )
        except (OSError, sqlite3.Error):
            self._db = None

    def digest(self, path: Path) -> tuple[int, str]:
        """(size, sha256) of `path`; a missing file is a DataError naming it."""
        try:
            resolved = Path(path).resolve()
            stat = resolved.stat()
        except OSError as exc:
            raise DataError(path, f"cannot be read ({exc.strerror or exc})") from exc
        key = (stat.st_size, stat.st_mtime_ns, stat.st_ino)
        cached = self._lookup(str(resolved), key)
        if cached is None:
            cached = file_digest(resolved)
            self._store(str(resolved), key, cached)
        return stat.st_size, cached

    def _lookup(self, path: str, key: tuple[int, int, int]) -> str | None:
        if self._db is None:
            return None
        try:
            row = self._db.execute(
                "SELECT size, mtime_ns, inode, sha256 FROM digests WHERE path = ?", (path,)
            ).fetchone()
        except sqlite3.Error:
            return None
        return row[3] if row is not None and tuple(row[:3]) == key else None

    def _store(self, path: str, key: tuple[int, int, int], sha256: str) -> None:
        if self._db is None:
            return
        try:
            self._db.execute(
                "INSERT OR REPLACE INTO digests VALUES (?, ?, ?, ?, ?)", (path, *key, sha256)
            )
            self._pending += 1
            if self._pending >= COMMIT_EVERY:
                self._commit()
        except sqlite3.Error:
            pass  # a busy or read-only cache: the next run hashes this file again

    def stored_fingerprint(self, key: str) -> tuple[int, str, bytes] | None:
        """(points, digest, sketch bytes) stored under `key`, or None."""
        if self._db is None:
            return None
        try:
            row = self._db.execute(
                "SELECT points, digest, sketch FROM point_fingerprints WHERE key = ?", (key,)
            ).fetchone()
        except sqlite3.Error:
            return None
        return None if row is None else (int(row[0]), str(row[1]), bytes(row[2]))

    def store_fingerprint(self, key: str, points: int, digest: str, sketch: bytes) -> None:
        if self._db is None:
            return
        try:
            self._db.execute(
                "INSERT OR REPLACE INTO point_fingerprints VALUES (?, ?, ?, ?)",
                (key, points, digest, sketch),
            )
            self._pending += 1
            if self._pending >= COMMIT_EVERY:
                self._commit()
        except sqlite3.Error:
            pass  # as in _store: computed again next time

    def _commit(self) -> None:
        try:
            self._db.commit()
        except sqlite3.Error:
            self._db.rollback()
        self._pending = 0

    def close(self) -> None:
        if self._db is not None:
            self._commit()
            self._db.close()
            self._db = None


def files_digest(entries: Iterable[tuple[str, Path]], cache: DigestCache) -> dict:
    """Bytes and one digest of (group, file name, size, content) over `entries` (group: the
    sequence a file belongs to), each path once, in the order given."""
    seen: set[Path] = set()
    listed = []
    total = 0
    for group, path in entries:
        if path in seen:
            continue
        seen.add(path)
        size, sha = cache.digest(path)
        total += size
        listed.append(f"{group}/{path.name}:{size}:{sha}")
    text = "\n".join(listed)
    return {"bytes": total, "content": hashlib.sha256(text.encode()).hexdigest()[:16]}
