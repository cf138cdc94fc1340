import numpy as np
import pytest

from harness.data import semantickitti as kitti
from harness.errors import DataError


def _write(root, seq="00", frame=0, n=10, raw=None, seed=0):
    rng = np.random.default_rng(seed)
    points = rng.uniform(-20, 20, (n, 3)).astype(np.float32)
    remission = rng.uniform(0, 1, n).astype(np.float32)
    raw = np.full(n, 40) if raw is None else np.asarray(raw)
    inst = np.arange(n)
    folder = root / "sequences" / seq
    kitti.write_points(folder / "velodyne" / f"{frame:06d}.bin", points, remission)
    kitti.write_raw_labels(folder / "labels" / f"{frame:06d}.label", raw, inst)
    return points, remission, inst


def test_round_trip(tmp_path):
    points, remission, inst = _write(tmp_path, raw=[10, 11, 40, 60, 0, 252, 50, 72, 80, 81])
    scan = kitti.read_scan(tmp_path, "00", 0)
    np.testing.assert_array_equal(scan.points, points)
    np.testing.assert_array_equal(scan.intensity, remission)
    assert scan.labels.tolist() == [0, 1, 8, 8, -1, 0, 12, 16, 17, 18]
    assert scan.instances.tolist() == inst.tolist()


def test_bin_is_float32_x_y_z_remission(tmp_path):
    points, remission, _ = _write(tmp_path, n=3)
    raw = (tmp_path / "sequences/00/velodyne/000000.bin").read_bytes()
    expected = np.column_stack([points, remission]).astype("<f4").tobytes()
    assert raw == expected


def test_label_bits_semantic_low_instance_high(tmp_path):
    _write(tmp_path, n=2, raw=[10, 30])
    words = np.fromfile(tmp_path / "sequences/00/labels/000000.label", dtype="<u4")
    assert words.tolist() == [10 + (0 << 16), 30 + (1 << 16)]


def test_waffleiron_dataset_layout(tmp_path):
    _write(tmp_path / "dataset")
    assert len(kitti.read_scan(tmp_path, "00", 0)) == 10


def test_prediction_writer_uses_raw_ids(tmp_path):
    kitti.write_predictions(tmp_path / "p.label", np.array([0, 8, 9, 18]))
    assert np.fromfile(tmp_path / "p.label", dtype="<u4").tolist() == [10, 40, 44, 81]


def test_missing_labels_folder_means_unlabelled(tmp_path):
    _write(tmp_path)
    import shutil

    shutil.rmtree(tmp_path / "sequences/00/labels")
    assert kitti.read_scan(tmp_path, "00", 0).labels is None


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda r: None, "root does not exist"),
        (lambda r: r.mkdir(), "no 'sequences' or 'dataset/sequences'"),
        (lambda r: (r / "sequences" / "01").mkdir(parents=True), "missing sequence 00"),
    ],
)
def test_missing_root_and_sequence(tmp_path, make, match):
    root = tmp_path / "kitti"
    make(root)
    with pytest.raises(DataError, match=match):
        kitti.read_scan(root, "00", 0)


def test_missing_frame(tmp_path):
    _write(tmp_path)
    with pytest.raises(DataError, match=r"000007\.bin: missing scan file"):
        kitti.read_scan(tmp_path, "00", 7)


def test_bin_size_not_multiple_of_16(tmp_path):
    _write(tmp_path)
    path = tmp_path / "sequences/00/velodyne/000000.bin"
    path.write_bytes(path.read_bytes()[:-4])
    with pytest.raises(DataError, match=r"000000\.bin: size 156 bytes is not a multiple of 16"):
        kitti.read_scan(tmp_path, "00", 0)


def test_label_length_differs(tmp_path):
    _write(tmp_path)
    path = tmp_path / "sequences/00/labels/000000.label"
    path.write_bytes(path.read_bytes()[:-8])
    with pytest.raises(DataError, match=r"000000\.label: has 8 labels but the scan has 10 points"):
        kitti.read_scan(tmp_path, "00", 0)


def test_unknown_raw_id(tmp_path):
    _write(tmp_path, raw=[40] * 9 + [123])
    with pytest.raises(DataError, match=r"000000\.label: 1 points have raw class ids unknown.*123"):
        kitti.read_scan(tmp_path, "00", 0)


def test_non_finite_coordinates(tmp_path):
    points = np.zeros((4, 3), np.float32)
    points[2, 1] = np.nan
    points[3, 0] = np.inf
    kitti.write_points(
        tmp_path / "sequences/00/velodyne/000000.bin", points, np.zeros(4, np.float32)
    )
    with pytest.raises(DataError, match="2 points have non-finite values"):
        kitti.read_scan(tmp_path, "00", 0)


def test_missing_label_file_for_existing_scan(tmp_path):
    _write(tmp_path)
    _write(tmp_path, frame=1)
    (tmp_path / "sequences/00/labels/000001.label").unlink()
    with pytest.raises(DataError, match=r"000001\.label: missing label file"):
        kitti.read_scan(tmp_path, "00", 1)


def test_real_sample(shared_data):
    root = shared_data / "semantickitti-sample"
    scan = kitti.read_scan(root, "00", 0)
    assert len(scan) == 50
    raw = np.fromfile(root / "sequences/00/labels/000000.label", dtype="<u4") & 0xFFFF
    assert set(raw.tolist()) == {0, 50, 52, 70, 71, 80}
    # 0 and 52 (other-structure) are ignored; the rest map to building, vegetation, trunk, pole.
    assert set(scan.labels.tolist()) <= {-1, 12, 14, 15, 17}
    assert (scan.labels == -1).sum() == np.isin(raw, [0, 52]).sum()
