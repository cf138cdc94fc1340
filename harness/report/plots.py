"""Figures: per-class IoU with the spread over seeds, mIoU per seed per method, the confusion
matrix and IoU by distance from the sensor."""

from __future__ import annotations

import functools
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display needed

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from harness.report.convention import TABLE_MIOU  # noqa: E402
from harness.report.distance import DistanceView  # noqa: E402
from harness.report.stats import run_set_groups  # noqa: E402


def plain_text(figure):
    """`figure` (a function that draws) with its text shown as written: a `$` in a method,
    variant, split or class name is no mathtext, which would typeset it or fail the figure."""

    @functools.wraps(figure)
    def drawn(*args, **kwargs):
        with plt.rc_context({"text.parse_math": False}):
            return figure(*args, **kwargs)

    return drawn


@plain_text
def per_class_bars(table: pd.DataFrame, split: str, path: Path) -> Path:
    """Mean per-class IoU per method, error bars = std over seeds, dots = single runs."""
    columns = [c for c in table.columns if c.startswith("iou.")]
    groups = run_set_groups(table[table.split == split])
    fig, ax = plt.subplots(
        figsize=(min(20, max(8, 0.35 * len(columns) * max(len(groups), 1))), 4.5)
    )
    width = 0.8 / max(len(groups), 1)
    x = np.arange(len(columns))
    for i, (name, group) in enumerate(groups):
        values = group[columns].astype(float).fillna(0.0).to_numpy()
        offset = x - 0.4 + width * (i + 0.5)
        std = values.std(axis=0, ddof=1) if len(values) > 1 else np.zeros(len(columns))
        ax.bar(
            offset,
            values.mean(axis=0),
            width,
            yerr=std,
            capsize=2,
            label=f"{name} (n={len(values)})",
        )
        for run in values:
            ax.plot(offset, run, "k.", markersize=2)
    ax.set_xticks(x, [c[4:] for c in columns], rotation=60, ha="right")
    ax.set_ylabel("IoU (%)")
    ax.set_title(f"Per-class IoU on {split} (bars: mean over seeds, whiskers: std, dots: runs)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


@plain_text
def miou_strip(table: pd.DataFrame, split: str, path: Path) -> Path:
    """mIoU of every run, one column per method: the seed noise at a glance."""
    groups = run_set_groups(table[table.split == split])
    fig, ax = plt.subplots(figsize=(1.8 * max(len(groups), 2) + 2, 4))
    rng = np.random.default_rng(0)  # horizontal jitter only, for legibility
    for i, (_, group) in enumerate(groups):
        values = group[TABLE_MIOU].to_numpy(dtype=float)
        ax.plot(i + rng.uniform(-0.08, 0.08, len(values)), values, "o", alpha=0.8)
        ax.hlines(values.mean(), i - 0.25, i + 0.25, colors="k")
    ax.set_xticks(range(len(groups)), [name for name, _ in groups], rotation=20, ha="right")
    ax.set_ylabel("mIoU (%), absent classes counting 0")
    ax.set_title(f"mIoU per seed on {split} (line: mean)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def row_shares(confusion, misses=None) -> np.ndarray:
    """Each cell as a percentage of its truth row's points, the row's misses included."""
    cm = np.asarray(confusion, dtype=np.float64)
    totals = cm.sum(axis=1, keepdims=True)
    if misses is not None:
        totals = totals + np.asarray(misses, dtype=np.float64)[:, None]
    return np.divide(100.0 * cm, totals, out=np.zeros_like(cm), where=totals > 0)


@plain_text
def confusion_heatmap(confusion, classes: list[str], title: str, path: Path, misses=None) -> Path:
    """The confusion matrix as a heat map: rows = ground truth, each normalised to its
    points (a row sums to 100 %, less its missed points' share where the method counts
    misses), so a rare class's confusions are as visible as a common one's; a class without
    truth points stays an empty row."""
    share = row_shares(confusion, misses)
    size = max(4.0, 0.38 * len(classes) + 2.5)
    fig, ax = plt.subplots(figsize=(size + 1.2, size))
    shown = ax.imshow(share, cmap="viridis", vmin=0, vmax=100)
    ticks = range(len(classes))
    ax.set_xticks(ticks, classes, rotation=60, ha="right", fontsize=8)
    ax.set_yticks(ticks, classes, fontsize=8)
    ax.set_xlabel("prediction")
    ax.set_ylabel("ground truth")
    ax.set_title(title, fontsize=9)
    fig.colorbar(shown, ax=ax, label="% of the truth class's points")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


@plain_text
def iou_by_distance(view: DistanceView, path: Path) -> Path:
    """IoU against distance from the sensor, one line per class and the bins' mIoU in bold:
    each point the mean over the seeds; a gap where the IoU is undefined (no such point)."""
    mean = view.mean()
    x = np.arange(len(view.bins))
    fig, ax = plt.subplots(figsize=(8, 4.5))
    colours = plt.get_cmap("tab20")(np.linspace(0, 1, max(len(view.rows) - 1, 1)))
    for row, colour in zip(range(len(view.rows) - 1), colours):
        ax.plot(x, mean[row], "o-", color=colour, linewidth=1, markersize=3, label=view.rows[row])
    ax.plot(x, mean[-1], "s-", color="k", linewidth=2.5, label=view.rows[-1])
    ax.set_xticks(x, [f"{b} m" for b in view.bins])
    ax.set_xlabel("distance from the sensor (x, y, z norm)")
    ax.set_ylabel("IoU (%)")
    ax.set_ylim(-2, 102)  # an IoU of 0 or 100 stays visible
    s = view.run_set
    ax.set_title(f"IoU by distance: {s.method} on {s.split} ({s.variant}, n={s.n})", fontsize=9)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
