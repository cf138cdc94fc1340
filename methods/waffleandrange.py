"""WaffleAndRange (Fusaro et al.): WaffleIron plus a range-image plane."""

from harness.method import register
from methods.common import SegmenterMethod


class WaffleAndRange(SegmenterMethod):
    name = "waffleandrange"
    summary = "WaffleAndRange: xy, xz, yz and range planes, layer scale (L=48, C=256)"
    planes_cycle = ["xy", "xz", "yz", "range"]
    gate = False
    layer_skip = False
    head_skip = True
    depth = 48
    lr = 0.002
    max_points = 20_000
    drop_unlabeled = False


register(WaffleAndRange())
