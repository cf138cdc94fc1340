"""WaffleIron (Puy et al.): xy, xz, yz planes, per-channel scale, head on tokens."""

from methods.waffleiron.method import SegmenterMethod


class WaffleIron(SegmenterMethod):
    name = "waffleiron"
    summary = "WaffleIron: xy, xz and yz planes, layer scale, head on backbone tokens (L=48, C=256)"
    recipe = "methods:recipes/waffleiron.yaml"
