"""Which sparse convolution library a model is built on: the harness's own ("harness",
exact and deterministic on any device; the reference) or spconv ("spconv", the field's
library, fast on CUDA: the optional extra `pip install -e '.[sparse]'`).

Both give the same names, signatures and parameters, so a model takes the namespace
`sparse_modules(backend)` and a state_dict saved under one backend loads under the other.
spconv is never the default on a CPU: its CPU build has no backward (it asks
torch.cuda for a stream) and its multi-threaded forward is not exact (issue 28: strided
convolutions off by 0.2-0.7 relative with 2 threads). Where it runs on a CPU anyway (asked
for, or an official model built on it) it runs on one torch thread (`spconv_cpu_threads`).
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import warnings
from types import SimpleNamespace

import torch

from harness.errors import HarnessError

BACKENDS = ("harness", "spconv")
_NAMES = (
    "SparseConvTensor", "SubMConv3d", "SparseConv3d", "SparseInverseConv3d", "SparseConvTranspose3d",
    "SparseModule", "SparseSequential",
)  # fmt: skip
_CONVOLUTIONS = ("SubMConv3d", "SparseConv3d", "SparseInverseConv3d", "SparseConvTranspose3d")


@functools.cache
def _spconv_module():
    """spconv.pytorch's names, or the ImportError that says why not."""
    try:
        # its build tools warn of a deprecation on import, which would break a one-line error
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            spconv = importlib.import_module("spconv.pytorch")
    except ImportError as error:
        return error

    class SparseConvTensor(spconv.SparseConvTensor):
        """spconv's, with contiguous indices: spconv 2.3.8 reads the indices' memory as
        row-major and gives wrong outputs, without an error, for any other layout
        (a transposed or column-major N x 4, as `nonzero().int()` can return)."""

        def __init__(self, features, indices, *args, **kwargs):
            super().__init__(features, indices.contiguous(), *args, **kwargs)

    names = {name: getattr(spconv, name) for name in _NAMES}
    convolutions = {name: _bias_after(names[name]) for name in _CONVOLUTIONS}
    return SimpleNamespace(**{**names, **convolutions, "SparseConvTensor": SparseConvTensor})


def _bias_after(convolution: type) -> type:
    """spconv's convolution class whose bias, on a CPU, is added after the product: spconv
    2.3.8's CPU build refuses a fused bias ("cpu don't support act and bias"), so a biased
    layer (Cylinder3D's logits) could not run there at all. The sum is the harness
    backend's (product, then + bias). On CUDA spconv fuses it, as before."""

    def forward(self, input, add_input=None):
        if self.bias is None or input.features.is_cuda:
            return convolution.forward(self, input, add_input)
        out = self._conv_forward(
            self.training, input, self.weight, None, add_input, name=self.name,
            sparse_unique_name=self._sparse_unique_name, act_type=self.act_type,
            act_alpha=self.act_alpha, act_beta=self.act_beta,
        )  # fmt: skip
        return out.replace_feature(out.features + self.bias)

    return type(
        convolution.__name__, (convolution,), {"forward": forward, "__doc__": _bias_after.__doc__}
    )


def spconv_available() -> bool:
    return not isinstance(_spconv_module(), ImportError)


def sparse_modules(backend: str) -> SimpleNamespace:
    """The backend's SparseConvTensor, SubMConv3d, SparseConv3d, SparseInverseConv3d,
    SparseConvTranspose3d, SparseModule and SparseSequential."""
    if backend == "harness":
        from methods.voxel.sparse import convolution, sequential, tensor

        source = SimpleNamespace(**{**vars(tensor), **vars(sequential), **vars(convolution)})
    elif backend == "spconv":
        source = _spconv_module()
        if isinstance(source, ImportError):
            raise ModuleNotFoundError(
                "sparse backend 'spconv' needs spconv>=2.3, the optional extra"
                f" (pip install -e '.[sparse]'): importing spconv.pytorch failed: {source}"
            ) from source
    else:
        raise ValueError(f"unknown sparse backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    return SimpleNamespace(**{name: getattr(source, name) for name in _NAMES})


def default_backend(device: torch.device | str) -> str:
    """spconv on CUDA where it imports; the harness's own everywhere else."""
    return "spconv" if torch.device(device).type == "cuda" and spconv_available() else "harness"


@contextlib.contextmanager
def spconv_cpu_threads():
    """One torch thread while spconv computes on a CPU (its CPU kernels split work over
    torch's threads, and are exact on one only); the setting is restored afterwards.
    Refused where one thread cannot be set (a pool that ignores set_num_threads)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        if torch.get_num_threads() != 1:
            raise HarnessError(
                "sparse backend 'spconv' on a CPU needs one torch thread (its multi-threaded"
                f" convolutions are wrong), but torch kept {torch.get_num_threads()};"
                " use options.sparse_backend=harness"
            )
        yield
    finally:
        torch.set_num_threads(before)
