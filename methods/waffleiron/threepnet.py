"""3PNet (Mosco et al.): five point-plane projections, swish gate, layer skip."""

from methods.waffleiron.method import SegmenterMethod


class ThreePNet(SegmenterMethod):
    name = "3pnet"
    summary = "3PNet: polar, xy, xz, yz and range planes, swish gate, layer skip (L=50, C=256)"
    recipe = "methods:recipes/3pnet.yaml"
