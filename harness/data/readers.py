"""Datasets as plug-ins: what the harness needs of one dataset, and the registry by name.

A dataset is one module that ends with `DATASET = Dataset(...)`: its reader functions,
its label map and the crop box, voxel size and range-image field of view a split of it
gets when its YAML leaves them out. The module is declared as an entry point of the group
"harness.datasets" (pyproject.toml; a package of your own declares its own the same way).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from harness import plugins
from harness.data.labels import LabelMap
from harness.data.scan import Scan

Vector3 = tuple[float, float, float]


@dataclass(frozen=True)
class SplitDefaults:
    """The box, voxel and range image of a split that does not give its own."""

    crop_min: Vector3
    crop_max: Vector3
    voxel_size: float  # metres
    range_fov_up: float  # degrees
    range_fov_down: float
    range_origin_z: float = (
        0.0  # m: the sensor above the scan frame's origin (model.range_origin=sensor)
    )


@dataclass(frozen=True)
class Dataset:
    name: str  # the `dataset:` of a split YAML
    title: str  # as people write it, for messages
    list_frames: Callable[[str | Path, str], list[str]]  # (root, sequence) -> sorted frames
    list_label_frames: Callable[[str | Path, str], list[str]]  # frames with a label file
    read_scan: Callable[..., Scan]  # (root, sequence, frame) -> Scan with training labels
    read_labels: Callable[[str | Path, str, str], object]  # -> (N,) training ids
    # What the data fingerprint hashes; with laser_rows it also takes laser_root=.
    frame_files: Callable[..., list[Path]]
    scan_path: Callable[[str | Path, str, str], Path]  # the points file given to external methods
    label_map: Callable[[], LabelMap]
    defaults: SplitDefaults
    laser_rows: bool = False  # read_scan takes laser_root= (data.laser_root), PandaSet's

    def read(
        self,
        root: str | Path,
        sequence: str,
        frame: str,
        laser_root: str | None = None,
        with_labels: bool = True,
    ) -> Scan:
        """One scan as training reads it; `laser_root` is used by a dataset with laser rows."""
        extra = {"laser_root": laser_root} if self.laser_rows and laser_root else {}
        return self.read_scan(root, sequence, frame, with_labels=with_labels, **extra)


def known_datasets() -> list[str]:
    return plugins.names(plugins.DATASETS)


def reader_for(dataset: str) -> Dataset:
    """The declared dataset `dataset`, loaded on first use."""
    return plugins.get(plugins.DATASETS, dataset, Dataset, "dataset")


def laser_row_datasets() -> list[str]:
    """Titles of the declared datasets that read laser rows (loads each)."""
    return [reader_for(n).title for n in known_datasets() if reader_for(n).laser_rows]
