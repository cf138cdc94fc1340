"""PandaSet read straight from the distributed files, without the devkit.

ROOT/SSS/lidar/NN.pkl.gz            pickled DataFrame x, y, z, i, t, d (world frame)
ROOT/SSS/annotations/semseg/NN.pkl.gz  DataFrame with column `class` (raw ids 1-42), same rows
ROOT/SSS/lidar/poses.json           one {position, heading} per frame

Only the spinning Pandar64 (d == 0) is kept and moved into the ego frame of its frame's
pose. The per-point laser row is not in these files; the official 3PNet pipeline reads
it from PandaSet converted to KITTI-style files, LASER_ROOT/SSS/velodyne/NN.bin with
float32 x, y, z, intensity, laser_id for the Pandar64 points in the original order.
Pass that folder as `laser_root` to use it.
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import numpy as np
import pandas as pd

from harness.data import labels as label_maps
from harness.data.readers import Dataset, SplitDefaults
from harness.data.scan import Scan, check_frame_names, check_point_values
from harness.errors import DataError
from harness.geometry import quaternion_to_matrix, world_to_local

LIDAR_COLUMNS = ("x", "y", "z", "i", "d")
PANDAR64 = 0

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
def label_map() -> label_maps.LabelMap:
    """The 42 raw classes onto the paper's 14 (SPEC section 1)."""
    to_train = np.full(max(_PANDASET_RAW_TO_CLASS) + 1, -2, dtype=np.int64)
    to_raw = np.full(len(PANDASET_CLASSES), -1, dtype=np.int64)
    for raw in sorted(_PANDASET_RAW_TO_CLASS):
        name = _PANDASET_RAW_TO_CLASS[raw]
        if name is None:
            to_train[raw] = label_maps.IGNORE
            continue
        train_id = PANDASET_CLASSES.index(name)
        to_train[raw] = train_id
        if to_raw[train_id] < 0:  # the lowest raw id represents the class when writing back
            to_raw[train_id] = raw
    return label_maps.LabelMap(
        "pandaset", PANDASET_CLASSES, dict(_PANDASET_RAW_NAMES), to_train, to_raw
    )


def lidar_path(root: str | Path, sequence: str, frame: str | int) -> Path:
    return _sequence(root, sequence) / "lidar" / f"{_frame_name(frame)}.pkl.gz"


def semseg_path(root: str | Path, sequence: str, frame: str | int) -> Path:
    return _sequence(root, sequence) / "annotations" / "semseg" / f"{_frame_name(frame)}.pkl.gz"


def list_frames(root: str | Path, sequence: str) -> list[str]:
    folder = _sequence(root, sequence) / "lidar"
    if not folder.is_dir():
        raise DataError(folder, "missing lidar folder")
    return check_frame_names(
        folder,
        sorted(p.name[: -len(".pkl.gz")] for p in folder.glob("*.pkl.gz")),
        ".pkl.gz",
        "00.pkl.gz",
    )


def list_label_frames(root: str | Path, sequence: str) -> list[str]:
    folder = _sequence(root, sequence) / "annotations" / "semseg"
    return (
        sorted(p.name[: -len(".pkl.gz")] for p in folder.glob("*.pkl.gz"))
        if folder.is_dir()
        else []
    )


def read_scan(
    root: str | Path,
    sequence: str,
    frame: str | int,
    with_labels: bool = True,
    laser_root: str | Path | None = None,
) -> Scan:
    path = lidar_path(root, sequence, frame)
    lidar = _read_frame(path, LIDAR_COLUMNS)
    keep = lidar["d"].to_numpy() == PANDAR64
    if not keep.any():
        raise DataError(path, "no Pandar64 points (d == 0) in the frame")
    world = lidar[["x", "y", "z"]].to_numpy(dtype=np.float64)[keep]
    intensity = lidar["i"].to_numpy(dtype=np.float64)[keep]
    if not np.isfinite(world).all():  # before the pose moves them: NaN would spread
        raise DataError(path, "non-finite coordinates among the Pandar64 points")
    rotation, translation = _pose(root, sequence, int(frame))
    local = world_to_local(world, rotation, translation)
    check_point_values(path, local, intensity=intensity)
    points, intensity = local.astype(np.float32), intensity.astype(np.float32)

    labels = None
    spath = semseg_path(root, sequence, frame)
    if with_labels and spath.parent.is_dir():
        semseg = _read_frame(spath, ("class",))
        if len(semseg) != len(lidar):
            raise DataError(spath, f"has {len(semseg)} rows but {path.name} has {len(lidar)}")
        raw = semseg["class"].to_numpy(dtype=np.int64)[keep]
        labels = label_map().to_train(raw, str(spath))

    ring = None
    if laser_root is not None:
        ring = _read_laser_ids(Path(laser_root), sequence, frame, len(points))
    return Scan(points, intensity, labels, None, str(path), ring)


def read_labels(root: str | Path, sequence: str, frame: str | int) -> np.ndarray:
    """Training ids of the Pandar64 points of one frame."""
    path = lidar_path(root, sequence, frame)
    keep = _read_frame(path, ("d",))["d"].to_numpy() == PANDAR64
    spath = semseg_path(root, sequence, frame)
    semseg = _read_frame(spath, ("class",))
    if len(semseg) != len(keep):
        raise DataError(spath, f"has {len(semseg)} rows but {path.name} has {len(keep)}")
    return label_map().to_train(semseg["class"].to_numpy(dtype=np.int64)[keep], str(spath))


def _read_frame(path: Path, columns: tuple[str, ...]) -> pd.DataFrame:
    if not path.is_file():
        raise DataError(path, "missing file")
    try:
        # PandaSet is distributed as pickles, which run code when read: only trusted copies.
        frame = pd.read_pickle(path, compression="gzip")
    except Exception as exc:  # a damaged file fails anywhere in gzip, pickle or pandas
        raise DataError(path, f"cannot be read as a gzipped pandas pickle ({exc})") from exc
    if not isinstance(frame, pd.DataFrame):
        raise DataError(path, f"holds a {type(frame).__name__}, expected a pandas DataFrame")
    missing = [c for c in columns if c not in frame.columns]
    if missing:
        raise DataError(path, f"missing columns {missing}; has {list(frame.columns)}")
    return frame


@lru_cache(maxsize=64)
def _poses(poses_file: Path) -> tuple:
    if not poses_file.is_file():
        raise DataError(poses_file, "missing poses file")
    try:
        return tuple(json.loads(poses_file.read_text()))
    except json.JSONDecodeError as exc:
        raise DataError(poses_file, f"not valid JSON ({exc})") from exc


def poses_path(root: str | Path, sequence: str) -> Path:
    return _sequence(root, sequence) / "lidar" / "poses.json"


def _pose(root: str | Path, sequence: str, frame: int) -> tuple[np.ndarray, np.ndarray]:
    poses_file = poses_path(root, sequence)
    poses = _poses(poses_file)
    if frame >= len(poses):
        raise DataError(poses_file, f"no pose entry for frame {frame} (the file has {len(poses)})")
    try:
        entry = poses[frame]
        heading, position = entry["heading"], entry["position"]
        rotation = quaternion_to_matrix(heading["w"], heading["x"], heading["y"], heading["z"])
        translation = np.array([position["x"], position["y"], position["z"]], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(poses_file, f"pose entry {frame} is malformed ({exc!r})") from exc
    return rotation, translation


def laser_path(laser_root: str | Path, sequence: str, frame: str | int) -> Path:
    """The KITTI-style file of a frame's per-point laser rows (float32 x, y, z, i, laser_id)."""
    return Path(laser_root) / sequence / "velodyne" / f"{_frame_name(frame)}.bin"


def _read_laser_ids(
    laser_root: Path, sequence: str, frame: str | int, num_points: int
) -> np.ndarray:
    path = laser_path(laser_root, sequence, frame)
    if not path.is_file():
        raise DataError(path, "missing laser-id file (float32 x, y, z, intensity, laser_id)")
    data = np.fromfile(path, dtype="<f4")
    if data.size % 5 or data.size // 5 != num_points:
        raise DataError(
            path, f"expected {num_points} rows of 5 float32, file holds {data.size} values"
        )
    return data.reshape(-1, 5)[:, 4].astype(np.int64)


def _sequence(root: str | Path, sequence: str) -> Path:
    root = Path(root)
    if not root.is_dir():
        raise DataError(root, "PandaSet root does not exist or is not a folder")
    folder = root / sequence
    if not folder.is_dir():
        raise DataError(folder, f"missing sequence {sequence}")
    return folder


def _frame_name(frame: str | int) -> str:
    return f"{int(frame):02d}"


def frame_files(
    root: str | Path, sequence: str, frame: str | int, laser_root: str | Path | None = None
) -> list[Path]:
    """The files one frame is read from (points, the sequence's poses that bring them to the
    ego frame, labels, and the laser rows where a laser root is used): what the data
    fingerprint hashes."""
    files = [
        lidar_path(root, sequence, frame),
        poses_path(root, sequence),
        semseg_path(root, sequence, frame),
    ]
    return files + ([laser_path(laser_root, sequence, frame)] if laser_root else [])


DATASET = Dataset(
    name="pandaset",
    title="PandaSet",
    list_frames=list_frames,
    list_label_frames=list_label_frames,
    read_scan=read_scan,
    read_labels=read_labels,
    frame_files=frame_files,
    scan_path=lidar_path,
    label_map=label_map,
    # The box and voxel of the paper's PandaSet runs; the Pandar64's field of view; the
    # sensor 1.5 m above the pose's origin (used by model.range_origin=sensor): measured on sequence 002, the nearest road ring
    # lies 4.1-4.3 m out (the -25 degree beam: the sensor 1.9-2.0 m above the road) and the
    # road 0.35-0.45 m below the origin; from the origin itself 6.4 % of the points (18.8 %
    # of frame 70's) lie above +15 degrees, from 1.5 m up 0.5 % (at most 0.9 % a frame).
    defaults=SplitDefaults((-100.0, -100.0, -2.0), (100.0, 100.0, 10.0), 0.1, 15.0, -25.0, 1.5),
    laser_rows=True,
)
