"""What `harness run` refuses before any training: each check once, each with one message.

The request (an evaluation part a run cannot score, a checkpoint policy that would select on
training data, a split with nothing to score), the laser root, and the data of every part a
run reads: its scan count (harness/data/dataset.py refuses another count wherever frames are
listed), and for the scored parts, read first after training, their label files and every
scan (harness/data/inventory.py, which `harness splits check` reports from too).
"""

from __future__ import annotations

import warnings
from pathlib import Path

from harness.config import RunConfig
from harness.data.dataset import part_frames
from harness.data.inventory import scan_problems, shared_scans
from harness.data.readers import laser_row_datasets, reader_for
from harness.data.splits import Split
from harness.errors import ConfigError, DataWarning, HarnessError
from harness.train.engine import scored_parts


def check_request(split: Split, config: RunConfig, eval_part: str) -> None:
    """Refuse what would give a silent zero or select on test."""
    requested = split.part(eval_part)
    if eval_part == "train" or not requested.labelled:
        what = "is the training part" if eval_part == "train" else "has no labels"
        raise HarnessError(
            f"--eval-part {eval_part}: part {eval_part} of split {split.name} {what}, so a run "
            f"cannot score it; predict it with `harness export --part {eval_part}` (and the "
            "official evaluation server)"
        )
    if config.train.trainval and config.train.checkpoint_policy == "best":
        raise ConfigError(
            "train.checkpoint_policy=best selects on val, which train.trainval=true trains on"
        )
    if not scored_parts(split):
        raise ConfigError(f"split {split.name}: no labelled part besides train to score")


def check_laser_root(config: RunConfig, split: Split) -> None:
    """A laser root is used by a dataset with laser rows (PandaSet) alone, and must exist."""
    laser_root = config.data.laser_root
    if laser_root is None:
        return
    if not reader_for(split.dataset).laser_rows:
        raise HarnessError(
            f"data.laser_root={laser_root}: laser rows are read for "
            f"{' and '.join(laser_row_datasets())} only, split {split.name} is {split.dataset}"
        )
    if not Path(laser_root).is_dir():
        raise HarnessError(f"data.laser_root={laser_root}: no such folder")


def check_parts(split: Split, root: Path, config: RunConfig, cache_dir: Path) -> None:
    """Every part the run trains on or scores is on disk with the scans the split expects
    (listing them is cheap: a wrong --root fails here, before anything is written), and no
    two parts share a scan (a sequence linked or copied into another part, a scan's points
    reordered); a near-copy (most points of a scan in a scan of another part) is a warning."""
    for part in dict.fromkeys(config.train.parts + scored_parts(split)):
        part_frames(split, root, (part,))
    shared = shared_scans(split, root, cache_dir)
    if shared.copies:
        more = f" (and {len(shared.copies) - 1} more)" if len(shared.copies) > 1 else ""
        raise HarnessError(shared.copies[0] + more)
    for line in shared.near:  # maybe a real scene scanned twice: the user judges
        warnings.warn(line, DataWarning, stacklevel=2)


def check_scans(split: Split, root: Path, config: RunConfig, progress: bool) -> None:
    """The scored parts, first read after training, have their label files and readable
    scans (every scan is read: the slow check, so it comes last)."""
    for part in scored_parts(split):
        problems = scan_problems(split, root, part, config.data.laser_root, progress)
        if problems:
            more = (
                f" (and {len(problems) - 1} more, see `harness splits check`)"
                if len(problems) > 1
                else ""
            )
            raise HarnessError(f"part {part}: {problems[0]}{more}")
