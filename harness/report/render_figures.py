"""A scan's render as one figure: truth, prediction and errors side by side (bird's-eye) or
stacked (range image), on axes in metres or degrees, with the class and error legend.

The images come from harness/report/renders.py; this module only lays them out and writes
the PNG (matplotlib, nearest-neighbour, so every pixel keeps its exact class colour).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display needed

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from harness.report.renders import ERRORS, UNLABELLED  # noqa: E402

VIEWS = ("truth", "prediction", "errors")


def scale_length(span: float) -> float:
    """A round scale-bar length (1, 2 or 5 times a power of ten) near a fifth of `span`."""
    target = max(span, 1e-9) / 5
    power = 10 ** np.floor(np.log10(target))
    return float(max(m * power for m in (1, 2, 5) if m * power <= target))


def _legend(fig, classes: list[str], colours: np.ndarray) -> None:
    """Below the panels: each class shown (its colour), unscored, and the error colours."""

    def patch(colour, label):
        return Patch(facecolor=np.asarray(colour) / 255, edgecolor="#444", label=label)

    handles = [patch(c, name) for name, c in zip(classes, colours)]
    handles.append(patch(UNLABELLED, "unscored (truth ignored)"))
    handles += [patch(c, f"errors: {name}") for name, c in ERRORS.items() if name != "unscored"]
    columns = max(2, int(fig.get_figwidth() / 2.0))
    fig.legend(
        handles=handles, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=columns,
        fontsize=8, frameon=False, handlelength=1.2,
    )  # fmt: skip


def bird_eye_figure(images: dict, box_low, box_high, classes, colours, path: Path) -> Path:
    """Three top views (forward up, left left) on axes in metres, with a scale bar."""
    height, width = images["truth"].shape[:2]
    panel = min(6.0, max(3.0, width / 100))
    fig, axes = plt.subplots(1, 3, figsize=(3 * panel, panel * height / width + 0.8))
    # image row 0 is the box's far front (largest x), column 0 its far left (largest y)
    extent = (box_high[1], box_low[1], box_low[0], box_high[0])
    bar = scale_length(box_high[0] - box_low[0])
    for ax, view in zip(axes, VIEWS):
        ax.imshow(images[view], extent=extent, interpolation="nearest", origin="upper")
        ax.set_title(view)
        ax.set_xlabel("y (m, + left)")
        ax.set_facecolor("black")
        x0, y0 = (
            box_high[1] - 0.05 * (box_high[1] - box_low[1]),
            box_low[0] + 0.04 * (box_high[0] - box_low[0]),
        )
        ax.plot([x0, x0 - bar], [y0, y0], color="white", linewidth=3)
        ax.text(x0 - bar / 2, y0, f"{bar:g} m\n", color="white", ha="center", va="bottom",
                fontsize=8)  # fmt: skip
    axes[0].set_ylabel("x (m, + forward)")
    _legend(fig, classes, colours)
    fig.tight_layout()
    fig.savefig(path, dpi=120, bbox_inches="tight")  # "tight": the legend below included
    plt.close(fig)
    return path


def range_figure(images: dict, fov_up, fov_down, classes, colours, path: Path) -> Path:
    """Three range images stacked, azimuth and elevation in degrees at equal scale: the
    sensor's own aspect (360° wide, its field of view high)."""
    height, width = images["truth"].shape[:2]
    aspect = (fov_up - fov_down) / 360.0
    panel_width = min(14.0, max(8.0, width / 80))
    fig, axes = plt.subplots(3, 1, figsize=(panel_width, 3 * (panel_width * aspect + 0.6)))
    extent = (180.0, -180.0, fov_down, fov_up)  # column 0 is behind, turning left first
    for ax, view in zip(axes, VIEWS):
        ax.imshow(images[view], extent=extent, interpolation="nearest", aspect="equal")
        ax.set_title(view, fontsize=9)
        ax.set_ylabel("elevation (°)", fontsize=8)
        ax.set_xticks([180, 90, 0, -90, -180])
    axes[-1].set_xlabel("azimuth (°, 0 ahead, + left)")
    _legend(fig, classes, colours)
    fig.tight_layout()
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return path
