"""SemanticKITTI as distributed: sequences/SS/velodyne/FFFFFF.bin and labels/FFFFFF.label."""

from __future__ import annotations

from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np
import yaml

from harness import atomic
from harness.data import labels as label_maps
from harness.data.readers import Dataset, SplitDefaults
from harness.data.scan import Scan, check_frame_names, check_point_values
from harness.errors import DataError

POINT_BYTES = 16  # float32 x, y, z, remission


@lru_cache(maxsize=1)
def label_map() -> label_maps.LabelMap:
    """The official learning map (harness/data/labels/semantic-kitti.yaml)."""
    text = resources.files("harness.data.labels").joinpath("semantic-kitti.yaml").read_text()
    config = yaml.safe_load(text)
    learning_map: dict[int, int] = config["learning_map"]
    learning_map_inv: dict[int, int] = config["learning_map_inv"]
    raw_names: dict[int, str] = config["labels"]
    # learning_map's 0 is "unlabeled"; training id = learning id - 1.
    num_classes = max(learning_map.values())
    to_train = np.full(max(learning_map) + 1, -2, dtype=np.int64)
    for raw, learn in learning_map.items():
        to_train[raw] = learn - 1 if learn > 0 else label_maps.IGNORE
    to_raw = np.array([learning_map_inv[i + 1] for i in range(num_classes)], dtype=np.int64)
    names = tuple(raw_names[int(r)] for r in to_raw)
    return label_maps.LabelMap("semantickitti", names, dict(raw_names), to_train, to_raw)


def sequences_dir(root: str | Path) -> Path:
    """The `sequences` folder under root, in the official or in WaffleIron's `dataset/` layout."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(root, "SemanticKITTI root does not exist or is not a folder")
    for candidate in (root / "sequences", root / "dataset" / "sequences"):
        if candidate.is_dir():
            return candidate
    raise DataError(
        root, "no 'sequences' or 'dataset/sequences' folder under the SemanticKITTI root"
    )


def scan_path(root: str | Path, sequence: str, frame: str | int) -> Path:
    return _sequence(root, sequence) / "velodyne" / f"{_frame_name(frame)}.bin"


def label_path(root: str | Path, sequence: str, frame: str | int) -> Path:
    return _sequence(root, sequence) / "labels" / f"{_frame_name(frame)}.label"


def list_frames(root: str | Path, sequence: str) -> list[str]:
    """Frame names (six digits) of a sequence, sorted."""
    velodyne = _sequence(root, sequence) / "velodyne"
    if not velodyne.is_dir():
        raise DataError(velodyne, "missing velodyne folder")
    return check_frame_names(
        velodyne, sorted(p.stem for p in velodyne.glob("*.bin")), ".bin", "000123.bin"
    )


def list_label_frames(root: str | Path, sequence: str) -> list[str]:
    folder = _sequence(root, sequence) / "labels"
    return sorted(p.stem for p in folder.glob("*.label")) if folder.is_dir() else []


def read_points(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """xyz (N, 3) and remission (N,) from a .bin file, validated."""
    if not path.is_file():
        raise DataError(path, "missing scan file")
    size = path.stat().st_size
    if size == 0:
        raise DataError(path, "empty scan file (0 bytes)")
    if size % POINT_BYTES:
        raise DataError(
            path,
            f"size {size} bytes is not a multiple of {POINT_BYTES} (x, y, z, remission as float32)",
        )
    data = np.fromfile(path, dtype="<f4").reshape(-1, 4)
    check_point_values(path, data[:, :3], remission=data[:, 3])
    return np.ascontiguousarray(data[:, :3]), np.ascontiguousarray(data[:, 3])


def read_uint32_per_point(path: Path, num_points: int, what: str = "labels") -> np.ndarray:
    """A .label-style file (one little-endian uint32 per point), its length checked."""
    if not path.is_file():
        raise DataError(path, f"missing {what} file")
    size = path.stat().st_size
    if size % 4:
        raise DataError(path, f"size {size} bytes is not a multiple of 4 (uint32 per point)")
    raw = np.fromfile(path, dtype="<u4")
    if len(raw) != num_points:
        raise DataError(path, f"has {len(raw)} {what} but the scan has {num_points} points")
    return raw


def read_label_file(path: Path, num_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Raw semantic ids (low 16 bits) and instance ids (high 16 bits) from a .label file."""
    raw = read_uint32_per_point(path, num_points)
    return (raw & 0xFFFF).astype(np.int64), (raw >> 16).astype(np.int64)


def read_scan(root: str | Path, sequence: str, frame: str | int, with_labels: bool = True) -> Scan:
    """One scan; labels are None when the sequence has no labels folder (test sequences)."""
    path = scan_path(root, sequence, frame)
    points, remission = read_points(path)
    labels = instances = None
    lpath = label_path(root, sequence, frame)
    if with_labels and lpath.parent.is_dir():
        if not lpath.is_file():
            raise DataError(lpath, "missing label file for an existing scan")
        raw, instances = read_label_file(lpath, len(points))
        labels = label_map().to_train(raw, str(lpath))
    return Scan(points, remission, labels, instances, str(path))


def read_labels(root: str | Path, sequence: str, frame: str | int) -> np.ndarray:
    """Training ids of one frame from its .label file alone (no point cloud read)."""
    path = label_path(root, sequence, frame)
    if not path.is_file():
        raise DataError(path, "missing label file")
    raw = np.fromfile(path, dtype="<u4")
    return label_map().to_train((raw & 0xFFFF).astype(np.int64), str(path))


def write_points(path: Path, points: np.ndarray, remission: np.ndarray) -> None:
    data = np.concatenate([points, remission[:, None]], axis=1).astype("<f4")
    atomic.write_bytes(path, data.tobytes())


def write_raw_labels(
    path: Path, raw_semantic: np.ndarray, instances: np.ndarray | None = None
) -> None:
    raw = np.asarray(raw_semantic, dtype=np.uint32)
    if instances is not None:
        raw = raw | (np.asarray(instances, dtype=np.uint32) << 16)
    atomic.write_bytes(path, raw.astype("<u4").tobytes())


def write_predictions(path: str | Path, train_ids: np.ndarray) -> None:
    """Predictions as a raw-id .label file, the format the official evaluator reads."""
    write_raw_labels(Path(path), label_map().to_raw(train_ids))


def _sequence(root: str | Path, sequence: str) -> Path:
    folder = sequences_dir(root) / sequence
    if not folder.is_dir():
        raise DataError(folder, f"missing sequence {sequence}")
    return folder


def _frame_name(frame: str | int) -> str:
    return f"{int(frame):06d}"


def frame_files(root: str | Path, sequence: str, frame: str | int) -> list[Path]:
    """The files one frame is read from (scan, then labels): what the data fingerprint hashes."""
    return [scan_path(root, sequence, frame), label_path(root, sequence, frame)]


DATASET = Dataset(
    name="semantickitti",
    title="SemanticKITTI",
    list_frames=list_frames,
    list_label_frames=list_label_frames,
    read_scan=read_scan,
    read_labels=read_labels,
    frame_files=frame_files,
    scan_path=scan_path,
    label_map=label_map,
    # The paper's box and voxel (SPEC), the HDL-64E's field of view (SPEC, range image).
    defaults=SplitDefaults((-50.0, -50.0, -3.0), (50.0, 50.0, 2.0), 0.1, 3.0, -25.0),
)
