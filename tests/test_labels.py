import json

import numpy as np
import pytest
import yaml

from harness.data import labels, pandaset, semantickitti
from harness.errors import DataError


def test_semantickitti_classes_in_paper_order():
    names = semantickitti.label_map().class_names
    assert names == (
        "car", "bicycle", "motorcycle", "truck", "other-vehicle", "person", "bicyclist",
        "motorcyclist", "road", "parking", "sidewalk", "other-ground", "building", "fence",
        "vegetation", "trunk", "terrain", "pole", "traffic-sign",
    )  # fmt: skip


@pytest.mark.parametrize(
    "raw, expected",
    [(0, -1), (1, -1), (10, 0), (252, 0), (13, 4), (60, 8), (52, -1), (99, -1), (258, 3), (81, 18)],
)
def test_semantickitti_learning_map_by_hand(raw, expected):
    # Values read off semantic-kitti.yaml: learning id minus one, 0 -> ignore.
    assert semantickitti.label_map().to_train(np.array([raw]), "x")[0] == expected


def test_semantickitti_inverse_map_writes_official_raw_ids():
    m = semantickitti.label_map()
    assert m.to_raw(np.array([0, 8, 18, -1])).tolist() == [10, 40, 81, 0]


def test_unknown_raw_id_is_an_error_naming_the_source():
    with pytest.raises(DataError, match=r"scan\.label.*unknown.*: 7, 300"):
        semantickitti.label_map().to_train(np.array([10, 7, 300]), "scan.label")


@pytest.mark.parametrize(
    "raw, name",
    [(5, "vegetation"), (6, "terrain"), (8, "road"), (12, "road"), (11, "sidewalk"), (14, "car"),
     (16, "truck"), (23, "other-vehicle"), (18, "motorcycle"), (25, "bicycle"), (31, "person"),
     (39, "road barriers"), (38, "traffic-sign"), (42, "background"), (41, "building")],
)  # fmt: skip
def test_pandaset_42_to_14_by_hand(raw, name):
    m = pandaset.label_map()
    assert m.class_names[m.to_train(np.array([raw]), "x")[0]] == name


@pytest.mark.parametrize("raw", [0, 1, 2, 3, 4, 24, 32, 33])
def test_pandaset_ignored_ids(raw):
    assert pandaset.label_map().to_train(np.array([raw]), "x")[0] == labels.IGNORE


def test_pandaset_has_14_classes_and_rejects_43():
    m = pandaset.label_map()
    assert m.num_classes == 14
    with pytest.raises(DataError, match="43"):
        m.to_train(np.array([43]), "semseg.pkl.gz")


def test_semantickitti_map_equals_the_official_config(shared_data):
    # Every raw id of the official semantic-kitti-api config (../shared, not the shipped
    # copy): training id = learning id - 1, learning id 0 -> ignored; learning_map_inv back.
    official = yaml.safe_load(
        (shared_data / "semantic-kitti-api" / "semantic-kitti.yaml").read_text()
    )
    m = semantickitti.label_map()
    raw = np.array(sorted(official["learning_map"]))
    expected = [official["learning_map"][r] - 1 for r in raw]
    assert m.to_train(raw, "x").tolist() == expected
    assert m.num_classes == 19 == len(official["learning_map_inv"]) - 1
    inverse = [official["learning_map_inv"][i + 1] for i in range(19)]
    assert m.to_raw(np.arange(19)).tolist() == inverse
    assert m.class_names == tuple(official["labels"][r] for r in inverse)
    assert m.raw_names == official["labels"]
    # An id between the official ones (2..9 are not in the config) is unknown.
    with pytest.raises(DataError, match="unknown"):
        m.to_train(np.array([2]), "x")


# SPEC section 1, written as PandaSet's own class names (classes.json), not raw ids.
PANDASET_BY_NAME = {
    None: ["Smoke", "Exhaust", "Spray or rain", "Reflection", "Personal Mobility Device",
           "Animals - Bird", "Animals - Other"],
    "vegetation": ["Vegetation"], "terrain": ["Ground"],
    "road": ["Road", "Lane Line Marking", "Stop Line Marking", "Other Road Marking", "Driveway"],
    "sidewalk": ["Sidewalk"], "car": ["Car", "Pickup Truck"],
    "truck": ["Medium-sized Truck", "Semi-truck"],
    "other-vehicle": ["Towed Object", "Other Vehicle - Construction Vehicle",
                      "Other Vehicle - Uncommon", "Other Vehicle - Pedicab", "Emergency Vehicle",
                      "Bus", "Train", "Trolley", "Tram / Subway"],
    "motorcycle": ["Motorcycle"], "bicycle": ["Motorized Scooter", "Bicycle"],
    "person": ["Pedestrian", "Pedestrian with Object"],
    "road barriers": ["Pylons", "Road Barriers", "Cones", "Temporary Construction Barriers"],
    "traffic-sign": ["Signs", "Construction Signs"],
    "background": ["Rolling Containers", "Other Static Object"], "building": ["Building"],
}  # fmt: skip


def test_pandaset_map_equals_the_spec_on_every_official_class(shared_data):
    classes = json.loads(
        (shared_data / "pandaset-sample/002/annotations/semseg/classes.json").read_text()
    )
    raw_of = {name: int(raw) for raw, name in classes.items()}
    assert sorted(raw_of.values()) == list(range(1, 43))
    m = pandaset.label_map()
    order = ["car", "bicycle", "motorcycle", "truck", "other-vehicle", "person", "road",
             "road barriers", "sidewalk", "building", "vegetation", "terrain", "background",
             "traffic-sign"]  # fmt: skip
    assert list(m.class_names) == order
    expected = {0: labels.IGNORE}  # 0: unlabelled (not in classes.json)
    for name, members in PANDASET_BY_NAME.items():
        for member in members:
            expected[raw_of[member]] = labels.IGNORE if name is None else order.index(name)
    assert sorted(expected) == list(range(43))  # every official class listed once
    raw = np.arange(43)
    assert m.to_train(raw, "x").tolist() == [expected[r] for r in raw]
    assert m.to_train_table.tolist() == [expected[r] for r in raw]
    # Written back as the lowest raw id of each class.
    lowest = [min(raw_of[n] for n in PANDASET_BY_NAME[c]) for c in order]
    assert m.to_raw(np.arange(14)).tolist() == lowest
    assert {r: n for r, n in m.raw_names.items() if r} == {int(r): n for r, n in classes.items()}


def test_to_train_rejects_negative_and_too_large_ids_listing_at_most_ten():
    m = pandaset.label_map()
    with pytest.raises(
        DataError,
        match=r"^f\.pkl\.gz: 1 points have raw class ids unknown to the pandaset label config: -3$",
    ):
        m.to_train(np.array([5, -3]), "f.pkl.gz")
    ten = np.arange(43, 53)
    with pytest.raises(DataError, match=r"config: 43, 44, 45, 46, 47, 48, 49, 50, 51, 52$"):
        m.to_train(np.concatenate([ten, ten]), "f")
    with pytest.raises(
        DataError, match=r"^f: 22 points .*: 43, 44, 45, 46, 47, 48, 49, 50, 51, 52 \.\.\.$"
    ):
        m.to_train(np.concatenate([ten, ten, [100, 100]]), "f")
    assert m.to_train(np.array([[42, 0], [13, 41]]), "f").tolist() == [[12, -1], [0, 9]]


def test_to_raw_bounds_and_ignore():
    m = semantickitti.label_map()
    out = m.to_raw(np.array([18, -1, 0]))
    assert out.tolist() == [81, 0, 10] and out.dtype == np.uint32  # the .label format's type
    assert m.to_raw([]).tolist() == []  # no predictions, as a plain list
    with pytest.raises(ValueError, match=r"^training ids outside \[-1, 18\]$"):
        m.to_raw(np.array([19]))
    with pytest.raises(ValueError, match=r"^training ids outside \[-1, 18\]$"):
        m.to_raw(np.array([-2]))
