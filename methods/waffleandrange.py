"""WaffleAndRange (Fusaro et al.): WaffleIron plus a range-image plane."""

from harness.config import RunConfig
from harness.data.splits import Split
from harness.train.method import register
from methods.common import SegmenterMethod

# The authors' pipeline fills only the top 32 rows of its 64 x 1024 range grid, with a
# +10 / -30 degree field of view, on every dataset (its datasets/pc_dataset.py).
OFFICIAL_RANGE_ROWS = 32
OFFICIAL_RANGE_FOV = (10.0, -30.0)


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

    def default_config(self, split: Split) -> RunConfig:
        config = super().default_config(split)
        config.model.range_rows = OFFICIAL_RANGE_ROWS
        config.model.range_fov_up, config.model.range_fov_down = OFFICIAL_RANGE_FOV
        return config


register(WaffleAndRange())
