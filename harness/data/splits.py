"""Splits as data: which dataset, which sequences in each part, which classes, which box.

A split is a YAML file in splits/ (shipped in the wheel as harness_splits); a path to
any YAML file of the same schema works too. Loading validates every key and names
the file and key that is wrong.
"""

from __future__ import annotations

import re
from collections import Counter
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path
from typing import Any

from harness.data import labels as label_maps
from harness.data.readers import known_datasets, reader_for
from harness.data.toy import Sensor
from harness.errors import ConfigError
from harness.names import check_name
from harness.yamltext import load_strict

# `frames` (a selection of scans within the sequences) is read by the part's frame
# selection; it is a known key here so a part using it is not refused as a typo.
PART_KEYS = ("sequences", "scans", "labelled", "frames")
# The most frames one `frames:` selection may name: above any sequence of SemanticKITTI
# (4,661 scans) or PandaSet (80) many times over, and checked before a range is expanded.
MAX_FRAMES = 100_000
TOY_KEYS = ("seed", "sensor", "sequences")
TOY_SEQUENCE_KEYS = ("scans", "without")
# The paper's small-data protocol; a split of another protocol says so with `setup:`.
DEFAULT_SETUP = "small-data"


@dataclass(frozen=True)
class Part:
    name: str
    sequences: tuple[str, ...]
    scans: int | None  # expected number of scans, where known
    labelled: bool = True
    # Frame names kept from each sequence (None: all); listed frames absent on disk are
    # simply not found, so `scans` states the count the part must have.
    frames: tuple[str, ...] | None = None

    def select(self, names: list[str]) -> list[str]:
        """The frames of a sequence listing that this part uses, in listing order."""
        if self.frames is None:
            return names
        wanted = set(self.frames)
        return [n for n in names if n in wanted]


# What a subset draws: single frames, or whole sequences with every frame of each.
SUBSET_UNITS = ("frames", "sequences")


@dataclass(frozen=True)
class Subset:
    """A recorded selection of one part's frames (a draw of a label-efficiency curve,
    harness/data/subsets.py). It is part of the split's content, so a subset's runs form a
    run set of their own and its frames are the ones the data fingerprint hashes."""

    part: str
    by: str  # one of SUBSET_UNITS
    size: int  # frames or sequences drawn
    draw: int  # which draw of this size (draws of one index are nested across sizes)
    seed: int  # of the draw (harness/seeding.py's derive_seed of the split, part, unit, draw)
    frames: tuple[str, ...]  # "sequence/frame" of every frame kept, in the part's order

    @property
    def label(self) -> str:
        return f"{self.part}-{self.size}{self.by[0]}-draw{self.draw}"


@dataclass(frozen=True)
class Split:
    name: str
    dataset: str
    description: str
    classes: tuple[str, ...]
    parts: dict[str, Part]
    crop_min: tuple[float, float, float]
    crop_max: tuple[float, float, float]
    voxel_size: float
    range_fov_up: float  # degrees
    range_fov_down: float
    notes: tuple[str, ...] = ()
    toy: dict[str, Any] | None = None  # generator settings of a simulated split
    # The sensor's height (m) above the scan frame's origin, where the scan frame is not the
    # sensor's own: the range image measures elevation from it under model.range_origin=sensor.
    range_origin_z: float = 0.0
    # Which recipe of each method applies (methods/recipes/*.yaml, `setups:`).
    setup: str = DEFAULT_SETUP
    source: str = ""
    subset: Subset | None = None  # the part's frames a label-efficiency run keeps

    def part(self, name: str) -> Part:
        if name not in self.parts:
            raise ConfigError(
                f"split {self.name} has no part {name!r}; it has {', '.join(self.parts)}"
            )
        return self.parts[name]

    def range_origin_height(self, range_origin: str) -> float:
        """Height (m) above the scan frame's origin the range image's elevation is measured
        from under `model.range_origin`: 0 for "scan" (the authors' arithmetic), the
        sensor's height for "sensor"."""
        return self.range_origin_z if range_origin == "sensor" else 0.0

    @property
    def label_map(self) -> label_maps.LabelMap:
        return reader_for(self.dataset).label_map()


def split_files() -> dict[str, Path]:
    """Bundled split name -> file."""
    folder = resources.files("harness_splits")
    return {
        Path(str(entry)).stem: Path(str(entry))
        for entry in folder.iterdir()
        if str(entry).endswith(".yaml")
    }


def known_splits() -> list[str]:
    return sorted(split_files())


def load_split(name_or_path: str | Path) -> Split:
    """A bundled split by name, or a split YAML file by path."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") and path.is_file():
        return parse_split(path.read_text(), str(path))
    files = split_files()
    if str(name_or_path) not in files:
        raise ConfigError(
            f"unknown split {str(name_or_path)!r}; known splits: {', '.join(sorted(files))}"
        )
    file = files[str(name_or_path)]
    return parse_split(file.read_text(), f"splits/{file.name}")


def parse_split(text: str, source: str) -> Split:
    data = load_strict(text, source)
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping at the top level")
    get = Fields(data, source)
    dataset = get.choice("dataset", tuple(known_datasets()))
    reader = reader_for(dataset)
    expected = reader.label_map().class_names
    classes = tuple(get.str_list("classes")) if "classes" in data else expected
    if classes != expected:
        raise ConfigError(
            f"{source}: key 'classes' must list the {dataset} training classes in order: {list(expected)}"
        )
    parts_raw = get.mapping("parts")
    if "train" not in parts_raw:
        raise ConfigError(f"{source}: key 'parts' needs a 'train' part")
    parts = {name: _parse_part(name, raw, source) for name, raw in parts_raw.items()}
    _refuse_shared_sequences(parts, source)
    # The box, voxel and range image default to the dataset's own (its DATASET.defaults).
    defaults = reader.defaults
    crop_min, crop_max = defaults.crop_min, defaults.crop_max
    if "crop" in data:
        cget = Fields(get.mapping("crop"), source, "crop.")
        cget.known(("min", "max"))
        crop_min, crop_max = cget.vector3("min"), cget.vector3("max")
    if any(lo >= hi for lo, hi in zip(crop_min, crop_max)):
        raise ConfigError(f"{source}: key 'crop': every min must be below its max")
    voxel = get.positive_float("voxel_size") if "voxel_size" in data else defaults.voxel_size
    fov_up, fov_down = defaults.range_fov_up, defaults.range_fov_down
    origin_z = defaults.range_origin_z
    if "range_image" in data:
        rget = Fields(get.mapping("range_image"), source, "range_image.")
        rget.known(("fov_up", "fov_down", "origin_z"))
        fov_up, fov_down = rget.float("fov_up"), rget.float("fov_down")
        if "origin_z" in rget.data:
            origin_z = rget.float("origin_z")
    if fov_up <= fov_down:
        raise ConfigError(f"{source}: key 'range_image': fov_up must be above fov_down")
    known = {"name", "dataset", "description", "classes", "parts", "crop", "voxel_size",
             "range_image", "notes", "toy", "setup"}  # fmt: skip
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"{source}: unknown keys {unknown}; known keys: {sorted(known)}")
    toy = data.get("toy")
    if toy is not None:
        _check_toy(toy, source)
    return Split(
        name=check_name(get.str("name"), f"{source}: key 'name'"),
        dataset=dataset,
        description=get.str("description"),
        classes=classes,
        parts=parts,
        crop_min=crop_min,
        crop_max=crop_max,
        voxel_size=voxel,
        range_fov_up=fov_up,
        range_fov_down=fov_down,
        range_origin_z=origin_z,
        notes=tuple(get.str_list("notes")) if "notes" in data else (),
        toy=toy,
        setup=get.str("setup") if "setup" in data else DEFAULT_SETUP,
        source=source,
    )


def _parse_part(part_name: str, part_raw: Any, source: str) -> Part:
    """One entry of a split's `parts`, checked."""
    check_name(part_name, f"{source}: key 'parts'")  # names table files
    pget = Fields(part_raw, source, f"parts.{part_name}.")
    pget.known(PART_KEYS)
    sequences = pget.names("sequences")
    twice = sorted({s for s in sequences if sequences.count(s) > 1})
    if twice:
        raise pget._fail("sequences", f"lists {twice} more than once")
    frames = pget.optional_frames("frames")
    scans = pget.optional_int("scans")
    if frames is not None and scans is None:
        raise ConfigError(
            f"{source}: key 'parts.{part_name}.scans': missing: a part that selects "
            "frames must state how many it has"
        )
    return Part(
        name=str(part_name),
        sequences=tuple(sequences),
        scans=scans,
        labelled=pget.optional_bool("labelled", True),
        frames=frames,
    )


def _refuse_shared_sequences(parts: dict[str, Part], source: str) -> None:
    """A scan in two parts scores a model on its own training scans: parts may share a
    sequence only where both pick frames (`frames:`) and no frame is picked twice."""
    listed = list(parts.values())
    for i, first in enumerate(listed):
        for second in listed[i + 1 :]:
            for sequence in sorted(set(first.sequences) & set(second.sequences)):
                if first.frames is None or second.frames is None:
                    shared = f"sequence {sequence!r} (all of its frames)"
                else:
                    both = sorted(set(first.frames) & set(second.frames))
                    if not both:
                        continue
                    shared = f"frames {both[:5]}{' ...' if len(both) > 5 else ''} of {sequence!r}"
                raise ConfigError(
                    f"{source}: key 'parts.{second.name}': {shared} also in part "
                    f"{first.name}; a part never repeats another part's scans"
                )


def _check_toy(toy: Any, source: str) -> None:
    """The simulated dataset's settings, checked before anything is generated."""
    tget = Fields(toy, source, "toy.")
    tget.known(TOY_KEYS)
    if "seed" in toy:
        tget.optional_int("seed")
    if "sensor" in toy:
        sensor = Fields(toy["sensor"], source, "toy.sensor.")
        sensor.known(tuple(f.name for f in fields(Sensor)))
        for f in fields(Sensor):
            if f.name in toy["sensor"]:
                value = sensor.float(f.name)
                if f.type in (int, "int") and value != int(value):
                    raise sensor._fail(f.name, f"expected a whole number, got {value}")
        try:
            Sensor(**toy["sensor"])
        except ConfigError as exc:
            raise ConfigError(f"{source}: key 'toy.sensor': {exc}") from None
    sequences = tget.mapping("sequences")
    for name, spec in sequences.items():
        check_name(name, f"{source}: key 'toy.sequences'")  # generated as a folder
        sget = Fields(spec, source, f"toy.sequences.{name}.")
        sget.known(TOY_SEQUENCE_KEYS)
        if sget.optional_int("scans") in (None, 0):
            raise sget._fail(
                "scans", f"expected a whole number of at least 1, got {spec.get('scans')!r}"
            )
        if "without" in spec and spec["without"] != []:
            sget.str_list("without")


class Fields:
    """Typed access to one mapping of a YAML file, with errors naming file and key (split
    files and the experiment plans, harness/report/plan.py)."""

    def __init__(self, data: Any, source: str, prefix: str = ""):
        if not isinstance(data, dict):
            raise ConfigError(f"{source}: key '{prefix.rstrip('.')}': expected a mapping")
        self.data, self.source, self.prefix = data, source, prefix

    def _fail(self, key: str, problem: str) -> ConfigError:
        return ConfigError(f"{self.source}: key '{self.prefix}{key}': {problem}")

    def known(self, keys: tuple[str, ...]) -> None:
        unknown = sorted(str(k) for k in set(self.data) - set(keys))
        if unknown:
            raise self._fail(unknown[0], f"unknown key; known keys: {', '.join(keys)}")

    def _value(self, key: str) -> Any:
        if key not in self.data:
            raise self._fail(key, "missing")
        return self.data[key]

    def str(self, key: str) -> str:
        value = self._value(key)
        if not isinstance(value, str) or not value:
            raise self._fail(key, f"expected a non-empty string, got {value!r}")
        return value

    def choice(self, key: str, options: tuple[str, ...]) -> str:
        value = self.str(key)
        if value not in options:
            raise self._fail(key, f"{value!r} is not one of {list(options)}")
        return value

    def str_list(self, key: str) -> list[str]:
        value = self._value(key)
        if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
            raise self._fail(
                key, f"expected a non-empty list of strings (quote sequence names), got {value!r}"
            )
        return value

    def names(self, key: str) -> list[str]:
        """A list of plain names (harness/names.py): each becomes a folder read or written."""
        value = self.str_list(key)
        for name in value:
            check_name(name, f"{self.source}: key '{self.prefix}{key}'")
        return value

    def mapping(self, key: str) -> dict:
        value = self._value(key)
        if not isinstance(value, dict) or not value:
            raise self._fail(key, f"expected a non-empty mapping, got {value!r}")
        return value

    def float(self, key: str) -> float:
        value = self._value(key)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self._fail(key, f"expected a number, got {value!r}")
        return float(value)

    def positive_float(self, key: str) -> float:
        value = self.float(key)
        if value <= 0:
            raise self._fail(key, f"expected a positive number, got {value}")
        return value

    def vector3(self, key: str) -> tuple[float, float, float]:
        value = self._value(key)
        if (
            not isinstance(value, list)
            or len(value) != 3
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
        ):
            raise self._fail(key, f"expected a list of three numbers, got {value!r}")
        return (float(value[0]), float(value[1]), float(value[2]))

    def optional_int(self, key: str) -> int | None:
        if key not in self.data:
            return None
        value = self.data[key]
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise self._fail(key, f"expected a non-negative whole number, got {value!r}")
        return value

    def optional_frames(self, key: str) -> tuple[str, ...] | None:
        """Frame names from "A-B" (inclusive, names as wide as A and B) or a list of
        names and such ranges; None where the key is absent."""
        if key not in self.data:
            return None
        value = self.data[key]
        entries = [value] if isinstance(value, str) else value
        if (
            not isinstance(entries, list)
            or not entries
            or not all(isinstance(e, str) for e in entries)
        ):
            raise self._fail(
                key,
                f'expected "first-last" or a non-empty list of quoted frame names, got {value!r}',
            )
        names: list[str] = []
        for entry in entries:
            first, dash, last = entry.partition("-")
            if not dash:
                names.append(entry)
                continue
            # ASCII digits only: str.isdigit() also takes '²' and Arabic-Indic digits.
            ascii_digits = re.fullmatch(r"[0-9]+", first) and re.fullmatch(r"[0-9]+", last)
            if not (ascii_digits and len(first) == len(last)):
                raise self._fail(
                    key, f'range {entry!r}: expected digits of equal width, e.g. "00-49"'
                )
            if int(first) > int(last):
                raise self._fail(key, f"range {entry!r}: the first frame is after the last")
            if int(last) - int(first) + 1 + len(names) > MAX_FRAMES:
                raise self._fail(key, f"range {entry!r}: selects more than {MAX_FRAMES} frames")
            names += [f"{i:0{len(first)}d}" for i in range(int(first), int(last) + 1)]
        repeated = sorted(n for n, count in Counter(names).items() if count > 1)
        if repeated:
            raise self._fail(key, f"frames listed more than once: {repeated}")
        return tuple(names)

    def whole(self, key: str, low: int) -> int:
        value = self._value(key)
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise self._fail(key, f"expected a whole number of at least {low}, got {value!r}")
        return value

    def list_of_mappings(self, key: str) -> list[dict]:
        value = self._value(key)
        if not isinstance(value, list) or not value or not all(isinstance(v, dict) for v in value):
            raise self._fail(key, f"expected a non-empty list of mappings, got {value!r}")
        return value

    def optional_bool(self, key: str, default: bool) -> bool:
        value = self.data.get(key, default)
        if not isinstance(value, bool):
            raise self._fail(key, f"expected true or false, got {value!r}")
        return value
