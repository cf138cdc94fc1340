"""WaffleIron (Puy et al.): xy, xz, yz planes, per-channel scale, head on tokens."""

from harness.train.method import register
from methods.common import SegmenterMethod


class WaffleIron(SegmenterMethod):
    name = "waffleiron"
    summary = "WaffleIron: xy, xz and yz planes, layer scale, head on backbone tokens (L=48, C=256)"
    planes_cycle = ["xy", "xz", "yz"]
    gate = False
    layer_skip = False
    head_skip = False
    depth = 48
    lr = 0.001
    max_points = 20_000
    drop_unlabeled = False


register(WaffleIron())
