"""Scan renders for the HTML report: a run set's best run predicts every scan of its
evaluation part from its stored checkpoint (harness/run/export.py, the export's own
prediction), the scans are scored one by one, and the first, the median and the worst by
mIoU are drawn (harness/report/renders.py) as ground truth, prediction and errors, in a
bird's-eye figure and a range-image figure with their legend (harness/report/render_figures.py),
and kept, subsampled, for the scan's 3D viewer page (harness/report/viewer.py).

A scan's mIoU is the mean IoU over the classes in its ground truth or its prediction (the
others have no IoU on one scan), in %, with the record's scoring: points the method leaves
unscored are not counted, and a point it misses counts against its class.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harness.data.dataset import read_frame
from harness.data.splits import load_split
from harness.report import renders
from harness.report.render_figures import bird_eye_figure, range_figure
from harness.report.viewer import viewer_data
from harness.run.export import check_same_training_data, predict_part
from harness.train.evaluation import scored_prediction
from harness.train.method import get_method
from harness.train.metrics import (
    confusion_matrix,
    iou_per_class,
    miou_present_from_ious,
    split_misses,
)


@dataclass
class ScanRender:
    label: str  # "first", "median" or "worst"
    sequence: str
    frame: str
    miou: float
    images: dict[str, str] = field(default_factory=dict)  # "bev" or "range" -> file name
    viewer: dict | None = None  # harness/report/viewer.py's viewer_data


@dataclass
class RunRenders:
    seed: int
    part: str
    scans: int
    note: str  # what the colours are
    renders: list[ScanRender]


def scan_miou(truth: np.ndarray, predicted: np.ndarray, classes: int, misses: bool) -> float:
    """`misses`: a prediction `classes` is a miss (harness/train/metrics.py)."""
    cm = confusion_matrix(truth, predicted, classes + int(misses))
    missed = None
    if misses:
        cm, missed = split_misses(cm)
    return 100.0 * miou_present_from_ious(iou_per_class(cm, missed))


def render_run(run: dict, root: Path, folder: Path, prefix: str, device: str = "cpu") -> RunRenders:
    """Predict, score and draw; PNGs go to `folder` as `prefix`-LABEL-VIEW.png."""
    split, method = load_split(run["split"]), get_method(run["method"])
    check_same_training_data(run, split, root)
    part = run.get("eval_part", "val")
    frames, pipeline, predictions = predict_part(run, split, method, root, part, device,
                                                 progress=False)  # fmt: skip
    kept, scores = {}, []
    for index, (item, predicted) in enumerate(predictions):
        # scored as the record scores it: unscored points left out, missed points misses
        truth, scored = scored_prediction(pipeline, item, predicted, len(split.classes))
        scores.append(scan_miou(truth, scored, len(split.classes), pipeline.counts_misses))
        kept[index] = predicted  # a few MB a scan; parts are a few hundred scans at most
    median, worst = renders.median_and_worst(scores)
    classes = list(split.classes)
    colours = renders.palette(split.dataset, classes)
    # The range image at the size of the model's own (its grid; the default where it has none)
    shape = run["config"].get("model", {}).get("grids", {}).get("range") or (64, 1024)
    origin = split.range_origin_height(run["config"].get("model", {}).get("range_origin", "scan"))
    rng = renders.range_plane(split.range_fov_up, split.range_fov_down, origin, tuple(shape))
    out = []
    for label, index in (("first", 0), ("median", median), ("worst", worst)):
        ref = frames[index]
        scan = read_frame(split, root, ref, run["config"].get("data", {}).get("laser_root"))
        predicted = kept[index]
        per_point = {
            "truth": renders.label_colours(scan.labels, colours),
            "prediction": renders.label_colours(predicted, colours),
            "errors": renders.error_colours(scan.labels, predicted),
        }
        shown = renders.present_classes(scan.labels, predicted, len(classes))
        legend = ([classes[k] for k in shown], colours[shown])
        low, high = renders.points_box(scan.points, split.crop_min, split.crop_max)
        bev = renders.bird_eye_plane(low, high)
        render = ScanRender(label, ref.sequence, str(ref.frame), scores[index])
        tops = {v: renders.bird_eye(scan.points, c, bev) for v, c in per_point.items()}
        path = folder / f"{prefix}-{label}-bev.png"
        render.images["bev"] = bird_eye_figure(tops, low, high, *legend, path).name
        views = {
            v: renders.range_view(scan.points, c, rng, scan.ring) for v, c in per_point.items()
        }
        path = folder / f"{prefix}-{label}-range.png"
        render.images["range"] = range_figure(
            views, split.range_fov_up, split.range_fov_down, *legend, path
        ).name
        render.viewer = viewer_data(scan.points, scan.labels, predicted, classes, colours)
        out.append(render)
    return RunRenders(run["seed"], part, len(frames), renders.palette_note(split.dataset), out)
