"""Cylinder3D's and 2DPASS*'s training against the authors' code: their loss on the same
logits and labels, their augmentations on the same scan with the same random draws.

Needs the checkouts (HARNESS_OFFICIAL_CYLINDER3D, HARNESS_OFFICIAL_2DPASS; each test skips
without its own) and, for the augmentations, the real PandaSet frame of ../shared/data.
The authors' labels are the harness's plus one, their 0 ("unlabelled") the ignored label.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
import yaml

from harness.data import pandaset
from harness.data.labels import IGNORE
from harness.data.scan import Scan
from harness.data.splits import load_split
from harness.train.method import get_method, resolve_config
from methods.voxel.batch import VoxelSample, collate_voxels
from methods.voxel.official import CYLINDER3D_CODE, TWODPASS_CODE
from tests.official_draws import Replay, recorded_draws

OUTPUTS = 20  # the authors' SemanticKITTI models: "unlabelled" and 19 classes


def checkout(env: str) -> Path:
    if not os.environ.get(env):
        pytest.skip(f"{env} is not set")
    return Path(os.environ[env])


def pipeline_of(method: str, overrides=()):
    m = get_method(method)
    split = load_split("kitti_small")  # SemanticKITTI's 19 classes, the authors' order
    config = resolve_config(m, split, list(overrides))
    return config, m.pipeline(config, split)


def harness_batch(logits: list[torch.Tensor], labels: list[torch.Tensor]):
    """The harness's batch of the output rows `logits` (per scan, rows x K) with the
    authors' labels: the harness's labels are theirs minus one (IGNORE for their 0)."""
    samples = [
        VoxelSample(
            np.zeros((len(y), 1), np.float32),
            [(np.zeros((len(y), 3), np.int32), np.arange(len(y)))],
            (y.numpy().astype(np.int64) - 1),
        )  # fmt: skip
        for y in labels
    ]
    assert IGNORE == -1  # their 0 becomes the harness's ignored label
    batch = collate_voxels(samples)
    return batch.padded(torch.cat(logits)), batch


def random_case(seed: int, shape: tuple[int, ...]):
    g = torch.Generator().manual_seed(seed)
    logits = torch.randn(2, OUTPUTS, *shape, generator=g) * 3
    labels = torch.randint(0, OUTPUTS, (2, *shape), generator=g)  # their 0 included
    return logits, labels


@pytest.mark.parametrize("unlabeled_output", [True, False])
def test_cylinder3d_loss_equals_the_authors_on_their_dense_voxel_grid(unlabeled_output):
    loss_builder = CYLINDER3D_CODE.import_module(
        checkout("HARNESS_OFFICIAL_CYLINDER3D"), "builder.loss_builder"
    )
    ce, lovasz = loss_builder.build(wce=True, lovasz=True, num_class=OUTPUTS, ignore_label=0)
    dense, labels = random_case(0, (6, 5, 4))
    occupied = torch.rand(2, 6, 5, 4, generator=torch.Generator().manual_seed(1)) < 0.4
    labels = torch.where(occupied, labels, 0)  # empty voxels: their ignore_label 0
    if not unlabeled_output:  # no unlabelled output: theirs with that output at probability 0
        dense[:, 0] = -torch.inf
    # train_cylinder_asym.py: lovasz_softmax(softmax(outputs), labels, ignore=0) + CE; their
    # softmax has no dim, which on five dimensions is dim 1
    theirs = lovasz(F.softmax(dense, dim=1), labels, ignore=0) + ce(dense, labels)
    # the harness: the occupied voxels only, in the model's output rows
    rows = [dense[b][:, occupied[b]].T for b in range(2)]
    if not unlabeled_output:
        rows = [r[:, 1:] for r in rows]
    output, batch = harness_batch(rows, [labels[b][occupied[b]] for b in range(2)])
    config, pipeline = pipeline_of(
        "cylinder3d", [f"options.unlabeled_output={str(unlabeled_output).lower()}"]
    )
    assert config.optim.lovasz_weight == 1.0  # theirs: the plain sum
    ours = pipeline.loss(output, batch)
    print(f"cylinder3d loss: theirs {theirs.item():.6f}, ours {ours.item():.6f}")
    assert ours.item() == pytest.approx(theirs.item(), rel=1e-5)


def test_2dpass_loss_equals_the_authors_criterion_with_their_class_weights():
    root = checkout("HARNESS_OFFICIAL_2DPASS")
    baseline = TWODPASS_CODE.import_module(root, "network.baseline")
    config = yaml.safe_load((root / "config/2DPASS-semantickitti.yaml").read_text())
    with np.errstate(divide="ignore"):  # their count 0 for "unlabelled": weight inf, ignored
        criterion = baseline.criterion(config)
    logits, labels = random_case(2, (300,))
    point_logits = [logits[b].T for b in range(2)]  # (points, 20) per scan
    theirs = criterion(
        {"logits": torch.cat(point_logits), "labels": labels.reshape(-1), "loss": 0.0}
    )
    output, batch = harness_batch(point_logits, list(labels))
    recipe, pipeline = pipeline_of("2dpass")
    assert recipe.optim.lovasz_weight == config["train_params"].get("lambda_lovasz", 0.1)
    ours = pipeline.loss(output, batch)
    print(f"2dpass loss: theirs {theirs['loss'].item():.6f}, ours {ours.item():.6f}")
    assert ours.item() == pytest.approx(theirs["loss"].item(), rel=1e-5)
    # the weights matter here: unweighted, the loss is another number
    _, unweighted = pipeline_of("2dpass", ["options.class_weights=none"])
    assert unweighted.loss(output, batch).item() != pytest.approx(theirs["loss"].item(), rel=1e-3)


@pytest.fixture(scope="module")
def frame(shared_data) -> Scan:
    """The real PandaSet frame with intensities in [0, 1] (SemanticKITTI's, the split the
    pipelines are built for) and labels within SemanticKITTI's 19 classes."""
    scan = pandaset.read_scan(shared_data / "pandaset-002", "002", "03")
    labels = np.where(scan.labels < 19, scan.labels, IGNORE)
    return Scan(scan.points, (scan.intensity / 255.0).astype(np.float32), labels, None, scan.source)


def their_labels(scan: Scan) -> np.ndarray:
    return (scan.labels + 1).astype(np.uint8).reshape(-1, 1)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cylinder3d_training_sample_equals_the_authors_with_the_same_draws(
    frame, monkeypatch, seed
):
    module = CYLINDER3D_CODE.import_module(
        checkout("HARNESS_OFFICIAL_CYLINDER3D"), "dataloader.dataset_semantickitti"
    )
    # their data_builder's training dataset at config/semantickitti.yaml
    dataset = module.cylinder_dataset(
        [(frame.points.copy(), their_labels(frame), frame.intensity.copy())], grid_size=[480, 360, 32],
        rotate_aug=True, flip_aug=True, scale_aug=True, transform_aug=True, ignore_label=0,
        fixed_volume_space=True, max_volume_space=[50, 3.1415926, 2], min_volume_space=[0, -3.1415926, -4],
    )  # fmt: skip
    monkeypatch.setattr(np, "int", int, raising=False)  # their np.int, gone from NumPy
    with recorded_draws(monkeypatch, seed) as draws:
        _, voxel_labels, cells, _, features = dataset[0]
    config, pipeline = pipeline_of("cylinder3d")
    replay = Replay(draws)
    sample = pipeline.training_sample(frame, config.augment, replay)
    assert replay.left() == []
    voxels, point_voxel = sample.scales[0]
    ours = voxels[point_voxel]
    differ = np.any(ours != cells, axis=1)
    print(
        f"seed {seed}: {len(cells):,} points, {int(differ.sum())} in another cell (float32 rounding)"
    )
    # they rotate, scale and translate in float32, the harness in float64: a point on a
    # cell border may fall on either side
    assert differ.mean() < 1e-3
    np.testing.assert_allclose(sample.point_features[~differ], features[~differ], atol=2e-4)
    # every voxel's label: theirs is label + 1 with 0 for ignored
    theirs = voxel_labels[tuple(voxels[point_voxel][~differ].T)].astype(np.int64) - 1
    mine = sample.labels[point_voxel][~differ]
    assert np.mean(theirs != mine) < 1e-3


class _Image(np.ndarray):
    """A stand-in for their PIL image: .size is (width, height) as PIL's."""

    @property
    def size(self):
        return self.shape[1], self.shape[0]


class _Items(list):
    """Their point-cloud dataset: items of (data, root) and the part it reads."""

    imageset = "train"


def twodpass_training_item(root: Path, scan: Scan, monkeypatch, seed: int):
    """Their training item (point_image_dataset_semkitti of config/2DPASS-semantickitti.yaml,
    its 3D augmentations on) of `scan`, without the image augmentations, and the draws."""
    module = TWODPASS_CODE.import_module(root, "dataloader.dataset")
    config = yaml.safe_load((root / "config/2DPASS-semantickitti.yaml").read_text())
    config.update(debug=False)
    config["dataset_params"].update(bottom_crop=None, color_jitter=None, image_normalizer=None)
    n = len(scan)
    data = {"xyz": scan.points.copy(), "labels": their_labels(scan),
            "instance_label": np.zeros((n, 1), np.int64), "signal": scan.intensity.reshape(-1, 1).copy(),
            "origin_len": n, "img": np.zeros((8, 16, 3), np.float32).view(_Image),
            "proj_matrix": np.eye(4)[:3]}  # fmt: skip
    dataset = module.point_image_dataset_semkitti(
        _Items([(data, "root")]), config, config["dataset_params"]["train_data_loader"]
    )
    with recorded_draws(monkeypatch, seed) as draws:
        item = dataset[0]
    return item, draws


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_2dpass_training_sample_equals_the_authors_with_the_same_draws(frame, monkeypatch, seed):
    item, draws = twodpass_training_item(
        checkout("HARNESS_OFFICIAL_2DPASS"), frame, monkeypatch, seed
    )
    config, pipeline = pipeline_of("2dpass")
    replay = Replay(draws)
    sample = pipeline.training_sample(frame, config.augment, replay)
    assert replay.left() == ["rand"]  # their image flip's, after the 3D augmentations
    theirs, labels = item["point_feat"], item["point_label"].reshape(-1).astype(np.int64) - 1
    # the authors keep a point their augmentation moves out of the volume (its voxel lies
    # outside the grid); the harness drops it (a documented difference)
    lo, hi = np.asarray(pipeline.grid.min_bound), np.asarray(pipeline.grid.max_bound)
    inside = np.all((theirs[:, :3] > lo) & (theirs[:, :3] < hi), axis=1)
    print(f"seed {seed}: {len(theirs):,} points, {int((~inside).sum())} moved out of the volume")
    # (KITTI's square on a PandaSet frame: 0 to 3.6 % of its points on these draws)
    assert (~inside).mean() < 0.05 and len(sample) == int(inside.sum())
    np.testing.assert_allclose(sample.point_features[:, :4], theirs[inside], atol=1e-4)
    np.testing.assert_array_equal(sample.labels, labels[inside])
    # their copies of point 0 are in both
    copies = np.all(theirs[inside] == theirs[0], axis=1).sum()
    assert copies > 1
