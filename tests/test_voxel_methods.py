"""The cylinder3d and 2dpass methods: their pipelines score every original point, batch
scans as spconv does, and their models carry over between sparse backends."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from harness.data.labels import IGNORE
from harness.data.scan import Scan
from harness.data.splits import load_split
from harness.errors import ConfigError
from harness.train.method import get_method, resolve_config
from methods.voxel.batch import VoxelSample, collate_voxels
from methods.voxel.sparse import spconv_available
from methods.voxel.twodpass import TwoDPassOptions, class_weights


def scan_of(points, labels, intensity=None) -> Scan:
    points = np.asarray(points, np.float32)
    intensity = (
        np.zeros(len(points), np.float32)
        if intensity is None
        else np.asarray(intensity, np.float32)
    )
    return Scan(points, intensity, np.asarray(labels, np.int64), None, "test scan")


def pipeline_of(method: str, split: str = "toy", overrides=()):
    m = get_method(method)
    config = resolve_config(m, load_split(split), list(overrides))
    return m, config, m.pipeline(config, load_split(split))


def test_cylinder3d_points_of_one_cell_share_its_voxel_and_its_label():
    _, _, pipeline = pipeline_of("cylinder3d", overrides=["options.grid=[50,36,8]"])
    # 50 cells of 50/49 m in rho, 36 of 10 degrees in phi: the first two points share a cell
    points = [[10.0, 0.1, 0.0], [10.1, 0.2, 0.05], [10.0, 5.0, 0.0], [80.0, 0.0, 0.0]]
    sample = pipeline.evaluation_sample(scan_of(points, [3, IGNORE, 4, 5]), None)
    assert len(sample.upsample) == 4 and len(sample) == 3  # every point has its voxel
    assert sample.upsample[0] == sample.upsample[1] != sample.upsample[2]
    # ties go to IGNORE as the authors' majority does for their "unlabelled" 0
    assert sample.labels[sample.upsample[0]] == IGNORE
    assert sample.labels[sample.upsample[2]] == 4
    # the point at 80 m is clipped into the outermost ring, not dropped
    voxels, _ = sample.scales[0]
    assert voxels[sample.upsample[3], 0] == 49


def test_2dpass_scores_points_outside_its_volume_by_the_nearest_inside():
    _, _, pipeline = pipeline_of("2dpass")
    points = [
        [1.0, 0.0, 0.0],
        [20.0, 0.0, 0.0],
        [60.0, 1.0, 0.0],
        [0.0, 0.0, 5.0],
        [19.0, 0.0, 3.0],
    ]
    sample = pipeline.evaluation_sample(scan_of(points, [1, 2, 3, 4, 5]), None)
    assert len(sample) == 2  # the points strictly inside [-50, 50]^2 x [-4, 2]
    np.testing.assert_array_equal(sample.labels, [1, 2])
    # 60 m -> the point at 20 m; 5 m up -> the one at the origin; (19, 0, 3) -> 20 m
    np.testing.assert_array_equal(sample.upsample, [0, 1, 1, 0, 1])


@pytest.mark.parametrize("dropout", ["copy-first", "remove"])
def test_2dpass_training_drops_points_but_never_adds_any(dropout):
    _, config, pipeline = pipeline_of("2dpass", overrides=[f"options.dropout={dropout}"])
    rng = np.random.default_rng(0)
    points = rng.uniform(-30, 30, (2000, 3)) * [1, 1, 0.05]
    sample = pipeline.training_sample(
        scan_of(points, rng.integers(0, 19, 2000)), config.augment, rng
    )
    distinct = len(np.unique(sample.point_features[:, :3], axis=0))
    assert 1500 < distinct < 2000 and sample.upsample is None
    # the authors' copies of point 0 keep every row; removing them leaves the distinct ones
    assert len(sample) == (2000 if dropout == "copy-first" else distinct)
    assert sample.point_features.shape == (len(sample), 10)


def test_collate_stacks_scans_with_a_batch_column_and_pads_the_output():
    def sample(voxels, point_voxel, labels):
        features = np.zeros((len(point_voxel), 2), np.float32)
        return VoxelSample(
            features, [(np.asarray(voxels, np.int32), np.asarray(point_voxel))], np.asarray(labels)
        )

    batch = collate_voxels([sample([[0, 0, 0], [1, 2, 3]], [0, 1, 1], [5, 6]),
                            sample([[4, 4, 4]], [0, 0], [7])])  # fmt: skip
    np.testing.assert_array_equal(
        batch.scales[0].coords, [[0, 0, 0, 0], [0, 1, 2, 3], [1, 4, 4, 4]]
    )
    np.testing.assert_array_equal(batch.scales[0].point_voxel, [0, 1, 1, 2, 2])
    np.testing.assert_array_equal(batch.labels, [[5, 6], [7, IGNORE]])
    rows = torch.tensor([[1.0, 10.0], [2.0, 20.0], [3.0, 30.0]])
    padded = batch.padded(rows)  # (B, C, N)
    np.testing.assert_array_equal(padded[0], [[1, 2], [10, 20]])
    np.testing.assert_array_equal(padded[1], [[3, 0], [30, 0]])


def _2dpass_options(split: str, **changed) -> TwoDPassOptions:
    options = resolve_config(get_method("2dpass"), load_split(split)).options
    return TwoDPassOptions(**{**options, **changed})


def test_2dpass_recipe_holds_the_authors_kitti_counts_and_none_for_pandaset():
    # seg_labelweights of the authors' config/2DPASS-semantickitti.yaml, after its 0 for unlabelled
    authors = [
        55437630, 320797, 541736, 2578735, 3274484, 552662, 184064, 78858, 240942562, 17294618,
        170599734, 6369672, 230413074, 101130274, 476491114, 9833174, 129609852, 4506626, 1168181,
    ]  # fmt: skip
    counts = _2dpass_options("kitti_small").class_counts
    assert list(counts) == list(load_split("kitti_small").classes)
    assert list(counts.values()) == authors
    assert _2dpass_options("pandaset_002").class_counts is None


def test_2dpass_class_weights_are_the_cube_root_of_the_frequency_ratio():
    kitti = load_split("kitti_small")
    weights = class_weights(_2dpass_options("kitti_small"), kitti, unlabeled=False)
    # car: (476,491,114 vegetation points / 55,437,630 car points = 8.5951) ** (1/3)
    assert weights[0].item() == pytest.approx(2.0484, abs=1e-4)
    assert weights[14].item() == pytest.approx(1.0)  # vegetation, the most frequent
    # the unlabelled output first, never a target: weight 0
    with_unlabeled = class_weights(_2dpass_options("kitti_small"), kitti, unlabeled=True)
    assert with_unlabeled[0].item() == 0 and with_unlabeled[1].item() == weights[0].item()
    pandaset = load_split("pandaset_small")
    assert class_weights(_2dpass_options("pandaset_small"), pandaset, unlabeled=True) is None
    off = _2dpass_options("kitti_small", class_weights="none")
    assert class_weights(off, kitti, unlabeled=True) is None
    with pytest.raises(ConfigError, match="options.class_weights"):
        class_weights(_2dpass_options("kitti_small", class_weights="inverse"), kitti, False)
    few = _2dpass_options("kitti_small", class_counts={"car": 3})
    with pytest.raises(ConfigError, match="options.class_counts: .* no count for bicycle"):
        class_weights(few, kitti, unlabeled=False)


def test_a_bad_backend_or_volume_is_refused_by_name():
    split = load_split("toy")
    with pytest.raises(ConfigError, match="options.sparse_backend"):
        resolve_config(get_method("cylinder3d"), split, ["options.sparse_backend=cuda"])
    with pytest.raises(ConfigError, match="options.min_volume"):
        resolve_config(get_method("2dpass"), split, ["options.min_volume=[60,-50,-4]"])


@pytest.mark.parametrize("method", ["cylinder3d", "2dpass"])
def test_one_state_dict_gives_the_same_logits_on_both_backends(method):
    if not spconv_available():
        pytest.skip("spconv is not installed")
    m, config, pipeline = pipeline_of(method)
    split = load_split("toy")
    rng = np.random.default_rng(1)
    points = rng.uniform(-20, 20, (3000, 3)) * [1, 1, 0.1]
    batch = pipeline.collate([pipeline.evaluation_sample(scan_of(points, np.zeros(3000)), None)])
    torch.manual_seed(0)
    harness = m.build_model(resolve_config(m, split, ["options.sparse_backend=harness"]), split)
    spconv = m.build_model(resolve_config(m, split, ["options.sparse_backend=spconv"]), split)
    assert (harness.backend, spconv.backend) == ("harness", "spconv")
    spconv.load_state_dict(harness.state_dict())
    threads = torch.get_num_threads()
    torch.set_num_threads(2)  # spconv is wrong on 2 threads: the model runs it on one
    try:
        with torch.no_grad():  # training mode: spconv's CPU convolution takes no bias in eval
            ours, theirs = (pipeline.forward(model.train(), batch) for model in (harness, spconv))
    finally:
        torch.set_num_threads(threads)
    # float32 sums in another order (the harness's matrix products split over 2 threads):
    # 3e-5 at most; spconv's own 2 threads, unguarded, were off by 3.7 here
    torch.testing.assert_close(ours, theirs, rtol=1e-4, atol=1e-4)


def test_the_backend_the_device_decides_is_part_of_the_run_set(monkeypatch):
    """Under "auto" a CUDA machine with spconv computes in float16 and one without it in
    float32 (the harness's backend): two run sets, told apart by the resolved backend."""
    from harness.run.identity import execution
    from methods.voxel import method as voxel_method

    method, split = get_method("cylinder3d"), load_split("toy")
    auto = resolve_config(method, split)
    assert method.execution(auto, "cpu") == {"sparse_backend": "harness"}
    monkeypatch.setattr(voxel_method, "default_backend", lambda device: "spconv")
    assert method.execution(auto, "cuda") == {"sparse_backend": "spconv"}
    chosen = resolve_config(method, split, ["options.sparse_backend=harness"])
    assert method.execution(chosen, "cuda") == {"sparse_backend": "harness"}
    with_spconv = execution("cuda", True, 1, method.execution(auto, "cuda"))
    without = execution("cuda", True, 1, method.execution(chosen, "cuda"))
    assert with_spconv != without and with_spconv["sparse_backend"] == "spconv"


def test_spconv_on_a_cpu_runs_on_one_thread_and_is_refused_where_it_cannot():
    from methods.voxel.method import SparseBackendModel

    seen = []

    class Probe(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.weight = torch.nn.Parameter(torch.zeros(1))

        def forward(self, x):
            seen.append(torch.get_num_threads())
            return x

    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        SparseBackendModel(lambda sp: Probe(), "harness")(torch.zeros(1))
        if spconv_available():
            SparseBackendModel(lambda sp: Probe(), "spconv")(torch.zeros(1))
            assert torch.get_num_threads() == 2  # restored
        assert seen == [2, 1][: len(seen)] and len(seen) == 1 + spconv_available()
    finally:
        torch.set_num_threads(threads)


def test_spconv_on_a_cpu_is_refused_where_one_thread_cannot_be_set(monkeypatch):
    from harness.errors import HarnessError
    from methods.voxel.sparse import spconv_cpu_threads

    monkeypatch.setattr(torch, "set_num_threads", lambda n: None)
    monkeypatch.setattr(torch, "get_num_threads", lambda: 2)
    with pytest.raises(HarnessError, match="one torch thread"):
        with spconv_cpu_threads():
            pass


@pytest.mark.parametrize(
    "method, overrides, parameters",
    [
        # the authors' models at SemanticKITTI, counted from their code (test_voxel_models.py)
        ("cylinder3d", [], 55_853_366),
        ("2dpass", [], 1_933_460),
        # without the unlabelled output: one output fewer on the last layer (128 x 3^3
        # weights and a bias for Cylinder3D; 128 weights and a bias for 2DPASS's head)
        ("cylinder3d", ["options.unlabeled_output=false"], 55_853_366 - (128 * 27 + 1)),
        ("2dpass", ["options.unlabeled_output=false"], 1_933_460 - (128 + 1)),
    ],
)
def test_the_methods_build_the_authors_model_on_semantickitti(method, overrides, parameters):
    m = get_method(method)
    split = load_split("kitti_small")
    model = m.build_model(resolve_config(m, split, overrides), split)
    assert sum(p.numel() for p in model.parameters()) == parameters
