"""WaffleAndRange (Fusaro et al.): WaffleIron plus a range-image plane."""

from methods.waffleiron.method import SegmenterMethod


class WaffleAndRange(SegmenterMethod):
    name = "waffleandrange"
    summary = "WaffleAndRange: xy, xz, yz and range planes, layer scale (L=48, C=256)"
    recipe = "methods:recipes/waffleandrange.yaml"
