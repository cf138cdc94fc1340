"""Our models and preprocessing against the authors' code, and loading their checkpoints.

The equivalence tests need checkouts of the official repositories (nothing of them is
vendored): set HARNESS_OFFICIAL_3PNET, HARNESS_OFFICIAL_WAFFLEIRON and
HARNESS_OFFICIAL_WAFFLEANDRANGE; each test skips without its variable. The preprocessing
comparison also needs the real scans of ../shared/data; HARNESS_OFFICIAL_FULL=1 adds one
comparison of the full-size models (L = 48-50, C = 256) on a real scan.
"""

import dataclasses
import os

import numpy as np
import pytest
import torch

from harness.data import pandaset, semantickitti
from harness.data.batch import collate
from harness.data.preprocess import preprocess, voxel_downsample
from harness.data.projections import PlaneSpec, cell_index
from harness.data.splits import load_split
from harness.errors import HarnessError
from harness.train.method import get_method, resolve_config
from methods.shared.official import load_official_checkpoint
from methods.waffleiron.official import REPOSITORIES, build_official_model
from tests.official_pipeline import (
    GivenGenerator,
    TrainingDraws,
    compare,
    compare_sample,
    compare_steps,
    official_preprocess,
    official_training_sample,
)

KINDS = ["3pnet", "waffleiron", "waffleandrange"]
SMALL = ["model.depth=7", "model.channels=16"]
# The harness's polar sector is the paper's floor (SPEC section 3); the comparison switches
# on the authors' rounding, every other default already is the authors' behaviour.
AS_OFFICIAL = {"3pnet": ["model.polar_official_sector=true"]}
MAX_ROUNDING_POINTS = 10  # per scan, over all planes: float-rounding differences allowed
REAL_SCANS = ["semantickitti-sample", "pandaset-as-kitti", "pandaset"]


def _checkout(kind):
    env = REPOSITORIES[kind].env
    if not os.environ.get(env):
        pytest.skip(f"{env} is not set")
    return REPOSITORIES[kind].checkout()


def _batch(method, split, config, toy_root):
    pp = method.preprocess_config(config, split)
    return collate([preprocess(semantickitti.read_scan(toy_root, "00", f), pp) for f in (0, 1)])


def _twin_models(kind, config, split, inputs, tmp_path):
    """The official model with random weights and BatchNorm statistics from one pass over
    `inputs`, and ours with those weights loaded from a checkpoint; both in eval mode."""
    torch.manual_seed(0)
    official = build_official_model(kind, REPOSITORIES[kind].checkout(), config, split)
    inner = getattr(official, "model", official)
    inner.train()
    with torch.no_grad():
        official(*inputs)
    path = tmp_path / "ckpt.pth"
    torch.save({"net": {"module." + k: v for k, v in inner.state_dict().items()}}, path)
    ours = get_method(kind).build_model(config, split)
    load_official_checkpoint(ours, path)
    return official.eval(), ours.eval()


@pytest.mark.parametrize("kind", KINDS)
def test_same_weights_same_logits_as_the_official_model(kind, toy_root, tmp_path):
    _checkout(kind)
    split = load_split("toy")
    method = get_method(kind)
    config = resolve_config(method, split, SMALL)
    batch = _batch(method, split, config, toy_root)
    inputs = (batch.features, batch.cells, batch.occupied, batch.neighbors)
    official, ours = _twin_models(kind, config, split, inputs, tmp_path)
    with torch.no_grad():
        theirs, mine = official(*inputs), ours(*inputs)
    n0, n1 = batch.sizes
    difference = max(
        (theirs[0, :, :n0] - mine[0, :, :n0]).abs().max(),
        (theirs[1, :, :n1] - mine[1, :, :n1]).abs().max(),
    )
    print(f"{kind}: largest logit difference {float(difference):.3g}")
    assert float(difference) < 1e-4


def _pandar64_rows(scan):
    """A laser row per point, as PandaSet converted for 3PNet carries (the distributed
    files have none): the elevation row over the Pandar64 field of view."""
    plane = PlaneSpec("range", (64, 1024), fov_up=15.0, fov_down=-25.0)
    return dataclasses.replace(scan, ring=cell_index(scan.points, plane) // 1024)


@pytest.fixture(scope="module")
def real_scans(shared_data, tmp_path_factory):
    """name -> (split, scan). A PandaSet frame written as a SemanticKITTI .bin stands for a
    full-size SemanticKITTI scan (the SemanticKITTI sample has 50 points)."""
    if not any(os.environ.get(r.env) for r in REPOSITORIES.values()):
        pytest.skip("no HARNESS_OFFICIAL_* checkout is set")
    frame = pandaset.read_scan(shared_data / "pandaset-002", "002", "03")
    root = tmp_path_factory.mktemp("kitti")
    (root / "sequences" / "00" / "velodyne").mkdir(parents=True)
    path = semantickitti.scan_path(root, "00", 0)
    semantickitti.write_points(path, frame.points, frame.intensity / 255.0)  # KITTI: 0..1
    return {
        "semantickitti-sample": (
            "kitti_small",
            semantickitti.read_scan(shared_data / "semantickitti-sample", "00", 0),
        ),
        "pandaset-as-kitti": ("kitti_small", semantickitti.read_scan(root, "00", 0)),
        "pandaset": (
            "pandaset_small",
            pandaset.read_scan(shared_data / "pandaset-sample", "002", 0),
        ),
    }


def _official_case(kind, scan_name, real_scans, overrides=()):
    checkout = _checkout(kind)
    split_name, scan = real_scans[scan_name]
    split = load_split(split_name)
    if kind == "3pnet" and split.dataset == "pandaset":
        scan = _pandar64_rows(scan)  # the authors' 3PNet always takes PandaSet's laser rows
    method = get_method(kind)
    config = resolve_config(method, split, AS_OFFICIAL.get(kind, []) + list(overrides))
    official = official_preprocess(kind, checkout, scan, config, split)
    sample = preprocess(scan, method.preprocess_config(config, split), with_upsample=True)
    return split, scan, method, config, official, sample


@pytest.mark.parametrize("scan_name", REAL_SCANS)
@pytest.mark.parametrize("kind", KINDS)
def test_preprocessing_equals_the_official_pipeline(kind, scan_name, real_scans):
    split, scan, method, config, official, sample = _official_case(kind, scan_name, real_scans)
    planes = method.planes(config, split)
    whole = compare_sample(official, planes, scan, sample)
    steps = compare_steps(official, planes, scan, config.data.neighbors)
    print(
        f"{kind} {scan_name}: {whole.line()}\n  each step on the official kept points: {steps.line()}"
    )
    for differences in (whole, steps):
        assert differences.official_kept == differences.harness_kept == differences.common_kept
        assert differences.features == 0
        assert sum(differences.cells.values()) <= MAX_ROUNDING_POINTS, differences.cells
        assert differences.neighbors == 0 and differences.upsample == 0  # ties only


# Geometry angle (2u - 1) pi of 0.2 pi, features' angle of -0.7 pi; flip of y; scale 1.06.
TRAINING_DRAWS = {"rotation_u": 0.6, "feature_rotation_u": 0.15, "flip": 1, "scale_u": 0.8}


@pytest.mark.parametrize("order", ["voxelise-first", "augment-first"])
def test_training_sample_equals_the_authors_training_path(order, real_scans):
    """WaffleIron's PCDataset in training (voxelise, max_points crop, rotation / flip /
    scale as the authors apply them, crop to the box) against the harness's training
    sample with the same draws: the authors' order gives the same points, cells,
    neighbours and features (up to float32 rounding: the authors rotate in float32);
    the harness's other order does not."""
    checkout = _checkout("waffleiron")
    split_name, scan = real_scans["pandaset-as-kitti"]
    split, method = load_split(split_name), get_method("waffleiron")
    config = resolve_config(method, split, ["augment.official_variant=true",
                                            f"options.training_order={order}"])  # fmt: skip
    pipeline = method.pipeline(config, split)
    pp = pipeline.preprocessing
    permutation = np.random.default_rng(5).permutation(len(scan))
    kept = voxel_downsample(scan.points, pp.voxel_size, GivenGenerator(
        TrainingDraws(permutation, 0, 0, 0, None, 0), np.zeros(0)), pp.voxel_anchor)  # fmt: skip
    draws = TrainingDraws(permutation, int(kept[len(kept) // 3]), **TRAINING_DRAWS)
    official = official_training_sample(checkout, scan, config, split, draws)
    sample = pipeline.training_sample(scan, config.augment, GivenGenerator(draws, kept))
    planes = method.planes(config, split)
    differences = compare(official, planes, scan, sample.kept, sample.features, sample.cells,
                          sample.neighbors, np.zeros(0, np.int64))  # fmt: skip
    print(f"{order}: {differences.line()}")
    if order == "augment-first":
        assert differences.common_kept < differences.official_kept
        return
    assert differences.official_kept == differences.harness_kept == differences.common_kept
    assert len(kept) > config.data.max_points  # the max_points crop cut, then the box
    assert sum(differences.cells.values()) <= MAX_ROUNDING_POINTS, differences.cells
    # Points whose 16 neighbours differ: near-equal distances that float32 rotation rounds
    # apart (3 of 16,099 measured).
    assert differences.neighbors <= MAX_ROUNDING_POINTS
    common, ours, theirs = np.intersect1d(sample.kept, official.kept, return_indices=True)
    np.testing.assert_allclose(sample.features[ours], official.features[theirs],
                               rtol=1e-6, atol=1e-5)  # fmt: skip


def _positions(kept, official_kept):
    """Where each official point sits in the harness's order."""
    order = np.argsort(kept)
    return order[np.searchsorted(kept, official_kept, sorter=order)]


def _logit_differences(kind, scan_name, real_scans, overrides, tmp_path):
    """Largest (absolute, relative) logit difference of the official model on the official
    input against ours on the official input and ours on the harness's own input."""
    split, scan, method, config, official, sample = _official_case(
        kind, scan_name, real_scans, overrides
    )
    twins = _twin_models(kind, config, split, official.inputs, tmp_path)
    batch = collate([sample])
    with torch.no_grad():
        theirs = twins[0](*official.inputs)[0]
        on_theirs = twins[1](*official.inputs)[0]
        on_ours = twins[1](batch.features, batch.cells, batch.occupied, batch.neighbors)[0]
    on_ours = on_ours[:, torch.from_numpy(_positions(sample.kept, official.kept))]
    scale = float(theirs.abs().max())
    result = {}
    for name, mine in (("official input", on_theirs), ("harness input", on_ours)):
        largest = float((theirs - mine).abs().max())
        flipped = int((theirs.argmax(0) != mine.argmax(0)).sum())
        result[name] = (largest, largest / scale, flipped)
        print(f"{kind} {scan_name}, ours on the {name}: largest logit difference {largest:.3g} "
              f"(relative {largest / scale:.3g}), argmax differs on {flipped} of {theirs.shape[1]} points")  # fmt: skip
    return result


@pytest.mark.parametrize("kind", KINDS)
def test_same_logits_on_the_official_pipelines_input(kind, real_scans, tmp_path):
    result = _logit_differences(kind, "pandaset-as-kitti", real_scans, SMALL, tmp_path)
    for name, (largest, relative, flipped) in result.items():
        assert relative < 1e-5 and flipped == 0, (name, largest)


@pytest.mark.skipif(
    os.environ.get("HARNESS_OFFICIAL_FULL") != "1", reason="HARNESS_OFFICIAL_FULL=1 is not set"
)
@pytest.mark.parametrize("kind", KINDS)
def test_full_size_models_on_a_real_scan(kind, real_scans, tmp_path):
    """Opt-in: the recipe's own depth and width (L = 48 or 50, C = 256), one PandaSet scan."""
    result = _logit_differences(kind, "pandaset", real_scans, [], tmp_path)
    for name, (largest, relative, _) in result.items():
        assert relative < 1e-4, (name, largest)


@pytest.mark.parametrize("kind", ["3pnet", "waffleiron", "waffleandrange"])
def test_same_weights_same_training_step_as_the_official_model(kind, toy_root):
    """Training mode (batch statistics, DropPath off): the same logits, the same gradient
    of every parameter and the same BatchNorm running estimates after one step. The
    official projections run in float32 whatever the input, so the comparison is in
    float32, as relative distances of whole tensors (rounding differs point by point).
    Some gradients are ill-conditioned: the gate's depthwise weight feeds a BatchNorm that
    almost cancels it (the official float32 gradient is 2.6 % from a float64 evaluation,
    ours 0.004 %), and the first BatchNorm's bias has a zero gradient up to rounding; so
    gradients get 5 % plus an absolute floor, far below what a wrong formula gives."""
    env = REPOSITORIES[kind].env
    if not os.environ.get(env):
        pytest.skip(f"{env} is not set")
    split = load_split("toy")
    ours_method = get_method(kind)
    config = resolve_config(ours_method, split, SMALL + ["model.drop_path=0.0"])
    torch.manual_seed(0)
    official = build_official_model(kind, REPOSITORIES[kind].checkout(), config, split)
    inner = getattr(official, "model", official)
    ours = ours_method.build_model(config, split)
    ours.load_state_dict(inner.state_dict())
    batch = _batch(ours_method, split, config, toy_root)
    n0, n1 = batch.sizes
    weights = torch.randn(2, len(split.classes), batch.features.shape[2])
    weights[1, :, n1:] = 0  # padding logits are never scored
    results = []
    for model in (official, ours):
        model.train()
        logits = model(batch.features, batch.cells, batch.occupied, batch.neighbors)
        (logits * weights).sum().backward()
        results.append(logits.detach())

    def distance(a, b, floor=1e-12):
        return float((a - b).norm() / b.norm().clamp(min=floor))

    assert distance(results[1][0, :, :n0], results[0][0, :, :n0]) < 1e-5
    assert distance(results[1][1, :, :n1], results[0][1, :, :n1]) < 1e-5
    theirs = dict(inner.named_parameters())
    for name, parameter in ours.named_parameters():
        assert distance(parameter.grad, theirs[name].grad, floor=1.0) < 5e-2, name
    theirs = inner.state_dict()
    for name, buffer in ours.state_dict().items():
        assert distance(buffer.double(), theirs[name].double(), floor=1e-3) < 1e-5, name


def test_checkpoint_with_wrong_keys_is_named(tmp_path):
    split = load_split("toy")
    method = get_method("waffleiron")
    model = method.build_model(resolve_config(method, split, SMALL), split)
    state = model.state_dict()
    state["extra.weight"] = state.pop("classif.weight")
    torch.save({"net": state}, tmp_path / "bad.pth")
    with pytest.raises(
        HarnessError,
        match=r"bad\.pth: does not fit the model: missing classif\.weight; unexpected extra\.weight",
    ):
        load_official_checkpoint(model, tmp_path / "bad.pth")
    torch.save({"weights": {}}, tmp_path / "none.pth")
    with pytest.raises(HarnessError, match="no weights under 'net'"):
        load_official_checkpoint(model, tmp_path / "none.pth")


def test_missing_or_wrong_checkout(tmp_path, monkeypatch):
    monkeypatch.delenv("HARNESS_OFFICIAL_3PNET", raising=False)
    with pytest.raises(HarnessError, match="set HARNESS_OFFICIAL_3PNET"):
        REPOSITORIES["3pnet"].checkout()
    (tmp_path / "waffleiron").mkdir()
    (tmp_path / "waffleiron" / "segmenter.py").write_text("class Segmenter: pass\n")
    with pytest.raises(HarnessError, match="no network/backbone.py"):
        REPOSITORIES["3pnet"].checkout(tmp_path)
    with pytest.raises(HarnessError, match="is not the one of WaffleAndRange"):
        REPOSITORIES["waffleandrange"].checkout(tmp_path)
    assert REPOSITORIES["waffleiron"].checkout(tmp_path) == tmp_path


@pytest.mark.parametrize("kind", ["3pnet", "waffleiron", "waffleandrange"])
def test_official_adapter_trains_through_the_harness(kind, toy_root, tmp_path):
    env = REPOSITORIES[kind].env
    if not os.environ.get(env):
        pytest.skip(f"{env} is not set")
    from harness.run.runner import RunRequest, run_repeats

    request = RunRequest(f"{kind}-official", "toy", toy_root, tmp_path, overrides=["model.depth=2", "model.channels=8", "train.epochs=1", "optim.warmup_epochs=0.5"],
                         progress=False, cache_dir=tmp_path / "c")  # fmt: skip
    [outcome] = run_repeats(request)
    record = outcome.record
    assert record["method"] == f"{kind}-official"
    assert record["method_provenance"]["official_checkout"] == os.environ[env]
    assert sum(map(sum, record["confusion"])) > 0


def test_importing_a_checkout_writes_nothing_beside_it(tmp_path, monkeypatch):
    """A checkout's module that numba-compiles with its on-disk cache at import (as
    Cylinder3D's dataloader does): neither bytecode nor numba's cache lands in the
    checkout, even where writing is allowed and the environment does not forbid it; numba's
    cache goes to NUMBA_CACHE_DIR."""
    from methods.shared.official import OfficialCode

    checkout, cache = tmp_path / "checkout", tmp_path / "numba-cache"
    (checkout / "utils").mkdir(parents=True)
    (checkout / "utils" / "__init__.py").write_text("")
    (checkout / "utils" / "kernel.py").write_text(
        "import numba\n\n\n@numba.njit('i8(i8)', cache=True)\ndef twice(x):\n    return 2 * x\n"
    )
    monkeypatch.setattr("sys.dont_write_bytecode", False)
    monkeypatch.setattr("sys.pycache_prefix", None)  # .ci/run's would write elsewhere anyway
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(cache))
    code = OfficialCode(
        "a kernel", "UNUSED", "utils.kernel", "utils/kernel.py", "twice", ("utils",)
    )
    assert code.import_module(checkout).twice(21) == 42
    assert sorted(p.name for p in checkout.rglob("*")) == ["__init__.py", "kernel.py", "utils"]
    assert any(cache.rglob("*.nbi"))  # the cache was written, elsewhere
