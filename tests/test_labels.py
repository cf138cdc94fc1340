import numpy as np
import pytest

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
