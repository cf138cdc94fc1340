"""Where the harness keeps what it derives from data and can make again: the generated toy
datasets (one folder per split and generator settings, made here) and the Instance CutMix banks
(keyed by harness/data/augment.py).

The folder is $HARNESS_CACHE, else $XDG_CACHE_HOME/harness, else ~/.cache/harness. A toy
dataset is generated into a staging folder and renamed into place when complete, so a crash
never leaves a half-made dataset that a later run would take for finished.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
from pathlib import Path

from harness.data import toy
from harness.data.splits import Split
from harness.names import sanitise


def default_cache_dir() -> Path:
    if os.environ.get("HARNESS_CACHE"):
        return Path(os.environ["HARNESS_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "harness"


def toy_root(split: Split, cache_dir: Path, progress: bool = True) -> Path:
    """The simulated dataset of a toy split, generated on first use into the cache."""
    config = toy.toy_config(split.toy)
    key = hashlib.sha256(json.dumps(split.toy, sort_keys=True).encode()).hexdigest()[:10]
    root = cache_dir / "toy" / f"{sanitise(split.name)}-{key}"
    if (root / "toy.json").is_file():
        print(f"using the {split.name} dataset in {root}", file=sys.stderr)
        return root
    staging = root.with_name(root.name + f".partial-{os.getpid()}")
    shutil.rmtree(staging, ignore_errors=True)
    print(f"generating the {split.name} dataset into {root}", file=sys.stderr)
    try:
        toy.make_toy(staging, config, progress=progress)
    except BaseException:  # never leave a half-generated dataset behind
        shutil.rmtree(staging, ignore_errors=True)
        raise
    try:
        staging.rename(root)
    except OSError:  # another process finished first: use its copy
        shutil.rmtree(staging, ignore_errors=True)
    return root
