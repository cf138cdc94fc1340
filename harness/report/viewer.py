"""The interactive 3D viewer of a rendered scan: one page per scan, offline.

The page holds the subsampled scan as JSON in an attribute (coordinates and labels as base64 little-endian
arrays, which a browser decodes without parsing a number at a time) and draws it with
plotly.js, the copy the `plotly` package bundles, written once per report beside the pages
(no CDN: the report opens from file://). The layers are truth, prediction and errors; each
class (or error kind) is one trace, so a click on the legend toggles it.

A browser's WebGL scatter draws a few tens of thousands of points smoothly; a scan holds
about 100 k to 170 k. Every STRIDE-th point is kept, STRIDE the smallest that leaves at most
MAX_POINTS, and the page says so.
"""

from __future__ import annotations

import base64
import json
import math
from importlib import resources
from pathlib import Path

import numpy as np

from harness import atomic
from harness.report.renders import ERRORS, UNLABELLED

MAX_POINTS = 40_000
PLOTLY = "plotly.min.js"
SCRIPT = "viewer.js"
INSTALL = "pip install 'lidar-harness[report]' (or: pip install plotly)"


def stride(points: int, cap: int = MAX_POINTS) -> int:
    """The smallest step k such that every k-th of `points` points is at most `cap` points."""
    return max(1, math.ceil(points / cap))


def _b64(array: np.ndarray, dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(array, dtype=dtype).tobytes()).decode("ascii")


def _hex(colour) -> str:
    return "#" + "".join(f"{int(c):02x}" for c in colour)


def viewer_data(points, truth, predicted, classes, colours, cap: int = MAX_POINTS) -> dict:
    """What the viewer page embeds: every `stride`-th point, its truth and prediction
    (training ids, -1 unscored), the class names and colours, and the counts it states."""
    points = np.asarray(points)
    step = stride(len(points), cap)
    kept = slice(None, None, step)
    xyz = np.asarray(points[kept, :3], dtype=np.float32)
    return {
        "total": int(len(points)), "stride": step, "drawn": int(len(xyz)),
        "xyz": _b64(xyz, "<f4"),
        "truth": _b64(np.asarray(truth)[kept], "<i2"),
        "prediction": _b64(np.asarray(predicted)[kept], "<i2"),
        "classes": list(classes), "colours": [_hex(c) for c in colours],
        "unscored": _hex(UNLABELLED),
        "errors": {name: _hex(c) for name, c in ERRORS.items()},
    }  # fmt: skip


def embedded(data: dict) -> str:
    """The data as the page's attribute holds it (the template escapes it like any text, and
    the browser's attribute parser undoes that exactly: no name can become markup)."""
    return json.dumps(data, separators=(",", ":"))


def plotly_source() -> str | None:
    """plotly.js as the `plotly` package bundles it, or None where it is not installed."""
    try:
        return resources.files("plotly").joinpath("package_data", PLOTLY).read_text("utf-8")
    except (ModuleNotFoundError, FileNotFoundError):
        return None


def write_assets(out: Path) -> str | None:
    """plotly.min.js and viewer.js into `out`, once per report; a note saying how to get the
    viewer where plotly is missing (None when written)."""
    source = plotly_source()
    if source is None:
        return f"no 3D viewer: plotly is not installed here ({INSTALL}, then rerun the report)"
    atomic.write_text(out / PLOTLY, source)
    script = resources.files("harness.report").joinpath("templates", SCRIPT).read_text()
    atomic.write_text(out / SCRIPT, script)
    return None
