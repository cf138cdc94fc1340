"""FRNet against the authors' code (HARNESS_OFFICIAL_FRNET=/path/to/a FRNet checkout; every
test skips without it): parameter count, logits with the same weights, and the data path
(RangeInterpolation's points and labels, the frustum indices and frustum labels of their
FrustumRangePreprocessor) point for point on real scans. Their code is built with the
stand-ins of methods/shared/official_shims.py."""

import os
from pathlib import Path

import numpy as np
import pytest
import torch

from harness.config import AugmentConfig
from harness.data import pandaset, semantickitti
from harness.data.labels import IGNORE
from harness.data.splits import load_split
from methods.rangeview.frnet import (
    FRNetOptions,
    FRNetPipeline,
    boundary_loss,
    cross_entropy,
    stacked,
)
from methods.rangeview.frnet_model import FrustumRangeNet
from methods.rangeview.frnet_official import (
    FRNET_CODE,
    build_official_frnet,
    official_kitti_model_config,
    official_logits,
    official_package,
    official_preprocessor,
    official_transforms,
)
from tests.test_frnet import OFFICIAL_KITTI_PARAMETERS

RELATIVE_TOLERANCE = 1e-5


@pytest.fixture(scope="module")
def checkout():
    path = os.environ.get("HARNESS_OFFICIAL_FRNET")
    if not path:
        pytest.skip("HARNESS_OFFICIAL_FRNET is not set")
    return Path(path)


@pytest.fixture(scope="module")
def scans(shared_data, tmp_path_factory):
    """name -> (split, scan): the real PandaSet frame, the SemanticKITTI sample, and the
    PandaSet frame written as a SemanticKITTI .bin (a full-size scan in KITTI's format)."""
    frame = pandaset.read_scan(shared_data / "pandaset-002", "002", "03")
    root = tmp_path_factory.mktemp("kitti")
    (root / "sequences" / "00" / "velodyne").mkdir(parents=True)
    semantickitti.write_points(
        semantickitti.scan_path(root, "00", 0), frame.points, frame.intensity / 255.0
    )
    return {
        "pandaset": (load_split("pandaset_002"), frame),
        "semantickitti-sample": (load_split("kitti_small"),
                                 semantickitti.read_scan(shared_data / "semantickitti-sample", "00", 0)),
        "pandaset-as-kitti": (load_split("kitti_small"), semantickitti.read_scan(root, "00", 0)),
    }  # fmt: skip


def test_parameter_count_equals_the_live_model(checkout):
    official = build_official_frnet(checkout, 20)
    assert sum(p.numel() for p in official.parameters()) == OFFICIAL_KITTI_PARAMETERS
    assert sum(p.numel() for p in FrustumRangeNet(20).parameters()) == OFFICIAL_KITTI_PARAMETERS
    assert FRNET_CODE.parameters == OFFICIAL_KITTI_PARAMETERS  # the declaration's


class _Points:
    """The two methods of mmdet3d's points object RangeInterpolation calls."""

    def __init__(self, array):
        self.array = array

    def numpy(self):
        return self.array

    def new_point(self, array):
        return _Points(array)


def _official_sample(checkout, scan, split, options):
    """RangeInterpolation then FrustumRangePreprocessor of the authors on one scan, the
    unlabelled as their extra class `len(classes)`."""
    unlabelled = len(split.classes)
    labels = (
        np.where(scan.labels == IGNORE, unlabelled, scan.labels)
        if scan.labels is not None
        else None
    )
    pipeline = FRNetPipeline(options, split, unlabelled)
    view = pipeline.view
    transforms = official_transforms(checkout)
    step = transforms.RangeInterpolation(H=options.height, W=pipeline.interpolation_width, fov_up=view.fov_up,
                                         fov_down=view.fov_down, ignore_index=unlabelled)  # fmt: skip
    data = step(
        {
            "points": _Points(stacked(scan)),
            **({"pts_semantic_mask": labels} if labels is not None else {}),
        }
    )
    points = torch.from_numpy(data["points"].numpy())
    preprocessor = official_preprocessor(checkout, options.height, options.width, view.fov_up, view.fov_down,
                                         unlabelled)  # fmt: skip

    class Seg(dict):
        pass

    class DataSample:
        gt_pts_seg = Seg()

    sample = DataSample()
    if labels is not None:
        sample.gt_pts_seg = Seg(pts_semantic_mask=torch.from_numpy(data["pts_semantic_mask"]))
        sample.gt_pts_seg.__dict__.update(sample.gt_pts_seg)
    with official_package(checkout):  # their preprocessor imports torch_scatter when it runs
        voxels = preprocessor.frustum_region_group([points], [sample])
    pixels = getattr(sample.gt_pts_seg, "semantic_seg", None)
    return data, voxels, pixels


@pytest.mark.parametrize("name", ["pandaset", "semantickitti-sample", "pandaset-as-kitti"])
def test_frustum_indices_equal_the_authors_pipeline(checkout, scans, name):
    split, scan = scans[name]
    options = FRNetOptions()
    ours = FRNetPipeline(options, split, len(split.classes)).evaluation_sample(scan, None)
    data, voxels, pixels = _official_sample(checkout, scan, split, options)
    np.testing.assert_array_equal(
        ours.points, data["points"].numpy()
    )  # the same interpolated points
    assert len(ours.points) > len(scan) or name == "semantickitti-sample"
    np.testing.assert_array_equal(
        np.stack([ours.rows, ours.columns], 1), voxels["coors"][:, 1:].numpy()
    )
    if scan.labels is not None:
        unlabelled = len(split.classes)
        np.testing.assert_array_equal(np.where(ours.labels == IGNORE, unlabelled, ours.labels),
                                      data["pts_semantic_mask"])  # fmt: skip
        np.testing.assert_array_equal(ours.pixel_labels, pixels.numpy())


@pytest.mark.parametrize("name", ["pandaset", "semantickitti-sample"])
def test_same_weights_give_the_authors_logits(checkout, scans, name):
    """Random weights, BatchNorm statistics from one training-mode pass over the scan, both
    models in eval mode: point logits and every auxiliary head's pixel logits."""
    split, scan = scans[name]
    pipeline = FRNetPipeline(FRNetOptions(), split, len(split.classes))
    batch = pipeline.collate([pipeline.evaluation_sample(scan, None)])
    torch.manual_seed(0)
    official = build_official_frnet(checkout, len(split.classes) + 1)
    with torch.no_grad():
        official_logits(official.train(), batch.points, batch.coors)
        official.eval()
        ours = FrustumRangeNet(len(split.classes) + 1)
        ours.load_state_dict(official.state_dict())
        ours.eval()
        point_logits, pixel_logits = official_logits(official, batch.points, batch.coors)
        output = ours(batch.points, batch.coors, 1)
    pairs = [(output.point_logits, point_logits), *zip(output.frustum_logits, pixel_logits)]
    for mine, theirs in pairs:
        relative = ((mine - theirs).abs().max() / theirs.abs().max()).item()
        print(f"{name}: {tuple(theirs.shape)} max relative difference {relative:.2e}")
        assert relative <= RELATIVE_TOLERANCE
    assert (output.point_logits.argmax(1) == point_logits.argmax(1)).all()


def test_one_training_step_gives_the_authors_gradients(checkout, scans):
    """Same weights, training mode, in float64, one backward of a loss over every head (a
    weighted sum, so that each output's gradient differs): every parameter's gradient and
    the BatchNorm running estimates equal the authors' model's. This covers the frustum
    poolings' and pixel gathers' own backwards (methods/rangeview/frustum_ops.py). float64, because a
    parameter ahead of a BatchNorm has a zero gradient in exact arithmetic (the norm takes
    out any shift), so in float32 both sides hold only rounding noise there."""
    split, scan = scans["pandaset"]
    # 16 x 128 frusta, not the authors' 64 x 512: the same layers on a 16th of the pixels (a
    # float64 step at full size took 160 s of CI); the logits test above runs full size. Every
    # 8th point of the frame (still several to a frustum, so each pooling picks among many):
    # the same layers, a step in 9 s where all the points took 50 s.
    scan = scan.take(np.arange(0, len(scan), 8))
    image = (16, 128)
    pipeline = FRNetPipeline(
        FRNetOptions(height=image[0], width=image[1]), split, len(split.classes)
    )
    batch = pipeline.collate([pipeline.evaluation_sample(scan, None)])
    points = batch.points.double()
    torch.manual_seed(0)
    official = build_official_frnet(checkout, len(split.classes) + 1, image).double().train()
    ours = FrustumRangeNet(len(split.classes) + 1, image_shape=image).double().train()
    ours.load_state_dict(official.state_dict())

    def weighted(outputs):
        return sum((o * torch.linspace(-1, 1, o.numel(), dtype=o.dtype).view_as(o)).sum() / o.numel()
                   for o in outputs)  # fmt: skip

    point_logits, pixel_logits = official_logits(official, points, batch.coors)
    weighted([point_logits, *pixel_logits]).backward()
    output = ours(points, batch.coors, 1)
    weighted([output.point_logits, *output.frustum_logits]).backward()
    theirs = dict(official.named_parameters())
    largest = max(p.grad.abs().max().item() for p in theirs.values())
    worst = 0.0
    for name, parameter in ours.named_parameters():
        reference = theirs[name].grad
        scale = max(reference.abs().max().item(), 1e-6 * largest)  # a zero gradient's noise
        worst = max(worst, (parameter.grad - reference).abs().max().item() / scale)
    print(f"largest relative gradient difference {worst:.2e}")
    assert worst <= 1e-7
    buffers = dict(official.named_buffers())
    for name, buffer in ours.named_buffers():
        assert torch.allclose(buffer.double(), buffers[name].double(), rtol=1e-10), name


def test_the_adapter_builds_the_authors_model_at_the_recipe(checkout, monkeypatch):
    from harness.train.method import get_method, resolve_config

    split = load_split("kitti_small")
    adapter, ours = get_method("frnet-official"), get_method("frnet")
    config = resolve_config(adapter, split)
    built = adapter.build_model(config, split)
    assert type(built.model).__name__ == "FRNet"  # the authors' segmentor class
    count = sum(p.numel() for p in built.parameters())
    assert (
        count
        == OFFICIAL_KITTI_PARAMETERS
        == sum(p.numel() for p in ours.build_model(config, split).parameters())
    )
    assert adapter.provenance()["official_checkout"] == str(checkout)


class _TorchPoints:
    """What the authors' FrustumMix and InstanceCopy call on mmdet3d's points object:
    `coord`, masking (torch or numpy) and `cat`."""

    def __init__(self, array):
        self.tensor = torch.as_tensor(array)

    @property
    def coord(self):
        return self.tensor[:, :3]

    def __getitem__(self, mask):
        return _TorchPoints(self.tensor[torch.as_tensor(mask)])

    def cat(self, parts):
        return _TorchPoints(torch.cat([p.tensor for p in parts]))

    def numpy(self):
        return self.tensor.numpy()

    def new_point(self, array):
        return _TorchPoints(array)


class _Partners:
    """The authors' `dataset` argument: get_data_info hands the partner scans in call order
    (whatever index was drawn), so each transform gets the scan the harness hands it."""

    def __init__(self, partners):
        self.partners = list(partners)

    def __len__(self):
        return 80

    def get_data_info(self, index):
        points, labels = self.partners.pop(0)
        return {"points": _TorchPoints(points), "pts_semantic_mask": labels}


class _Recorder:
    """Wraps numpy's global draws the authors' transforms make, keeping each value."""

    def __init__(self, monkeypatch):
        self.values = []
        for name in ("rand", "randint", "choice"):
            monkeypatch.setattr(np.random, name, self._keep(getattr(np.random, name)))

    def _keep(self, draw):
        def call(*args, **kwargs):
            value = draw(*args, **kwargs)
            self.values.append(value)
            return value

        return call


class _GivenDraws:
    """A Generator that answers the harness's FrustumMix with the authors' recorded draws:
    random() for the direction, choice() for the band count, integers() for the columns."""

    def __init__(self, direction, band_or_start):
        self.direction, self.band_or_start = direction, band_or_start

    def random(self):
        return self.direction

    def choice(self, values):
        assert int(self.band_or_start) in values
        return self.band_or_start

    def integers(self, low, high):
        assert low <= self.band_or_start < high
        return self.band_or_start


@pytest.mark.parametrize("seed", [0, 1, 4, 5])  # vertical 6, 4 bands; halves from 104, 144
def test_frustum_mix_and_instance_copy_equal_the_authors(checkout, shared_data, monkeypatch, seed):
    """Three real PandaSet frames: the scan, FrustumMix's partner and InstanceCopy's. The
    authors' FrustumMix, InstanceCopy and RangeInterpolation, their draws from numpy's
    global generator seeded `seed` (vertical bands or horizontal halves, which seed gives
    which is printed), against the harness's training sample given the same draws and the
    same partners, augmentation off on both sides (their pre_transform is mmdet3d's):
    the same points in the same order, the same labels."""
    split = load_split("pandaset_002")
    root = shared_data / "pandaset-002"
    scan, first, second = (pandaset.read_scan(root, "002", f) for f in ("03", "20", "40"))
    options = FRNetOptions()
    unlabelled = len(split.classes)
    pipeline = FRNetPipeline(options, split, unlabelled)
    view = pipeline.view
    transforms = official_transforms(checkout)
    steps = [
        transforms.FrustumMix(H=view.height, W=view.width, fov_up=view.fov_up, fov_down=view.fov_down,
                              num_areas=list(options.frustum_mix_bands)),
        transforms.InstanceCopy(instance_classes=list(pipeline.copy_ids)),
        transforms.RangeInterpolation(H=view.height, W=pipeline.interpolation_width, fov_up=view.fov_up,
                                      fov_down=view.fov_down, ignore_index=unlabelled),
    ]  # fmt: skip
    assert len(pipeline.copy_ids) == 6  # of the authors' 11 classes, those PandaSet has

    def theirs(s):
        return stacked(s), np.where(s.labels == IGNORE, unlabelled, s.labels)

    points, labels = theirs(scan)
    data = {"points": _TorchPoints(points), "pts_semantic_mask": labels,
            "dataset": _Partners([theirs(first), theirs(second)])}  # fmt: skip
    np.random.seed(seed)
    recorder = _Recorder(monkeypatch)
    for step in steps:
        data = step(data)
    # FrustumMix: p, scan index, direction, bands or start; InstanceCopy: p, scan index.
    p_mix, _, direction, band_or_start, p_copy, _ = recorder.values
    assert p_mix <= 1 and p_copy <= 1
    band_or_start = band_or_start[0] if direction > 0.5 else band_or_start
    print(f"seed {seed}: {'vertical' if direction > 0.5 else 'horizontal'} {band_or_start}")
    monkeypatch.undo()
    still = AugmentConfig(rotation=False, flip=False, scale=False)
    sample = pipeline.training_sample(scan, still, _GivenDraws(direction, band_or_start),
                                      [first, second])  # fmt: skip
    np.testing.assert_array_equal(sample.points, data["points"].numpy())
    np.testing.assert_array_equal(np.where(sample.labels == IGNORE, unlabelled, sample.labels),
                                  data["pts_semantic_mask"])  # fmt: skip
    copied = np.isin(theirs(second)[1], pipeline.copy_ids).sum()
    assert copied > 0 and len(sample.points) > len(scan) // 2


def test_frustum_head_losses_equal_the_authors(checkout, scans):
    """A frustum head's terms on the real PandaSet frame's frustum labels and random logits:
    their BoundaryLoss (frnet/models/losses) against ours; the loss weights of their
    SemanticKITTI config against the options' defaults; mmdet's CrossEntropyLoss (mean of
    the per-position losses, the ignored ones counting 0) against ours."""
    import importlib

    split, scan = scans["pandaset"]
    options = FRNetOptions()
    unlabelled = len(split.classes)
    sample = FRNetPipeline(options, split, unlabelled).evaluation_sample(scan, None)
    pixels = torch.from_numpy(sample.pixel_labels)[None]
    logits = torch.randn(
        1, unlabelled + 1, *pixels.shape[1:], generator=torch.Generator().manual_seed(0)
    )
    with official_package(checkout):
        module = importlib.import_module("frnet.models.losses.boundary_loss")
        theirs = module.BoundaryLoss()(logits, pixels)
    ours = boundary_loss(logits, pixels)
    print(f"boundary loss: ours {float(ours):.6f}, the authors' {float(theirs):.6f}")
    assert abs(float(ours) - float(theirs)) <= 1e-6
    head = official_kitti_model_config(checkout)["auxiliary_head"]
    assert len(head) == 4
    for h in head:
        assert h["loss_lovasz"]["loss_weight"] == options.lovasz_weight
        assert h["loss_boundary"]["loss_weight"] == options.boundary_weight
        assert h["loss_ce"]["loss_weight"] == 1.0
    mmdet = torch.nn.functional.cross_entropy(
        logits, pixels, ignore_index=unlabelled, reduction="none"
    ).mean()
    assert torch.allclose(
        cross_entropy(logits, pixels, unlabelled, options.ce_over_all_positions), mmdet
    )
