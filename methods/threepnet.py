"""3PNet (Mosco et al.): five point-plane projections, swish gate, layer skip."""

from harness.train.method import register
from methods.common import SegmenterMethod


class ThreePNet(SegmenterMethod):
    name = "3pnet"
    summary = "3PNet: polar, xy, xz, yz and range planes, swish gate, layer skip (L=50, C=256)"
    planes_cycle = ["polar", "xy", "xz", "yz", "range"]
    gate = True
    layer_skip = True
    head_skip = True
    depth = 50
    lr = 0.002
    max_points = 200_000
    drop_unlabeled = True


register(ThreePNet())
