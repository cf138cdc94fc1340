"""The harness's sparse convolutions (methods/voxel/sparse/) against dense torch convolutions of
the densified input, read at the output sites, in float64: outputs and the gradients of
the input and the weight. Where spconv is installed, against spconv's single-threaded
forward, and one state_dict under both backends."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from harness.compiled import GENERIC_KERNELS
from methods.voxel.sparse import BACKENDS, convolution, default_backend, sparse_modules
from methods.voxel.sparse import kernel_map as kernel_map_module
from methods.voxel.sparse.kernel_map import strided_map, submanifold_map, transposed_map

harness = sparse_modules("harness")
SHAPE = (7, 9, 6)
TOLERANCE = 1e-9


def _sites(seed: int, shape=SHAPE, batch: int = 2, fraction: float = 0.25) -> torch.Tensor:
    """Random active sites, different in each sample; rows in a shuffled order so that
    nothing relies on sorted input."""
    generator = torch.Generator().manual_seed(seed)
    occupied = torch.rand(batch, *shape, generator=generator) < fraction
    sites = occupied.nonzero().to(torch.int32)
    return sites[torch.randperm(len(sites), generator=generator)].contiguous()


def _densify(features: torch.Tensor, sites: torch.Tensor, batch: int, shape) -> torch.Tensor:
    grid = features.new_zeros(batch, *shape, features.shape[1])
    rows = sites.long()
    grid = grid.index_put((rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3]), features)
    return grid.permute(0, 4, 1, 2, 3)


def _read(dense: torch.Tensor, sites: torch.Tensor) -> torch.Tensor:
    rows = sites.long()
    return dense.permute(0, 2, 3, 4, 1)[rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3]]


def _relative(value: torch.Tensor, reference: torch.Tensor) -> float:
    return ((value - reference).abs().max() / reference.abs().max().clamp(min=1e-300)).item()


def _random_input(seed: int, channels: int = 3, shape=SHAPE, fraction: float = 0.25):
    sites = _sites(seed, shape, fraction=fraction)
    generator = torch.Generator().manual_seed(seed + 1)
    features = torch.randn(len(sites), channels, generator=generator, dtype=torch.float64)
    return features.requires_grad_(), sites


def _compare_with_dense(layer, features, sites, shape, dense_conv, inputs=None):
    """Our layer and dense_conv(dense input, weight, bias) read at our output sites:
    outputs and gradients of a random linear loss. Returns the output tensor."""
    layer = layer.double()
    x = inputs if inputs is not None else harness.SparseConvTensor(features, sites, shape, 2)
    out = layer(x)
    reference = _read(
        dense_conv(_densify(features, sites, 2, shape), layer.weight, layer.bias), out.indices
    )
    assert out.features.shape == reference.shape
    assert _relative(out.features, reference) <= TOLERANCE
    probe = torch.randn(
        out.features.shape, generator=torch.Generator().manual_seed(5), dtype=torch.float64
    )
    ours = torch.autograd.grad((out.features * probe).sum(), (features, layer.weight))
    dense = torch.autograd.grad((reference * probe).sum(), (features, layer.weight))
    for our_grad, dense_grad in zip(ours, dense):
        assert _relative(our_grad, dense_grad) <= TOLERANCE
    return out


def _as_conv3d(weight: torch.Tensor) -> torch.Tensor:
    return weight.permute(0, 4, 1, 2, 3)  # spconv's [out, k0, k1, k2, in] -> torch's


def _as_conv_transpose3d(weight: torch.Tensor) -> torch.Tensor:
    return weight.permute(4, 0, 1, 2, 3)


def _reached(sites, shape, kernel, stride, padding, dilation) -> int:
    """How many output sites a dense convolution of the occupancy reaches."""
    occupancy = _densify(torch.ones(len(sites), 1, dtype=torch.float64), sites, 2, shape)
    ones = torch.ones(1, 1, *kernel, dtype=torch.float64)
    return int(
        (F.conv3d(occupancy, ones, stride=stride, padding=padding, dilation=dilation) > 0).sum()
    )


@pytest.mark.parametrize(
    ("kernel", "dilation"), [(3, 1), ((1, 3, 3), 1), ((3, 1, 3), 1), ((3, 3, 1), 1), (3, 2), (5, 1)]
)
def test_submanifold_equals_dense_conv3d_at_the_input_sites(kernel, dilation):
    features, sites = _random_input(seed=11)
    layer = harness.SubMConv3d(3, 4, kernel, padding=0, dilation=dilation)
    size = (kernel,) * 3 if isinstance(kernel, int) else kernel
    centred = [dilation * (k // 2) for k in size]  # spconv centres the kernel: padding is ignored
    out = _compare_with_dense(
        layer, features, sites, SHAPE,
        lambda dense, w, b: F.conv3d(dense, _as_conv3d(w), b, padding=centred, dilation=dilation),
    )  # fmt: skip
    assert torch.equal(out.indices, sites) and out.spatial_shape == list(SHAPE)


@pytest.mark.parametrize(
    ("kernel", "stride", "padding", "dilation"),
    [
        (3, 2, 1, 1),
        (3, (2, 2, 1), 1, 1),  # Cylinder3D's height-keeping downsampling
        ((3, 1, 3), (2, 2, 1), (1, 0, 1), 1),
        ((1, 3, 3), 1, (0, 1, 1), 1),
        (2, 2, 0, 1),
        (3, 3, 2, 1),
        (3, 1, 2, 2),
        (3, 2, 0, 1),
    ],
)
def test_strided_equals_dense_conv3d_and_reaches_every_output_site(
    kernel, stride, padding, dilation
):
    features, sites = _random_input(seed=12)
    layer = harness.SparseConv3d(3, 4, kernel, stride=stride, padding=padding, dilation=dilation)
    out = _compare_with_dense(
        layer, features, sites, SHAPE,
        lambda dense, w, b: F.conv3d(dense, _as_conv3d(w), b, stride=stride, padding=padding, dilation=dilation),
    )  # fmt: skip
    k, s, p, d = (layer.kernel_size, layer.stride, layer.padding, layer.dilation)
    assert len(out.indices) == _reached(sites, SHAPE, k, s, p, d)
    assert len(torch.unique(out.indices, dim=0)) == len(out.indices)
    expected = [
        (n + 2 * pp - dd * (kk - 1) - 1) // ss + 1 for n, kk, ss, pp, dd in zip(SHAPE, k, s, p, d)
    ]
    assert out.spatial_shape == expected


@pytest.mark.parametrize(
    ("kernel", "stride", "padding"),
    [(3, 2, 1), (2, 2, 0), ((3, 1, 3), (2, 2, 1), (1, 0, 1)), (3, 1, 1)],
)
def test_transposed_equals_dense_conv_transpose3d(kernel, stride, padding):
    features, sites = _random_input(seed=13)
    layer = harness.SparseConvTranspose3d(3, 4, kernel, stride=stride, padding=padding)
    out = _compare_with_dense(
        layer, features, sites, SHAPE,
        lambda dense, w, b: F.conv_transpose3d(dense, _as_conv_transpose3d(w), b, stride=stride, padding=padding),
    )  # fmt: skip
    k, s, p = layer.kernel_size, layer.stride, layer.padding
    assert out.spatial_shape == [
        (n - 1) * ss - 2 * pp + kk for n, kk, ss, pp in zip(SHAPE, k, s, p)
    ]
    ones = torch.ones(1, 1, *k, dtype=torch.float64)  # reached: some i * s - p + k lands on o
    occupancy = _densify(torch.ones(len(sites), 1, dtype=torch.float64), sites, 2, SHAPE)
    reached = F.conv_transpose3d(occupancy, ones, stride=s, padding=p) > 0
    assert len(out.indices) == int(reached.sum())


@pytest.mark.parametrize(("kernel", "stride", "padding"), [(3, 2, 1), (3, (2, 2, 1), 1), (2, 2, 0)])
def test_inverse_returns_to_the_paired_input_sites_and_equals_conv_transpose3d(
    kernel, stride, padding
):
    features, sites = _random_input(seed=14)
    down = harness.SparseConv3d(
        3, 5, kernel, stride=stride, padding=padding, indice_key="down"
    ).double()
    low = down(harness.SparseConvTensor(features, sites, SHAPE, 2))
    low_features = low.features.detach().requires_grad_()
    inverse = harness.SparseInverseConv3d(5, 4, kernel, indice_key="down")
    low_input = low.replace_feature(low_features)

    # the inverse is the transposed convolution grown back to the paired input's shape
    k, s, p = down.kernel_size, down.stride, down.padding
    grown = [
        n - ((m - 1) * ss - 2 * pp + kk)
        for n, m, kk, ss, pp in zip(SHAPE, low.spatial_shape, k, s, p)
    ]

    def dense_inverse(dense, weight, bias):
        return F.conv_transpose3d(
            dense, _as_conv_transpose3d(weight), bias, stride=s, padding=p, output_padding=grown
        )

    out = _compare_with_dense(
        inverse, low_features, low.indices, low.spatial_shape, dense_inverse, inputs=low_input
    )
    assert torch.equal(out.indices, sites) and out.spatial_shape == list(SHAPE)


@pytest.mark.parametrize(
    ("kind", "options"),
    [
        ("SubMConv3d", dict(kernel_size=3)),
        ("SparseConv3d", dict(kernel_size=3, stride=2, padding=1)),
    ],
)
def test_float32_products_of_many_rows_equal_float64_dense_for_any_thread_count(kind, options):
    """Products of many float32 rows go through oneDNN (convolution._rows_mm): against the
    float64 dense convolution to float32 accuracy, and bitwise the same on 1 and 2 threads."""
    shape = (48, 48, 12)
    features, sites = _random_input(seed=31, channels=32, shape=shape, fraction=0.5)
    layer = getattr(harness, kind)(32, 32, bias=False, **options)
    kernel_map, _ = layer._kernel_map(harness.SparseConvTensor(features, sites, shape, 2))
    fewest = min(map(len, kernel_map.in_rows))
    assert fewest * 32 * 32 >= convolution._ONEDNN_WORK  # every offset takes oneDNN
    dense = F.conv3d(_densify(features, sites, 2, shape), _as_conv3d(layer.weight.double()),
                     stride=layer.stride, padding=(1, 1, 1))  # fmt: skip
    single = features.detach().float().requires_grad_()
    threads = torch.get_num_threads()
    runs = []
    try:
        for count in (1, 2):
            torch.set_num_threads(count)
            out = layer(harness.SparseConvTensor(single, sites, shape, 2))
            (grad,) = torch.autograd.grad(out.features.sum(), single)
            runs.append((out, grad))
    finally:
        torch.set_num_threads(threads)
    (out, grad), (again, grad_again) = runs
    assert torch.equal(out.features, again.features) and torch.equal(grad, grad_again)
    assert _relative(out.features.double(), _read(dense, out.indices)) <= 1e-5
    (dense_grad,) = torch.autograd.grad(_read(dense, out.indices).sum(), features)
    assert _relative(grad.double(), dense_grad) <= 1e-5


def test_a_batch_keeps_its_samples_apart():
    """Two samples with one site each at the same coordinates: no mixing across batch."""
    sites = torch.tensor([[0, 3, 3, 3], [1, 3, 3, 4]], dtype=torch.int32)
    features = torch.tensor([[1.0], [10.0]], dtype=torch.float64)
    layer = harness.SubMConv3d(1, 1, 3, bias=False).double()
    with torch.no_grad():
        layer.weight.fill_(1.0)
    out = layer(harness.SparseConvTensor(features, sites, SHAPE, 2))
    assert out.features.flatten().tolist() == [1.0, 10.0]  # neighbours across samples not summed


def test_dense_places_each_row_at_its_site():
    features, sites = _random_input(seed=23)
    dense = harness.SparseConvTensor(features, sites, SHAPE, 2).dense()
    assert dense.shape == (2, 3, *SHAPE)
    for row, (b, d0, d1, d2) in zip(features.tolist(), sites.tolist()):
        assert dense[b, :, d0, d1, d2].tolist() == row
    assert dense.count_nonzero() == features.count_nonzero()  # nothing anywhere else
    with pytest.raises(ValueError, match="replace_feature"):  # as spconv 2
        harness.SparseConvTensor(features, sites, SHAPE, 2).features = features


def test_empty_input_gives_empty_outputs_and_zero_gradients():
    sites = torch.zeros(0, 4, dtype=torch.int32)
    features = torch.zeros(0, 3, dtype=torch.float64, requires_grad=True)
    x = harness.SparseConvTensor(features, sites, SHAPE, 2)
    for layer in (
        harness.SubMConv3d(3, 4, 3),
        harness.SparseConv3d(3, 4, 3, stride=2, padding=1, indice_key="d"),
        harness.SparseConvTranspose3d(3, 4, 3, stride=2),
    ):
        out = layer.double()(x)
        assert out.features.shape == (0, 4) and out.indices.shape == (0, 4)
        out.features.sum().backward()
        assert torch.equal(layer.weight.grad, torch.zeros_like(layer.weight))
    assert harness.SparseInverseConv3d(4, 2, 3, indice_key="d").double()(
        harness.SparseConv3d(3, 4, 3, stride=2, padding=1, indice_key="d").double()(x)
    ).features.shape == (0, 2)


def test_a_single_element_kernel_reads_the_weight_as_spconv_does():
    """spconv's 1x1x1 path multiplies by weight.view(in, out), the [out, 1, 1, 1, in]
    parameter's memory as an (in x out) matrix (checked against spconv below)."""
    features, sites = _random_input(seed=15)
    layer = harness.SubMConv3d(3, 2, 1).double()
    out = layer(harness.SparseConvTensor(features, sites, SHAPE, 2))
    flat = layer.weight.detach().flatten().tolist()  # memory order: out-major, then in
    by_hand = [
        [sum(row[c] * flat[c * 2 + o] for c in range(3)) + layer.bias[o].item() for o in range(2)]
        for row in features.tolist()
    ]
    assert _relative(out.features, torch.tensor(by_hand, dtype=torch.float64)) <= TOLERANCE


def test_layers_sharing_a_key_follow_spconvs_rules():
    features, sites = _random_input(seed=16)
    x = harness.SparseConvTensor(features.detach(), sites, SHAPE, 2)
    first = harness.SubMConv3d(3, 3, 3, indice_key="a").double()(x)
    again = harness.SubMConv3d(3, 3, 3, indice_key="a").double()(first)
    assert torch.equal(again.indices, sites)
    wide = harness.SparseConvTensor(features.detach(), sites.long(), SHAPE, 2)  # int64 sites
    harness.SubMConv3d(3, 3, 3, indice_key="a").double()(
        harness.SubMConv3d(3, 3, 3, indice_key="a").double()(wide)
    )
    with pytest.raises(ValueError, match="kernel"):
        harness.SubMConv3d(3, 3, (1, 3, 3), indice_key="a").double()(first)
    with pytest.raises(ValueError, match="only submanifold"):
        harness.SparseConv3d(3, 3, 3, indice_key="a").double()(first)
    with pytest.raises(KeyError, match="indice_key 'b'"):
        harness.SparseInverseConv3d(3, 3, 3, indice_key="b").double()(first)
    with pytest.raises(ValueError, match="regular one"):
        harness.SparseInverseConv3d(3, 3, 3, indice_key="a").double()(first)


def test_no_offset_adds_twice_into_one_row():
    """What makes the scatter deterministic on any device (atomics included): within one
    kernel offset no output row, and no input row, appears twice."""
    _, sites = _random_input(seed=20, fraction=0.5)
    maps = [
        submanifold_map(sites, SHAPE, (3, 3, 3), (1, 1, 1)),
        strided_map(sites, SHAPE, (3, 3, 3), (2, 2, 1), (1, 1, 1), (1, 1, 1)),
        transposed_map(sites, SHAPE, (2, 3, 3), (2, 2, 2), (0, 1, 1)),
    ]
    maps.append(maps[1].reversed(sites, SHAPE))
    for kernel_map in maps:
        assert sum(map(len, kernel_map.in_rows)) > 2 * len(sites)  # neighbours were found
        for in_rows, out_rows in zip(kernel_map.in_rows, kernel_map.out_rows):
            assert len(torch.unique(in_rows)) == len(in_rows)
            assert len(torch.unique(out_rows)) == len(out_rows)


def _fast_and_generic(monkeypatch, dtype):
    """Outputs and input and weight gradients of a submanifold, a strided, an inverse and
    a 1x1x1 layer, on the CPU path and on the generic one (HARNESS_GENERIC_KERNELS=1)."""
    features, sites = _random_input(seed=33, channels=16, shape=(12, 12, 8), fraction=0.4)
    torch.manual_seed(34)
    net = harness.SparseSequential(
        harness.SubMConv3d(16, 24, 3, indice_key="s"),
        harness.SparseConv3d(24, 24, 3, stride=2, padding=1, indice_key="down"),
        harness.SparseInverseConv3d(24, 16, 3, indice_key="down"),
        harness.SubMConv3d(16, 8, 1),
    ).to(dtype)
    runs = []
    for generic in ("0", "1"):
        monkeypatch.setenv(GENERIC_KERNELS, generic)
        x = features.detach().to(dtype).requires_grad_()
        out = net(harness.SparseConvTensor(x, sites, (12, 12, 8), 2)).features
        probe = torch.randn(out.shape, generator=torch.Generator().manual_seed(35)).to(dtype)
        grads = torch.autograd.grad((out * probe).sum(), [x, *net.parameters()])
        runs.append([out, *grads])
    return runs


def test_the_cpu_path_equals_the_generic_one_bitwise_in_float64(monkeypatch):
    """The compiled scatter (methods/shared/rows.py) adds the same rows in the same order
    as index_add_, and float64 products are torch's on both paths: equal to the bit."""
    fast, generic = _fast_and_generic(monkeypatch, torch.float64)
    assert all(torch.equal(a, b) for a, b in zip(fast, generic))


def test_the_cpu_path_equals_the_generic_one_in_float32(monkeypatch):
    """float32 products through oneDNN on the CPU path, torch.mm on the generic one."""
    fast, generic = _fast_and_generic(monkeypatch, torch.float32)
    assert all(_relative(a, b) <= 1e-5 for a, b in zip(fast, generic))


@pytest.mark.parametrize(("kernel", "dilation"), [((3, 3, 3), (1, 1, 1)), ((3, 1, 5), (2, 1, 1))])
def test_the_merge_the_dense_table_and_the_binary_search_find_the_same_neighbours(
    monkeypatch, kernel, dilation
):
    """On a CPU neighbours are found by a compiled merge; on the generic path small grids
    look them up in a dense table, large ones by binary search."""
    _, sites = _random_input(seed=21, fraction=0.4)
    merged = submanifold_map(sites, SHAPE, kernel, dilation)
    monkeypatch.setenv(GENERIC_KERNELS, "1")
    dense = submanifold_map(sites, SHAPE, kernel, dilation)
    monkeypatch.setattr(kernel_map_module, "_DENSE_CELLS", 0)
    searched = submanifold_map(sites, SHAPE, kernel, dilation)
    assert sum(map(len, dense.in_rows)) > 3 * len(sites)  # neighbours were found
    for other in (merged, searched):
        for ours, theirs in [(dense.in_rows, other.in_rows), (dense.out_rows, other.out_rows)]:
            assert all(torch.equal(a, b) for a, b in zip(ours, theirs, strict=True))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_on_cuda_equal_to_the_cpu_and_bitwise_repeatable():
    features, sites = _random_input(seed=21, channels=16, fraction=0.5)
    results = []
    for device in ("cpu", "cuda", "cuda"):
        torch.manual_seed(22)
        subm = harness.SubMConv3d(16, 16, 3, indice_key="s").double().to(device)
        down = (
            harness.SparseConv3d(16, 8, 3, stride=2, padding=1, indice_key="d").double().to(device)
        )
        up = harness.SparseInverseConv3d(8, 4, 3, indice_key="d").double().to(device)
        inputs = features.detach().to(device).requires_grad_()
        x = harness.SparseConvTensor(inputs, sites.to(device), SHAPE, 2)
        out = up(down(subm(x))).features
        (out * torch.arange(out.numel(), device=device).reshape(out.shape)).sum().backward()
        results.append([out.detach(), inputs.grad, subm.weight.grad, down.weight.grad])
    cpu, cuda, again = results
    for on_cpu, on_cuda, repeated in zip(cpu, cuda, again):
        assert _relative(on_cuda.cpu(), on_cpu) <= TOLERANCE
        assert torch.equal(on_cuda, repeated)
    # under the engine's autocast (float16 on CUDA) the backend computes in float32
    layer = harness.SubMConv3d(16, 16, 3).cuda()
    x = harness.SparseConvTensor(features.detach().float().cuda(), sites.cuda(), SHAPE, 2)
    plain = layer(x).features
    with torch.autocast(device_type="cuda", dtype=torch.float16):
        autocast = layer(x).features
    assert autocast.dtype == torch.float32 and torch.equal(autocast, plain)


def test_a_sparse_sequence_maps_the_features_through_dense_layers():
    features, sites = _random_input(seed=24)
    conv = harness.SubMConv3d(3, 4, 3).double()
    norm = torch.nn.BatchNorm1d(4).double()
    sequence = harness.SparseSequential(conv, norm, torch.nn.ReLU())
    out = sequence(harness.SparseConvTensor(features, sites, SHAPE, 2))
    by_hand = torch.relu(norm(conv(harness.SparseConvTensor(features, sites, SHAPE, 2)).features))
    assert torch.equal(out.features, by_hand) and torch.equal(out.indices, sites)
    assert list(sequence.state_dict())[:3] == ["0.weight", "0.bias", "1.weight"]
    empty = harness.SparseConvTensor(torch.zeros(0, 3, dtype=torch.float64), sites[:0], SHAPE, 2)
    assert sequence(empty).features.shape == (0, 4)  # BatchNorm1d skipped, as spconv does


def test_the_backend_switch():
    assert BACKENDS == ("harness", "spconv")
    assert default_backend("cpu") == "harness"
    with pytest.raises(ValueError, match="unknown sparse backend 'minkowski'"):
        sparse_modules("minkowski")


# --- spconv, where installed ---------------------------------------------------------


@pytest.fixture
def spconv():
    pytest.importorskip("spconv.pytorch")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # spconv's CPU forward is exact single-threaded only
    yield sparse_modules("spconv")
    torch.set_num_threads(threads)


def _by_site(tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Rows sorted by site: spconv orders its outputs by its hash table."""
    rows = tensor.indices.long()
    key = ((rows[:, 0] * 1000 + rows[:, 1]) * 1000 + rows[:, 2]) * 1000 + rows[:, 3]
    order = torch.argsort(key)
    return tensor.indices[order], tensor.features[order]


SPCONV_CASES = [
    ("SubMConv3d", dict(kernel_size=3)),
    ("SubMConv3d", dict(kernel_size=(3, 1, 3), padding=(1, 0, 1))),
    ("SubMConv3d", dict(kernel_size=1)),
    ("SubMConv3d", dict(kernel_size=3, dilation=2)),
    ("SparseConv3d", dict(kernel_size=3, padding=2, dilation=2)),
    ("SparseConv3d", dict(kernel_size=3, stride=2, padding=1)),
    ("SparseConv3d", dict(kernel_size=3, stride=(2, 2, 1), padding=1)),
    ("SparseConv3d", dict(kernel_size=2, stride=2)),
    ("SparseConv3d", dict(kernel_size=1)),
    ("SparseConvTranspose3d", dict(kernel_size=3, stride=2, padding=1)),
    ("SparseConvTranspose3d", dict(kernel_size=2, stride=2)),
]


@pytest.mark.parametrize("mode", ["train", "eval"])
@pytest.mark.parametrize(("kind", "options"), SPCONV_CASES)
def test_forward_equals_spconv_single_threaded(spconv, kind, options, mode):
    """With a bias: in eval mode spconv 2.3.8's CPU build refuses to fuse one ("cpu don't
    support act and bias"); the namespace's layers add it after the product."""
    features, sites = _random_input(seed=17, channels=8)
    features = features.detach().float()
    ours = getattr(harness, kind)(8, 6, **options).train(mode == "train")
    theirs = getattr(spconv, kind)(8, 6, **options).train(mode == "train")
    theirs.load_state_dict(ours.state_dict())
    out = ours(harness.SparseConvTensor(features, sites, SHAPE, 2))
    reference = theirs(spconv.SparseConvTensor(features, sites, list(SHAPE), 2))
    assert out.spatial_shape == list(reference.spatial_shape)
    our_sites, our_features = _by_site(out)
    their_sites, their_features = _by_site(reference)
    assert torch.equal(our_sites, their_sites.to(torch.int32))
    assert _relative(our_features, their_features) <= 1e-5


def test_spconv_is_given_contiguous_indices(spconv):
    """Column-major indices (what `nonzero().int()` returned here) are read as row-major
    by spconv itself; through the namespace it gets them contiguous."""
    features, sites = _random_input(seed=25, channels=3)
    features = features.detach().float()
    column_major = sites.T.contiguous().T
    assert not column_major.is_contiguous()
    ours = harness.SubMConv3d(3, 2, 3)
    theirs = spconv.SubMConv3d(3, 2, 3)
    theirs.load_state_dict(ours.state_dict())
    out = theirs(spconv.SparseConvTensor(features, column_major, list(SHAPE), 2))
    reference = ours(harness.SparseConvTensor(features, column_major, SHAPE, 2))
    assert _relative(_by_site(out)[1], _by_site(reference)[1]) <= 1e-5


def _tiny_net(modules):
    """Submanifold, strided down, inverse up and a 1x1x1 head sharing the first layer's
    key (2DPASS does so: spconv's 1x1x1 path never reads a key), BatchNorm and ReLUs."""
    return modules.SparseSequential(
        modules.SubMConv3d(4, 8, 3, bias=False, indice_key="s"),
        torch.nn.BatchNorm1d(8),
        torch.nn.LeakyReLU(0.1),
        modules.SparseConv3d(8, 8, 3, stride=(2, 2, 1), padding=1, indice_key="down"),
        torch.nn.ReLU(),
        modules.SparseInverseConv3d(8, 8, 3, indice_key="down", bias=False),
        torch.nn.ReLU(),
        modules.SubMConv3d(8, 5, 1, indice_key="s"),
    )


def _logits(net, modules, features, sites):
    return net(modules.SparseConvTensor(features, sites, list(SHAPE), 2))


def test_one_state_dict_gives_the_same_logits_under_both_backends(spconv):
    features, sites = _random_input(seed=18, channels=4)
    features = features.detach().float()
    torch.manual_seed(19)
    ours = _tiny_net(harness)
    theirs = _tiny_net(spconv)
    assert {k: v.shape for k, v in ours.state_dict().items()} == {
        k: v.shape for k, v in theirs.state_dict().items()
    }
    theirs.load_state_dict(ours.state_dict())
    ours_logits = _logits(ours, harness, features, sites)
    their_logits = _logits(theirs, spconv, features, sites)
    assert torch.equal(ours_logits.indices, sites) and torch.equal(their_logits.indices, sites)
    assert _relative(ours_logits.features, their_logits.features) <= 1e-5
    # and back: spconv's own initialisation loaded into ours
    spconv_born = _tiny_net(spconv)
    ours.load_state_dict(spconv_born.state_dict())
    assert (
        _relative(
            _logits(ours, harness, features, sites).features,
            _logits(spconv_born, spconv, features, sites).features,
        )
        <= 1e-5
    )


@pytest.mark.parametrize(
    "site", [[0, 0, 0, -1], [0, 4, 0, 0], [1, 0, 0, 0], [-1, 0, 0, 0]], ids=str
)
def test_a_site_outside_the_grid_or_the_batch_is_refused(site):
    """A batch of 1 in a 4 x 4 x 4 grid: every site must lie in it (the kernel map would
    otherwise pair sites across the grid's edge)."""
    from methods.voxel.sparse import check_sites

    indices = torch.tensor([[0, 0, 0, 0], site], dtype=torch.int32)
    with pytest.raises(ValueError, match="outside batch 1 x spatial_shape"):
        check_sites(indices, [4, 4, 4], 1)
