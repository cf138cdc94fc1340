"""The SemanticKITTI test server's submission zip: written, then checked as the server reads it.

The server is Codabench's competition 12448 (SemanticKITTI: Semantic Segmentation, single
scan) since February 2026, when CodaLab stopped taking submissions. Its format is the one
the dataset's authors document and validate in their API (README and validate_submission.py):

- the zip's root holds `sequences/` (not a folder around it) and, optionally,
  `description.txt`; nothing else (the server counts the label files of each sequence);
- `sequences/SS/predictions/FFFFFF.label` for every scan of every test sequence, with an
  entry for each of these folders (the authors' validator looks for them);
- a label file is one little-endian uint32 per point of the scan, in the scan's point order,
  the lower 16 bits the raw (not training) id of the class;
- description.txt, where given, names the method on the leaderboard in lines
  `name: ...`, `pdf url: ...`, `code url: ...` (without it the server shows Anonymous).
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np

from harness import atomic
from harness.errors import HarnessError

ROOT = "sequences"
DESCRIPTION = "description.txt"
DESCRIPTION_KEYS = ("name", "pdf url", "code url")
LABEL_BYTES = 4  # uint32


def label_file(sequence: str, frame: str) -> str:
    """A scan's prediction file inside the zip."""
    return f"{ROOT}/{sequence}/predictions/{int(frame):06d}.label"


def zip_path(out: Path) -> Path:
    """The zip beside the export folder `out`: OUT-predictions.zip. The folder's whole name
    (a dot in it is no suffix: run.1 and run.2 get two zips), `.` named as the folder it is."""
    folder = Path(out).absolute()
    return folder.with_name(folder.name + "-predictions.zip")


def check_zip_target(path: Path) -> None:
    """Before any prediction: the zip's place holds nothing or an earlier zip, which the
    export replaces; a folder or another file there is refused, not found at the end."""
    if path.is_dir():
        raise HarnessError(f"{path}: a folder where the export writes its zip; move it away")
    if path.exists() and not zipfile.is_zipfile(path):
        raise HarnessError(
            f"{path}: exists and is not a zip, where the export writes its zip; not replaced "
            "(move it away, or give --out another name)"
        )


# Line breaks of str.splitlines() that a file read line by line (the server's) does not break at.
_OTHER_BREAKS = "\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029"


def check_description(text: str, source: str | Path) -> None:
    """Refuse a description.txt that is not `key: value` lines of the server's keys, as the
    server reads it: lines end at a newline only (a U+2028 would join two of our lines into
    one of its), and a byte order mark would be part of its first key."""
    if text.startswith("\ufeff"):
        raise HarnessError(
            f"{source}: starts with a byte order mark (U+FEFF), which the server reads as part "
            "of the first key; save it as UTF-8 without one"
        )
    lines = [line.removesuffix("\r") for line in text.split("\n")]
    for number, line in enumerate(lines, 1):
        other = next((c for c in line if c in _OTHER_BREAKS), None)
        if other is not None:
            raise HarnessError(
                f"{source}: line {number} holds {ascii(other)}, a line break to some readers "
                "but not to the server's; write one key a line, lines ended by newlines"
            )
    for number, line in enumerate(lines, 1):
        key = line.partition(":")[0].strip()
        if line.strip() and (":" not in line or key not in DESCRIPTION_KEYS):
            raise HarnessError(
                f"{source}: line {number} ({line.strip()!r}) is not one of "
                f"{', '.join(k + ': ...' for k in DESCRIPTION_KEYS)}"
            )


def write_submission(path: Path, predictions: Path, description: str | None = None) -> Path:
    """Zip the folder `predictions` (which holds sequences/) as the server takes it."""
    files = sorted(
        p.relative_to(predictions) for p in predictions.glob(f"{ROOT}/*/predictions/*.label")
    )
    folders = {ROOT} | {str(f.parent) for f in files} | {str(f.parent.parent) for f in files}
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for folder in sorted(folders):
            archive.writestr(zipfile.ZipInfo(folder + "/"), b"")
        for file in files:
            archive.write(predictions / file, str(file))
        if description is not None:
            archive.writestr(DESCRIPTION, description)
    atomic.write_bytes(path, buffer.getvalue())
    return path


def check_submission(path: Path, scans: dict[str, dict[str, int]], raw_ids: np.ndarray) -> int:
    """Refuse, naming the first problem, a zip the server would not score as `scans` (sequence
    -> frame -> its points): another root, a folder entry or a scan's file missing, a file
    of another size than 4 bytes a point, a label whose lower 16 bits are none of `raw_ids`
    (a file written as another dtype), or a file the server does not expect. Returns the
    number of label files."""
    try:
        archive = zipfile.ZipFile(path)
    except (OSError, zipfile.BadZipFile) as exc:
        raise HarnessError(f"{path}: not a readable zip file ({exc})") from exc
    with archive:
        entries = {info.filename: info for info in archive.infolist()}
        stray = sorted(n for n in entries if n != DESCRIPTION and n.split("/")[0] != ROOT)
        if stray:
            raise HarnessError(
                f"{path}: {stray[0]!r} is outside {ROOT}/: the zip's root must hold {ROOT}/ "
                f"(and optionally {DESCRIPTION}), not a folder around it"
            )
        expected = {
            label_file(s, f): points for s, frames in scans.items() for f, points in frames.items()
        }
        folders = {ROOT + "/"} | {f"{ROOT}/{s}/" for s in scans}
        folders |= {f"{ROOT}/{s}/predictions/" for s in scans}
        files = {n for n, info in entries.items() if not info.is_dir() and n != DESCRIPTION}
        for problem, names in (
            ("the folder entry {} is missing", folders - set(entries)),
            ("{} is missing (a scan of the part without its prediction)", set(expected) - files),
            ("{} is no scan of the part (the server counts the files)", files - set(expected)),
        ):
            if names:
                raise HarnessError(f"{path}: " + problem.format(min(names)))
        valid = np.asarray(raw_ids, dtype=np.uint32)
        for name, points in sorted(expected.items()):
            size = entries[name].file_size
            if size != LABEL_BYTES * points:
                raise HarnessError(
                    f"{path}: {name} has {size} bytes; its scan has {points} points, so "
                    f"{LABEL_BYTES * points} bytes (one uint32 a point) are expected"
                )
            labels = np.frombuffer(archive.read(name), dtype="<u4") & 0xFFFF
            unknown = ~np.isin(labels, valid)
            if unknown.any():
                raise HarnessError(
                    f"{path}: {name} holds {int(unknown.sum())} labels that are no class's raw "
                    f"id (first {int(labels[unknown][0])}): raw-id uint32 labels are expected"
                )
        if DESCRIPTION in entries:
            check_description(
                archive.read(DESCRIPTION).decode("utf-8", "replace"), f"{path}: {DESCRIPTION}"
            )
    return len(expected)
