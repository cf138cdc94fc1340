"""How submanifold convolutions of different kernel shapes that share an indice_key compute.

Cylinder3D's code gives layers of different kernel shapes one indice_key. Under spconv 1.x,
which the authors trained with, the first layer to run under a key stores its kernel map
in the dict every tensor of the network shares (layers run on the same input see it too),
and every later layer of the key loops over that map's offsets with its own weights, taken
in their flat order (xinge008/Cylinder3D#102): a 3x1x3 layer after a 1x3x3 one applies its
9 weights at the 1x3x3 offsets, a 3x3x3 layer its first 9 of 27. spconv 2 refuses a
shared key of another shape, so every port keys each shape apart instead, which is another
function than the one the published checkpoints learnt.

  shared     spconv 1.x's function: a layer whose key a layer of another shape used first
             runs that layer's kernel shape with the first K of its own weights (K: that
             shape's volume), on either backend;
  per-shape  each kernel shape keyed apart (what spconv 2 allows): every layer runs its
             own kernel.

The parameters (names, shapes, values) are the same under both, so a checkpoint loads
under either; only the function differs.
"""

from __future__ import annotations

import math
import re
from types import SimpleNamespace

import torch

INDICE_KEYS = ("shared", "per-shape")


def _shape_suffix(kernel) -> str:
    return "_k" + "x".join(map(str, kernel))


def _first_shape(indice_dict: dict, key: str):
    """The kernel shape of the layer that first stored a map under `key`, or None."""
    pattern = re.compile(re.escape(key) + r"_k(\d+)x(\d+)x(\d+)")
    for stored in indice_dict:
        match = pattern.fullmatch(str(stored))
        if match:
            return tuple(int(size) for size in match.groups())
    return None


def keyed_modules(sp: SimpleNamespace, sharing: str) -> SimpleNamespace:
    """`sp` with a SubMConv3d whose stored key names its kernel shape and which computes
    as `sharing` says (INDICE_KEYS)."""
    if sharing not in INDICE_KEYS:
        raise ValueError(f"indice_keys: {sharing!r}; choose one of {', '.join(INDICE_KEYS)}")
    base = sp.SubMConv3d

    class SubMConv3d(base):
        def __init__(self, *args, indice_key=None, **kwargs):
            super().__init__(*args, indice_key=indice_key, **kwargs)
            self.shared_key = indice_key
            if indice_key is not None:
                self.indice_key = indice_key + _shape_suffix(self.kernel_size)
            self.__dict__["_borrowed"] = {}  # kernel shape -> a layer of it, not a submodule

        def forward(self, input):
            first = None
            if sharing == "shared" and self.shared_key is not None:
                first = _first_shape(input.indice_dict, self.shared_key)
            if first is None or first == tuple(self.kernel_size):
                output = super().forward(input)
                if sharing == "shared" and self.shared_key is not None:
                    # spconv 1.x stored the map in the input's own dict, so layers run
                    # beside this one on the same input see it (both backends copy it)
                    input.indice_dict.setdefault(
                        self.indice_key, output.indice_dict[self.indice_key]
                    )
                return output
            return self._as_shape(first, input)

        def _as_shape(self, shape, input):
            """spconv 1.x's loop: the stored map's K offsets with this layer's first K weights."""
            volume = math.prod(shape)
            own = self.weight.shape
            if volume > math.prod(self.kernel_size):
                raise ValueError(
                    f"indice_key {self.shared_key!r}: a {tuple(self.kernel_size)} layer after a"
                    f" {shape} one has fewer weights than the map's {volume} offsets"
                )
            if shape not in self._borrowed:
                self._borrowed[shape] = base(
                    self.in_channels, self.out_channels, kernel_size=shape, stride=1,
                    padding=tuple(k // 2 for k in shape), bias=self.bias is not None,
                    indice_key=self.shared_key + _shape_suffix(shape),
                )  # fmt: skip
            # spconv 2's and the harness's layout: [out, k0, k1, k2, in], offsets row-major
            weight = self.weight.reshape(own[0], -1, own[-1])[:, :volume]
            parameters = {"weight": weight.reshape(own[0], *shape, own[-1]).contiguous()}
            if self.bias is not None:
                parameters["bias"] = self.bias
            return torch.func.functional_call(self._borrowed[shape], parameters, (input,))

    return SimpleNamespace(**{**vars_of(sp), "SubMConv3d": SubMConv3d})


def vars_of(sp) -> dict:
    """The public names of a backend namespace or module."""
    return {name: getattr(sp, name) for name in dir(sp) if not name.startswith("_")}
