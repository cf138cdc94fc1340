import numpy as np
import pytest

from harness.data.projections import PlaneSpec, cartesian_plane, cell_index

LOW, HIGH = (-50.0, -50.0, -3.0), (50.0, 50.0, 2.0)


def test_xy_cells_by_hand():
    plane = cartesian_plane("xy", (250, 250), LOW, HIGH)  # 0.4 m cells
    points = np.array([[0.1, -49.9, 0.0], [49.99, 49.99, 0.0], [-50.0, -50.0, 0.0]])
    # rows: floor(50.1 / 0.4) = 125, floor(99.99 / 0.4) = 249, 0
    assert cell_index(points, plane).tolist() == [125 * 250 + 0, 249 * 250 + 249, 0]


def test_xz_and_yz_cells_by_hand():
    xz = cartesian_plane("xz", (250, 12), LOW, HIGH)  # z cells of 5/12 m
    yz = cartesian_plane("yz", (250, 12), LOW, HIGH)
    p = np.array([[0.1, -49.9, -1.0], [0.1, -49.9, 1.9]])
    # xz: row 125; col floor(2.0 / 0.41667) = 4 and floor(4.9 / 0.41667) = 11
    assert cell_index(p, xz).tolist() == [125 * 12 + 4, 125 * 12 + 11]
    # yz: row floor(0.1 / 0.4) = 0
    assert cell_index(p, yz).tolist() == [4, 11]


def test_cells_outside_the_grid_are_clamped():
    plane = cartesian_plane("xy", (250, 250), LOW, HIGH)
    assert cell_index(np.array([[80.0, -70.0, 0.0]]), plane).tolist() == [249 * 250 + 0]


def _polar_points():
    # rho = 1, e, e^2 -> log rho = 0, 1, 2; phi = 0, pi/2, just above -pi
    rho = np.array([1.0, np.e, np.e**2])
    phi = np.array([0.0, np.pi / 2, -np.pi + 1e-9])
    return np.column_stack([rho * np.cos(phi), rho * np.sin(phi), np.zeros(3)])


def test_polar_cells_by_hand():
    plane = PlaneSpec("polar", (64, 1024))
    # ring = floor(log_rho / 2 * 63) = 0, 31, 63; sector = floor((phi + pi) / 2pi * 1024) = 512, 768, 0
    assert cell_index(_polar_points(), plane).tolist() == [
        0 * 1024 + 512,
        31 * 1024 + 768,
        63 * 1024 + 0,
    ]


def test_polar_official_sector_rounding():
    plane = PlaneSpec("polar", (64, 1024), official_sector=True)
    # trunc(512 - 1) = 511, trunc(768 - 1) = 767, trunc(~0 - 1) = 0 (toward zero)
    assert cell_index(_polar_points(), plane).tolist() == [511, 31 * 1024 + 767, 63 * 1024 + 0]


def test_range_image_by_hand():
    plane = PlaneSpec("range", (64, 1024), fov_up=3.0, fov_down=-25.0)
    pitch = np.radians(-10.0)
    points = np.array([[10.0, 0.0, 0.0], [0.0, 10 * np.cos(pitch), 10 * np.sin(pitch)]])
    # col = floor(0.5 * (1 - yaw / pi) * 1024): 512, 256
    # row = floor((1 - (pitch + 25) / 28) * 64): floor(6.857) = 6, floor(29.714) = 29
    assert cell_index(points, plane).tolist() == [6 * 1024 + 512, 29 * 1024 + 256]


def test_waffleandrange_range_image_fills_its_top_32_rows():
    plane = PlaneSpec("range", (64, 1024), fov_up=10.0, fov_down=-30.0, fov_rows=32)
    pitch = np.radians([-12.0, 20.0, -35.0])
    points = np.column_stack([10 * np.cos(pitch), np.zeros(3), 10 * np.sin(pitch)])
    # row = floor((1 - (pitch + 30) / 40) * 32): -12 deg -> 17.6 -> 17; +20 deg -> -8 -> 0;
    # -35 deg -> 36 -> 31, the last row of the field of view, never the lower half.
    assert cell_index(points, plane).tolist() == [17 * 1024 + 512, 512, 31 * 1024 + 512]


def test_polar_log_shift_and_clamp_by_hand():
    points = np.array([[1e-6, 0.0, 0.0], [3e-6, 0.0, 0.0], [1.0, 0.0, 0.0]])  # phi = 0: sector 512
    shift = PlaneSpec("polar", (64, 1024), polar_log="shift", dtype="float64")
    clamp = PlaneSpec("polar", (64, 1024), polar_log="clamp", dtype="float64")
    # shift: (log 4e-6 - log 2e-6) / (log 1.000001 - log 2e-6) * 63 = 0.6931 / 13.1224 * 63 = 3.33
    assert cell_index(points, shift).tolist() == [512, 3 * 1024 + 512, 63 * 1024 + 512]
    # clamp: (log 3e-6 - log 1e-6) / (log 1 - log 1e-6) * 63 = 1.0986 / 13.8155 * 63 = 5.01
    assert cell_index(points, clamp).tolist() == [512, 5 * 1024 + 512, 63 * 1024 + 512]


def test_float32_projection_rounds_as_the_authors_code():
    # A real PandaSet point whose azimuth column is 907.9999983 exactly: float64 gives 907,
    # the authors' float32 arithmetic 908 (their code assigns it to column 908).
    point = np.array([[-12.703269958496094, -10.957916259765625, 0.2845926284790039]], np.float32)
    for dtype, col in (("float32", 908), ("float64", 907)):
        plane = PlaneSpec("range", (64, 1024), fov_up=3.0, fov_down=-25.0, dtype=dtype)
        assert cell_index(point, plane).tolist() == [4 * 1024 + col]


def test_range_image_rows_from_laser_ids():
    plane = PlaneSpec("range", (64, 1024), fov_up=15.0, fov_down=-25.0)
    points = np.array([[10.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    assert cell_index(points, plane, ring=np.array([3, 70])).tolist() == [
        3 * 1024 + 512,
        63 * 1024 + 512,
    ]


def test_unknown_plane_kind():
    with pytest.raises(ValueError, match="unknown plane kind 'xw'"):
        PlaneSpec("xw", (4, 4))


@pytest.mark.parametrize("origin, row", [("scan", 10), ("sensor", 24)])
def test_range_origin_switch_on_pandaset(origin, row):
    """PandaSet's scan frame is the pose's, 1.5 m below its sensor (range_image.origin_z).
    A point 10 m ahead and 1.5 m up: seen from the frame's origin (the authors' arithmetic,
    the default) its elevation is atan(0.15) = 8.53 deg, row floor((1 - 33.53 / 40) * 64) = 10;
    from the sensor (model.range_origin=sensor) 0 deg, row floor((1 - 25 / 40) * 64) = 24.
    The record's protocol says which."""
    import types

    import torch

    from harness.data.splits import load_split
    from harness.run.schema import protocol
    from harness.train.method import get_method, plane_specs, resolve_config

    split, method = load_split("pandaset_002"), get_method("3pnet")
    overrides = [] if origin == "scan" else ["model.range_origin=sensor"]
    config = resolve_config(method, split, overrides)
    [plane] = [p for p in plane_specs(config, split) if p.kind == "range"]
    assert (plane.fov_up, plane.fov_down, plane.shape[1]) == (15.0, -25.0, 1024)
    assert cell_index(np.array([[10.0, 0.0, 1.5]]), plane).tolist() == [row * 1024 + 512]
    outcome = types.SimpleNamespace(checkpoint_policy="last", best_epoch=None, stages=())
    rows = protocol(outcome, config, 1, torch.device("cpu"), split, method)["range_image_rows"]
    height = "0.0" if origin == "scan" else "1.5"
    assert rows == f"elevation from {height} m above the scan frame's origin"


def test_the_spherical_projection_by_hand_and_its_switches():
    """Rows and columns worked out on paper: 64 x 2048 rows over [-25°, +3°] (a row spans
    28/64 = 0.4375°), column 0 behind the sensor, clockwise seen from above."""
    from harness.data.projections import Spherical, spherical_pixels

    sphere = Spherical(64, 2048, fov_up=3.0, fov_down=-25.0)
    tan = np.tan(np.deg2rad([0.0, -10.0, 2.0, -30.0, 10.0]))
    points = np.stack([np.ones(5), np.zeros(5), tan], axis=1).astype(np.float32)
    points = np.concatenate([points, [[0, 0, 0], [0, 1, 0], [-1, -1e-3, 0]]]).astype(np.float32)
    rows, cols = spherical_pixels(points, sphere)
    # 3° / 0.4375° = 6.86 rows above the horizon; 13° -> 29.7; 1° -> 2.3; below and above the
    # field of view: the last and first rows; the origin on the horizon's row.
    assert rows.tolist() == [6, 29, 2, 63, 0, 6, 6, 6]
    # ahead: the middle; +y (left) a quarter turn before it; just right of straight behind: the last
    assert cols.tolist() == [1024] * 6 + [512, 2047]
    top = Spherical(64, 2048, 3.0, -25.0, float32_angles=True, origin_on_top=True)
    assert spherical_pixels(points, top)[0].tolist() == [6, 29, 2, 63, 0, 0, 6, 6]
    # 40 rows over the field of view (0.7° each): below it, the 40th row, not the 64th
    few = Spherical(64, 2048, 3.0, -25.0, fov_rows=40)
    assert spherical_pixels(points, few)[0].tolist() == [4, 18, 1, 39, 0, 4, 4, 4]
    # elevation from 1 m up: a point 1 m up and 1 m ahead is on the horizon there
    raised = Spherical(64, 2048, 3.0, -25.0, origin_z=1.0)
    assert spherical_pixels(np.array([[1, 0, 1]], np.float32), raised)[0].tolist() == [6]
