"""Cylinder3D and the 2DPASS baseline against the authors' models.

The authors' models are built from checkouts (HARNESS_OFFICIAL_CYLINDER3D,
HARNESS_OFFICIAL_2DPASS; methods/voxel/official.py) on spconv 2.3.8; each test that needs
one skips without it. The parameter counts below were read off those models.
"""

from __future__ import annotations

import os
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from methods.voxel.cylinder3d_model import Cylinder3D
from methods.voxel.input import (
    CartesianGrid,
    CylinderGrid,
    cartesian_voxels,
    cylinder_partition,
    inside_volume,
    voxel_features,
)
from methods.voxel.sparse import sparse_modules
from methods.voxel.twodpass_model import ScaleIndex, TwoDPassBaseline

# sum(p.numel() for p in model.parameters()) of the authors' models at their SemanticKITTI
# configurations (config/semantickitti.yaml; config/2DPASS-semantickitti.yaml with
# --baseline_only), 20 classes
CYLINDER3D_OFFICIAL_PARAMETERS = 55_853_366
TWODPASS_OFFICIAL_PARAMETERS = 1_933_460

KITTI_CYLINDER = CylinderGrid((480, 360, 32), (0.0, -np.pi, -4.0), (50.0, np.pi, 2.0))
KITTI_CARTESIAN = CartesianGrid(
    (1000, 1000, 60), (-50.0, -50.0, -4.0), (50.0, 50.0, 2.0), (2, 4, 8, 16)
)


def spconv_modules():
    return pytest.importorskip("spconv.pytorch", reason="spconv is not installed")


def checkout(env: str) -> Path:
    if not os.environ.get(env):
        pytest.skip(f"{env} is not set")
    return Path(os.environ[env])


def count(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def shapes(model: torch.nn.Module) -> dict[str, tuple[int, ...]]:
    return {k: tuple(v.shape) for k, v in model.state_dict().items()}


def test_parameter_counts_equal_the_authors():
    sp = sparse_modules("harness")  # the same parameters as on spconv (test_sparse_conv.py)
    assert count(Cylinder3D(sp)) == CYLINDER3D_OFFICIAL_PARAMETERS
    assert count(TwoDPassBaseline(sp)) == TWODPASS_OFFICIAL_PARAMETERS


def test_fewer_levels_and_narrower_blocks_shrink_cylinder3d():
    sp = sparse_modules("harness")
    small = Cylinder3D(sp, init_size=4, levels=2)
    # the point MLP (9 -> 64 -> 128 -> 256 -> 256 -> 16 with its BatchNorms) does not shrink
    encoder = 2 * 9 + (9 * 64 + 64) + 2 * 64 + (64 * 128 + 128) + 2 * 128 + (128 * 256 + 256)
    encoder += 2 * 256 + (256 * 256 + 256) + (256 * 16 + 16)
    assert count(small.cylinder_3d_generator) == encoder
    assert not hasattr(small.cylinder_3d_spconv_seg, "resBlock4")
    assert count(small) < count(Cylinder3D(sp)) / 100


def test_names_and_shapes_match_the_authors_one_to_one():
    from methods.voxel.official import (
        CYLINDER3D_CODE,
        TWODPASS_CODE,
        build_official_2dpass,
        build_official_cylinder3d,
    )

    sp = spconv_modules()
    pairs = [
        (Cylinder3D(sp), build_official_cylinder3d(checkout("HARNESS_OFFICIAL_CYLINDER3D"), sp).model,
         CYLINDER3D_OFFICIAL_PARAMETERS),
        (TwoDPassBaseline(sp), build_official_2dpass(checkout("HARNESS_OFFICIAL_2DPASS"), sp).model,
         TWODPASS_OFFICIAL_PARAMETERS),
    ]  # fmt: skip
    for ours, official, parameters in pairs:
        assert shapes(ours) == shapes(official)
        assert count(official) == parameters
    assert (CYLINDER3D_CODE.parameters, TWODPASS_CODE.parameters) == tuple(p for *_, p in pairs)


def real_frame(shared_data, radius: float):
    from harness.data.pandaset import read_scan

    scan = read_scan(shared_data / "pandaset-002", "002", "00")
    near = np.hypot(scan.points[:, 0], scan.points[:, 1]) < radius
    return scan.points[near].astype(np.float64), scan.intensity[near]


def random_state(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    """Weights and BatchNorm statistics far from the defaults, so every layer counts."""
    g = torch.Generator().manual_seed(0)
    state = {}
    for key, value in model.state_dict().items():
        if not value.is_floating_point():
            state[key] = value
        elif key.endswith("running_var"):
            state[key] = torch.rand(value.shape, generator=g, dtype=torch.float64) + 0.5
        else:
            state[key] = torch.randn(value.shape, generator=g, dtype=torch.float64) * 0.1
    return state


@pytest.fixture
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # spconv's CPU results differ with 2 threads
    yield
    torch.set_num_threads(threads)


def test_2dpass_forward_equals_the_authors_on_a_real_frame(shared_data, one_thread):
    from methods.voxel.official import build_official_2dpass

    sp = spconv_modules()
    official = build_official_2dpass(checkout("HARNESS_OFFICIAL_2DPASS"), sp).double().eval()
    xyz, intensity = real_frame(shared_data, radius=1000.0)
    keep = inside_volume(xyz, KITTI_CARTESIAN)
    xyz, intensity = xyz[keep], intensity[keep]
    scales = []
    for scale in (1, *KITTI_CARTESIAN.scales):
        v = cartesian_voxels(xyz, KITTI_CARTESIAN, scale)
        coords = np.concatenate([np.zeros((len(v.voxels), 1), np.int32), v.voxels], 1)
        scales.append(ScaleIndex(torch.from_numpy(coords), torch.from_numpy(v.point_voxel)))
    ours = TwoDPassBaseline(sp).double().eval()
    ours.load_state_dict(random_state(ours))
    official.model.load_state_dict(ours.state_dict())
    features = torch.from_numpy(voxel_features(xyz, intensity, KITTI_CARTESIAN)).double()
    with torch.no_grad():
        mine = ours(features, scales, 1)
        # the authors' model reads x, y, z, intensity and voxelises them again itself
        theirs = official(features, scales, 1)
    assert len(mine) > 50_000
    # our offsets to the voxel mean and corner are rounded to float32 (the pipeline's
    # features); the authors derive them in the model's float64: 1.5e-7 at most
    torch.testing.assert_close(mine, theirs, rtol=1e-6, atol=1e-6)


def test_cylinder3d_forward_equals_the_authors_on_a_real_frame(shared_data, one_thread):
    from methods.voxel.official import build_official_cylinder3d

    sp = spconv_modules()
    official = build_official_cylinder3d(checkout("HARNESS_OFFICIAL_CYLINDER3D"), sp).double()
    xyz, intensity = real_frame(shared_data, radius=20.0)  # the scan within 20 m: seconds
    part = cylinder_partition(xyz, intensity, KITTI_CYLINDER)
    coords = torch.from_numpy(np.c_[np.zeros(len(part.voxels), np.int32), part.voxels])
    ours = Cylinder3D(sp).double()
    ours.load_state_dict(random_state(ours))
    official.model.load_state_dict(ours.state_dict())
    # training mode: spconv's CPU convolution refuses a bias outside it (the classifier's)
    args = (torch.from_numpy(part.features).double(), torch.from_numpy(part.point_voxel), coords, 1)
    with torch.no_grad():
        mine, theirs = ours.train()(*args), official.train()(*args)
    assert len(mine) > 5_000
    torch.testing.assert_close(mine, theirs, rtol=1e-6, atol=1e-6)


def test_the_authors_cylinder3d_runs_on_the_harness_backend_as_ours_does():
    """The official adapter trains on a CPU: the authors' model on the harness's backend (no
    spconv needed at run time) gives our model's logits and gradients."""
    from methods.voxel.official import build_official_cylinder3d

    sp = sparse_modules("harness")
    changes = {"output_shape": [40, 30, 8], "init_size": 4, "out_fea_dim": 16}
    official = build_official_cylinder3d(checkout("HARNESS_OFFICIAL_CYLINDER3D"), sp, 5, changes)
    ours = Cylinder3D(sp, (40, 30, 8), classes=5, init_size=4, pooled=16).double()
    ours.load_state_dict(random_state(ours))
    official.double().model.load_state_dict(ours.state_dict())
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-30, 30, (3000, 3)) * [1, 1, 0.1]
    part = cylinder_partition(
        xyz, rng.random(3000), CylinderGrid((40, 30, 8), (0, -np.pi, -4), (50, np.pi, 2))
    )
    coords = torch.from_numpy(np.c_[np.zeros(len(part.voxels), np.int32), part.voxels])
    args = (torch.from_numpy(part.features).double(), torch.from_numpy(part.point_voxel), coords, 1)
    mine, theirs = ours.train()(*args), official.train()(*args)
    torch.testing.assert_close(mine, theirs, rtol=1e-9, atol=1e-9)
    mine.square().sum().backward()
    theirs.square().sum().backward()
    grads = dict(official.model.named_parameters())
    for name, parameter in ours.named_parameters():
        torch.testing.assert_close(parameter.grad, grads[name].grad, rtol=1e-8, atol=1e-9)


def spconv1_modules() -> SimpleNamespace:
    """The harness's backend with spconv 1.x's indice_key rule, written as its indiceConv
    loop (not as methods/voxel/keys.py does it): a SubMConv3d whose key is stored runs
    that map's K offsets with its own weights 0..K-1, whatever its kernel shape."""
    sp = sparse_modules("harness")

    class SubMConv3d(sp.SubMConv3d):
        def forward(self, input):
            cached = input.find_indice_pair(self.indice_key)
            if cached is None:  # stored in the input's dict, as spconv 1.x's one dict did
                output = super().forward(input)
                input.indice_dict[self.indice_key] = output.indice_dict[self.indice_key]
                return output
            maps = cached.kernel_map
            weights = self.weight.reshape(self.out_channels, -1, self.in_channels)
            out = input.features.new_zeros(len(input.features), self.out_channels)
            for k, (rows_in, rows_out) in enumerate(zip(maps.in_rows, maps.out_rows)):
                out = out.index_add(0, rows_out, input.features[rows_in] @ weights[:, k].T)
            if self.bias is not None:
                out = out + self.bias
            return input.replace_feature(out)

    return SimpleNamespace(**{**vars(sp), "SubMConv3d": SubMConv3d})


def small_cylinder_input(points: int = 3000):
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-30, 30, (points, 3)) * [1, 1, 0.1]
    part = cylinder_partition(
        xyz, rng.random(points), CylinderGrid((40, 30, 8), (0, -np.pi, -4), (50, np.pi, 2))
    )
    coords = torch.from_numpy(np.c_[np.zeros(len(part.voxels), np.int32), part.voxels])
    return (torch.from_numpy(part.features).double(), torch.from_numpy(part.point_voxel), coords, 1)


SMALL_OFFICIAL = {"output_shape": [40, 30, 8], "init_size": 4, "out_fea_dim": 16}


def test_shared_keys_compute_what_the_authors_model_computed_under_spconv1():
    """indice_keys=shared against the authors' model on spconv 1.x's rule (logits and
    gradients), and per-shape is another function."""
    from methods.voxel.official import build_official_cylinder3d

    official = build_official_cylinder3d(
        checkout("HARNESS_OFFICIAL_CYLINDER3D"), spconv1_modules(), 5, SMALL_OFFICIAL, None
    ).double()  # None: the authors' keys as written, under the namespace's own rule
    sp = sparse_modules("harness")
    models = {keys: Cylinder3D(sp, (40, 30, 8), classes=5, init_size=4, pooled=16,
                               indice_keys=keys).double() for keys in ("shared", "per-shape")}  # fmt: skip
    state = random_state(models["shared"])
    for model in (*models.values(), official.model):
        model.load_state_dict(state)
    args = small_cylinder_input()
    theirs = official.train()(*args)
    shared, per_shape = (models[k].train()(*args) for k in ("shared", "per-shape"))
    torch.testing.assert_close(shared, theirs, rtol=1e-9, atol=1e-9)
    assert (shared - per_shape).abs().max() > 1e-2  # the rule changes the function
    shared.square().sum().backward()
    theirs.square().sum().backward()
    grads = dict(official.model.named_parameters())
    for name, parameter in models["shared"].named_parameters():
        torch.testing.assert_close(parameter.grad, grads[name].grad, rtol=1e-8, atol=1e-9)


@pytest.mark.parametrize("indice_keys", ["shared", "per-shape"])
def test_both_key_rules_equal_the_authors_model_built_on_them_on_spconv(indice_keys, one_thread):
    """The authors' model on the backend the official adapter gets on CUDA (spconv, the
    harness's namespace of it: it crashed there) equals ours under each rule."""
    from methods.voxel.official import build_official_cylinder3d

    spconv_modules()
    sp = sparse_modules("spconv")
    official = build_official_cylinder3d(
        checkout("HARNESS_OFFICIAL_CYLINDER3D"), sp, 5, SMALL_OFFICIAL, indice_keys
    ).double()
    ours = Cylinder3D(sp, (40, 30, 8), classes=5, init_size=4, pooled=16, indice_keys=indice_keys)
    ours.double().load_state_dict(random_state(ours))
    official.model.load_state_dict(ours.state_dict())
    reference = Cylinder3D(sparse_modules("harness"), (40, 30, 8), classes=5, init_size=4,
                           pooled=16, indice_keys=indice_keys).double()  # fmt: skip
    reference.load_state_dict(ours.state_dict())
    args = small_cylinder_input()
    with torch.no_grad():
        mine, theirs, exact = (m.train()(*args) for m in (ours, official, reference))
    torch.testing.assert_close(mine, theirs, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(mine, exact, rtol=1e-9, atol=1e-9)


def test_shared_recon_gates_all_run_along_the_first_kernel():
    """Under spconv 1.x's rule the reconstruction block's 1x3x1 and 1x1x3 gates run the
    3x1x1 offsets (its first layer's) with their own 3 weights each: each gate equals a
    plain 3x1x1 convolution holding those weights."""
    from methods.voxel.cylinder3d_model import ReconBlock
    from methods.voxel.keys import keyed_modules

    sp = sparse_modules("harness")
    block = ReconBlock(keyed_modules(sp, "shared"), 3, "recon").double().eval()
    state = random_state(block)
    block.load_state_dict(state)
    rng = np.random.default_rng(2)
    sites = np.unique(rng.integers(0, 6, (120, 3)), axis=0)
    coords = torch.from_numpy(np.c_[np.zeros(len(sites), np.int32), sites]).int()
    x = sp.SparseConvTensor(torch.randn(len(sites), 3, dtype=torch.float64), coords, [6, 6, 6], 1)
    gate = 0
    for conv, norm in (("conv1", "bn0"), ("conv1_2", "bn0_2"), ("conv1_3", "bn0_3")):
        plain = sp.SubMConv3d(3, 3, (3, 1, 1), padding=(1, 0, 0), bias=False).double()
        plain.weight.data = state[f"{conv}.weight"].reshape(3, 3, 1, 1, 3)
        features = plain(x).features
        mean, var = state[f"{norm}.running_mean"], state[f"{norm}.running_var"]
        normed = (features - mean) / torch.sqrt(var + 1e-5) * state[f"{norm}.weight"] + state[
            f"{norm}.bias"
        ]
        gate = gate + torch.sigmoid(normed)
    with torch.no_grad():
        torch.testing.assert_close(block(x).features, gate * x.features, rtol=1e-12, atol=1e-12)
