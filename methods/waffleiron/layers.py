"""Building blocks shared by 3PNet, WaffleIron and WaffleAndRange (SPEC section 4).

Parameter names and shapes follow the official modules so their checkpoints load
unchanged; the computation does not follow their layout. Tokens are point-major
(B x N x C rows), so projection, back-projection and residuals are contiguous row
operations and the maps come out channels-last for the depthwise convolutions.
Nothing here moves a tensor to a device: everything follows its input.

Speed (measured with benchmarks/bench_models.py): 1x1 convolutions are matrix products;
a BatchNorm is never applied as its own pass: it is folded into the product or the
projection that follows it, with its gradient written out (`_NormalisedLinear`,
`_NormalisedProjection`); a per-channel scale after a 1x1 convolution is folded into
its weights; batch statistics are summed in fp64 (on a CPU in one compiled pass). The
neighbourhood branch of the embedding, K times larger than everything else, takes the
neighbour differences without a gradient, runs in chunks of points that stay in cache
and is recomputed in backward (`_ChunkedNeighbourhoodMax`). `tests/test_models.py`
checks each of these against the official modules' order of operations (outputs,
gradients, running estimates); `tests/test_cpu_kernels.py` the compiled loops.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.autograd.function import once_differentiable

from methods.shared.autocast import autocast_backward, autocast_forward, autocasting, full_precision
from methods.shared.compiled import runs_compiled
from methods.shared.linear import linear
from methods.waffleiron.cpu_kernels import (
    column_covariance,
    column_moments,
    max_over_neighbours,
    max_over_neighbours_backward,
    weighted_cell_sums,
)


class DropPath(nn.Module):
    """Stochastic depth: drop the whole residual branch of a sample with probability p."""

    def __init__(self, p: float):
        super().__init__()
        self.p = p

    def extra_repr(self) -> str:
        return f"p={self.p}"

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        factor = self._factor(x)
        return x if factor is None else x * factor

    def in_place(self, x: torch.Tensor) -> torch.Tensor:
        """forward, written into x: for a branch autograd does not keep (an output no
        backward reads). Each temporary of a residual branch leaves a hole in the heap
        between the tensors a training step keeps: with the two of the out-of-place form,
        a checkpointed forward's resident memory grew by about 90 MB a layer (real frame,
        C = 64); in place, by about 30, what it keeps."""
        factor = self._factor(x)
        return x if factor is None else x.mul_(factor)

    def _factor(self, x: torch.Tensor) -> torch.Tensor | None:
        """0 or 1 / (1 - p) per sample, broadcastable to x; None when nothing is dropped."""
        if not self.training or self.p == 0.0:
            return None
        keep = 1.0 - self.p
        shape = (x.shape[0],) + (1,) * (x.ndim - 1)
        return (torch.rand(shape, device=x.device, dtype=x.dtype) < keep).to(x.dtype) / keep


class Embedding(nn.Module):
    """Point branch + neighbourhood branch (max over K neighbours of f_j - f_i), merged."""

    def __init__(self, channels_in: int, channels: int):
        super().__init__()
        self.norm = nn.BatchNorm1d(channels_in)
        self.conv1 = nn.Conv1d(channels_in, channels, 1)
        self.conv2 = nn.Sequential(
            nn.BatchNorm2d(channels_in),
            nn.Conv2d(channels_in, channels, 1, bias=False),
            nn.BatchNorm2d(channels),
            nn.ReLU(inplace=True),
            nn.Conv2d(channels, channels, 1, bias=False),
        )
        self.final = nn.Conv1d(2 * channels, channels, 1)

    def forward(
        self, features: torch.Tensor, neighbors: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """features B x C_in x N, neighbors B x (K+1) x N -> (tokens, neighbour features),
        both point-major B x N x C."""
        x = self.norm(features)
        batch, channels, points = x.shape
        # Point-major rows (B*N, C_in); neighbour j of point i of sample b is row b*N + j.
        rows = x.transpose(1, 2).reshape(batch * points, channels)
        offset = torch.arange(batch, device=x.device).view(batch, 1, 1) * points
        others = (neighbors[:, 1:] + offset).transpose(1, 2).reshape(-1)  # column 0: the point
        k = neighbors.shape[1] - 1
        if synchronised(self.norm) or self.norm.weight is None or features.requires_grad:
            local = neighbourhood_max(differences(rows, others, k), None, k, self.conv2)
        else:
            # x_j - x_i = gamma * (z_j - z_i) for the standardised features z: the norm's
            # bias cancels and the differences of z need no gradient (the features have
            # none), so backward never spends a pass over the M*K differences; gamma
            # joins the first weight.
            with torch.no_grad():
                standard = standardised(self.norm, features)
                diffs = differences(standard.transpose(1, 2).reshape(batch * points, channels),
                                    others, k)  # fmt: skip
            local = neighbourhood_max(diffs, self.norm.weight, k, self.conv2)
        # final(cat(conv1(x), local)) with conv1 folded into the first half of final.
        first, second = self.final.weight.flatten(1).split(local.shape[1], dim=1)
        conv1 = self.conv1.weight.flatten(1)
        point = linear(rows, first @ conv1, first @ self.conv1.bias + self.final.bias)
        tokens = linear(local, second).add_(point)
        return tokens.view(batch, points, -1), local.view(batch, points, -1)


def standardised(norm: nn.modules.batchnorm._BatchNorm, features: torch.Tensor) -> torch.Tensor:
    """(features - mean) / sqrt(var + eps) with the statistics `norm` normalised them with
    in its last call (the running estimates in eval, else the batch's), updating nothing."""
    running = uses_running_estimates(norm)
    return F.batch_norm(
        features,
        norm.running_mean if running else None,
        norm.running_var if running else None,
        training=not running,
        momentum=0.0,
        eps=norm.eps,
    )


def differences(rows: torch.Tensor, others: torch.Tensor, k: int) -> torch.Tensor:
    """f_j - f_i for the K neighbour rows j of each row i: rows (M, C), others (M*K,)
    -> (M*K, C)."""
    points, channels = rows.shape
    rows = rows.contiguous()  # a row gather from a strided table is a scalar loop: 12x slower
    around = F.embedding(others, rows).view(points, k, channels) - rows.unsqueeze(1)
    return around.view(points * k, channels)


def normalising_statistics(
    norm: nn.modules.batchnorm._BatchNorm, mean, var, count: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """The mean and variance `norm` normalises with, given callables for the batch mean and
    biased variance over `count` values: the running estimates in eval, else the batch's;
    in training the running estimates are updated as BatchNorm does (unbiased variance,
    momentum or cumulative average)."""
    if uses_running_estimates(norm):
        return norm.running_mean, norm.running_var
    mean, var = mean(), var()
    if norm.training and norm.track_running_stats:
        norm.num_batches_tracked.add_(1)
        momentum = norm.momentum
        if momentum is None:
            momentum = 1.0 / float(norm.num_batches_tracked)
        with torch.no_grad():
            norm.running_mean.lerp_(mean.detach(), momentum)
            norm.running_var.lerp_(var.detach() * (count / max(count - 1, 1)), momentum)
    return mean, var


def uses_running_estimates(norm: nn.modules.batchnorm._BatchNorm) -> bool:
    """torch's rule: in eval, the running estimates whenever the norm holds them (also
    when track_running_stats was switched off after construction)."""
    return not norm.training and norm.running_mean is not None and norm.running_var is not None


def synchronised(norm: nn.modules.batchnorm._BatchNorm) -> bool:
    """A SyncBatchNorm training beside other ranks: only its own forward all-reduces the
    batch statistics (and their gradient), so the folded paths, which read its parameters
    and compute local statistics, must call it instead."""
    return (
        isinstance(norm, nn.SyncBatchNorm)
        and norm.training
        and torch.distributed.is_available()
        and torch.distributed.is_initialized()
        and torch.distributed.get_world_size() > 1
    )


def batch_moments(rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-channel mean and biased variance of rows (M, C), summed in fp64 and returned
    in fp32 at least, with their gradient. fp32 sums over 10^5 rows put errors of about
    1e-4 into the normalised values, where torch's own BatchNorm (fp64 sums on a CPU)
    has 1e-7. On a CPU the sums are one compiled pass (`cpu_kernels.column_moments`);
    elsewhere matrix-vector products (torch's Welford var_mean is slower on rows)."""
    if runs_compiled(rows):
        return _CompiledMoments.apply(rows)
    dtype = torch.promote_types(rows.dtype, torch.float32)
    wide = rows.to(wide_dtype(rows))
    ones = wide.new_ones(1, wide.shape[0])
    mean = (ones @ wide)[0] / wide.shape[0]
    centred = wide - mean
    var = (ones @ (centred * centred))[0] / wide.shape[0]
    return mean.to(dtype), var.to(dtype)


def wide_dtype(tensor: torch.Tensor) -> torch.dtype:
    """fp64 for sums, except on devices without it (Apple's MPS), fp32 there."""
    return torch.float32 if tensor.device.type == "mps" else torch.float64


class _CompiledMoments(torch.autograd.Function):
    """`column_moments` with the closed-form gradient d mean / dx = 1/M and
    d var / dx = 2 (x - mean) / M."""

    @staticmethod
    def forward(ctx, rows):
        mean, var = column_moments(rows)
        dtype = torch.promote_types(rows.dtype, torch.float32)
        mean, var = mean.to(dtype), var.to(dtype)
        ctx.save_for_backward(rows, mean)
        return mean, var

    @staticmethod
    def backward(ctx, grad_mean, grad_var):
        rows, mean = ctx.saved_tensors
        count = rows.shape[0]
        return torch.addcmul(grad_mean / count, rows - mean, grad_var * (2.0 / count))


def neighbourhood_max(
    d: torch.Tensor, scale: torch.Tensor | None, k: int, mlp: nn.Sequential
) -> torch.Tensor:
    """max over the K neighbours j of mlp(scale * (f_j - f_i)), point-major: d (M*K, C_in)
    the differences, scale (C_in,) or None (1) -> (M, C). `mlp` is the official BN2d,
    Conv2d 1x1, BN2d, ReLU, Conv2d 1x1 stack.

    BN, 1x1 conv, BN is one affine map of the differences, so it runs as one product
    fused with the ReLU; the batch statistics of both BatchNorms follow in closed form
    from the C_in x C_in moments of d (the hidden layer's variance is diag(A cov(d) A^T)),
    so no pass over the M*K x C hidden rows is spent on them. The rest runs in chunks of
    points (see `_ChunkedNeighbourhoodMax`)."""
    norm_in, conv_in, norm_mid, _, conv_out = mlp
    count = d.shape[0]
    if synchronised(norm_in):
        scaled = d if scale is None else d * scale
        hidden = mlp[:4](scaled[:, :, None, None]).flatten(1)  # (M*K, C, 1, 1): 2-d norms
        return F.linear(hidden, conv_out.weight.flatten(1)).view(-1, k, hidden.shape[1]).amax(1)
    if scale is None:
        scale = d.new_ones(d.shape[1])
    moments = []

    def mean_d():
        if not moments:
            if runs_compiled(d) and not d.requires_grad and count:
                mean, cov = column_covariance(d)
            else:
                wide = d.to(wide_dtype(d))  # as in `batch_moments`
                mean = wide.sum(dim=0) / count
                centred = wide - mean
                cov = centred.T @ centred / count
            mean, cov = mean.to(scale), cov.to(scale)
            moments.extend((mean * scale, cov * torch.outer(scale, scale)))
        return moments[0]

    def cov_d():
        mean_d()
        return moments[1]

    # The statistics and folded weights in float32 at least, also under autocast (whose
    # half-precision products would round them, and could not update the running estimates).
    with full_precision(d):
        mean_in, var_in = normalising_statistics(norm_in, mean_d, lambda: cov_d().diagonal(), count)
        scale_in = norm_in.weight * torch.rsqrt(var_in + norm_in.eps)
        weight = conv_in.weight.flatten(1)  # C x C_in
        mapped = weight * scale_in  # pre-norm hidden rows: (scale * d) @ mapped.T + offset
        offset = weight @ (norm_in.bias - mean_in * scale_in)
        mean_mid, var_mid = normalising_statistics(
            norm_mid,
            lambda: mapped @ mean_d() + offset,
            lambda: ((mapped @ cov_d()) * mapped).sum(dim=1),
            count,
        )
        scale_mid = norm_mid.weight * torch.rsqrt(var_mid + norm_mid.eps)
        bias = (offset - mean_mid) * scale_mid + norm_mid.bias
        weight_in = mapped * scale_mid.unsqueeze(1) * scale
    weight_out = conv_out.weight.flatten(1)
    if torch.is_grad_enabled() and any(t.requires_grad for t in (d, weight_in, bias, weight_out)):
        return _ChunkedNeighbourhoodMax.apply(d, weight_in, bias, weight_out, k)
    return _neighbourhood_forward(d, weight_in, bias, weight_out, k, with_indices=False)[0]


NEIGHBOURHOOD_CHUNK = 2048  # points per chunk: its M*K x C hidden rows stay in cache
# Hidden rows up to 64 MiB (32.8 k points at K = 16, C = 32) are kept for backward, not
# recomputed: a toy step's 54 MB (26 k points); a real frame's (70 k points, C = 64: 290 MB)
# are not.
KEPT_HIDDEN_BYTES = 64 * 2**20


def _chunks(points: int):
    return [
        (s, min(s + NEIGHBOURHOOD_CHUNK, points)) for s in range(0, points, NEIGHBOURHOOD_CHUNK)
    ]


def _hidden(d, weight_in, bias):
    """relu(d @ weight_in.T + bias) for a chunk of differences."""
    return linear(d, weight_in, bias).relu_()


def _neighbourhood_forward(d, weight_in, bias, weight_out, k, with_indices, kept=None):
    """(maxima, arg-maxima or None); each chunk's hidden rows are appended to `kept`
    where it is a list."""
    points = d.shape[0] // k
    values, indices = [], []
    for start, end in _chunks(points):
        hidden = _hidden(d[start * k : end * k], weight_in, bias)
        if kept is not None:
            kept.append(hidden)
        out = linear(hidden, weight_out).view(end - start, k, -1)
        if with_indices and _compiled_max(out, k):
            best, index = max_over_neighbours(out)
            values.append(best)
            indices.append(index)
        elif with_indices:
            best = out.max(dim=1)
            values.append(best.values)
            indices.append(best.indices.to(torch.uint8 if k <= 256 else torch.int64))
        else:
            values.append(out.amax(dim=1))
    return torch.cat(values), (torch.cat(indices) if with_indices else None)


class _ChunkedNeighbourhoodMax(torch.autograd.Function):
    """max over K of relu(d @ weight_in.T + bias) @ weight_out.T, in chunks of points.

    Autograd would store the M*K x C hidden rows (K times the size of a feature map) and
    run every pass over them in memory; here a chunk's rows are made, used and dropped
    while in cache, and backward recomputes them (the cheap C_in -> C product) from d.
    Only d and the arg-max of each output are kept, and the hidden rows themselves where
    they are small (`KEPT_HIDDEN_BYTES`: the toy scans'), which saves backward its
    recomputation and gives it the same rows, bit for bit. The gradient of the max goes to the
    arg-max (ties have equal inputs, so the weight gradients equal an even split's).
    The thin product of backward is taken as d^T g (C_in x C), not g^T d: on a CPU that
    is several times faster. On a CPU the arg-max and the max's backward run compiled
    (`cpu_kernels`): torch's max with indices is a scalar loop there, and each output's
    gradient reaches one of the K rows, which the dense products cannot exploit."""

    @staticmethod
    @autocast_forward()
    def forward(ctx, d, weight_in, bias, weight_out, k):
        small = d.shape[0] * weight_in.shape[0] * d.element_size() <= KEPT_HIDDEN_BYTES
        kept = [] if small else None
        values, indices = _neighbourhood_forward(d, weight_in, bias, weight_out, k, True, kept)
        ctx.save_for_backward(d, weight_in, bias, weight_out, indices, *(kept or ()))
        ctx.k = k
        return values

    @staticmethod
    @once_differentiable
    @autocast_backward
    def backward(ctx, grad):
        d, weight_in, bias, weight_out, indices, *kept = ctx.saved_tensors
        k = ctx.k
        grad = grad.contiguous()
        grad_d = torch.empty_like(d) if ctx.needs_input_grad[0] else None
        dtype = torch.promote_types(weight_in.dtype, torch.float32)
        grad_in = weight_in.new_zeros(weight_in.shape[::-1], dtype=dtype)  # transposed
        grad_bias = weight_in.new_zeros(weight_in.shape[0], dtype=dtype)
        sums = None  # the compiled loops' fp64 sum over every point, where they run
        grad_out = weight_out.new_zeros(weight_out.shape, dtype=dtype)
        for number, (start, end) in enumerate(_chunks(d.shape[0] // k)):
            chunk = d[start * k : end * k]
            hidden = kept[number] if kept else _hidden(chunk, weight_in, bias)
            g = grad[start:end]
            if _compiled_max(hidden, k):
                sums = np.zeros(weight_out.shape) if sums is None else sums
                grad_hidden = max_over_neighbours_backward(
                    g, indices[start:end], hidden, weight_out, sums
                )
            else:
                spread = g.new_zeros(end - start, k, g.shape[1])
                spread.scatter_(1, indices[start:end].long().unsqueeze(1), g.unsqueeze(1))
                spread = spread.view(-1, g.shape[1])
                grad_out += spread.T @ hidden
                # The ReLU's gradient: relu(x) > 0 exactly where x > 0 (a bool multiply
                # is several times slower on a CPU).
                grad_hidden = torch.ops.aten.threshold_backward(
                    linear(spread, weight_out.T), hidden, 0
                )
            grad_in += chunk.T @ grad_hidden
            grad_bias += grad_hidden.sum(dim=0)
            if grad_d is not None:
                grad_d[start * k : end * k] = linear(grad_hidden, weight_in.T)
        if sums is not None:
            grad_out += torch.from_numpy(sums).to(grad_out)
        return grad_d, grad_in.T, grad_bias, grad_out, None


def _compiled_max(values: torch.Tensor, k: int) -> bool:
    """Whether the max over K neighbours of `values` runs the compiled CPU loops
    (`cpu_kernels`); decided per chunk, from the tensor those loops would read."""
    return runs_compiled(values) and k <= 256


class ChannelMix(nn.Module):
    """tokens + DropPath(scale(MLP(BN(tokens)))), on point-major tokens B x N x C."""

    def __init__(self, channels: int, drop_path: float):
        super().__init__()
        self.norm = nn.BatchNorm1d(channels)
        self.mlp = nn.Sequential(
            nn.Conv1d(channels, channels, 1),
            nn.ReLU(inplace=True),
            nn.Conv1d(channels, channels, 1),
        )
        self.scale = nn.Conv1d(channels, channels, 1, bias=False, groups=channels)
        self.drop_path = DropPath(drop_path)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        first, _, second = self.mlp
        rows = tokens.view(-1, tokens.shape[-1])
        hidden = normalised_linear(self.norm, rows, first.weight.flatten(1), first.bias).relu_()
        # scale(conv(h)) = (s * W) h + s * b: one product instead of a product and a pass.
        scale = self.scale.weight.view(-1, 1)
        mixed = linear(hidden, second.weight.flatten(1) * scale, second.bias * scale.view(-1))
        mixed = mixed.view_as(tokens)
        if autocasting(tokens):  # add_ would round the tokens
            return tokens + self.drop_path(mixed)
        return self.drop_path.in_place(mixed).add_(tokens)


def normalised_linear(
    norm: nn.modules.batchnorm._BatchNorm, rows: torch.Tensor, weight, bias
) -> torch.Tensor:
    """F.linear(norm(rows), weight, bias) for rows (M, C), without the normalised rows:
    the BatchNorm is folded into the product (its batch statistics, and their gradient,
    in `_NormalisedLinear`; in eval its running estimates into the weights)."""
    if synchronised(norm):
        return linear(norm(rows), weight, bias)
    if uses_running_estimates(norm):
        scale = norm.weight * torch.rsqrt(norm.running_var + norm.eps)
        shift = norm.bias - norm.running_mean * scale
        return linear(rows, weight * scale, bias + weight @ shift)
    with torch.no_grad():
        moments = batch_moments(rows)
    mean, var = normalising_statistics(norm, lambda: moments[0], lambda: moments[1], rows.shape[0])
    return _NormalisedLinear.apply(rows, norm.weight, norm.bias, weight, bias, mean, var, norm.eps)


class _NormalisedLinear(torch.autograd.Function):
    """y = linear(BN(x)) with BN in training mode (batch mean and biased variance of the
    rows x, given). Forward is one product with the folded weights; backward is the
    BatchNorm gradient written out: every per-channel sum it needs follows from the
    weight gradient (sum_i dz_i x_i = diag(W^T dy^T x)), so backward is two products and
    one pass over x, and neither the normalised rows nor their gradient are stored."""

    @staticmethod
    @autocast_forward(cast_inputs=torch.float32)
    def forward(ctx, x, gamma, beta, weight, bias, mean, var, eps):
        rstd = torch.rsqrt(var + eps)
        scale = gamma * rstd
        ctx.save_for_backward(x, gamma, beta, weight, mean, rstd)
        return linear(x, weight * scale, bias + weight @ (beta - mean * scale))

    @staticmethod
    @autocast_backward
    def backward(ctx, grad):
        x, gamma, beta, weight, mean, rstd = ctx.saved_tensors
        count = x.shape[0]
        scale = gamma * rstd
        grad_bias = grad.sum(dim=0)
        grad_folded = grad.T @ x  # gradient of the folded weight W * scale
        grad_z_sum = grad_bias @ weight  # sum over rows of dL/dBN(x)
        grad_z_x = (weight * grad_folded).sum(dim=0)  # ... times x
        grad_gamma = (grad_z_x - grad_z_sum * mean) * rstd  # ... times (x - mean) / std
        slope = -scale * rstd * grad_gamma / count
        grad_x = linear(grad, (weight * scale).T, -scale * grad_z_sum / count - slope * mean)
        grad_x.addcmul_(x, slope)
        grad_weight = (grad_folded - torch.outer(grad_bias, mean)) * scale + torch.outer(
            grad_bias, beta
        )
        return grad_x, grad_gamma, grad_z_sum, grad_weight, grad_bias, None, None, None


@dataclass
class PlaneIndex:
    """Where each point falls on one plane, and its weight in its cell's mean."""

    weight: torch.Tensor  # (B * N, 1) float32: 1 / points in the cell, 0 for padding
    shape: tuple[int, int]
    rows: torch.Tensor  # (B * N,) int64: the cell's row b * H * W + cell in point-major maps
    filled: torch.Tensor  # (B * H * W, 1) float32: 1 where the cell holds a real point
    batch: int


def plane_index(cells: torch.Tensor, occupied: torch.Tensor, shape: tuple[int, int]) -> PlaneIndex:
    batch = cells.shape[0]
    offset = torch.arange(batch, device=cells.device).unsqueeze(1) * (shape[0] * shape[1])
    rows = (cells + offset).reshape(-1)
    count = torch.zeros(batch * shape[0] * shape[1], device=cells.device, dtype=torch.float32)
    count.index_add_(0, rows, occupied.reshape(-1).float())
    weight = occupied.reshape(-1).float() / count[rows].clamp(min=1.0)
    return PlaneIndex(weight.unsqueeze(1), shape, rows, (count > 0).float().unsqueeze(1), batch)


def project(rows: torch.Tensor, plane: PlaneIndex) -> torch.Tensor:
    """Mean of the point-major rows (B*N, C) of each cell: -> (B*H*W, C), summed in
    fp32 at least. The map is channels-last memory, what the depthwise convolutions run
    fastest on, and the backward is one row gather."""
    dtype = torch.promote_types(rows.dtype, torch.float32)
    with full_precision(rows):
        values = rows.to(dtype) * plane.weight.to(dtype)
        return values.new_zeros(plane.filled.shape[0], rows.shape[1]).index_add_(
            0, plane.rows, values
        )


def normalised_projection(
    norm: nn.modules.batchnorm._BatchNorm, rows: torch.Tensor, plane: PlaneIndex
) -> torch.Tensor:
    """project(norm(rows), plane) without the normalised rows: BN(x) = x * scale + shift
    is applied while the rows are weighted (in training by `_NormalisedProjection`)."""
    if synchronised(norm):
        return project(norm(rows), plane)
    if uses_running_estimates(norm):
        scale = norm.weight * torch.rsqrt(norm.running_var + norm.eps)
        shift = norm.bias - norm.running_mean * scale
        if torch.is_grad_enabled() and any(t.requires_grad for t in (rows, scale, shift)):
            return project(torch.addcmul(shift, rows, scale), plane)
        with full_precision(rows):
            dtype = torch.promote_types(rows.dtype, torch.float32)
            return _affine_projection(rows.to(dtype), scale, shift, plane)
    with torch.no_grad():
        moments = batch_moments(rows)
    mean, var = normalising_statistics(norm, lambda: moments[0], lambda: moments[1], rows.shape[0])
    with full_precision(rows):
        dtype = torch.promote_types(rows.dtype, torch.float32)
        return _NormalisedProjection.apply(
            rows.to(dtype), norm.weight, norm.bias, mean, var, norm.eps, plane
        )


class _NormalisedProjection(torch.autograd.Function):
    """Cell means of BN(x) for rows x with BN in training mode (batch moments given).
    Backward is one row gather of the map's gradient and the BatchNorm gradient written
    out (two passes over x), instead of autograd's pass per elementwise op."""

    @staticmethod
    def forward(ctx, x, gamma, beta, mean, var, eps, plane):
        rstd = torch.rsqrt(var + eps)
        scale = gamma * rstd
        ctx.save_for_backward(x, gamma, mean, rstd)
        ctx.plane = plane
        return _affine_projection(x, scale, beta - mean * scale, plane)

    @staticmethod
    def backward(ctx, grad):
        x, gamma, mean, rstd = ctx.saved_tensors
        plane = ctx.plane
        count = x.shape[0]
        scale = gamma * rstd
        grad_z = grad.index_select(0, plane.rows).mul_(plane.weight)  # dL/dBN(x)
        grad_beta = grad_z.sum(dim=0)
        grad_gamma = ((grad_z * x).sum(dim=0) - grad_beta * mean) * rstd
        slope = -scale * rstd * grad_gamma / count
        grad_x = torch.addcmul(-scale * grad_beta / count - slope * mean, x, slope)
        grad_x.addcmul_(grad_z, scale)
        return grad_x, grad_gamma, grad_beta, None, None, None, None


def _affine_projection(x, scale, shift, plane: PlaneIndex) -> torch.Tensor:
    """project(x * scale + shift, plane) without a gradient, in x's dtype."""
    if runs_compiled(x):
        return weighted_cell_sums(x, scale, shift, plane.weight, plane.rows, plane.filled.shape[0])
    values = torch.addcmul(shift, x, scale).mul_(plane.weight)
    return values.new_zeros(plane.filled.shape[0], x.shape[1]).index_add_(0, plane.rows, values)


def back_project(grid: torch.Tensor, plane: PlaneIndex) -> torch.Tensor:
    """Copy each cell's row to its points: (B*H*W, C) -> (B*N, C), one row gather.
    Padding reads a cell of its sample; it never reaches a real point (its projection
    weight is 0), so no mask pass is spent."""
    return grid.index_select(0, plane.rows)


def as_image(grid: torch.Tensor, plane: PlaneIndex) -> torch.Tensor:
    """(B*H*W, C) rows as a B x C x H x W channels-last view."""
    height, width = plane.shape
    return grid.view(plane.batch, height, width, -1).permute(0, 3, 1, 2)


def as_rows(image: torch.Tensor) -> torch.Tensor:
    """B x C x H x W (channels-last) -> (B*H*W, C) rows, a view when channels-last."""
    return image.permute(0, 2, 3, 1).reshape(-1, image.shape[1])


class SpatialMix(nn.Module):
    """Project to a plane, two depthwise 3x3 convolutions, gate or scale, copy back; on
    point-major tokens B x N x C.

    gate=True is 3PNet's swish gate g = r * sigmoid(BN(dwconv1x1(r))) on the 2D map
    (parameters `att.0`, `att.1`); gate=False is WaffleIron's per-channel scale
    (parameter `scale`). `skip` (3PNet's layer skip) is added to the projected map.
    """

    def __init__(self, channels: int, drop_path: float, gate: bool):
        super().__init__()
        self.norm = nn.BatchNorm1d(channels)
        self.ffn = nn.Sequential(
            nn.Conv2d(channels, channels, 3, padding=1, groups=channels),
            nn.ReLU(inplace=True),
            nn.Conv2d(channels, channels, 3, padding=1, groups=channels),
        )
        self.gate = gate
        if gate:
            self.att = nn.Sequential(
                nn.Conv1d(channels, channels, 1, bias=False, groups=channels),
                nn.BatchNorm1d(channels),
            )
        else:
            self.scale = nn.Conv1d(channels, channels, 1, bias=False, groups=channels)
        self.drop_path = DropPath(drop_path)

    def forward(
        self, tokens: torch.Tensor, plane: PlaneIndex, skip: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns the new tokens and the convolved map rows (before the gate) for the
        layer skip."""
        grid = normalised_projection(self.norm, tokens.view(-1, tokens.shape[-1]), plane)
        if skip is not None:
            grid = grid + skip
        mixed = as_rows(self.ffn(as_image(grid, plane)))
        # Gate or scale on the map, before copying back: a plane has fewer cells than points.
        if self.gate:
            gated = mixed * torch.sigmoid(self._gate_logits(mixed))
        else:
            gated = mixed * self.scale.weight.view(1, -1)
        residual = back_project(gated, plane).view_as(tokens)
        return tokens + self.drop_path.in_place(residual), mixed

    def _gate_logits(self, mixed: torch.Tensor) -> torch.Tensor:
        """BN(a * mixed) for the depthwise weight a, as mixed * (a * scale) + shift: the
        statistics of a * x are a * mean and a^2 * var of x's."""
        depthwise, norm = self.att
        a = depthwise.weight.view(-1)
        if synchronised(norm):
            return norm(mixed * a)
        mean_x, var_x = _lazy_moments(mixed)
        mean, var = normalising_statistics(
            norm, lambda: a * mean_x(), lambda: a * a * var_x(), mixed.shape[0]
        )
        scale = norm.weight * torch.rsqrt(var + norm.eps)
        return torch.addcmul(norm.bias - mean * scale, mixed, a * scale)


def _lazy_moments(rows: torch.Tensor):
    """Callables for the batch mean and biased variance of rows, computed once on demand
    (with their gradient)."""
    cache = []

    def get(i):
        if not cache:
            cache.extend(batch_moments(rows))
        return cache[i]

    return (lambda: get(0)), (lambda: get(1))
