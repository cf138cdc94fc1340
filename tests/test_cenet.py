"""CENet's pieces checked by hand: range projection, k-NN voting, losses, augmentation,
the pipeline's scoring of every point, the network's size; and a short toy training."""

from __future__ import annotations

import math
from dataclasses import replace
from importlib import resources

import numpy as np
import pytest
import torch
import torch.nn.functional as F
import yaml

from harness.data.labels import IGNORE
from harness.data.scan import Scan
from harness.data.splits import load_split
from harness.errors import ConfigError
from harness.train.losses import lovasz_softmax
from harness.train.method import get_method, resolve_config
from methods.rangeview.cenet import OFFICIAL_PARAMETERS, CENetOptions, cenet_data
from methods.rangeview.cenet_augment import AugmentSwitches, augment_scan
from methods.rangeview.cenet_loss import (
    LossWeights,
    boundary_loss,
    class_weights,
    head_loss,
    target_channels,
)
from methods.rangeview.cenet_network import CENetNetwork, stage_blocks
from methods.rangeview.knn import KnnParameters, inverse_gaussian_weights, knn_votes
from methods.rangeview.projection import RangeGeometry, channel_image, project, standardised
from methods.waffleiron.segmenter import count_parameters

KITTI = RangeGeometry(64, 2048, 3.0, -25.0)


def _scan(points, labels=None, intensity=None):
    points = np.asarray(points, dtype=np.float32)
    n = len(points)
    intensity = np.arange(n, dtype=np.float32) if intensity is None else intensity
    labels = np.arange(n, dtype=np.int64) if labels is None else np.asarray(labels, dtype=np.int64)
    return Scan(points, intensity, labels, None, "test")


def test_pixels_by_hand():
    # Straight ahead on the horizon: the middle column; the horizon is 3/28 of the way down
    # a +3 / -25 degree image of 64 rows: row floor(64 * 3 / 28) = 6. Behind (-x): column 0
    # (yaw -pi); left (+y): yaw -pi/2, a quarter of the width; 25 degrees down: the last row.
    down = [math.cos(math.radians(25)), 0.0, -math.sin(math.radians(25)) - 1e-4]
    image = project(np.array([[10, 0, 0], [-10, 0, 0], [0, 10, 0], down], np.float32), KITTI)
    rows, columns = np.divmod(image.pixel, KITTI.width)
    assert rows.tolist() == [6, 6, 6, 63]
    assert columns.tolist() == [1024, 0, 512, 1024]


def test_nearest_point_is_shown_and_channels_hold_it():
    # Three points on one ray (same pixel), the nearest in the middle of the list.
    points = np.array([[20, 0, 0], [5, 0, 0], [10, 0, 0], [0, 7, 0]], np.float32)
    image = project(points, KITTI)
    assert image.pixel[0] == image.pixel[1] == image.pixel[2] != image.pixel[3]
    assert image.shown[image.pixel[0]] == 1 and image.shown[image.pixel[3]] == 3
    assert (image.shown >= 0).sum() == 2
    channels = channel_image(points, np.array([0.1, 0.2, 0.3, 0.4], np.float32), image)
    assert channels[:, image.pixel[0]].tolist() == pytest.approx([5, 5, 0, 0, 0.2])
    assert channels[:, image.pixel[3]].tolist() == pytest.approx([7, 0, 7, 0, 0.4])
    assert (channels[:, image.shown < 0] == -1).all()
    normal = standardised(channels, image.shown >= 0, (1, 0, 0, 0, 0), (2, 1, 1, 1, 0.1))
    assert normal[:, image.pixel[0]].tolist() == pytest.approx([2, 5, 0, 0, 2])
    assert (normal[:, image.shown < 0] == 0).all()


def test_knn_by_hand():
    # A 3 x 5 image; the point of interest sits on pixel (1, 2) at 10 m, predicted class 0.
    # Its row neighbours are at 10.5 m (class 1) and 10.2 m (class 1); everything else is
    # far (30 m, class 2) or empty. With k = 3 the nearest are itself and its two
    # neighbours, all within the cutoff: two votes for 1, one for 0.
    ranges = np.full((3, 5), 30.0, np.float32)
    predicted = np.full((3, 5), 2)
    ranges[1, 1:4], predicted[1, 1:4] = (10.5, 10.0, 10.2), (1, 0, 1)
    ranges[0, 0] = -1
    params = KnnParameters(k=3, search=3, sigma=1.0, cutoff=1.0)
    votes = knn_votes(ranges, predicted, np.array([1]), np.array([2]), np.array([10.0], np.float32),
                      3, params)  # fmt: skip
    assert votes.tolist() == [[1, 2, 0]]
    # A cutoff below 0.2 m x the side weight leaves only the point itself.
    side = float(inverse_gaussian_weights(3, 1.0)[3])
    tight = replace(params, cutoff=0.2 * side - 1e-4)
    votes = knn_votes(ranges, predicted, np.array([1]), np.array([2]), np.array([10.0], np.float32),
                      3, tight)  # fmt: skip
    assert votes.tolist() == [[1, 0, 0]]
    # The weights: 1 - a normalised 3 x 3 Gaussian; its centre exp(0) / (1 + 4 e^-1/2 + 4 e^-1).
    centre = 1 / (1 + 4 * math.exp(-0.5) + 4 * math.exp(-1))
    assert inverse_gaussian_weights(3, 1.0)[4] == pytest.approx(1 - centre)


def test_knn_at_the_border_pads_without_votes():
    # A point on the top-left pixel with k = 9 of a 3 x 3 window: five of the nine window
    # positions are outside the image (range 0, no class), the four inside vote.
    ranges = np.full((2, 2), 1.0, np.float32)
    predicted = np.array([[0, 1], [1, 1]])
    votes = knn_votes(ranges, predicted, np.array([0]), np.array([0]), np.array([1.0], np.float32),
                      2, KnnParameters(k=9, search=3, cutoff=0.0))  # fmt: skip
    assert votes.tolist() == [[1, 3]]


def test_weighted_cross_entropy_equals_torch_nll():
    torch.manual_seed(0)
    logits = torch.randn(2, 4, 3, 5)
    labels = torch.randint(0, 3, (2, 3, 5))
    labels[0, 0, :2] = IGNORE
    targets = target_channels(labels, True)
    weights = class_weights([0.5, 0.3, 0.2], 0.001, True)
    loss = head_loss(
        torch.softmax(logits, 1), targets, LossWeights(weights, True, lovasz=0.0, boundary=False)
    )
    expected = F.nll_loss(torch.log_softmax(logits, 1), targets, weight=weights)
    assert float(loss) == pytest.approx(float(expected), rel=1e-5)
    # Lovász only on the labelled pixels, over the real classes (channels 1..3).
    with_lovasz = head_loss(
        torch.softmax(logits, 1), targets, LossWeights(weights, True, lovasz=1.5, boundary=False)
    )
    p = torch.softmax(logits, 1).permute(0, 2, 3, 1).reshape(-1, 4)
    t = targets.reshape(-1)
    assert float(with_lovasz - loss) == pytest.approx(
        1.5 * float(lovasz_softmax(p[t > 0], t[t > 0])), rel=1e-5
    )


def test_boundary_loss_by_hand():
    # Left half class 0, right half class 1 on 4 x 6 pixels, a perfect prediction: both
    # classes' boundaries match (F1 = 1), a third channel has none (F1 = 0): loss 1/3.
    targets = torch.zeros(1, 4, 6, dtype=torch.long)
    targets[..., 3:] = 1
    perfect = F.one_hot(targets, 3).permute(0, 3, 1, 2).float()
    assert float(boundary_loss(perfect, targets)) == pytest.approx(1 / 3, abs=1e-5)
    # Predicting everything as class 0: no predicted boundary anywhere, F1 = 0 for all.
    flat = torch.zeros_like(perfect)
    flat[:, 0] = 1
    assert float(boundary_loss(flat, targets)) == pytest.approx(1.0, abs=1e-5)


def _cenet_options(split: str) -> dict:
    return resolve_config(get_method("cenet"), load_split(split)).options


def test_the_recipe_holds_the_authors_kitti_statistics_and_shares():
    options = _cenet_options("kitti_small")
    # config/arch/senet-2048p.yml of the authors' CENet: img_means, img_stds (range, x, y, z, signal)
    assert options["sensor_means"] == [11.71279, -0.1023471, 0.4952, -1.0545, 0.2877]
    assert options["sensor_spreads"] == [10.24, 12.295865, 9.4287, 0.8643, 0.1450]
    shares = options["class_frequencies"]
    # car gathers raw ids 10 (car) and 252 (moving-car) of semantic-kitti.yaml's content.
    assert shares["car"] == 0.040818519255974316 + 0.001789309418528068
    # Every class: the content summed over the raw ids its learning_map sends to it.
    text = resources.files("harness.data.labels").joinpath("semantic-kitti.yaml").read_text()
    config = yaml.safe_load(text)
    names = config["labels"]
    expected: dict[str, float] = {}
    for raw, share in config["content"].items():
        train_id = config["learning_map"][raw]
        if train_id:  # 0: unlabeled, no class
            name = names[config["learning_map_inv"][train_id]]
            expected[name] = expected.get(name, 0.0) + share
    assert shares == expected  # the same sums, in the same order: the same floats
    weights = class_weights([shares["car"]], 0.001, True)
    assert weights.tolist() == pytest.approx([0.0, 1 / (shares["car"] + 0.001)])


def test_the_recipe_holds_pandasets_measured_statistics_and_shares():
    # Measured once on pandaset_002's training scans (formerly tables in methods/rangeview/cenet.py).
    options = _cenet_options("pandaset_002")
    assert options["sensor_means"] == [19.5719, -3.9824, 0.8608, 1.1424, 13.6976]
    assert options["sensor_spreads"] == [17.0043, 15.045, 20.6219, 1.6378, 27.2883]
    assert options["class_frequencies"] == {
        "car": 0.1826, "bicycle": 0.0, "motorcycle": 0.0007529, "truck": 0.01364,
        "other-vehicle": 0.0156, "person": 0.001042, "road": 0.1381, "road barriers": 0.0003704,
        "sidewalk": 0.01471, "building": 0.3435, "vegetation": 0.03251, "terrain": 0.0001691,
        "background": 0.2496, "traffic-sign": 0.0009309,
    }  # fmt: skip


def test_a_dataset_without_statistics_or_shares_is_refused_by_option():
    config = resolve_config(get_method("cenet"), load_split("kitti_small"))
    options = {**config.options, "sensor_means": None}
    with pytest.raises(ConfigError, match="options.sensor_means.*options.normalise=false"):
        cenet_data(CENetOptions(**options), config, load_split("kitti_small"))
    options = {**config.options, "sensor_means": [1.0, 2.0]}
    with pytest.raises(ConfigError, match="5 numbers each"):
        cenet_data(CENetOptions(**options), config, load_split("kitti_small"))
    options = {**config.options, "class_frequencies": {"car": 0.5}}
    with pytest.raises(ConfigError, match="options.class_frequencies: .* no share for bicycle"):
        cenet_data(CENetOptions(**options), config, load_split("kitti_small"))
    unweighted = {**config.options, "class_frequencies": None, "class_weighting": False}
    data = cenet_data(CENetOptions(**unweighted), config, load_split("kitti_small"))
    assert data.loss.class_weights.tolist() == [0.0] + [1.0] * 19


def test_augmentation_keeps_labels_with_their_points():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(1000, 3)).astype(np.float32) * 10
    scan = _scan(points, labels=np.arange(1000), intensity=np.arange(1000, dtype=np.float32))
    always = AugmentSwitches(
        probability=1.0, max_drop=0.5, flip=False, translate=False, rotate=False
    )
    out = augment_scan(scan, always, np.random.default_rng(1))
    assert 500 <= len(out) <= 1000
    # Without flip, translation or rotation the kept points are unmoved and keep their labels.
    assert np.array_equal(out.points, points[out.labels]) and np.array_equal(
        out.intensity, out.labels
    )
    assert augment_scan(scan, replace(always, probability=0.0), np.random.default_rng(1)) is scan
    # A flip and a rotation keep each point's range and height.
    moved = augment_scan(
        scan, replace(always, flip=True, rotate=True, max_drop=0.0), np.random.default_rng(3)
    )
    assert np.allclose(
        np.linalg.norm(moved.points, axis=1),
        np.linalg.norm(points[moved.labels], axis=1),
        atol=1e-4,
    )
    assert np.allclose(moved.points[:, 2], points[moved.labels, 2])


def test_network_size_equals_the_authors():
    # 6,781,968: the authors' ResNet_34(20, aux=True), counted by instantiating it.
    assert count_parameters(CENetNetwork(5, 20)) == OFFICIAL_PARAMETERS
    # 19 outputs: four heads of 128 inputs + bias lose one class each.
    assert count_parameters(CENetNetwork(5, 19)) == OFFICIAL_PARAMETERS - 4 * 129
    assert stage_blocks(16) == (3, 4, 6, 3) and stage_blocks(4) == (1, 1, 1, 1)
    heads = CENetNetwork(5, 7, width=16, blocks=(1, 1, 1, 1))(torch.zeros(2, 5, 16, 64))
    assert [tuple(h.shape) for h in heads] == [(2, 7, 16, 64)] * 4


@pytest.fixture(scope="module")
def toy_pipeline():
    split = load_split("toy")
    method = get_method("cenet")
    config = resolve_config(method, split)
    return split, method, config, method.pipeline(config, split)


def test_every_point_is_scored_also_when_sharing_a_pixel(toy_pipeline):
    split, _, config, pipeline = toy_pipeline
    # Two points on one ray and one elsewhere: three scores, the pair's from one pixel.
    scan = _scan([[10, 0, 0], [20, 0, 0], [0, 10, 0]], labels=[1, 2, 3])
    sample = pipeline.evaluation_sample(scan, None)
    assert len(sample.upsample) == 3 and sample.upsample[0] == sample.upsample[1]
    assert sample.labels[sample.upsample[0]] == 1  # the nearer point's label on the pixel
    classes = len(split.classes)
    # Every output, the unlabelled one (channel 0) first, as prediction_logits gives them.
    probabilities = np.random.default_rng(0).random((classes + 1, len(sample)))
    probabilities[0] = 0.0
    nearest = get_method("cenet").pipeline(
        resolve_config(get_method("cenet"), split, ["options.post_processing=nearest"]), split
    )
    scores = nearest.point_scores(probabilities, sample)
    assert np.array_equal(scores, probabilities[1:].T[sample.upsample])
    votes = pipeline.point_scores(probabilities, sample)
    assert votes.shape == (3, classes)
    # Alone in its window, a point takes its own pixel's class...
    assert votes[2].argmax() == probabilities[1:, sample.upsample[2]].argmax()
    # ...and where the unlabelled output wins there, its pixel casts no vote.
    probabilities[0, sample.upsample[2]] = 2.0
    assert not pipeline.point_scores(probabilities, sample)[2].any()


def test_bad_options_are_named(toy_pipeline):
    split, method, _, _ = toy_pipeline
    with pytest.raises(ConfigError, match="options.post_processing"):
        resolve_config(method, split, ["options.post_processing=bilinear"])
    with pytest.raises(ConfigError, match="augment.polarmix"):
        resolve_config(method, split, ["augment.polarmix=true"])
    with pytest.raises(ConfigError, match="options.knn"):
        resolve_config(method, split, ["options.knn_search=4"])
    with pytest.raises(ConfigError, match="options.activation"):
        method.build_model(resolve_config(method, split, ["options.activation=relu6"]), split)


@pytest.mark.parametrize(
    ("method", "override", "named"),
    [
        ("cenet-official", ["model.channels=64"], "model.channels=64"),
        ("frnet-official", ["model.depth=18", "model.channels=128"], "model.depth=18"),
    ],
)
def test_an_official_range_view_method_refuses_another_size(method, override, named, monkeypatch):
    """Before their checkout is looked for: a missing one would be the other error."""
    monkeypatch.delenv("HARNESS_OFFICIAL_CENET", raising=False)
    monkeypatch.delenv("HARNESS_OFFICIAL_FRNET", raising=False)
    chosen = get_method(method)
    split = load_split("toy")
    config = resolve_config(chosen, split, override)
    with pytest.raises(ConfigError, match=f"{method}: the authors' model is .*; got {named}$"):
        chosen.build_model(config, split)
