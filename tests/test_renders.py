"""The scan renders' pure functions on hand-made points: every expected pixel worked out by
hand from the planes' geometry, every colour from the official config's numbers."""

import numpy as np
import pytest

from harness.data.labels import IGNORE
from harness.report import renders
from harness.run.scan_renders import scan_miou

RED, BLUE, GREEN = (255, 0, 0), (0, 0, 255), (0, 255, 0)


def test_semantickitti_colours_are_the_official_ones_in_rgb():
    # semantic-kitti.yaml (BGR): car 10 -> [245, 150, 100], vegetation 70 -> [0, 175, 0],
    # person 30 -> [30, 30, 255]; a name it lacks takes tab20's colour of its index (3)
    colours = renders.palette("semantickitti", ["car", "vegetation", "person", "not-kitti"])
    assert colours.tolist() == [[100, 150, 245], [0, 175, 0], [255, 30, 30], [255, 187, 120]]


def test_a_dataset_without_a_colour_map_takes_tab20_in_class_order():
    colours = renders.palette("pandaset", [f"c{i}" for i in range(21)])
    assert colours[0].tolist() == [31, 119, 180] and colours[1].tolist() == [174, 199, 232]
    assert colours[20].tolist() == colours[0].tolist()  # 20 colours, then again
    assert "tab20" in renders.palette_note("pandaset")


def test_label_and_error_colours():
    colours = np.array([RED, BLUE], np.uint8)
    assert renders.label_colours(np.array([1, IGNORE, 0]), colours).tolist() == [
        list(BLUE),
        list(renders.UNLABELLED),
        list(RED),
    ]
    errors = renders.error_colours(np.array([0, 1, IGNORE]), np.array([0, 0, 1]))
    assert errors.tolist() == [list(renders.CORRECT), list(renders.WRONG), list(renders.UNLABELLED)]


def test_bird_eye_puts_forward_up_left_left_and_the_highest_point_on_top():
    # A 4 m box at 1 m a pixel: 4 x 4. A point's cell is (floor(x + 2), floor(y + 2)); the
    # image shows +x up and +y left, so cell (r, c) is pixel (3 - r, 3 - c).
    plane = renders.bird_eye_plane((-2.0, -2.0, -1.0), (2.0, 2.0, 1.0), pixel=1.0)
    assert plane.shape == (4, 4)
    points = np.array([
        [1.5, 1.5, 0.0],  # front left: cell (3, 3) -> pixel (0, 0)
        [1.5, -1.5, 0.0],  # front right: cell (3, 0) -> pixel (0, 3)
        [-1.5, -1.5, 0.0],  # behind right, low: cell (0, 0) -> pixel (3, 3) ...
        [-1.5, -1.5, 0.5],  # ... and above it: drawn
        [5.0, 0.0, 0.0],  # outside the box: not drawn (not clipped onto the border)
    ])  # fmt: skip
    colours = np.array([RED, GREEN, RED, BLUE, GREEN], np.uint8)
    image = renders.bird_eye(points, colours, plane)
    assert image.shape == (4, 4, 3) and image.dtype == np.uint8
    assert tuple(image[0, 0]) == RED and tuple(image[0, 3]) == GREEN
    assert tuple(image[3, 3]) == BLUE
    drawn = (image != renders.BACKGROUND).any(axis=2)
    assert drawn.sum() == 3


def test_range_view_rows_columns_and_the_nearest_point_on_top():
    # fov +10 to -10 degrees over 2 rows, 4 columns: col = floor(0.5 (1 - yaw / pi) 4),
    # row = floor((1 - (pitch + 10) / 20) 2).
    plane = renders.range_plane(10.0, -10.0, shape=(2, 4))
    points = np.array([
        [10.0, 0.0, 0.0],  # ahead, level: yaw 0 -> col 2, pitch 0 -> row 1
        [5.0, 0.0, 0.0],  # same pixel, nearer: drawn
        [10.0, 0.0, 1.5],  # ahead, 8.5 degrees up: row floor(0.15) = 0
        [0.0, 10.0, 0.0],  # left: yaw pi/2 -> col 1, row 1
    ])  # fmt: skip
    colours = np.array([RED, BLUE, GREEN, RED], np.uint8)
    image = renders.range_view(points, colours, plane)
    assert tuple(image[1, 2]) == BLUE and tuple(image[0, 2]) == GREEN
    assert tuple(image[1, 1]) == RED
    assert (image != renders.BACKGROUND).any(axis=2).sum() == 3


def test_median_and_worst():
    # sorted: 10 (scan 1), 20 (scan 3), 30 (scan 2), 50 (scan 0): the lower middle is scan 3
    assert renders.median_and_worst([50.0, 10.0, 30.0, 20.0]) == (3, 1)
    assert renders.median_and_worst([5.0, 5.0, 5.0]) == (1, 0)  # ties: the earlier scan
    assert renders.median_and_worst([7.0]) == (0, 0)


def test_scan_miou_over_the_classes_in_truth_or_prediction():
    truth = np.array([0, 0, 1, 1, IGNORE])
    predicted = np.array([0, 1, 1, 1, 2])  # the unscored point's prediction is not counted
    # class 0: 1 / 2, class 1: 2 / 3, class 2: nowhere (no IoU)
    assert scan_miou(truth, predicted, 3) == pytest.approx(100 * (1 / 2 + 2 / 3) / 2)
