import numpy as np
import pytest
import torch
from torch import nn

from harness.data.batch import collate
from harness.data.preprocess import preprocess
from harness.data.splits import load_split
from harness.train.method import get_method, known_methods, resolve_config
from methods.waffleiron.layers import DropPath, back_project, plane_index, project
from methods.waffleiron.segmenter import count_parameters

from .conftest import small_toy_config  # noqa: F401


# Official parameter counts (SPEC section 4).
@pytest.mark.parametrize(
    "method, split, overrides, expected",
    [
        ("3pnet", "kitti_small", [], 7_142_695),
        ("3pnet", "pandaset_small", [], 7_141_410),
        ("3pnet", "kitti_small", ["model.depth=5"], 898_855),
        ("waffleiron", "kitti_small", [], 6_840_615),
        ("waffleandrange", "kitti_small", [], 6_840_615),
        ("waffleandrange", "kitti_small", ["model.depth=4"], 758_055),
    ],
)
def test_parameter_counts_equal_the_official_ones(method, split, overrides, expected):
    m, s = get_method(method), load_split(split)
    model = m.build_model(resolve_config(m, s, overrides), s)
    assert count_parameters(model) == expected


def test_registry():
    assert known_methods() == [
        "2dpass", "2dpass-official", "3pnet", "3pnet-official", "cenet", "cenet-official",
        "cylinder3d", "cylinder3d-official", "external", "frnet", "frnet-official", "waffleandrange",
        "waffleandrange-official", "waffleiron", "waffleiron-official",
    ]  # fmt: skip


def test_projection_is_the_mean_per_cell():
    torch.manual_seed(0)
    tokens = torch.randn(2, 3, 7)
    cells = torch.tensor([[0, 0, 5, 3, 5, 5, 1], [2, 2, 2, 0, 0, 1, 1]])
    occupied = torch.tensor([[1, 1, 1, 1, 1, 1, 0], [1, 1, 1, 1, 1, 0, 0]], dtype=torch.float32)
    plane = plane_index(cells, occupied, (2, 3))
    grid = project(tokens.transpose(1, 2).reshape(14, 3), plane).view(2, 6, 3)
    for b in range(2):
        for cell in range(6):
            members = [i for i in range(7) if cells[b, i] == cell and occupied[b, i] == 1]
            expected = tokens[b][:, members].mean(dim=1) if members else torch.zeros(3)
            torch.testing.assert_close(grid[b, cell], expected)
            assert plane.filled[b * 6 + cell, 0] == (1.0 if members else 0.0)
    back = back_project(grid.view(12, 3), plane).view(2, 7, 3)
    torch.testing.assert_close(back[0, 2], grid[0, 5])
    torch.testing.assert_close(back[1, 3], grid[1, 0])


def _toy_batch(method_name, toy_root, frames=(0, 1), overrides=()):
    from harness.data import semantickitti

    split = load_split("toy")
    method = get_method(method_name)
    config = resolve_config(method, split, list(overrides))
    pp = method.preprocess_config(config, split)
    samples = [preprocess(semantickitti.read_scan(toy_root, "00", f), pp) for f in frames]
    return method, split, config, samples


@pytest.mark.parametrize("name", ["3pnet", "waffleiron", "waffleandrange"])
def test_forward_backward_on_cpu(name, toy_root):
    method, split, config, samples = _toy_batch(name, toy_root)
    model = method.build_model(config, split)
    batch = collate(samples)
    logits = model(batch.features, batch.cells, batch.occupied, batch.neighbors)
    assert logits.shape == (2, 19, batch.features.shape[2])
    logits.sum().backward()
    grads = [p.grad for p in model.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)


def test_padding_does_not_change_real_points_in_eval(toy_root):
    method, split, config, samples = _toy_batch("3pnet", toy_root)
    small, large = sorted(samples, key=len)
    torch.manual_seed(0)
    model = method.build_model(config, split).eval()
    alone = collate([small])
    padded = collate([small, large])
    with torch.no_grad():
        a = model(alone.features, alone.cells, alone.occupied, alone.neighbors)
        b = model(padded.features, padded.cells, padded.occupied, padded.neighbors)
    torch.testing.assert_close(a[0], b[0, :, : len(small)], rtol=1e-4, atol=1e-4)


def _outputs(model, batch):
    with torch.no_grad():
        return model(batch.features, batch.cells, batch.occupied, batch.neighbors)


def test_layer_skip_only_acts_from_the_second_plane_cycle(toy_root):
    for depth, differs in ((5, False), (7, True)):
        _, split, _, samples = _toy_batch("3pnet", toy_root, (0,))
        batch = collate(samples)
        method = get_method("3pnet")
        models = []
        for skip in ("true", "false"):
            config = resolve_config(
                method, split, [f"model.depth={depth}", f"model.layer_skip={skip}"]
            )
            torch.manual_seed(0)
            models.append(method.build_model(config, split).eval())
        same = torch.allclose(_outputs(models[0], batch), _outputs(models[1], batch))
        assert same != differs, depth


def test_3pnet_without_gate_and_skip_has_waffleiron_names_and_shapes():
    split = load_split("kitti_small")
    ablated = get_method("3pnet")
    config = resolve_config(
        ablated, split,
        ["model.gate=false", "model.layer_skip=false", "model.head_skip=false", "model.planes=xy,xz,yz", "model.depth=48"],
    )  # fmt: skip
    ours = {k: v.shape for k, v in ablated.build_model(config, split).state_dict().items()}
    wi = get_method("waffleiron")
    theirs = {
        k: v.shape for k, v in wi.build_model(resolve_config(wi, split), split).state_dict().items()
    }
    assert ours == theirs
    assert theirs["waffleiron.spatial_mix.0.scale.weight"] == (256, 1, 1)
    assert theirs["waffleiron.spatial_mix.47.ffn.2.weight"] == (256, 1, 3, 3)
    assert theirs["embed.conv2.4.weight"] == (256, 256, 1, 1)
    assert theirs["classif.weight"] == (19, 256, 1)
    tp = get_method("3pnet")
    names = tp.build_model(resolve_config(tp, split, ["model.depth=5"]), split).state_dict()
    assert names["waffleiron.spatial_mix.4.att.0.weight"].shape == (256, 1, 1)
    assert "waffleiron.spatial_mix.4.att.1.running_var" in names


def test_drop_path_per_sample():
    layer = DropPath(0.5)
    x = torch.ones(400, 3, 5)
    assert layer.eval()(x) is x
    torch.manual_seed(0)
    out = layer.train()(x)
    per_sample = out.reshape(400, -1)
    assert ((per_sample == 0).all(1) | (per_sample == 2).all(1)).all()
    assert 0.35 < (per_sample[:, 0] == 0).float().mean() < 0.65
    torch.manual_seed(0)
    branch = x.clone()
    assert layer.in_place(branch) is branch and torch.equal(branch, out)  # the same draw


def test_model_follows_the_input_device_and_dtype(toy_root):
    method, split, config, samples = _toy_batch("waffleiron", toy_root, (0,))
    model = method.build_model(config, split).double().eval()
    batch = collate(samples)
    with torch.no_grad():
        out = model(batch.features.double(), batch.cells, batch.occupied.double(), batch.neighbors)
    assert out.dtype == torch.float64 and np.isfinite(out.numpy()).all()


@pytest.mark.parametrize("kept", [True, False], ids=["hidden rows kept", "recomputed"])
@pytest.mark.parametrize("mode", ["train", "features with gradient", "eval"])
def test_neighbourhood_branch_equals_the_module_stack_applied_channel_first(
    mode, kept, monkeypatch
):
    """The point-major branch against the official order of operations: the nn.Sequential
    run as convolutions on B x C x K x N, then the max over K. Outputs, gradients (of the
    features too, where they have one) and the BatchNorm running estimates must agree (two
    samples, own neighbours; the norms' weights, biases and running estimates random),
    with backward reading the hidden rows kept from forward and recomputing them."""
    from methods.waffleiron import layers
    from methods.waffleiron.layers import Embedding

    monkeypatch.setattr(layers, "KEPT_HIDDEN_BYTES", 2**40 if kept else 0)

    torch.manual_seed(0)
    batch, points, k = 2, 40, 4
    features = torch.randn(batch, 5, points, dtype=torch.float64) * 2 + 1
    neighbors = torch.cat(
        [
            torch.arange(points).expand(batch, 1, points),
            torch.randint(0, points, (batch, k, points)),
        ],
        dim=1,
    )
    ours = Embedding(5, 8).double()
    for norm in (m for m in ours.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)):
        with torch.no_grad():
            for tensor in (norm.weight, norm.bias, norm.running_mean):
                tensor.normal_()
            norm.running_var.uniform_(0.5, 2.0)
    reference = Embedding(5, 8).double()
    reference.load_state_dict(ours.state_dict())
    ours.train(mode != "eval")
    reference.train(mode != "eval")
    inputs = [features.clone().requires_grad_(mode == "features with gradient") for _ in "ab"]

    def plain(module, features, neighbors):
        x = module.norm(features)
        index = neighbors[:, 1:].reshape(batch, 1, k * points).expand(-1, 5, -1)
        around = torch.gather(x, 2, index).reshape(batch, 5, k, points) - x.unsqueeze(2)
        local = module.conv2(around).amax(dim=2)
        tokens = module.final(torch.cat([module.conv1(x), local], dim=1))
        return tokens.transpose(1, 2), local.transpose(1, 2)  # point-major, as ours

    weights = torch.randn(batch, points, 8, dtype=torch.float64)
    outputs = []
    for module, fn, f in (
        (ours, lambda f, n: ours(f, n), inputs[0]),
        (reference, lambda f, n: plain(reference, f, n), inputs[1]),
    ):
        tokens, local = fn(f, neighbors)
        ((tokens + local) * weights).sum().backward()
        outputs.append((tokens, local, f.grad if f.requires_grad else f,
                        {n: p.grad for n, p in module.named_parameters()}))  # fmt: skip
    _assert_same_results(outputs, ours, reference)


def _assert_same_results(results, ours, reference):
    """results: (tensors..., parameter gradients) of ours and of the reference."""
    for a, b in zip(*(r[:-1] for r in results)):
        torch.testing.assert_close(a, b)
    grads = [r[-1] for r in results]
    for name in grads[1]:
        torch.testing.assert_close(grads[0][name], grads[1][name], msg=name)
    for name, buffer in reference.state_dict().items():
        torch.testing.assert_close(ours.state_dict()[name], buffer, msg=name)


@pytest.mark.parametrize("name", ["3pnet", "waffleiron"])
def test_checkpointing_gives_the_same_gradients_and_running_statistics(name, toy_root):
    method, split, config, samples = _toy_batch(name, toy_root, overrides=["model.depth=6"])
    batch = collate(samples)
    results = []
    for switch in (False, True):
        config.model.checkpointing = switch
        torch.manual_seed(0)
        model = method.build_model(config, split).train()
        torch.manual_seed(1)  # DropPath draws its masks from here: the recomputation must too
        logits = model(batch.features, batch.cells, batch.occupied, batch.neighbors)
        (logits * torch.linspace(-1, 1, logits.shape[1]).view(1, -1, 1)).sum().backward()
        results.append((model, logits.detach()))
    # Recomputation in backward must not count the batch a second time (the buffers).
    _assert_same_step(*results)


def _assert_same_step(first, second):
    """Two (model, logits) after one training step: equal logits, gradients and buffers."""
    (a, logits_a), (b, logits_b) = first, second
    torch.testing.assert_close(logits_a, logits_b)
    for (n, p), q in zip(a.named_parameters(), b.parameters()):
        torch.testing.assert_close(p.grad, q.grad, msg=n)
    for (n, x), y in zip(a.named_buffers(), b.buffers()):
        torch.testing.assert_close(x, y, msg=n)


def _official_order(module, tokens, plane_cells=None, occupied=None, shape=None, skip=None):
    """The mixing layers as the official modules compute them, channel-first B x C x N:
    the nn modules called in order, the projection a dense average per cell."""
    from methods.waffleiron.layers import ChannelMix

    if isinstance(module, ChannelMix):
        mixed = module.scale(module.mlp(module.norm(tokens)))
        return tokens + mixed, None
    x = module.norm(tokens)
    batch, channels, points = x.shape
    cells = shape[0] * shape[1]
    member = torch.nn.functional.one_hot(plane_cells, cells).to(x.dtype) * occupied.unsqueeze(2)
    # B x N x cells; the weights 1 / count are float32, as in the official code and ours
    mean = (member / member.sum(dim=1, keepdim=True).clamp(min=1)).float().to(x.dtype)
    grid = torch.bmm(x, mean).view(batch, channels, *shape)
    if skip is not None:
        grid = grid + skip
    mixed = module.ffn(grid)
    flat = mixed.flatten(2)
    if module.gate:
        gated = flat * torch.sigmoid(module.att(flat))
    else:
        gated = module.scale(flat)
    back = torch.gather(gated, 2, plane_cells.unsqueeze(1).expand(-1, channels, -1))
    return tokens + back, mixed


@pytest.mark.parametrize("kind", ["channel", "gate", "scale"])
def test_mixing_layers_equal_the_official_order_of_operations(kind):
    """Point-major layers with folded BatchNorms and written-out gradients against the
    official modules run channel-first (float64, training mode, two samples with padding,
    a layer skip): outputs, every parameter and input gradient, and running estimates."""
    from methods.waffleiron.layers import ChannelMix, SpatialMix, as_image, as_rows

    torch.manual_seed(0)
    batch, points, channels, shape = 2, 50, 6, (3, 4)
    tokens = (torch.randn(batch, channels, points, dtype=torch.float64) * 2 + 1).requires_grad_()
    cells = torch.randint(0, 12, (batch, points))
    occupied = torch.ones(batch, points, dtype=torch.float64)
    occupied[1, 40:] = 0
    skip = torch.randn(batch, channels, *shape, dtype=torch.float64)
    make = (
        (lambda: ChannelMix(channels, 0.0))
        if kind == "channel"
        else (lambda: SpatialMix(channels, 0.0, gate=kind == "gate"))
    )
    ours, reference = make().double(), make().double()
    with torch.no_grad():  # parameters away from their initial values
        for p in ours.parameters():
            p.add_(torch.randn_like(p) * 0.3)
    reference.load_state_dict(ours.state_dict())
    plane = plane_index(cells, occupied, shape)
    weights = torch.randn(batch, points, channels, dtype=torch.float64)
    results = []
    for module in (ours, reference):
        x = tokens.detach().clone().requires_grad_()
        if module is reference:
            out, mixed = _official_order(module, x, cells, occupied, shape, skip)
            out = out.transpose(1, 2)
        elif kind == "channel":
            out, mixed = module(x.transpose(1, 2).contiguous()), None
        else:
            rows_skip = as_rows(skip.contiguous(memory_format=torch.channels_last))
            out, mixed = module(x.transpose(1, 2).contiguous(), plane, rows_skip)
            mixed = as_image(mixed, plane)
        loss = (out * weights).sum() + (0.0 if mixed is None else (mixed * mixed).sum())
        loss.backward()
        results.append((out, x.grad, {n: p.grad for n, p in module.named_parameters()}))
    _assert_same_results(results, ours, reference)


def test_synchronised_batchnorm_runs_its_own_forward_with_the_same_numbers(toy_root, monkeypatch):
    """Beside other ranks a SyncBatchNorm must run its forward (only that all-reduces the
    statistics); the unfused path it takes must compute what the folded paths compute."""
    import methods.waffleiron.layers as layers

    method, split, config, samples = _toy_batch("3pnet", toy_root, overrides=["model.depth=4"])
    batch = collate(samples)
    called, norms = set(), set()
    results = []
    for synced in (False, True):
        monkeypatch.setattr(layers, "synchronised", lambda norm, synced=synced: synced)
        torch.manual_seed(0)
        model = method.build_model(config, split).double().train()  # float64: no rounding noise
        for name, module in model.named_modules():
            if isinstance(module, torch.nn.modules.batchnorm._BatchNorm):
                norms.add(name)
                hook = (lambda n: lambda *_: called.add(n))(name) if synced else None
                if hook:
                    module.register_forward_hook(hook)
        torch.manual_seed(1)
        logits = model(
            batch.features.double(), batch.cells, batch.occupied.double(), batch.neighbors
        )
        (logits * torch.linspace(-1, 1, logits.shape[1]).view(1, -1, 1)).sum().backward()
        results.append((model, logits.detach()))
    assert called == norms  # every BatchNorm ran its own forward
    _assert_same_step(*results)


def test_synchronised_asks_for_a_sync_norm_in_training_beside_other_ranks(monkeypatch):
    from methods.waffleiron.layers import synchronised

    sync = torch.nn.SyncBatchNorm(4)
    assert not synchronised(sync)  # no process group
    monkeypatch.setattr(torch.distributed, "is_initialized", lambda: True)
    monkeypatch.setattr(torch.distributed, "get_world_size", lambda *a, **k: 2)
    assert synchronised(sync)
    assert not synchronised(sync.eval())
    assert not synchronised(torch.nn.BatchNorm1d(4))


def test_kept_hidden_rows_give_the_recomputed_gradients_bit_for_bit(monkeypatch):
    """Backward reading the hidden rows forward kept must give what recomputing them gives,
    in float32 and across several chunks (the records of a run may not depend on it)."""
    from methods.waffleiron import layers

    k, points = 16, layers.NEIGHBOURHOOD_CHUNK * 2 + 100
    results = []
    for limit, saved in ((0, 5), (2**40, 5 + 3)):  # three chunks' rows kept beside the five
        monkeypatch.setattr(layers, "KEPT_HIDDEN_BYTES", limit)
        generator = torch.Generator().manual_seed(1)
        d = torch.randn(points * k, 5, generator=generator).requires_grad_()
        weights = [torch.randn(shape, generator=generator).requires_grad_()
                   for shape in ((32, 5), (32,), (32, 32))]  # fmt: skip
        out = layers._ChunkedNeighbourhoodMax.apply(d, *weights, k)
        assert len(out.grad_fn.saved_tensors) == saved  # the path this round is meant to take
        (out * torch.randn(out.shape, generator=generator)).sum().backward()
        results.append([out, d.grad] + [w.grad for w in weights])
    assert all(torch.equal(a, b) for a, b in zip(*results))
