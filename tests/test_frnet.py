"""FRNet's pieces against values worked out by hand: frustum cells, range interpolation,
frustum labels, the mixing augmentations, the boundary loss and the parameter count."""

import numpy as np
import pytest
import torch

from harness.data.labels import IGNORE
from methods.rangeview.frnet import FRNetOptions, boundary_loss, cross_entropy
from methods.rangeview.frnet_model import FrustumRangeNet, group_frusta, pool_max, pool_mean
from methods.rangeview.frnet_projection import (
    RangeView,
    frustum_cells,
    frustum_labels,
    frustum_mix,
    instance_copy,
    range_interpolation,
)

# Counted on the authors' model (Xiangxu-0103/FRNet at d3749c8, built with
# methods/shared/official_shims.py from configs/frnet/frnet-semantickitti_seg.py: 20 outputs).
OFFICIAL_KITTI_PARAMETERS = 10_029_572
VIEW = RangeView(height=8, width=16, fov_up=10.0, fov_down=-30.0)


def _point(azimuth_deg, elevation_deg, distance=10.0):
    a, e = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
    return [
        distance * np.cos(e) * np.cos(a),
        distance * np.cos(e) * np.sin(a),
        distance * np.sin(e),
    ]


def test_frustum_cells_by_hand():
    # Column: (1 - azimuth / 180) / 2 * 16, the image starting behind the sensor; row: the
    # elevation from the top (10 deg) in steps of 40 / 8 = 5 deg.
    points = np.array(
        [_point(1, 9), _point(-1, -29), _point(90, 0.5), _point(178, 40), _point(-120, -80)],
        np.float32,
    )
    rows, columns = frustum_cells(points, VIEW)
    assert columns.tolist() == [7, 8, 4, 0, 13]
    assert rows.tolist() == [0, 7, 1, 0, 7]  # 40 and -80 deg clamp to the first and last row


def test_range_interpolation_by_hand():
    # One row: pixels 1, 3 and 5 filled; 2 and 4 have both neighbours, 0 and 6 do not.
    view = RangeView(height=1, width=16, fov_up=10.0, fov_down=-30.0)
    azimuths = [180 - 22.5 * c - 11.25 for c in (1, 3, 5)]  # pixel centres of columns 1, 3, 5
    points = np.array(
        [[*_point(a, 0, 10 + i), float(i)] for i, a in enumerate(azimuths)], np.float32
    )
    made = range_interpolation(points, np.array([4, 4, 7]), view)
    # The pixel of point 0 reads as empty (as in the authors' code): pixel 2 has no filled left
    # neighbour, pixel 4 lies between points 1 and 2.
    np.testing.assert_allclose(made.points, [(points[1] + points[2]) / 2], rtol=1e-6)
    assert made.labels.tolist() == [IGNORE]  # labels 4 and 7 disagree
    shifted = np.concatenate(
        [points[2:3] * [1, 1, 1, 0] + [0, 0, 50, 0], points]
    )  # a far point 0 elsewhere
    made = range_interpolation(shifted, np.array([0, 4, 4, 7]), view)
    np.testing.assert_allclose(
        made.points, [(points[0] + points[1]) / 2, (points[1] + points[2]) / 2], rtol=1e-6
    )
    assert made.labels.tolist() == [4, IGNORE]


def test_frustum_labels_vote_with_unlabelled_as_a_class():
    rows = np.array([0, 0, 0, 1, 1, 1, 1])
    columns = np.array([0, 0, 0, 1, 1, 1, 1])
    labels = np.array([2, IGNORE, IGNORE, 1, 1, 0, 0])  # unlabelled wins (0, 0); (1, 1) ties -> 0
    image = frustum_labels(rows, columns, labels, 2, 2, num_classes=3)
    assert image.tolist() == [[3, 3], [3, 0]]


def test_frustum_mix_keeps_bands_and_halves():
    own = np.array(
        [[*_point(a, e), 0.0] for a in range(-170, 180, 20) for e in (-28, -15, -2, 8)], np.float32
    )
    other = own.copy()
    other[:, 3] = 1.0  # tells the partner's points apart
    labels, other_labels = np.zeros(len(own), np.int64), np.ones(len(own), np.int64)
    modes = []
    for seed in range(12):
        points, mixed = frustum_mix(
            own, labels, other, other_labels, VIEW, (2,), np.random.default_rng(seed)
        )
        rows, columns = frustum_cells(points, VIEW)
        from_other = points[:, 3] == 1.0
        assert (mixed == from_other).all() and len(points) == len(own)  # each cell from one scan
        if (rows[~from_other] < 4).all() and (rows[from_other] >= 4).all():
            modes.append("bands")  # two bands: rows 0-3 ours, 4-7 the partner's
            continue
        start = columns[from_other].min()  # every column holds points, so this is the half's start
        assert columns[from_other].max() == start + VIEW.width // 2 - 1
        assert (
            (columns[~from_other] < start) | (columns[~from_other] >= start + VIEW.width // 2)
        ).all()
        modes.append("halves")
    assert set(modes) == {"bands", "halves"}


def test_instance_copy_appends_listed_classes():
    points = np.zeros((3, 4), np.float32)
    other = np.arange(20, dtype=np.float32).reshape(5, 4)
    out, labels = instance_copy(
        points, np.array([0, 0, 0]), other, np.array([2, 5, 2, 1, 5]), (5, 2)
    )
    assert labels.tolist() == [0, 0, 0, 5, 5, 2, 2]
    np.testing.assert_array_equal(out[3:], other[[1, 4, 0, 2]])


def test_frusta_pooling_by_hand():
    coors = torch.tensor([[0, 0, 0], [0, 0, 1], [0, 3, 3], [1, 0, 0]])
    frusta = group_frusta(coors, 2, (4, 4))  # stride 2: the first two share a frustum
    assert frusta.index.tolist() == [0, 0, 1, 2] and frusta.cells.tolist() == [
        [0, 0, 0],
        [0, 1, 1],
        [1, 0, 0],
    ]
    values = torch.tensor([[1.0, -4.0], [3.0, -2.0], [5.0, 6.0], [-1.0, -1.0]])
    assert pool_max(values, frusta).tolist() == [[3.0, -2.0], [5.0, 6.0], [-1.0, -1.0]]
    assert pool_mean(values, frusta).tolist() == [[2.0, -3.0], [5.0, 6.0], [-1.0, -1.0]]


def test_boundary_loss_is_zero_for_a_perfect_split_and_one_without_boundaries():
    target = torch.zeros(1, 6, 6, dtype=torch.long)
    target[..., 3:] = 1
    perfect = 200.0 * (torch.nn.functional.one_hot(target, 2).permute(0, 3, 1, 2).float() - 0.5)
    assert boundary_loss(perfect, target).item() == pytest.approx(0.0, abs=1e-5)
    # A target of one class has no boundary: recall 0, F1 0, loss 1 for each class.
    assert boundary_loss(perfect, torch.zeros_like(target)).item() == pytest.approx(1.0, abs=1e-5)


def test_cross_entropy_over_all_positions_counts_the_unlabelled():
    logits = torch.zeros(4, 3)  # CE of each labelled position: log 3
    labels = torch.tensor([0, 1, 2, 2])  # 2 is the unlabelled output
    assert cross_entropy(logits, labels, 2, over_all=True).item() == pytest.approx(
        2 * np.log(3) / 4
    )
    assert cross_entropy(logits, labels, 2, over_all=False).item() == pytest.approx(np.log(3))


def test_parameter_count_is_the_authors():
    model = FrustumRangeNet(
        19 + 1, channels=128, depth=34
    )  # the harness's 19 classes plus unlabelled
    assert sum(p.numel() for p in model.parameters()) == OFFICIAL_KITTI_PARAMETERS


def test_options_refuse_an_unknown_postprocessing():
    with pytest.raises(Exception, match="options.postprocessing"):
        FRNetOptions(postprocessing="knn")


def _tiny_split():
    from harness.data.splits import load_split

    return load_split("toy")


def test_every_original_point_is_scored_and_frustum_postprocessing_shares_a_pixel():
    from harness.data.scan import Scan
    from methods.rangeview.frnet import FRNetPipeline

    split = _tiny_split()
    rng = np.random.default_rng(0)
    xyz = np.array([_point(a, e, d) for a, e, d in zip(rng.uniform(-180, 180, 300), rng.uniform(-20, 0, 300),
                                                       rng.uniform(3, 30, 300))], np.float32)  # fmt: skip
    xyz[1] = xyz[0] * 1.5  # the same pixel as point 0, farther away
    scan = Scan(
        xyz, rng.uniform(0, 1, 300).astype(np.float32), rng.integers(0, 5, 300), None, "synthetic"
    )
    torch.manual_seed(0)
    model = FrustumRangeNet(
        len(split.classes) + 1, channels=8, depth=18, image_shape=(8, 16)
    ).eval()
    scores = {}
    for post in ("point-head", "frustum"):
        pipeline = FRNetPipeline(FRNetOptions(height=8, width=16, interpolation_width=64, postprocessing=post),
                                 split, len(split.classes))  # fmt: skip
        sample = pipeline.evaluation_sample(scan, None)
        assert sample.upsample.tolist() == list(range(300)) and len(sample) >= 300
        assert (sample.rows[0], sample.columns[0]) == (sample.rows[1], sample.columns[1])
        with torch.no_grad():
            logits = pipeline.logits(pipeline.forward(model, pipeline.collate([sample])))
        assert logits.shape == (1, len(split.classes), len(sample))
        probabilities = torch.softmax(logits, 1)[0].numpy()
        scores[post] = pipeline.point_scores(probabilities, sample)
        assert scores[post].shape == (300, len(split.classes))
    np.testing.assert_allclose(scores["frustum"][0], scores["frustum"][1])
    assert not np.allclose(
        scores["point-head"][0], scores["point-head"][1]
    )  # the point head tells them apart


def test_frustum_mix_and_instance_copy_each_draw_their_own_scan(toy_root, monkeypatch):
    """The training set hands FRNet one scan per mixing transform, each of its own draw
    (the authors' FrustumMix and InstanceCopy each pick a scan): over every item of an epoch
    the two differ somewhere, and FrustumMix gets the first, InstanceCopy the second."""
    from harness.config import AugmentConfig
    from harness.data.dataset import TrainingSet, part_frames
    from harness.data.splits import load_split
    from methods.rangeview import frnet
    from methods.rangeview.frnet import FRNetPipeline, stacked

    split = load_split("toy")
    frames = part_frames(split, toy_root, ("train",))
    pipeline = FRNetPipeline(FRNetOptions(max_train_points=64), split, len(split.classes))
    assert pipeline.partner_scans == 2
    handed, mixed = [], {}

    def recorded(name, function):
        def call(points, labels, partner, *args):
            mixed[name] = partner
            return function(points, labels, partner, *args)

        return call

    monkeypatch.setattr(frnet, "frustum_mix", recorded("mix", frustum_mix))
    monkeypatch.setattr(frnet, "instance_copy", recorded("copy", instance_copy))
    original = pipeline.training_sample

    def training_sample(scan, augment, rng, others=()):
        handed.append(others)
        return original(scan, augment, rng, others)

    pipeline.training_sample = training_sample
    still = AugmentConfig(rotation=False, flip=False, scale=False)
    dataset = TrainingSet(split, toy_root, frames, pipeline, still, seed=0)
    for index in range(len(frames)):
        dataset[(0, index)]
        first, second = handed[-1]
        np.testing.assert_array_equal(mixed["mix"], stacked(first))
        np.testing.assert_array_equal(mixed["copy"], stacked(second))
    assert all(len(others) == 2 for others in handed)
    assert any(len(a) != len(b) or (a.points != b.points).any() for a, b in handed)
