"""Label maps between a dataset's raw class ids and the harness's training ids.

Training ids are 0..K-1 in the paper's column order; IGNORE marks points that are
not scored and not trained on. Each dataset module builds its own map (its
`label_map()`); the official SemanticKITTI label config is shipped beside this file
(semantic-kitti-api, MIT licence, see LICENSE.semantic-kitti-api.MIT.txt).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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
