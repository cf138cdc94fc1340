"""Scan renders as pure functions: points + labels -> RGB image arrays (H x W x 3 uint8).

Two views, both on the planes the models project onto (harness/data/projections.py), so a
render shows a scan the way the split's own geometry sees it:
- bird's-eye: the xy plane over the split's crop box, forward (+x) up, left (+y) left;
  where several points share a pixel the highest is drawn (what one sees from above);
- range image: the split's field of view, the laser's rows top to bottom, the azimuth
  left to right starting behind the car; where several points share a pixel the nearest
  is drawn (what the sensor sees).
Colours: SemanticKITTI's official colour map (harness/data/labels/semantic-kitti.yaml,
stored BGR, shown RGB), the one the field's figures use. PandaSet has no official map: its
classes take the SemanticKITTI colour of the class they correspond to (PANDASET_AS_KITTI,
fixed here and in docs/html-report.md), so a car is the same blue on both datasets. Error
panels use colours no class of either map uses (ERRORS): grey correct, spring green wrong,
darker grey unscored; tests/test_renders.py checks every error colour is far from every
class colour.
"""

from __future__ import annotations

from functools import lru_cache
from importlib import resources

import numpy as np
import yaml

from harness.data.labels import IGNORE
from harness.data.projections import PlaneSpec, cartesian_plane, cell_index
from harness.geometry import row_norms

BACKGROUND = (0, 0, 0)  # no point in the pixel (black, as SemanticKITTI's own viewer)
# Red, the usual "wrong", is SemanticKITTI's person, traffic-sign and outlier: errors take
# colours at least 80 (RGB distance) from every class colour instead.
UNLABELLED = (84, 84, 84)  # truth IGNORE: not scored
CORRECT = (150, 150, 150)
WRONG = (0, 255, 120)
ERRORS = {"correct": CORRECT, "wrong": WRONG, "unscored": UNLABELLED}
# PandaSet class -> the SemanticKITTI class whose official colour it takes.
PANDASET_AS_KITTI = {
    "car": "car", "bicycle": "bicycle", "motorcycle": "motorcycle", "truck": "truck",
    "other-vehicle": "other-vehicle", "person": "person", "road": "road",
    "road barriers": "fence", "sidewalk": "sidewalk", "building": "building",
    "vegetation": "vegetation", "terrain": "terrain", "background": "other-structure",
    "traffic-sign": "traffic-sign",
}  # fmt: skip
# tab20's 20 colours (matplotlib's, fixed here so a render never depends on its version).
TAB20 = (
    (31, 119, 180), (174, 199, 232), (255, 127, 14), (255, 187, 120), (44, 160, 44),
    (152, 223, 138), (214, 39, 40), (255, 152, 150), (148, 103, 189), (197, 176, 213),
    (140, 86, 75), (196, 156, 148), (227, 119, 194), (247, 182, 210), (127, 127, 127),
    (199, 199, 199), (188, 189, 34), (219, 219, 141), (23, 190, 207), (158, 218, 229),
)  # fmt: skip


@lru_cache(maxsize=1)
def _kitti_colours() -> dict[str, tuple[int, int, int]]:
    """SemanticKITTI class name -> RGB, from the official config (its colours are BGR)."""
    text = resources.files("harness.data.labels").joinpath("semantic-kitti.yaml").read_text()
    config = yaml.safe_load(text)
    return {
        config["labels"][raw]: tuple(int(c) for c in reversed(bgr))
        for raw, bgr in config["color_map"].items()
    }


def _dataset_colours(dataset: str) -> dict[str, tuple[int, int, int]]:
    kitti = _kitti_colours()
    if dataset == "semantickitti":
        return kitti
    if dataset == "pandaset":
        return {name: kitti[as_kitti] for name, as_kitti in PANDASET_AS_KITTI.items()}
    return {}


def palette(dataset: str, classes: list[str]) -> np.ndarray:
    """(K, 3) uint8 colour of each training class: the dataset's fixed map (a class it lacks,
    and every class of another dataset, takes tab20's colour of its index)."""
    known = _dataset_colours(dataset)
    return np.array(
        [known.get(name, TAB20[k % len(TAB20)]) for k, name in enumerate(classes)], np.uint8
    )


def palette_note(dataset: str) -> str:
    """What the colours are, for the page that shows them."""
    if dataset == "semantickitti":
        return "colours: SemanticKITTI's official colour map (semantic-kitti.yaml)"
    if dataset == "pandaset":
        return (
            "colours: PandaSet has no official colour map; each class takes the official "
            "SemanticKITTI colour of its counterpart (road barriers as fence, background as "
            "other-structure)"
        )
    return f"colours: {dataset} has no colour map here; matplotlib's tab20 in class order"


def label_colours(labels: np.ndarray, colours: np.ndarray) -> np.ndarray:
    """(N, 3) colour per point; IGNORE (unscored) points dark grey."""
    labels = np.asarray(labels, dtype=np.int64)
    out = np.tile(np.array(UNLABELLED, np.uint8), (len(labels), 1))
    scored = labels != IGNORE
    out[scored] = colours[labels[scored]]
    return out


def error_colours(truth: np.ndarray, predicted: np.ndarray) -> np.ndarray:
    """(N, 3): ERRORS' correct where the prediction equals the truth, wrong where not,
    unscored where the truth is IGNORE."""
    truth, predicted = np.asarray(truth), np.asarray(predicted)
    out = np.tile(np.array(WRONG, np.uint8), (len(truth), 1))
    out[truth == predicted] = CORRECT
    out[truth == IGNORE] = UNLABELLED
    return out


def paint(cells: np.ndarray, order: np.ndarray, colours: np.ndarray, shape) -> np.ndarray:
    """An image whose pixel `cell` takes the colour of its point of largest `order`."""
    height, width = shape
    image = np.tile(np.array(BACKGROUND, np.uint8), (height * width, 1))
    ranked = np.argsort(order, kind="stable")  # ascending: the largest is written last
    image[cells[ranked]] = colours[ranked]  # NumPy keeps the last write of a repeated index
    return image.reshape(height, width, 3)


def bird_eye_plane(crop_min, crop_max, pixel: float = 0.2) -> PlaneSpec:
    """The xy plane over the crop box at `pixel` metres per pixel."""
    shape = tuple(max(1, round((crop_max[a] - crop_min[a]) / pixel)) for a in (0, 1))
    return cartesian_plane("xy", shape, crop_min, crop_max)


def bird_eye(points: np.ndarray, colours: np.ndarray, plane: PlaneSpec) -> np.ndarray:
    """Top view: points outside the plane's box are left out, the highest point per pixel
    is drawn, +x points up the image and +y to the left."""
    points = np.asarray(points, dtype=np.float64)
    inside = np.all((points[:, :2] >= plane.low) & (points[:, :2] < plane.high), axis=1)
    cells = cell_index(points[inside], plane)
    image = paint(cells, points[inside, 2], colours[inside], plane.shape)
    # cell rows grow with x and columns with y: flip both so forward is up and left is left
    return image[::-1, ::-1]


def points_box(points: np.ndarray, crop_min, crop_max, pixel: float = 0.2, margin: float = 2.0):
    """The xy box a bird's-eye view draws: the points' extent inside the crop box, widened by
    `margin` metres and snapped outwards to whole pixels from the crop box's corner (so a
    point keeps the pixel it has in the full view), never beyond the crop box."""
    low, high = np.asarray(crop_min[:2], float), np.asarray(crop_max[:2], float)
    xy = np.asarray(points, dtype=np.float64)[:, :2]
    xy = xy[np.all((xy >= low) & (xy < high), axis=1)]
    if not len(xy):
        return tuple(low), tuple(high)
    first = np.floor((xy.min(axis=0) - margin - low) / pixel)
    last = np.ceil((xy.max(axis=0) + margin - low) / pixel)
    box_low = np.maximum(low, low + first * pixel)
    box_high = np.minimum(high, low + last * pixel)
    return tuple(box_low.tolist()), tuple(box_high.tolist())


def range_plane(
    fov_up: float, fov_down: float, origin_z: float = 0.0, shape=(64, 1024)
) -> PlaneSpec:
    return PlaneSpec("range", tuple(shape), fov_up=fov_up, fov_down=fov_down, origin_z=origin_z)


def range_view(
    points: np.ndarray, colours: np.ndarray, plane: PlaneSpec, ring: np.ndarray | None = None
) -> np.ndarray:
    """The spherical projection: the nearest point per pixel is drawn."""
    points = np.asarray(points, dtype=np.float32)
    cells = cell_index(points, plane, ring)
    return paint(cells, -row_norms(points.astype(np.float64)), colours, plane.shape)


def present_classes(truth: np.ndarray, predicted: np.ndarray, classes: int) -> np.ndarray:
    """The training ids a scan's legend lists: those in its truth or its prediction."""
    ids = np.concatenate([np.asarray(truth).ravel(), np.asarray(predicted).ravel()])
    return np.unique(ids[(ids >= 0) & (ids < classes)])


def median_and_worst(scores: list[float]) -> tuple[int, int]:
    """Indices of the median (the lower of two middles) and the lowest of `scores`; ties
    take the earliest scan."""
    order = sorted(range(len(scores)), key=lambda i: (scores[i], i))
    return order[(len(order) - 1) // 2], order[0]
