import pytest

from harness.data.splits import known_splits, load_split, parse_split
from harness.errors import ConfigError


def test_bundled_splits():
    assert known_splits() == [
        "kitti_small",
        "kitti_standard",
        "pandaset_002",
        "pandaset_small",
        "pandaset_standard",
        "toy",
    ]


def test_kitti_small_matches_the_paper():
    split = load_split("kitti_small")
    assert split.part("train").sequences == ("04",) and split.part("train").scans == 271
    assert split.part("val").sequences == ("08",) and split.part("val").scans == 4071
    assert split.crop_min == (-50, -50, -3) and split.crop_max == (50, 50, 2)


def test_kitti_standard_scan_counts_add_up():
    known = {"00": 4541, "01": 1101, "02": 4661, "03": 801, "04": 271, "05": 2761, "06": 1101,
             "07": 1101, "09": 1591, "10": 1201}  # fmt: skip
    train = load_split("kitti_standard").part("train")
    assert train.scans == sum(known[s] for s in train.sequences)
    assert not load_split("kitti_standard").part("test").labelled


def test_pandaset_parts():
    standard, small = load_split("pandaset_standard"), load_split("pandaset_small")
    assert len(standard.part("train").sequences) == 55
    assert small.part("train").sequences == ("030", "072", "115")
    for split in (standard, small):
        assert len(split.part("val").sequences) == 7 and len(split.part("test").sequences) == 14
        assert split.part("train").scans == 80 * len(split.part("train").sequences)
    assert not set(standard.part("train").sequences) & set(standard.part("val").sequences)
    assert any("4320" in note for note in small.notes)


BASE = """
name: x
dataset: semantickitti
description: d
classes: [car, bicycle, motorcycle, truck, other-vehicle, person, bicyclist, motorcyclist, road,
  parking, sidewalk, other-ground, building, fence, vegetation, trunk, terrain, pole, traffic-sign]
parts: {train: {sequences: ["04"]}}
crop: {min: [-1, -1, -1], max: [1, 1, 1]}
voxel_size: 0.1
range_image: {fov_up: 3, fov_down: -25}
"""


def test_base_is_valid():
    assert parse_split(BASE, "x.yaml").part("train").scans is None


@pytest.mark.parametrize(
    "old, new, match",
    [
        (
            "dataset: semantickitti",
            "dataset: nuscenes",
            r"x\.yaml: key 'dataset': 'nuscenes' is not one of",
        ),
        (
            'sequences: ["04"]',
            "sequences: [4]",
            r"key 'parts\.train\.sequences': expected a non-empty list of strings",
        ),
        ("voxel_size: 0.1", "voxel_size: -1", r"key 'voxel_size': expected a positive number"),
        ("max: [1, 1, 1]", "max: [1, 1]", r"key 'crop\.max': expected a list of three numbers"),
        ("max: [1, 1, 1]", "max: [1, -2, 1]", r"key 'crop': every min must be below its max"),
        (
            "classes: [car, bicycle,",
            "classes: [bicycle, car,",
            r"key 'classes' must list the semantickitti",
        ),
        ("parts: {train:", "parts: {training:", r"key 'parts' needs a 'train' part"),
        ("voxel_size: 0.1", "voxel_size: 0.1\nvoxel: 2", r"unknown keys \['voxel'\]"),
        ("fov_up: 3", "fov_up: -30", r"key 'range_image': fov_up must be above fov_down"),
        ("description: d\n", "", r"key 'description': missing"),
        (
            'sequences: ["04"]',
            'sequences: ["04"], frames: "0-9"',
            r"key 'parts\.train\.scans': missing: a part that selects frames must state",
        ),
        (
            'sequences: ["04"]',
            'sequences: ["04"], frames: "8-10", scans: 3',
            r"key 'parts\.train\.frames': range '8-10': expected digits of equal width",
        ),
        (
            'sequences: ["04"]',
            'sequences: ["04"], frames: "05-03", scans: 3',
            r"range '05-03': the first frame is after the last",
        ),
        (
            'sequences: ["04"]',
            'sequences: ["04"], frames: ["01-03", "02"], scans: 3',
            r"frames listed more than once: \['02'\]",
        ),
        (
            'sequences: ["04"]',
            'sequences: ["04"], frames: [1, 2], scans: 2',
            r"key 'parts\.train\.frames': expected \"first-last\" or a non-empty list of quoted",
        ),
    ],
)
def test_errors_name_file_and_key(old, new, match):
    assert old in BASE
    with pytest.raises(ConfigError, match=match):
        parse_split(BASE.replace(old, new), "x.yaml")


def test_not_yaml():
    with pytest.raises(ConfigError, match=r"bad\.yaml: not valid YAML"):
        parse_split("a: [", "bad.yaml")


def test_unknown_name_lists_known():
    with pytest.raises(ConfigError, match="known splits: kitti_small"):
        load_split("kitti_tiny")


def test_split_from_path(tmp_path):
    path = tmp_path / "mine.yaml"
    path.write_text(BASE)
    assert load_split(path).name == "x"


def test_frames_ranges_and_names():
    text = BASE.replace('sequences: ["04"]', 'sequences: ["04"], frames: ["7", "08-11"], scans: 4')
    part = parse_split(text, "x.yaml").part("train")
    assert part.frames == ("7", "08", "09", "10", "11") and part.scans == 4
    # Listing order is kept; names not on disk are simply not found.
    assert part.select(["11", "07", "7", "09", "12"]) == ["11", "7", "09"]
    assert parse_split(BASE, "x.yaml").part("train").select(["b", "a"]) == ["b", "a"]


def test_pandaset_002_frames():
    split, small = load_split("pandaset_002"), load_split("pandaset_small")
    train, val = split.part("train"), split.part("val")
    assert train.frames == tuple(f"{i:02d}" for i in range(50)) and train.scans == 48
    assert val.frames == tuple(f"{i:02d}" for i in range(60, 80)) and val.scans == 19
    assert train.sequences == val.sequences == ("002",)
    # the tuning part: frames 50-55 of the old buffer (the data holds 00, 03-55, 59-70, 72-79)
    tune = split.part("tune")
    assert tune.frames == tuple(f"{i:02d}" for i in range(50, 56)) and tune.scans == 6
    assert set(split.parts) == {"train", "tune", "val"}
    for key in ("dataset", "classes", "crop_min", "crop_max", "voxel_size", "range_fov_up",
                "range_fov_down"):  # fmt: skip
        assert getattr(split, key) == getattr(small, key), key
    assert "8-second" in split.description and "not" in split.description
