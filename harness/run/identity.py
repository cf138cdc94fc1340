"""Run identity: the run set a run belongs to.

A run set is (method, split, variant, digest). The digest covers everything that can
change the numbers: the resolved configuration without bookkeeping fields, the split's
resolved content (parts, sequences, classes, crop, voxel, range image, toy generator),
the content of the data actually read (per part: scans, bytes and a digest of every file's
bytes, labels, poses and laser rows included; harness/data/content.py), how it executes
(device class, fp32 or mixed precision, process count), a digest of the code that computes
a run (harness/run/code_digest.py) and the version of the harness's training protocol. The
dataset's location is not part of it (moving a dataset keeps its runs), its content is. A variant
is a short name: given with --variant (a named entry of harness/variants.yaml), else
derived from the overrides against the method's defaults. Folder names are built from
sanitised identifiers, never from raw strings of a YAML file.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness import numerics
from harness.config import RunConfig, apply_overrides, config_digest, science_config
from harness.data.content import DigestCache
from harness.data.splits import Split
from harness.errors import ConfigError
from harness.names import sanitise, stable_hash
from harness.variants import DEFAULT_VARIANT, known_variants, variant_overrides

# Split fields that describe rather than define it (the name is part of the run set itself;
# the setup only picks the recipe, whose every value is in the config digest).
SPLIT_DESCRIPTION = ("name", "description", "notes", "source", "setup")

# What the harness does with a configuration beyond its values: random streams, orders of
# ties, the training loop. Raised with every change that alters the numbers one
# configuration gives on the same data, so that runs of the old code and of the new never
# pool into one run set, and a finished run of the old code does not stand for the new.
# 2: DropPath seeded per rank and epoch; neighbour ties by distance, self, index.
PROTOCOL_VERSION = 2


def split_content(split: Split) -> dict[str, Any]:
    data = dataclasses.asdict(split)
    for key in SPLIT_DESCRIPTION:
        data.pop(key, None)
    if data.get("subset") is None:
        data.pop("subset", None)  # a whole split keeps the digest it had before subsets
    return data


def data_fingerprint(
    split: Split,
    root: str | Path,
    parts: tuple[str, ...],
    cache_dir: Path | None = None,
    laser_root: str | None = None,
) -> dict[str, dict]:
    """Per part: scans, bytes and a digest of every file's content (harness/data/content.py),
    each file once (frames may share one, such as a sequence's poses). Digests are cached in
    `cache_dir` by path, size and mtime, so only new or changed files are read."""
    # Imported here: the dataset module imports torch (1.6 s), which the commands that
    # read records (tables, report) never need.
    from harness.data.dataset import frames_digest, part_frames

    out = {}
    for part in parts:
        frames = part_frames(split, root, (part,))
        digest = frames_digest(split, root, frames, DigestCache(cache_dir), laser_root)
        out[part] = {"scans": len(frames), **digest}
    return out


def execution(
    device_type: str, amp: bool, processes: int, method: dict[str, Any] | None = None
) -> dict[str, Any]:
    """How a run executes, as far as it changes the numbers: the device class, the precision
    actually used (mixed only on CUDA), the process count (each process takes its share of
    the batch and its own DropPath stream), whether BatchNorm is synchronised, and what the
    method says the device decides (`method`: Method.execution, e.g. a sparse backend), and
    on a CPU the numerics mode in force (with the CPU's instruction-set class where it is
    native; harness/numerics.py). Thread counts and library versions are recorded, not in
    the digest: the portable mode fixes what of them changes numbers."""
    return {
        **numerics.identity(device_type),
        "device": device_type,
        "precision": "mixed" if amp and device_type == "cuda" else "fp32",
        "processes": int(processes),
        "sync_batchnorm": processes > 1 and device_type == "cuda",
        **(method or {}),
    }


@dataclass(frozen=True)
class RunIdentity:
    method: str
    split: str
    variant: str
    digest: str  # of config, split content, data, execution, code and protocol
    config_digest: str
    split_digest: str
    data: dict[str, dict]
    execution: dict[str, Any]
    code_digest: str
    protocol_version: int

    @property
    def folder(self) -> str:
        return f"{sanitise(self.variant)}-{self.digest}"

    @property
    def data_digest(self) -> str:
        return stable_hash(self.data)[:12]

    def to_dict(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "data_digest": self.data_digest}


def identify(
    method_name: str,
    split: Split,
    config: RunConfig,
    variant: str,
    data: dict[str, dict],
    execution: dict[str, Any],
    code: str,
) -> RunIdentity:
    parts = {
        "config": science_config(config),
        "split": split_content(split),
        "data": data,
        "execution": execution,
        "code": code,
        "protocol": PROTOCOL_VERSION,
    }
    return RunIdentity(
        method=method_name,
        split=split.name,
        variant=variant,
        digest=stable_hash(parts)[:12],
        config_digest=config_digest(config),
        split_digest=stable_hash(parts["split"])[:12],
        data=data,
        execution=execution,
        code_digest=code,
        protocol_version=PROTOCOL_VERSION,
    )


def _flat(data: dict[str, Any]) -> dict[str, Any]:
    return {
        f"{section}.{key}": value
        for section, values in data.items()
        if isinstance(values, dict)
        for key, value in values.items()
    }


def _changes(config: RunConfig, base: RunConfig) -> dict[str, Any]:
    mine, theirs = _flat(science_config(config)), _flat(science_config(base))
    return {k: v for k, v in sorted(mine.items()) if theirs.get(k) != v}


def derive_variant(
    base: RunConfig, config: RunConfig, named: str | None = None, options: type | None = None,
    rescale=None,
) -> str:  # fmt: skip
    """The variant name of `config` against the method's defaults `base`.

    With `named` (from --variant), the name itself, plus the keys --set changed on top;
    without, the named variant whose changes are exactly these, else "default" when
    nothing changed, else a name spelt from the changed keys (e.g. depth-4+epochs-6).
    `rescale` (a budget: config -> its assignments) is applied to every configuration
    compared, so that a budget's schedule is not spelt into the name (the record and the
    run-set digest hold it)."""

    def fit(c: RunConfig) -> RunConfig:
        return apply_overrides(c, rescale(c), options) if rescale else c

    if named is not None and named != DEFAULT_VARIANT:
        start = fit(apply_overrides(base, variant_overrides(named, base.method), options))
        extra = _changes(config, start)
        return named + ("+" + _spell(extra) if extra else "")
    changes = _changes(config, fit(base))
    if not changes:
        return DEFAULT_VARIANT
    for name, variant in sorted(known_variants().items()):
        if not variant.applies_to(base.method):
            continue
        try:
            named_config = fit(apply_overrides(base, list(variant.overrides), options))
        except ConfigError:
            continue  # a variant that does not apply to this method (e.g. planes it lacks)
        if _changes(named_config, fit(base)) == changes:
            return name
    return _spell(changes)


def _spell(changes: dict[str, Any]) -> str:
    def value(v: Any) -> str:
        if isinstance(v, list):
            return ",".join(map(str, v))
        return json.dumps(v) if not isinstance(v, str) else v

    return sanitise("+".join(f"{key.split('.')[-1]}-{value(v)}" for key, v in changes.items()))
