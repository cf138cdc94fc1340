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
    colours = renders.palette("other", [f"c{i}" for i in range(21)])
    assert colours[0].tolist() == [31, 119, 180] and colours[1].tolist() == [174, 199, 232]
    assert colours[20].tolist() == colours[0].tolist()  # 20 colours, then again
    assert "tab20" in renders.palette_note("other")


def test_pandaset_classes_take_their_semantickitti_counterparts_official_colours():
    # semantic-kitti.yaml (BGR): road 40 -> [255, 0, 255], fence 51 -> [50, 120, 255],
    # other-structure 52 -> [0, 150, 255], car 10 -> [245, 150, 100]
    colours = renders.palette("pandaset", ["road", "road barriers", "background", "car"])
    assert colours.tolist() == [[255, 0, 255], [255, 120, 50], [255, 150, 0], [100, 150, 245]]


def _official_rgb() -> list[tuple[int, int, int]]:
    from importlib import resources

    import yaml

    text = resources.files("harness.data.labels").joinpath("semantic-kitti.yaml").read_text()
    return [tuple(reversed(bgr)) for bgr in yaml.safe_load(text)["color_map"].values()]


def test_error_colours_are_far_from_every_class_colour_and_from_each_other():
    from harness.data.splits import load_split

    classes = set(_official_rgb())
    for name in ("pandaset_002", "toy"):
        split = load_split(name)
        classes |= {tuple(c) for c in renders.palette(split.dataset, list(split.classes)).tolist()}
    errors = list(renders.ERRORS.values())
    for colour in errors:
        nearest = min(np.linalg.norm(np.subtract(colour, c)) for c in classes)
        assert nearest >= 80, (colour, nearest)  # not a class colour, nor close to one
    assert (
        min(
            np.linalg.norm(np.subtract(a, b)) for i, a in enumerate(errors) for b in errors[i + 1 :]
        )
        >= 60
    )


def test_points_box_crops_to_the_points_on_the_full_views_pixel_grid():
    crop_min, crop_max = (-50.0, -50.0, -3.0), (50.0, 50.0, 2.0)
    points = np.array([[-3.3, 10.1, 0.0], [12.05, -7.0, 0.0], [80.0, 0.0, 0.0]])  # last: outside
    low, high = renders.points_box(points, crop_min, crop_max, pixel=0.5, margin=1.0)
    # x: -4.3 .. 13.05 -> snapped out on the 0.5 m grid from -50: -4.5 .. 13.5
    # y: -8.0 .. 11.1 -> -8.0 .. 11.5
    assert low == pytest.approx((-4.5, -8.0)) and high == pytest.approx((13.5, 11.5))
    # near the crop box's edge the box stops at it
    low, high = renders.points_box(np.array([[49.9, -49.9, 0.0]]), crop_min, crop_max, 0.5, 1.0)
    assert high[0] == 50.0 and low[1] == -50.0
    # no point inside: the whole crop box
    assert renders.points_box(points[2:], crop_min, crop_max) == ((-50.0, -50.0), (50.0, 50.0))


def test_present_classes_are_those_in_truth_or_prediction():
    assert renders.present_classes(np.array([3, IGNORE, 3]), np.array([0, 1, 3]), 5).tolist() == [
        0, 1, 3,
    ]  # fmt: skip


def test_scale_bar_is_a_round_length_near_a_fifth_of_the_span():
    from harness.report.render_figures import scale_length

    assert scale_length(100.0) == 20.0 and scale_length(37.0) == 5.0 and scale_length(8.0) == 1.0


def test_viewer_keeps_every_kth_point_with_the_smallest_k_under_the_cap():
    import base64

    from harness.report import viewer

    assert [viewer.stride(n, 10) for n in (1, 10, 11, 20, 21)] == [1, 1, 2, 2, 3]
    points = np.arange(21 * 4, dtype=np.float64).reshape(21, 4)
    truth, predicted = np.arange(21) % 3 - 1, np.zeros(21, int)
    data = viewer.viewer_data(points, truth, predicted, ["a", "b"], [RED, BLUE], cap=10)
    assert (data["total"], data["stride"], data["drawn"]) == (21, 3, 7)  # points 0, 3, ..., 18
    xyz = np.frombuffer(base64.b64decode(data["xyz"]), "<f4").reshape(-1, 3)
    assert xyz[:, 0].tolist() == [4.0 * i for i in range(0, 21, 3)]
    kept_truth = np.frombuffer(base64.b64decode(data["truth"]), "<i2")
    assert kept_truth.tolist() == [i % 3 - 1 for i in range(0, 21, 3)]
    assert data["colours"] == ["#ff0000", "#0000ff"]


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
    assert scan_miou(truth, predicted, 3, False) == pytest.approx(100 * (1 / 2 + 2 / 3) / 2)


def test_a_scans_miou_counts_a_miss_against_its_class():
    # the third point is a miss (predicted 3 = K): class 1's union gains it, no class's FP
    truth = np.array([0, 0, 1, 1, 2])
    predicted = np.array([0, 1, 3, 1, 3])
    # class 0: 1 / 2 (one FN to class 1); class 1: TP 1 / (1 + FP 1 + miss 1) = 1 / 3;
    # class 2: its one point missed, IoU 0 / 1 = 0 (defined: counted)
    assert scan_miou(truth, predicted, 3, True) == pytest.approx(100 * (1 / 2 + 1 / 3 + 0) / 3)
