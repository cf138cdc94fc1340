"""Label maps between a dataset's raw class ids and the harness's training ids.

Training ids are 0..K-1 in the paper's column order; IGNORE marks points that are
not scored and not trained on. The SemanticKITTI map is read from the official
label config shipped beside this file (semantic-kitti-api, MIT licence, see
LICENSE.semantic-kitti-api.MIT.txt); the PandaSet 42 -> 14 map is written from
the paper's class list (SPEC section 1).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

import numpy as np
import yaml

from harness.errors import DataError

IGNORE = -1


@dataclass(frozen=True)
class LabelMap:
    """Raw id <-> training id tables for one dataset."""

    dataset: str
    class_names: tuple[str, ...]
    raw_names: dict[int, str]
    to_train_table: np.ndarray  # indexed by raw id; IGNORE for ignored ids, -2 for unknown ids
    to_raw_table: np.ndarray  # indexed by training id

    @property
    def num_classes(self) -> int:
        return len(self.class_names)

    def to_train(self, raw: np.ndarray, source: str) -> np.ndarray:
        """Map raw semantic ids to training ids; unknown ids raise a DataError naming `source`."""
        raw = np.asarray(raw, dtype=np.int64)
        table = self.to_train_table
        inside = (raw >= 0) & (raw < len(table))
        mapped = np.full(raw.shape, -2, dtype=np.int64)
        mapped[inside] = table[raw[inside]]
        unknown = mapped == -2
        if unknown.any():
            ids = np.unique(raw[unknown])
            shown = ", ".join(str(i) for i in ids[:10]) + (" ..." if len(ids) > 10 else "")
            raise DataError(
                source,
                f"{int(unknown.sum())} points have raw class ids unknown to the {self.dataset} "
                f"label config: {shown}",
            )
        return mapped

    def to_raw(self, train_ids: np.ndarray) -> np.ndarray:
        """Map training ids (IGNORE allowed) back to raw ids, as the official evaluators read them."""
        train_ids = np.asarray(train_ids, dtype=np.int64)
        if train_ids.size and (train_ids.max() >= self.num_classes or train_ids.min() < IGNORE):
            raise ValueError(f"training ids outside [{IGNORE}, {self.num_classes - 1}]")
        unlabeled = 0
        table = np.concatenate([[unlabeled], self.to_raw_table]).astype(np.uint32)
        return table[train_ids + 1]


@lru_cache(maxsize=1)
def semantickitti() -> LabelMap:
    text = resources.files("harness.data.labels").joinpath("semantic-kitti.yaml").read_text()
    config = yaml.safe_load(text)
    learning_map: dict[int, int] = config["learning_map"]
    learning_map_inv: dict[int, int] = config["learning_map_inv"]
    raw_names: dict[int, str] = config["labels"]
    # learning_map's 0 is "unlabeled"; training id = learning id - 1.
    num_classes = max(learning_map.values())
    to_train = np.full(max(learning_map) + 1, -2, dtype=np.int64)
    for raw, learn in learning_map.items():
        to_train[raw] = learn - 1 if learn > 0 else IGNORE
    to_raw = np.array([learning_map_inv[i + 1] for i in range(num_classes)], dtype=np.int64)
    names = tuple(raw_names[int(r)] for r in to_raw)
    return LabelMap("semantickitti", names, dict(raw_names), to_train, to_raw)


PANDASET_CLASSES = (
    "car", "bicycle", "motorcycle", "truck", "other-vehicle", "person", "road",
    "road barriers", "sidewalk", "building", "vegetation", "terrain", "background",
    "traffic-sign",
)  # fmt: skip

# Raw PandaSet semseg id -> training class name (SPEC section 1); None = ignored.
_PANDASET_RAW_TO_CLASS: dict[int, str | None] = {
    0: None, 1: None, 2: None, 3: None, 4: None, 24: None, 32: None, 33: None,
    5: "vegetation", 6: "terrain",
    7: "road", 8: "road", 9: "road", 10: "road", 12: "road",
    11: "sidewalk", 13: "car", 14: "car", 15: "truck", 16: "truck",
    17: "other-vehicle", 19: "other-vehicle", 20: "other-vehicle", 21: "other-vehicle",
    22: "other-vehicle", 23: "other-vehicle", 27: "other-vehicle", 28: "other-vehicle",
    29: "other-vehicle",
    18: "motorcycle", 25: "bicycle", 26: "bicycle", 30: "person", 31: "person",
    34: "road barriers", 35: "road barriers", 37: "road barriers", 39: "road barriers",
    36: "traffic-sign", 38: "traffic-sign", 40: "background", 42: "background",
    41: "building",
}  # fmt: skip

_PANDASET_RAW_NAMES = {
    0: "Unlabeled", 1: "Smoke", 2: "Exhaust", 3: "Spray or rain", 4: "Reflection",
    5: "Vegetation", 6: "Ground", 7: "Road", 8: "Lane Line Marking", 9: "Stop Line Marking",
    10: "Other Road Marking", 11: "Sidewalk", 12: "Driveway", 13: "Car", 14: "Pickup Truck",
    15: "Medium-sized Truck", 16: "Semi-truck", 17: "Towed Object", 18: "Motorcycle",
    19: "Other Vehicle - Construction Vehicle", 20: "Other Vehicle - Uncommon",
    21: "Other Vehicle - Pedicab", 22: "Emergency Vehicle", 23: "Bus",
    24: "Personal Mobility Device", 25: "Motorized Scooter", 26: "Bicycle", 27: "Train",
    28: "Trolley", 29: "Tram / Subway", 30: "Pedestrian", 31: "Pedestrian with Object",
    32: "Animals - Bird", 33: "Animals - Other", 34: "Pylons", 35: "Road Barriers",
    36: "Signs", 37: "Cones", 38: "Construction Signs", 39: "Temporary Construction Barriers",
    40: "Rolling Containers", 41: "Building", 42: "Other Static Object",
}  # fmt: skip


@lru_cache(maxsize=1)
def pandaset() -> LabelMap:
    to_train = np.full(max(_PANDASET_RAW_TO_CLASS) + 1, -2, dtype=np.int64)
    to_raw = np.full(len(PANDASET_CLASSES), -1, dtype=np.int64)
    for raw in sorted(_PANDASET_RAW_TO_CLASS):
        name = _PANDASET_RAW_TO_CLASS[raw]
        if name is None:
            to_train[raw] = IGNORE
            continue
        train_id = PANDASET_CLASSES.index(name)
        to_train[raw] = train_id
        if to_raw[train_id] < 0:  # the lowest raw id represents the class when writing back
            to_raw[train_id] = raw
    return LabelMap("pandaset", PANDASET_CLASSES, dict(_PANDASET_RAW_NAMES), to_train, to_raw)


def for_dataset(dataset: str) -> LabelMap:
    maps = {"semantickitti": semantickitti, "pandaset": pandaset}
    if dataset not in maps:
        raise ValueError(f"unknown dataset {dataset!r}; known: {', '.join(maps)}")
    return maps[dataset]()
