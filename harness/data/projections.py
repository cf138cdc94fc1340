"""Cell index of each point on each 2D plane (SPEC section 3), as pure vectorised functions.

Every plane is an H x W grid and a point's cell is the flat index row * W + col. The
models average point features per cell, run 2D convolutions and copy each cell back
to its points; which plane a layer uses is the method's business, the geometry is here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.config import POLAR_LOGS, PROJECTION_DTYPES
from harness.geometry import row_norms

CARTESIAN_AXES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}
KINDS = ("xy", "xz", "yz", "polar", "range")
POLAR_EPS = 1e-6


@dataclass(frozen=True)
class PlaneSpec:
    """One plane: its kind, grid shape (H, W) and the parameters its projection needs.

    Cartesian planes use `low`/`high` (the field of view along their two axes); the
    range image uses `fov_up`/`fov_down` in degrees, spread over its first `fov_rows`
    rows (None: all H), its elevation measured from `origin_z` metres above the scan
    frame's origin (the sensor's height where the scan frame is not the sensor's); the polar grid takes its radial limits from each scan,
    `official_sector` reproduces the official sector rounding and `polar_log` its log.
    `dtype` is the arithmetic of the polar and range projections (Cartesian cells are
    computed in float64, as the authors' code does).
    """

    kind: str
    shape: tuple[int, int]
    low: tuple[float, float] = (0.0, 0.0)
    high: tuple[float, float] = (0.0, 0.0)
    fov_up: float = 0.0
    fov_down: float = 0.0
    official_sector: bool = False
    fov_rows: int | None = None
    origin_z: float = 0.0
    polar_log: str = "shift"
    dtype: str = "float32"

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"unknown plane kind {self.kind!r}; known: {', '.join(KINDS)}")
        if len(self.shape) != 2 or min(self.shape) < 1:
            raise ValueError(
                f"plane {self.kind}: grid shape must be two positive sizes, got {self.shape}"
            )
        if self.fov_rows is not None and not 1 <= self.fov_rows <= self.shape[0]:
            raise ValueError(
                f"plane {self.kind}: fov_rows must be between 1 and the grid height {self.shape[0]}, got {self.fov_rows}"
            )
        if self.polar_log not in POLAR_LOGS:
            raise ValueError(f"polar_log: {self.polar_log!r} is not one of {list(POLAR_LOGS)}")
        if self.dtype not in PROJECTION_DTYPES:
            raise ValueError(
                f"projection dtype: {self.dtype!r} is not one of {list(PROJECTION_DTYPES)}"
            )

    @property
    def cells(self) -> int:
        return self.shape[0] * self.shape[1]


def cartesian_plane(kind: str, shape, crop_min, crop_max) -> PlaneSpec:
    """A Cartesian plane whose field of view is the crop box along the plane's axes."""
    a, b = CARTESIAN_AXES[kind]
    return PlaneSpec(kind, tuple(shape), (crop_min[a], crop_min[b]), (crop_max[a], crop_max[b]))


def cell_index(points: np.ndarray, plane: PlaneSpec, ring: np.ndarray | None = None) -> np.ndarray:
    """Flat cell index (N,) int64 of every point on `plane`.

    `ring` (the sensor's laser row per point) replaces the elevation-derived row of the
    range image when the data provides it.
    """
    if plane.kind in CARTESIAN_AXES:
        rows, cols = _cartesian(np.asarray(points, dtype=np.float64), plane)
    elif plane.kind == "polar":
        rows, cols = _polar(np.asarray(points, dtype=plane.dtype), plane)
    else:
        rows, cols = _range_image(np.asarray(points, dtype=plane.dtype), plane, ring)
    height, width = plane.shape
    rows = np.clip(rows, 0, height - 1)
    cols = np.clip(cols, 0, width - 1)
    return rows * width + cols


def _cartesian(points, plane):
    a, b = CARTESIAN_AXES[plane.kind]
    size_a = (plane.high[0] - plane.low[0]) / plane.shape[0]
    size_b = (plane.high[1] - plane.low[1]) / plane.shape[1]
    rows = np.floor((points[:, a] - plane.low[0]) / size_a).astype(np.int64)
    cols = np.floor((points[:, b] - plane.low[1]) / size_b).astype(np.int64)
    return rows, cols


# The polar and range formulas below keep the array dtype: every constant is a Python
# scalar (NumPy computes it in the array's precision), so float32 input gives the
# authors' float32 rounding at cell borders.


def _polar(points, plane):
    rings, sectors = plane.shape
    rho = np.sqrt(points[:, 0] * points[:, 0] + points[:, 1] * points[:, 1])
    phi = np.arctan2(points[:, 1], points[:, 0])
    if len(rho) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)

    def log(r):
        return (
            np.log(r + POLAR_EPS)
            if plane.polar_log == "shift"
            else np.log(np.maximum(r, POLAR_EPS))
        )

    log_rho = log(rho)
    lo, hi = log(rho.min()), log(rho.max())
    span = hi - lo if hi > lo else 1.0
    ring = np.floor((log_rho - lo) / span * (rings - 1)).astype(np.int64)
    fraction = (phi + np.pi) / (2 * np.pi) * sectors
    if plane.official_sector:
        # The official code subtracts one and truncates toward zero, so sector 0 is twice as wide.
        sector = np.trunc(fraction - 1).astype(np.int64)
    else:
        sector = np.floor(fraction).astype(np.int64)
    return ring, sector


def _range_image(points, plane, ring):
    height, width = plane.shape
    cols = spherical_columns(points, width)
    if ring is not None:
        return np.asarray(ring, dtype=np.int64), cols
    sphere = Spherical(height, width, plane.fov_up, plane.fov_down, fov_rows=plane.fov_rows,
                       origin_z=plane.origin_z, min_depth=1e-6)  # fmt: skip
    return spherical_rows(points, sphere), cols


@dataclass(frozen=True)
class Spherical:
    """The spherical projection of every range image (the WaffleIron family's range plane,
    CENet's image, FRNet's frusta), with the switches that reproduce each author's
    arithmetic and clipping (Eq. 7: f = |f_up| + |f_down|)."""

    height: int
    width: int
    fov_up: float  # degrees above the horizon of the top row's upper edge
    fov_down: float  # degrees (negative: below the horizon) of the field of view's lower edge
    fov_rows: int | None = None  # the rows the field of view spans (None: all); below, the last
    origin_z: float = 0.0  # metres above the frame's origin where elevation is measured from
    min_depth: float = 0.0  # a range below it counts as it (WaffleAndRange's guard: 1e-6)
    float32_angles: bool = False  # the bounds rounded to float32, summed in float32 (FRNet)
    origin_on_top: bool = False  # a point at the origin on the top row (FRNet's NaN pitch, zeroed)


def spherical_columns(points: np.ndarray, width: int) -> np.ndarray:
    """(N,) int64 column of every point: azimuth atan2(y, x), the image starting behind the
    sensor and turning clockwise, clamped into the image. In the points' precision."""
    yaw = np.arctan2(points[:, 1], points[:, 0])
    return np.clip(np.floor(0.5 * (1.0 - yaw / np.pi) * width), 0, width - 1).astype(np.int64)


def spherical_rows(points: np.ndarray, sphere: Spherical) -> np.ndarray:
    """(N,) int64 row of every point: its elevation within [fov_down, fov_up] spread over
    the field of view's rows, clamped into them. The arithmetic stays in the points' precision
    and in the published order, so a point on a row edge falls on the authors' side."""
    if sphere.origin_z:
        points = points - np.asarray([0.0, 0.0, sphere.origin_z], dtype=points.dtype)
    depth = row_norms(points[:, :3])  # never below |z|, so z / depth needs no clipping
    if sphere.min_depth:
        depth = np.maximum(depth, sphere.min_depth)
    with np.errstate(invalid="ignore", divide="ignore"):  # a point at the origin: NaN
        pitch = np.arcsin(points[:, 2] / depth)
    if not sphere.origin_on_top:
        pitch = np.where(depth > 0, pitch, pitch.dtype.type(0))  # on the horizon's row
    if sphere.float32_angles:
        up, down = np.float32(np.deg2rad(sphere.fov_up)), np.float32(np.deg2rad(sphere.fov_down))
    else:
        up, down = sphere.fov_up / 180.0 * np.pi, sphere.fov_down / 180.0 * np.pi
    rows_used = sphere.fov_rows or sphere.height
    rows = np.floor((1.0 - (pitch + abs(down)) / (abs(up) + abs(down))) * rows_used)
    return np.clip(np.nan_to_num(rows, nan=0.0), 0, rows_used - 1).astype(np.int64)


def spherical_pixels(points: np.ndarray, sphere: Spherical) -> tuple[np.ndarray, np.ndarray]:
    """(rows, columns) int64 of every point on the range image `sphere` describes."""
    return spherical_rows(points, sphere), spherical_columns(points, sphere.width)


def nearest_per_pixel(pixel: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Index of the point each occupied pixel shows, pixel by pixel in increasing order: its
    nearest (of two at the same range, the first in the scan; lexsort is stable)."""
    order = np.lexsort((depth, pixel))
    first = np.ones(len(order), dtype=bool)
    first[1:] = pixel[order[1:]] != pixel[order[:-1]]
    return order[first]
