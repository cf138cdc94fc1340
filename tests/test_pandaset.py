import json

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from harness.data import pandaset
from harness.errors import DataError


def _write_sequence(root, seq="030", frames=1, n=20, seed=0, classes=None):
    rng = np.random.default_rng(seed)
    folder = root / seq
    (folder / "lidar").mkdir(parents=True)
    (folder / "annotations" / "semseg").mkdir(parents=True)
    poses = []
    for frame in range(frames):
        df = pd.DataFrame(
            {
                "x": rng.uniform(-50, 50, n), "y": rng.uniform(-50, 50, n), "z": rng.uniform(-2, 5, n),
                "i": rng.integers(0, 256, n).astype(float), "t": np.full(n, 1.5e9), "d": np.arange(n) % 2,
            }
        )  # fmt: skip
        df.index.name = "index"
        df.to_pickle(folder / "lidar" / f"{frame:02d}.pkl.gz", compression="gzip")
        cls = classes if classes is not None else rng.integers(5, 42, n)
        pd.DataFrame({"class": np.asarray(cls, dtype=np.int64)}).to_pickle(
            folder / "annotations" / "semseg" / f"{frame:02d}.pkl.gz", compression="gzip"
        )
        q = Rotation.random(random_state=seed + frame).as_quat()  # x, y, z, w
        poses.append(
            {
                "position": dict(zip("xyz", rng.uniform(-100, 100, 3))),
                "heading": dict(zip("xyzw", q)),
            }
        )
    (folder / "lidar" / "poses.json").write_text(json.dumps(poses))
    return folder


def test_pandar64_only_and_ego_frame_by_scipy(tmp_path):
    folder = _write_sequence(tmp_path)
    scan = pandaset.read_scan(tmp_path, "030", 0)
    df = pd.read_pickle(folder / "lidar/00.pkl.gz")
    pose = json.loads((folder / "lidar/poses.json").read_text())[0]
    rot = Rotation.from_quat([pose["heading"][k] for k in "xyzw"])
    t = np.array([pose["position"][k] for k in "xyz"])
    keep = df["d"].to_numpy() == 0
    expected = rot.inv().apply(df[["x", "y", "z"]].to_numpy()[keep] - t)
    assert len(scan) == keep.sum() == 10
    np.testing.assert_allclose(scan.points, expected, atol=1e-4)
    np.testing.assert_array_equal(scan.intensity, df["i"].to_numpy()[keep])


def test_labels_follow_the_d_filter(tmp_path):
    classes = [13, 41] * 10  # even rows (d == 0) are cars, odd rows (d == 1) buildings
    _write_sequence(tmp_path, classes=classes)
    scan = pandaset.read_scan(tmp_path, "030", 0)
    assert scan.labels.tolist() == [0] * 10
    assert pandaset.read_labels(tmp_path, "030", 0).tolist() == [0] * 10


def test_laser_ids_from_converted_files(tmp_path):
    _write_sequence(tmp_path)
    laser = tmp_path / "laser" / "030" / "velodyne"
    laser.mkdir(parents=True)
    rows = np.zeros((10, 5), np.float32)
    rows[:, 4] = np.arange(10) * 6
    rows.tofile(laser / "00.bin")
    scan = pandaset.read_scan(tmp_path, "030", 0, laser_root=tmp_path / "laser")
    assert scan.ring.tolist() == list(range(0, 60, 6))
    rows[:9].tofile(laser / "00.bin")
    with pytest.raises(DataError, match=r"00\.bin: expected 10 rows of 5 float32, file holds 45"):
        pandaset.read_scan(tmp_path, "030", 0, laser_root=tmp_path / "laser")


def test_missing_pose_entry(tmp_path):
    folder = _write_sequence(tmp_path)
    (folder / "lidar/00.pkl.gz").rename(folder / "lidar/03.pkl.gz")
    (folder / "annotations/semseg/00.pkl.gz").rename(folder / "annotations/semseg/03.pkl.gz")
    with pytest.raises(
        DataError, match=r"poses\.json: no pose entry for frame 3 \(the file has 1\)"
    ):
        pandaset.read_scan(tmp_path, "030", 3)


def test_lengths_differ(tmp_path):
    folder = _write_sequence(tmp_path)
    pd.DataFrame({"class": np.full(19, 5)}).to_pickle(
        folder / "annotations/semseg/00.pkl.gz", compression="gzip"
    )
    with pytest.raises(DataError, match=r"semseg/00\.pkl\.gz: has 19 rows but 00\.pkl\.gz has 20"):
        pandaset.read_scan(tmp_path, "030", 0)


def test_unknown_class_id(tmp_path):
    _write_sequence(tmp_path, classes=[5] * 18 + [77, 5])
    with pytest.raises(
        DataError, match=r"semseg/00\.pkl\.gz: 1 points have raw class ids unknown.*77"
    ):
        pandaset.read_scan(tmp_path, "030", 0)


def test_unreadable_pickle(tmp_path):
    folder = _write_sequence(tmp_path)
    (folder / "lidar/00.pkl.gz").write_bytes(b"not a gzip file")
    with pytest.raises(
        DataError, match=r"lidar/00\.pkl\.gz: cannot be read as a gzipped pandas pickle"
    ):
        pandaset.read_scan(tmp_path, "030", 0)


def test_missing_columns(tmp_path):
    folder = _write_sequence(tmp_path)
    pd.DataFrame({"x": [1.0], "y": [2.0], "z": [3.0]}).to_pickle(
        folder / "lidar/00.pkl.gz", compression="gzip"
    )
    with pytest.raises(DataError, match=r"lidar/00\.pkl\.gz: missing columns \['i', 'd'\]"):
        pandaset.read_scan(tmp_path, "030", 0)


def test_not_a_dataframe(tmp_path):
    folder = _write_sequence(tmp_path)
    pd.Series([1, 2]).to_pickle(folder / "lidar/00.pkl.gz", compression="gzip")
    with pytest.raises(DataError, match="holds a Series, expected a pandas DataFrame"):
        pandaset.read_scan(tmp_path, "030", 0)


def test_real_sample(shared_data):
    root = shared_data / "pandaset-sample"
    scan = pandaset.read_scan(root, "002", 0)
    assert len(scan) == 106_169  # Pandar64 points of the frame (shared/README.md)
    raw = pd.read_pickle(root / "002/lidar/00.pkl.gz")
    assert len(raw) == 166_768
    classes = pd.read_pickle(root / "002/annotations/semseg/00.pkl.gz")["class"].to_numpy()
    keep = raw["d"].to_numpy() == 0
    # Independent count: raw reflection (4) is the only ignored id present among these points.
    assert (scan.labels == -1).sum() == np.isin(classes[keep], [0, 1, 2, 3, 4, 24, 32, 33]).sum()
    # Frame 0's pose has position 0, so the ego frame is a pure rotation: ranges are preserved.
    np.testing.assert_allclose(
        np.linalg.norm(scan.points, axis=1),
        np.linalg.norm(raw[["x", "y", "z"]].to_numpy()[keep], axis=1),
        rtol=1e-5,
    )
