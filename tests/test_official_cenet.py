"""CENet against the authors' code (huixiancheng/CENet): model, range image, k-NN.

Needs a checkout (nothing of it is vendored): set HARNESS_OFFICIAL_CENET; every test
skips without it, and without the real scans of ../shared/data. Their LaserScan module
imports OpenCV and their dataset module torchvision, neither of which is installed here
nor used by the code under comparison: both are empty stand-in modules while importing.
Compared on one real PandaSet frame (Pandar64, +15 / -25 degrees) and on the same frame
written as a SemanticKITTI .bin (the authors' +3 / -25 degree SemanticKITTI geometry).
"""

from __future__ import annotations

import os
import sys
import types

import numpy as np
import pytest
import torch

from harness.data import pandaset, semantickitti
from harness.data.splits import load_split
from harness.train.method import get_method, resolve_config
from methods.rangeview.cenet import OFFICIAL_PARAMETERS, CENetOptions, sensor_statistics
from methods.rangeview.cenet_augment import AugmentSwitches, augment_scan
from methods.rangeview.cenet_loss import LossWeights, class_weights
from methods.rangeview.cenet_network import CENetNetwork
from methods.rangeview.cenet_official import CENET_CODE, build_official_cenet
from methods.rangeview.cenet_pipeline import CENetData, range_sample
from methods.rangeview.knn import KnnParameters
from methods.rangeview.projection import RangeGeometry, project
from methods.waffleiron.segmenter import count_parameters

KITTI_OUTPUTS = 20  # the authors' SemanticKITTI model: 19 classes + unlabeled
RELATIVE_TOLERANCE = 1e-5
UNUSED_IMPORTS = ("cv2", "torchvision")


@pytest.fixture(scope="module")
def checkout():
    if not os.environ.get("HARNESS_OFFICIAL_CENET"):
        pytest.skip("HARNESS_OFFICIAL_CENET is not set")
    return CENET_CODE.checkout()


def official_module(checkout, name):
    stand_ins = {n: types.ModuleType(n) for n in UNUSED_IMPORTS if n not in sys.modules}
    sys.modules.update(stand_ins)
    try:
        return CENET_CODE.import_module(checkout, name)
    finally:
        for n in stand_ins:
            sys.modules.pop(n, None)


@pytest.fixture(scope="module")
def cases(shared_data, tmp_path_factory):
    """name -> (scan, geometry, statistics, KITTI-layout root holding the scan as 000000.bin)."""
    frame = pandaset.read_scan(shared_data / "pandaset-002", "002", "03")
    out = {}
    for name, intensity, geometry, split in (
        ("pandaset", frame.intensity, RangeGeometry(64, 2048, 15.0, -25.0), "pandaset_002"),
        ("semantickitti-format", frame.intensity / 255.0, RangeGeometry(64, 2048, 3.0, -25.0),
         "kitti_small"),
    ):  # fmt: skip
        statistics = _recipe_statistics(split)
        root = tmp_path_factory.mktemp(name)
        (root / "sequences" / "00" / "velodyne").mkdir(parents=True)
        semantickitti.write_points(semantickitti.scan_path(root, "00", 0), frame.points, intensity)
        scan = semantickitti.read_scan(root, "00", 0, with_labels=False)
        out[name] = (scan, geometry, statistics, root)
    return out


def _recipe_statistics(split: str):
    """The sensor statistics the cenet recipe gives a split's dataset."""
    options = resolve_config(get_method("cenet"), load_split(split)).options
    return sensor_statistics(CENetOptions(**options), load_split(split))


def _data(geometry, statistics, outputs=KITTI_OUTPUTS) -> CENetData:
    weights = class_weights([0.05] * (outputs - 1), 0.001, True)
    return CENetData(geometry, statistics, AugmentSwitches(), LossWeights(weights, True),
                     KnnParameters(), unlabeled_channel=True)  # fmt: skip


def test_the_recipes_kitti_statistics_are_the_authors_config(checkout):
    import yaml

    sensor = yaml.safe_load((checkout / "config/arch/senet-2048p.yml").read_text())["dataset"][
        "sensor"
    ]
    ours = _recipe_statistics("kitti_small")
    assert list(ours.means) == sensor["img_means"] and list(ours.stds) == sensor["img_stds"]


def test_parameter_count_equals_the_official_model(checkout):
    official = build_official_cenet(checkout, KITTI_OUTPUTS, True, (3, 4, 6, 3), "hardswish")
    ours = CENetNetwork(5, KITTI_OUTPUTS)
    print(f"parameters: ours {count_parameters(ours):,}, official {count_parameters(official):,}")
    assert count_parameters(ours) == count_parameters(official) == OFFICIAL_PARAMETERS
    assert CENET_CODE.parameters == OFFICIAL_PARAMETERS  # the declaration's


@pytest.mark.parametrize("name", ["pandaset", "semantickitti-format"])
def test_range_image_equals_their_laserscan(checkout, cases, name):
    scan, g, _, _ = cases[name]
    laser = official_module(checkout, "common.laserscan").LaserScan(
        project=True, H=g.height, W=g.width, fov_up=g.fov_up, fov_down=g.fov_down
    )
    laser.set_points(scan.points.copy(), scan.intensity.copy())
    ours = project(scan.points, g)
    rows, columns = np.divmod(ours.pixel, g.width)
    assert np.array_equal(rows, laser.proj_y) and np.array_equal(columns, laser.proj_x)
    shown = laser.proj_idx.ravel().astype(np.int64)
    differ = np.flatnonzero(shown != ours.shown)
    print(f"{name}: {len(scan):,} points, {int((ours.shown >= 0).sum()):,} pixels shown, "
          f"{len(differ)} pixels show another point")  # fmt: skip
    # Of two points at exactly the same range on one pixel either may be shown (their
    # sort is not stable): a differing pixel must be such a tie.
    assert np.all(ours.depth[shown[differ]] == ours.depth[ours.shown[differ]])
    assert np.array_equal(
        laser.proj_range.ravel(), np.where(ours.shown >= 0, ours.depth[ours.shown], -1)
    )


def their_dataset(checkout, scan, g, statistics, root, transform: bool):
    """Their SemanticKitti dataset over the one-scan sequence at `root`, at our geometry and
    statistics; `transform`: their training augmentation on."""
    sensor = {"img_prop": {"height": g.height, "width": g.width}, "fov_up": g.fov_up,
              "fov_down": g.fov_down, "img_means": list(statistics.means),
              "img_stds": list(statistics.stds)}  # fmt: skip
    return official_module(checkout, "dataset.kitti.parser").SemanticKitti(
        str(root), [0], {}, {}, {}, {i: i for i in range(KITTI_OUTPUTS)}, sensor,
        max_points=len(scan) + 1, gt=False, transform=transform,
    )  # fmt: skip


@pytest.mark.parametrize("name", ["pandaset", "semantickitti-format"])
def test_network_input_equals_their_dataset(checkout, cases, name):
    scan, g, statistics, root = cases[name]
    dataset = their_dataset(checkout, scan, g, statistics, root, transform=False)
    item = dataset[0]
    theirs, mask = item[0].numpy(), item[1].numpy().ravel()
    sample = range_sample(scan, _data(g, statistics), with_points=True)
    difference = np.abs(theirs - sample.image).reshape(5, -1).max(axis=0)
    # Their mask is `point index > 0`: the pixel showing point 0 counts as empty there.
    quirk = (mask == 0) & (project(scan.points, g).shown == 0)
    print(f"{name}: largest input difference {difference[~quirk].max():.3g}, "
          f"{int(quirk.sum())} pixel(s) of point 0")  # fmt: skip
    assert difference[~quirk].max() <= 1e-6
    assert np.array_equal(item[6][: len(scan)].numpy(), sample.upsample % g.width)
    assert np.array_equal(item[7][: len(scan)].numpy(), sample.upsample // g.width)


def _twins(checkout, image):
    """Ours with random weights and BatchNorm statistics from one pass over the first quarter
    of `image`'s columns (the same scan's statistics for a quarter of a full-size forward's
    7 s), the authors' model with the same weights; both in eval mode."""
    torch.manual_seed(0)
    ours = CENetNetwork(5, KITTI_OUTPUTS)
    ours.train()
    with torch.no_grad():
        ours(image[..., : image.shape[-1] // 4])
    official = build_official_cenet(checkout, KITTI_OUTPUTS, True, (3, 4, 6, 3), "hardswish")
    official.model.load_state_dict(ours.state_dict())
    return ours.eval(), official.eval()


@pytest.fixture(scope="module")
def heads(checkout, cases):
    """name -> (sample, our heads, their heads) on the full-size model."""
    out = {}
    for name, (scan, g, statistics, _) in cases.items():
        sample = range_sample(scan, _data(g, statistics), with_points=True)
        image = torch.from_numpy(sample.image)[None]
        ours, official = _twins(checkout, image)
        # their forward's own output (the softmax), kept from the adapter's one pass over
        # their model: a second full-size forward would give the same (9 s of CI each)
        kept = []
        official.model.register_forward_hook(
            lambda module, inputs, output, kept=kept: kept.append(output)
        )
        with torch.no_grad():
            mine, theirs = ours(image), official(image)
        [probabilities] = kept
        out[name] = (sample, mine, theirs, probabilities)
    return out


@pytest.mark.parametrize("name", ["pandaset", "semantickitti-format"])
def test_same_weights_same_logits_as_the_official_model(heads, name):
    sample, mine, theirs, probabilities = heads[name]
    assert len(mine) == len(theirs) == 4
    for index, (a, b) in enumerate(zip(mine, theirs)):
        relative = float((a - b).norm() / b.norm())
        print(f"{name} head {index}: relative logit difference {relative:.3g}")
        assert relative <= RELATIVE_TOLERANCE
        assert torch.equal(a.argmax(1), b.argmax(1))
    # Their forward's output (after its softmax) is our logits' softmax.
    assert torch.allclose(torch.softmax(mine[0], 1), probabilities[0], atol=1e-6)


@pytest.mark.parametrize("name", ["pandaset", "semantickitti-format"])
def test_knn_post_processing_equals_theirs(checkout, heads, cases, name):
    """Every point's class through the harness's own evaluation path (the pipeline's
    prediction logits, their softmax, the engine's vote with the pipeline's k-NN scores,
    the arg-max) against the authors' KNN module on the arg-max of their model's output
    over all 20 outputs. Random weights seldom let the unlabelled output win, so its bias
    is raised in both models until it wins on about 30 % of the pixels, which then vote in
    neither."""
    from harness.train.engine import vote
    from methods.rangeview.cenet_pipeline import CENetPipeline

    sample, mine, official, _ = heads[name]
    _, g, statistics, _ = cases[name]
    margin = official[0][0, 1:].max(0).values - official[0][0, 0]
    raised = torch.zeros(KITTI_OUTPUTS, 1, 1)
    raised[0] = torch.quantile(margin.flatten(), 0.3)
    mine = (mine[0] + raised, *mine[1:])
    argmax = (official[0][0] + raised).argmax(0)
    knn = official_module(checkout, "postproc.KNN").KNN(
        {"knn": 7, "search": 7, "sigma": 1.0, "cutoff": 2.0}, KITTI_OUTPUTS
    )
    w = sample.range_image.shape[1]
    rows, columns = np.divmod(sample.upsample, w)
    theirs = knn(torch.from_numpy(sample.range_image), torch.from_numpy(sample.point_range),
                 argmax, torch.from_numpy(columns), torch.from_numpy(rows)).numpy()  # fmt: skip
    pipeline = CENetPipeline(_data(g, statistics))
    ours_probabilities = torch.softmax(pipeline.prediction_logits(mine), dim=1).numpy()
    ours = vote(ours_probabilities, [sample], pipeline.point_scores).argmax(axis=1)
    unlabelled_pixels = int((argmax.view(-1)[sample.upsample] == 0).sum())
    differ = int((ours + 1 != theirs).sum())  # their class 0 is the unlabelled
    print(f"{name}: {unlabelled_pixels:,} points on a pixel whose arg-max is unlabelled; "
          f"k-NN classes differ on {differ} of {len(ours):,} points")  # fmt: skip
    assert unlabelled_pixels > 0.1 * len(ours)
    assert differ == 0


def test_loss_equals_the_authors_trainer(checkout, heads, cases, shared_data, monkeypatch):
    """The training loss of the real PandaSet frame with its labels on the full-size model:
    the authors' trainer's formula (aux_loss, lamda 1.0 of senet-2048p.yml) with their own
    modules (NLLLoss on log of the clamped softmax weighted by the class weights, their
    Lovasz_softmax ignoring label 0 at 1.5, their BoundaryLoss on every head) against
    methods/rangeview/cenet_loss.py on our logits. Their one_hot builds its identity on CUDA:
    torch.eye is given the CPU while it runs."""
    import dataclasses

    from methods.rangeview.cenet_loss import cenet_loss, target_channels

    sample, mine, _, probabilities = heads["pandaset"]
    scan, g, statistics, _ = cases["pandaset"]
    frame = pandaset.read_scan(shared_data / "pandaset-002", "002", "03")
    data = _data(g, statistics)
    labelled = range_sample(dataclasses.replace(scan, labels=frame.labels), data, with_points=False)
    targets = target_channels(torch.from_numpy(labelled.labels).view(1, g.height, g.width), True)
    assert len(targets.unique()) > 5 and (targets == 0).any()  # classes, and label 0 (empty)
    lovasz = official_module(checkout, "modules.losses.Lovasz_Softmax").Lovasz_softmax(ignore=0)
    boundary = official_module(checkout, "modules.losses.boundary_loss").BoundaryLoss()
    criterion = torch.nn.NLLLoss(weight=data.loss.class_weights)
    eye = torch.eye
    monkeypatch.setattr(torch, "eye", lambda *args, device=None, **kwargs: eye(*args, **kwargs))
    with torch.no_grad():
        theirs = sum(
            criterion(torch.log(p.clamp(min=1e-8)), targets) + 1.5 * lovasz(p, targets)
            + boundary(p, targets)
            for p in probabilities
        )  # fmt: skip
        ours = cenet_loss(mine, targets, data.loss)
    print(f"CENet loss: ours {float(ours):.6f}, the authors' {float(theirs):.6f}")
    assert len(probabilities) == 4
    assert abs(float(ours) - float(theirs)) <= 1e-5 * abs(float(theirs))


# seeds whose draws leave the scan as read (1), and augment it with each of the eight sets
# of transforms (translate, mirror, rotate: 42 none, 0 t, 10 m, 22 r, 17 t m, 24 t r, 37 m r, 5 all)
AUGMENT_SEEDS = (1, 42, 0, 10, 22, 17, 24, 37, 5)


@pytest.mark.parametrize("seed", AUGMENT_SEEDS)
def test_training_augmentation_equals_their_dataset_with_the_same_draws(
    checkout, cases, monkeypatch, seed
):
    """Their `SemanticKitti` dataset in training (transform=True) on the frame, its random
    calls recorded and replayed to the harness's training sample (tests/official_draws.py):
    the same points kept and moved, the same network input."""
    from methods.rangeview.cenet_pipeline import CENetPipeline
    from tests.official_draws import Replay, recorded_draws

    scan, g, statistics, root = cases["semantickitti-format"]
    dataset = their_dataset(checkout, scan, g, statistics, root, transform=True)
    with recorded_draws(monkeypatch, seed) as draws:
        item = dataset[0]
    replay = Replay(draws)
    sample = CENetPipeline(_data(g, statistics)).training_sample(scan, None, replay)
    assert replay.left() == []
    n = int(item[14])
    augmented = len(draws) > 1
    print(f"seed {seed}: {'augmented' if augmented else 'as read'}, {n:,} of {len(scan):,} points, "
          f"draws {[d.kind for d in draws]}")  # fmt: skip
    # they move the points in float32 (and rotate in float64), the harness in float64
    mine = augment_scan(scan, AugmentSwitches(), Replay(draws)).points
    assert len(mine) == n
    np.testing.assert_allclose(item[11][:n].numpy(), mine, atol=2e-4)
    theirs = item[0].numpy()
    # pixels whose shown point or range differs by rounding: a few at most
    differ = np.abs(theirs - sample.image).max(axis=0) > 1e-3
    print(f"seed {seed}: {int(differ.sum())} of {differ.size:,} pixels differ")
    assert differ.mean() < 1e-3


def test_the_three_stages_are_the_authors_launcher_and_scheduler(checkout):
    """kitti.sh trains senet-512.yml, then senet-1024p.yml and senet-2048p.yml, each from the
    last one's weights (-p): the widths, epochs and warm restarts of AUTHORS_STAGES; and
    their CosineAnnealingWarmUpRestarts, one per stage on a fresh SGD as their trainer builds
    it, gives the harness's learning rates at every step, the warm-ups included: each rises
    from their min_lr (CENet's optim.warmup_start)."""
    import yaml

    from harness.train.optimisation import Optimisation
    from methods.rangeview.cenet import AUTHORS_STAGES

    launcher = [line.split() for line in (checkout / "kitti.sh").read_text().splitlines() if line]
    archs = [words[words.index("-ac") + 1] for words in launcher]
    assert archs == ["config/arch/senet-512.yml", "config/arch/senet-1024p.yml",
                     "config/arch/senet-2048p.yml"]  # fmt: skip
    assert ["-p" in words for words in launcher] == [False, True, True]
    stages = []
    for arch in archs:
        train = yaml.safe_load((checkout / arch).read_text())
        cosine = train["train"]["consine"]
        assert train["train"]["scheduler"] == "consine" and cosine["cycle"] == 1
        assert train["train"]["batch_size"] == 6 and cosine["wup_epochs"] == 1
        width = train["dataset"]["sensor"]["img_prop"]["width"]
        epochs = train["train"]["max_epochs"]
        stages.append((2048 // width, epochs, epochs // cosine["first_cycle"], cosine))
    assert [s[:3] for s in stages] == list(AUTHORS_STAGES)

    cosine_module = CENET_CODE.import_module(checkout, "modules.scheduler.cosine")
    per_epoch = 3  # their `length`: steps a pass
    theirs = []
    for _, epochs, _, cosine in stages:
        weight = torch.nn.Parameter(torch.zeros(1))
        sgd = torch.optim.SGD([weight], lr=cosine["min_lr"], momentum=0.9)
        scheduler = cosine_module.CosineAnnealingWarmUpRestarts(
            sgd, T_0=cosine["first_cycle"] * per_epoch, T_mult=cosine["cycle"],
            eta_max=cosine["max_lr"], T_up=cosine["wup_epochs"] * per_epoch,
            gamma=cosine["gamma"])  # fmt: skip
        for _ in range(epochs * per_epoch):
            theirs.append(sgd.param_groups[0]["lr"])
            sgd.step()
            scheduler.step()
    method, split = get_method("cenet"), load_split("kitti_small")
    config = resolve_config(method, split, [f"optim.lr={stages[0][3]['max_lr']}",
                                            f"optim.final_lr={stages[0][3]['min_lr']}"])  # fmt: skip
    model = torch.nn.Linear(1, 1, bias=False)
    ours = Optimisation.create(model, config, per_epoch, torch.device("cpu"),
                               method.pipeline(config, split).stages)  # fmt: skip
    assert ours.plan.total == len(theirs) == 160 * per_epoch
    harness = []
    for _ in range(ours.plan.total):
        harness.append(ours.optimizer.param_groups[0]["lr"])
        ours.step(model.weight.sum())
    assert config.optim.warmup_start == stages[0][3]["min_lr"]  # the recipe's: their min_lr
    for step, (a, b) in enumerate(zip(harness, theirs)):
        assert a == pytest.approx(b, rel=1e-9, abs=1e-15), step
    # the warm-ups' first steps (each cycle's start) are their min_lr, not 0
    assert [harness[s] for s in (0, 150, 300, 390)] == pytest.approx([stages[0][3]["min_lr"]] * 4)
