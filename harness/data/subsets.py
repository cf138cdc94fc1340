"""Nested random subsets of a split's part, for label-efficiency curves.

A draw orders the part's units (frames, or sequences) by a hash of (draw seed, unit name)
and a subset of size k keeps the first k units of that order: the subsets of one draw index
are nested (size 6 within size 12 within ...), the same for every method (the seed names the
split, part, unit and draw, never the method), and independent of the library that shuffles,
of the listing order and of units added later. The kept frames stay in the part's own order.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import re
from dataclasses import dataclass
from pathlib import Path

from harness.data.dataset import FrameRef, part_frames
from harness.data.splits import SUBSET_UNITS, Split, Subset
from harness.errors import ConfigError
from harness.seeding import derive_seed

_COUNT = re.compile(r"[0-9]+")
_FRACTION = re.compile(r"[0-9]*\.[0-9]+")


@dataclass(frozen=True)
class SubsetPlan:
    """Which subsets a curve draws from one part: unit, sizes (in units) and draws."""

    part: str
    by: str
    sizes: tuple[int, ...]  # ascending, each at least 1 and at most the part's units
    draws: int
    base_seed: int = 0


def parse_sizes(texts: list[str], units: int, by: str = "frames") -> tuple[int, ...]:
    """Sizes as counts ("6") or fractions of the part's `units` ("0.25": the nearest whole
    number, halves up), ascending; 0, more than the part, and two sizes of one count are
    refused naming the sizes given."""
    if not texts:
        raise ConfigError(
            "--sizes: give at least one size (a count, e.g. 6, or a fraction, e.g. 0.25)"
        )
    counts: dict[int, str] = {}
    for text in texts:
        count = _size(text, units, by)
        if count in counts:
            raise ConfigError(
                f"--sizes: {counts[count]!r} and {text!r} are both {count} {by}: each size once"
            )
        counts[count] = text
    return tuple(sorted(counts))


def _size(text: str, units: int, by: str) -> int:
    text = text.strip()
    if _COUNT.fullmatch(text):
        count = int(text)
    elif _FRACTION.fullmatch(text):
        fraction = float(text)
        if not 0 < fraction <= 1:
            raise ConfigError(f"--sizes: fraction {text!r} must be above 0 and at most 1")
        count = math.floor(fraction * units + 0.5)
        if count == 0:
            raise ConfigError(f"--sizes: fraction {text!r} of the part's {units} {by} is 0 {by}")
    else:
        raise ConfigError(
            f"--sizes: {text!r} is neither a count (e.g. 6) nor a fraction (e.g. 0.25)"
        )
    if count == 0:
        raise ConfigError(f"--sizes: {text!r}: a subset needs at least one of the {by}")
    if count > units:
        raise ConfigError(f"--sizes: {text!r} is more than the part's {units} {by}")
    return count


def check_draws(draws: int, units: int, sizes: tuple[int, ...], by: str = "frames") -> None:
    """Refuse more draws than any size has distinct subsets (C(units, size)): every draw
    past that repeats one already drawn for every size, and is left out after its work."""
    most = max(math.comb(units, size) for size in sizes)
    if draws > most:
        raise ConfigError(
            f"--draws {draws}: the sizes {', '.join(map(str, sizes))} of {units} {by} have at "
            f"most {most} distinct subsets (C({units}, k)); give --draws {most} or fewer"
        )


def draw_seed(split: Split, part: str, by: str, draw: int, base_seed: int = 0) -> int:
    return derive_seed(base_seed, "subset", split.name, part, by, draw)


def draw_order(units: list[str], seed: int) -> list[str]:
    """`units` in the order draw `seed` takes them: by SHA-256 of (seed, unit), ties by name."""

    def key(unit: str) -> tuple[str, str]:
        return hashlib.sha256(f"{seed}\x1f{unit}".encode()).hexdigest(), unit

    return sorted(units, key=key)


def frame_key(ref: FrameRef) -> str:
    return f"{ref.sequence}/{ref.frame}"


def part_units(
    split: Split, root: str | Path, part: str, by: str
) -> tuple[list[FrameRef], list[str]]:
    """The part's frames on disk and its units: frame keys, or the sequences that have frames."""
    if by not in SUBSET_UNITS:
        raise ConfigError(f"--by: {by!r} is not one of {list(SUBSET_UNITS)}")
    whole = dataclasses.replace(split, subset=None)
    frames = part_frames(whole, root, (split.part(part).name,))
    if by == "frames":
        return frames, [frame_key(f) for f in frames]
    return frames, list(dict.fromkeys(f.sequence for f in frames))


def draw_subsets(split: Split, root: str | Path, plan: SubsetPlan) -> dict[tuple[int, int], Subset]:
    """(size, draw) -> the subset; for each draw index one order, each size a prefix of it.
    A draw that keeps the same frames as an earlier draw of its size is left out: it would
    train the same data again and count as a second, independent draw (the whole part is
    one subset whatever the draw: draw 0 alone; 15 of 16 frames has only 16 subsets)."""
    frames, units = part_units(split, root, plan.part, plan.by)
    out = {}
    drawn: set[tuple[int, tuple[str, ...]]] = set()
    for draw in range(plan.draws):
        seed = draw_seed(split, plan.part, plan.by, draw, plan.base_seed)
        order = draw_order(units, seed)
        for size in plan.sizes:
            kept = set(order[:size])
            unit_of = frame_key if plan.by == "frames" else (lambda f: f.sequence)
            chosen = tuple(frame_key(f) for f in frames if unit_of(f) in kept)
            if (size, chosen) not in drawn:
                drawn.add((size, chosen))
                out[size, draw] = Subset(plan.part, plan.by, size, draw, seed, chosen)
    return out


def with_subset(split: Split, subset: Subset) -> Split:
    """`split` whose part `subset.part` keeps only the subset's frames (checked when read)."""
    split.part(subset.part)  # a part the split lacks is refused here, naming its parts
    if subset.by not in SUBSET_UNITS or not subset.frames:
        raise ConfigError(f"subset {subset.label}: no frames, or unit {subset.by!r} unknown")
    return dataclasses.replace(split, subset=subset)
