import dataclasses

import numpy as np
import pytest

from harness.data import semantickitti as kitti
from harness.data import toy
from harness.data.dataset import part_frames
from harness.data.inventory import check_split, class_counts_of_part
from harness.data.splits import load_split, split_files
from harness.errors import DataError

from .conftest import toy_split_config


def _files(root):
    return {p.relative_to(root): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_gives_identical_files(tmp_path, toy_root):
    toy.make_toy(tmp_path, toy_split_config(), progress=False)
    assert _files(tmp_path) == _files(toy_root)


def test_another_seed_gives_other_scans(tmp_path, toy_root):
    other = dataclasses.replace(toy_split_config(), seed=toy_split_config().seed + 1)
    toy.make_toy(tmp_path, other, progress=False)
    name = "sequences/00/velodyne/000000.bin"
    assert (tmp_path / name).read_bytes() != (toy_root / name).read_bytes()


def test_files_read_back_with_the_real_reader(toy_root):
    scan = kitti.read_scan(toy_root, "00", 0)
    sensor = toy_split_config().sensor
    rays = sensor.beams * sensor.azimuth_steps
    assert rays / 2 < len(scan) <= rays * 1.01
    assert np.isfinite(scan.points).all()
    assert (scan.intensity >= 0).all() and (scan.intensity <= 1).all()
    # Every car point belongs to an instance; stuff classes carry none.
    car = scan.labels == 0
    assert car.any() and (scan.instances[car] > 0).all()
    assert (scan.instances[scan.labels == 8] == 0).all()


def test_sensor_geometry(toy_root):
    scan = kitti.read_scan(toy_root, "01", 1)
    sensor = toy_split_config().sensor
    real = scan.labels != -1  # outliers are placed in mid-air on purpose
    depth = np.linalg.norm(scan.points[real], axis=1)
    pitch = np.degrees(np.arcsin(scan.points[real, 2] / depth))
    assert depth.max() < sensor.max_range + 0.1
    assert pitch.max() < sensor.fov_up + 0.5 and pitch.min() > sensor.fov_down - 0.5
    ground = np.isin(scan.labels, [8, 9, 16])  # road, parking, terrain lie on z = -height
    np.testing.assert_allclose(scan.points[ground, 2].mean(), -sensor.height, atol=0.05)


def test_training_lacks_classes_that_validation_has(toy_root):
    split = load_split("toy")
    train = class_counts_of_part(split, toy_root, "train", progress=False)
    val = class_counts_of_part(split, toy_root, "val", progress=False)
    missing = [c for c in split.classes if train[c] == 0 and val[c] > 0]
    assert {"truck", "bicycle"} <= set(missing)
    for name in ("car", "road", "sidewalk", "building", "vegetation", "terrain"):
        assert train[name] > 0, name


def test_check_split_on_toy(toy_root):
    report = check_split(load_split("toy"), toy_root, progress=False)
    assert [p.scans for p in report.parts] == [16, 8] and report.ok  # what the split expects
    assert "truck" in report.absent_from_train and "car" not in report.absent_from_train


def test_ground_classes():
    scene = toy.generate_scene(np.random.default_rng(0), 0, 10)
    scene.parking = [(1.0, 0.0, 5.0)]
    x = np.array([1.0, 4.0, 1.0, 7.0, 1.0, 1.0])
    y = np.array([0.0, 0.0, 5.0, 5.0, -5.0, 11.0])
    assert toy.ground_class(x, y, scene).tolist() == [60, 40, 44, 40, 40, 72]


def test_ray_hits_a_box_at_the_closed_form_distance():
    scene = toy._SceneBuilder()
    scene.box((10.0, 0.0, 1.0), (1.0, 1.0, 1.0), 0.0, 10, 1)
    scene.cylinder(0.0, 5.0, 0.0, 3.0, 0.5, 80)
    scene.sphere((-8.0, 0.0, 1.0), 2.0, 70)
    built = scene.build()
    origin = np.array([0.0, 0.0, 1.0])
    dirs = np.array([[1.0, 0, 0], [0, 1.0, 0], [-1.0, 0, 0], [0, 0, -1.0], [0, 0, 1.0]])
    t, raw, inst = toy.cast_rays(built, origin, dirs, 50.0)
    np.testing.assert_allclose(t[:4], [9.0, 4.5, 6.0, 1.0])
    # Straight down at (0, 0) lands on a centre-line dash (lane marking, raw 60).
    assert raw[:4].tolist() == [10, 80, 70, 60] and inst[0] == 1
    assert np.isinf(t[4])


def test_frame_selection_on_toy(toy_root, tmp_path):
    """Only the listed frames are used; a listed frame absent on disk is simply not found."""
    text = (
        split_files()["toy"]
        .read_text()
        .replace(
            'train: {sequences: ["00"], scans: 16}',
            'train: {sequences: ["00"], frames: ["000000", "000002", "000099"], scans: 2}',
        )
    )
    assert "000099" in text
    path = tmp_path / "picked.yaml"
    path.write_text(text)
    split = load_split(path)
    assert [(f.sequence, f.frame) for f in part_frames(split, toy_root, ("train",))] == [
        ("00", "000000"), ("00", "000002"),
    ]  # fmt: skip
    report = check_split(split, toy_root, progress=False)
    assert report.parts[0].scans == 2 and report.parts[0].ok
    labels = np.concatenate([kitti.read_labels(toy_root, "00", f) for f in ("000000", "000002")])
    counts = class_counts_of_part(split, toy_root, "train", progress=False)
    assert list(counts.values()) == [int((labels == k).sum()) for k in range(len(split.classes))]
    path.write_text(text.replace("scans: 2}", "scans: 3}"))
    assert not check_split(load_split(path), toy_root, progress=False).parts[0].ok
    with pytest.raises(
        DataError, match="part train of split toy: 2 scans on disk, the split expects 3"
    ):
        part_frames(load_split(path), toy_root, ("train",))
