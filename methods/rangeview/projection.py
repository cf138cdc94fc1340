"""The spherical range image of range-view networks (RangeNet++'s projection, used by CENet).

A point at azimuth yaw = atan2(y, x) and elevation pitch = asin(z / r) lands in column
floor(W * (1 - yaw / pi) / 2) and row floor(H * (fov_up - pitch) / fov), both clamped
into the image; where several points share a pixel the nearest one is shown. The image
holds five channels per pixel, range, x, y, z and remission, -1 where no point lands,
then (optionally) each channel is standardised by the sensor's mean and spread and empty
pixels set to 0. Every function is pure NumPy, float32 as the scans are.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.data.projections import Spherical, nearest_per_pixel, spherical_pixels

CHANNELS = ("range", "x", "y", "z", "remission")
EMPTY = -1  # the value of a channel, and the point index, at a pixel no point lands on


@dataclass(frozen=True)
class RangeGeometry:
    height: int
    width: int
    fov_up: float  # degrees above the horizon of the top row's upper edge
    fov_down: float  # degrees (negative: below the horizon) of the bottom row's lower edge

    @property
    def pixels(self) -> int:
        return self.height * self.width


@dataclass(frozen=True)
class RangeImage:
    """Where each point lands and which point each pixel shows."""

    pixel: np.ndarray  # (N,) int64: row * width + column of every point
    shown: np.ndarray  # (H * W,) int64: the index of the nearest point on the pixel, EMPTY if none
    depth: np.ndarray  # (N,) float32: every point's range


def point_pixels(points: np.ndarray, geometry: RangeGeometry) -> tuple[np.ndarray, np.ndarray]:
    """(rows, columns) int64 of every point, in float32 as the published projection."""
    sphere = Spherical(geometry.height, geometry.width, geometry.fov_up, geometry.fov_down)
    return spherical_pixels(np.asarray(points, dtype=np.float32), sphere)


def project(points: np.ndarray, geometry: RangeGeometry) -> RangeImage:
    row, column = point_pixels(points, geometry)
    pixel = row * geometry.width + column
    depth = np.linalg.norm(points, 2, axis=1)
    nearest = nearest_per_pixel(pixel, depth)
    shown = np.full(geometry.pixels, EMPTY, dtype=np.int64)
    shown[pixel[nearest]] = nearest
    return RangeImage(pixel=pixel, shown=shown, depth=depth.astype(np.float32))


def channel_image(points: np.ndarray, intensity: np.ndarray, image: RangeImage) -> np.ndarray:
    """(5, H * W) float32: range, x, y, z, remission of the point each pixel shows, EMPTY elsewhere."""
    values = np.concatenate([image.depth[:, None], points, intensity[:, None]], axis=1).astype(
        np.float32
    )
    out = np.full((len(CHANNELS), len(image.shown)), EMPTY, dtype=np.float32)
    occupied = image.shown != EMPTY
    out[:, occupied] = values[image.shown[occupied]].T
    return out


def standardised(
    channels: np.ndarray, occupied: np.ndarray, means: tuple[float, ...], stds: tuple[float, ...]
) -> np.ndarray:
    """(channel - mean) / std per channel, 0 on empty pixels (the network's input)."""
    mean = np.asarray(means, dtype=np.float32)[:, None]
    std = np.asarray(stds, dtype=np.float32)[:, None]
    return ((channels - mean) / std * occupied[None]).astype(np.float32)


def pixel_labels(labels: np.ndarray, image: RangeImage, empty_label: int) -> np.ndarray:
    """(H * W,) int64: the label of the point each pixel shows, `empty_label` elsewhere."""
    out = np.full(len(image.shown), empty_label, dtype=np.int64)
    occupied = image.shown != EMPTY
    out[occupied] = labels[image.shown[occupied]]
    return out
