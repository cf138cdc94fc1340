"""The authors' preprocessing (their PCDataset and Collate) run on one harness Scan, and a
point-by-point comparison with the harness's preprocessing.

Nothing of the official code is copied: their dataset class is imported from the checkout
and fed the scan through a `load_pc` that returns it. The labels handed to their pipeline
are the point indices 0..M-1, so whatever their voxelisation and crop keep can be read back
as indices into the scan. WaffleAndRange computes neighbours and upsampling indices with
its own CUDA KD-tree inside its training loop; a scipy KD-tree on the same points stands
in for it, so what is compared there are neighbour sets, not the library call.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from harness.config import RunConfig
from harness.data.preprocess import (
    NeighbourSearch,
    Sample,
    neighbor_indices,
    point_features,
    upsample_index,
)
from harness.data.projections import PlaneSpec, cell_index
from harness.data.scan import Scan
from harness.data.splits import Split
from methods.waffleiron.official import REPOSITORIES

# The official configs pick each Cartesian plane by the axis it projects along; the codes
# differ between WaffleIron and the two repositories derived from it.
PLANE_CODES = {
    "waffleiron": {"yz": 0, "xz": 1, "xy": 2},
    "waffleandrange": {"yz": 1, "xz": 2, "xy": 3},
    "3pnet": {"yz": 1, "xz": 2, "xy": 3},
}
# Where the official code puts its non-Cartesian planes (it hard-codes them).
FIXED_PLANES = {"waffleiron": ((), ()), "waffleandrange": ((), ("range",)), "3pnet": (("polar",), ("range",))}  # fmt: skip
OFFICIAL_FEATURES = ["intensity", "xyz", "radius"]  # the configs of all three: 5 inputs


@dataclass
class OfficialSample:
    """The official pipeline's output for one scan, with its points as scan indices."""

    kept: np.ndarray  # (N,) scan index of each official point, in the official order
    features: np.ndarray  # (N, 5) float32
    cells: np.ndarray  # (P, N) int64
    neighbors: np.ndarray  # (N, K + 1) scan indices
    upsample: np.ndarray  # (M,) scan index of the kept point each scan point takes
    inputs: tuple  # (features, cells, occupied, neighbors) tensors for the models


@dataclass(frozen=True)
class TrainingDraws:
    """The random draws of one training sample, given, so that the authors' training path
    and the harness's can be run on the same ones: the voxelisation's shuffle of the scan,
    the scan point the max_points crop centres on, and the augmentation as the authors'
    transforms draw it (uniform numbers u in [0, 1) turned into angle, flip and scale)."""

    permutation: np.ndarray  # (M,) the shuffle before the first-point-per-voxel pick
    centre: int  # scan index of the crop's centre (a kept point)
    rotation_u: float  # geometry angle (2u - 1) * pi
    feature_rotation_u: float  # angle of the features' copy of x, y
    flip: int | None  # geometry axis 0 or 1, None: no flip
    scale_u: float  # feature scale 1 + (2u - 1) * 0.1

    def angle(self, u: float) -> float:
        """The angle the authors' Rotation makes of u: computed in float32 by torch."""
        return float((2 * torch.tensor(u, dtype=torch.float32) - 1) * np.pi)

    @property
    def scale(self) -> float:
        return (2 * float(np.float32(self.scale_u)) - 1) * 0.1


class GivenGenerator:
    """Stands for the harness's np.random.Generator of one training sample in the authors'
    training order, answering its draws with `draws`: the voxelisation's permutation, the
    crop centre's position among the voxelisation's kept points `kept`, then angle, flip, scale and the
    features' angle (augment.rotate_flip_scale's order)."""

    def __init__(self, draws: TrainingDraws, kept: np.ndarray):
        self.draws, self.kept = draws, kept
        self.angles = [draws.angle(draws.rotation_u), draws.angle(draws.feature_rotation_u)]

    def permutation(self, count: int) -> np.ndarray:
        assert count == len(self.draws.permutation)
        return self.draws.permutation.copy()

    def integers(self, high: int) -> int:
        if high == 3:  # augment._flip_axis: 0, 1 or 2 (none)
            return 2 if self.draws.flip is None else self.draws.flip
        # The centre's position among `kept` (in the harness's other order, whose kept
        # points differ, the same position).
        return min(int(np.searchsorted(self.kept, self.draws.centre)), high - 1)

    def uniform(self, low: float, high: float) -> float:
        if (low, high) == (-0.1, 0.1):
            return self.draws.scale
        assert (low, high) == (-np.pi, np.pi)
        return self.angles.pop(0)


def official_training_sample(
    checkout: Path, scan: Scan, config: RunConfig, split: Split, draws: TrainingDraws
) -> OfficialSample:
    """WaffleIron's PCDataset in its training phase with the augmentations its launcher
    builds for SemanticKITTI (max_points crop, rotation of the geometry and of the
    features' x, y, flip of x or y with p = 2/3, scale of the features by 1 +- 0.1), torch's
    random draws replaced by `draws`. Its output keeps no upsampling index (training)."""
    transforms = REPOSITORIES["waffleiron"].import_module(checkout, "utils.transforms")
    augmentations = transforms.Compose([
        transforms.LimitNumPoints(dims=(0, 1, 2), max_point=config.data.max_points, random=True),
        transforms.Rotation(inplace=True, dim=2),
        transforms.Rotation(inplace=True, dim=6),
        transforms.RandomApply(transforms.FlipXY(inplace=True), prob=2 / 3),
        transforms.Scale(inplace=True, dims=(4, 5, 6, 7), range=0.1),
    ])  # fmt: skip
    module, dataset = _official_dataset("waffleiron", checkout, scan, config, split, "train",
                                        augmentations)  # fmt: skip
    limit = augmentations.transformations[0]
    position = {}

    def limit_recording(pc, labels):  # where the centre sits in their order
        position["centre"] = int(np.flatnonzero(np.asarray(labels) == draws.centre)[0])
        return limit(pc, labels)

    augmentations.transformations[0] = limit_recording
    uniforms = [draws.rotation_u, draws.feature_rotation_u,
                0.0 if draws.flip is not None else 0.9, draws.scale_u]  # fmt: skip

    def randint(high, size, **_):
        value = position["centre"] if high != 2 else draws.flip
        return torch.tensor([value])

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(torch, "randperm", lambda n, **_: torch.from_numpy(draws.permutation))
        patch.setattr(torch, "rand", lambda *_, **__: torch.tensor([uniforms.pop(0)]))
        patch.setattr(torch, "randint", randint)
        item = dataset[0]
    assert not uniforms, "the authors' transforms drew fewer numbers than expected"
    kept = np.asarray(item[1], dtype=np.int64)
    batch = module.Collate()([item])
    inputs = (batch["feat"], batch["cell_ind"], batch["occupied_cells"], batch["neighbors_emb"])
    return OfficialSample(kept, item[0][0].T.astype(np.float32), np.asarray(item[2][0], np.int64),
                          kept[item[3][0].T], np.zeros(0, np.int64), inputs)  # fmt: skip


def official_cloud(scan: Scan, with_ring: bool) -> np.ndarray:
    """The scan as the official loaders return it: float32 x, y, z, intensity (+ laser id)."""
    columns = [scan.points, scan.intensity[:, None]]
    if with_ring:
        columns.append(scan.ring[:, None])
    return np.concatenate(columns, axis=1).astype(np.float32)


def _official_dataset(kind, checkout, scan, config, split, phase="val", augmentations=None):
    """The authors' PCDataset of one item, `scan`, whose labels are its point indices."""
    module = REPOSITORIES[kind].import_module(checkout, "datasets.pc_dataset")
    planes = list(config.model.planes)
    head, tail = FIXED_PLANES[kind]
    middle = planes[len(head) : len(planes) - len(tail)]
    if tuple(planes[: len(head)]) != head or tuple(planes[len(planes) - len(tail) :]) != tail:
        raise ValueError(
            f"{kind}: the official code needs the planes {head} ... {tail}, got {planes}"
        )
    codes = [0] * len(head) + [PLANE_CODES[kind][p] for p in middle] + [0] * len(tail)
    cloud = official_cloud(scan, with_ring=kind == "3pnet" and scan.ring is not None)

    class OneScan(module.PCDataset):
        def load_pc(self, index):
            return cloud, np.arange(len(cloud)), "scan"

        def __len__(self):
            return 1

    dataset = OneScan(
        phase=phase, input_feat=OFFICIAL_FEATURES, voxel_size=split.voxel_size,
        dim_proj=codes, grids_shape=[list(config.model.grids[p]) for p in planes],
        fov_xyz=(tuple(split.crop_min), tuple(split.crop_max)),
        num_neighbors=config.data.neighbors, train_augmentations=augmentations,
    )  # fmt: skip
    return module, dataset


def official_preprocess(
    kind: str, checkout: Path, scan: Scan, config: RunConfig, split: Split
) -> OfficialSample:
    module, dataset = _official_dataset(kind, checkout, scan, config, split)
    recorded = {}
    crop = dataset.crop_to_fov

    def recording_crop(pc, labels):
        pc, labels = crop(pc, labels)
        recorded["kept"] = np.asarray(labels, dtype=np.int64)
        return pc, labels

    dataset.crop_to_fov = recording_crop
    item = dataset[0]
    kept = recorded["kept"]
    batch = module.Collate()([item])
    if kind == "waffleandrange":  # (feat, pc, labels, cells, pc_orig, name); KD-tree stand-in
        xyz, cells, everything = item[1], item[3], item[4]
        tree = cKDTree(xyz)
        _, neighbors = tree.query(xyz, k=config.data.neighbors + 1)
        _, upsample = tree.query(everything, k=1)
        neighbors_tensor = torch.from_numpy(neighbors.T[None].astype(np.int64))
    else:  # (feat, labels, cells, neighbours, upsample, name)
        cells, neighbors, upsample = item[2], item[3][0].T, item[4]
        neighbors_tensor = batch["neighbors_emb"]
    features = item[0][0].T.astype(np.float32)
    inputs = (batch["feat"], batch["cell_ind"], batch["occupied_cells"], neighbors_tensor)
    return OfficialSample(
        kept, features, np.asarray(cells[0], dtype=np.int64), kept[neighbors],
        kept[np.asarray(upsample)], inputs,
    )  # fmt: skip


@dataclass
class Differences:
    """How many points differ at each step between the official and the harness output."""

    official_kept: int
    harness_kept: int
    common_kept: int
    features: int = 0
    cells: dict[str, int] = field(default_factory=dict)
    neighbors: int = 0  # points whose neighbour set differs, ties excluded
    neighbor_ties: int = 0  # ... differ only among points at the same distance
    upsample: int = 0
    upsample_ties: int = 0

    def line(self) -> str:
        cells = ", ".join(f"{k} {v}" for k, v in self.cells.items())
        return (
            f"kept official {self.official_kept} harness {self.harness_kept} common {self.common_kept}; "
            f"features {self.features}; cells {cells}; neighbours {self.neighbors} (+{self.neighbor_ties} ties); "
            f"upsampling {self.upsample} (+{self.upsample_ties} ties)"
        )


def compare(
    official: OfficialSample,
    planes: tuple[PlaneSpec, ...],
    scan: Scan,
    kept: np.ndarray,
    features: np.ndarray,
    cells: np.ndarray,
    neighbors: np.ndarray,
    upsample: np.ndarray,
) -> Differences:
    """Count differing points; harness arrays are in the harness order of `kept`, its
    neighbours and upsampling indices index `kept`. Points kept by one side only are
    counted in the kept figures and left out of the others."""
    common, ours, theirs = np.intersect1d(kept, official.kept, return_indices=True)
    result = Differences(len(official.kept), len(kept), len(common))
    result.features = int(np.any(features[ours] != official.features[theirs], axis=1).sum())
    for row, plane in enumerate(planes):
        result.cells[plane.kind] = int((cells[row, ours] != official.cells[row, theirs]).sum())
    points = np.asarray(scan.points, dtype=np.float64)
    mine = np.sort(kept[neighbors[ours]], axis=1)
    their = np.sort(official.neighbors[theirs], axis=1)
    differ = np.where(np.any(mine != their, axis=1))[0]
    ties = _same_distances(points, common[differ], mine[differ], their[differ])
    result.neighbor_ties, result.neighbors = int(ties.sum()), int((~ties).sum())
    nearest = kept[upsample]
    differ = np.where(nearest != official.upsample)[0]
    ties = _same_distances(points, differ, nearest[differ, None], official.upsample[differ, None])
    result.upsample_ties, result.upsample = int(ties.sum()), int((~ties).sum())
    return result


def compare_sample(official: OfficialSample, planes, scan: Scan, sample: Sample) -> Differences:
    """The harness's whole preprocessing against the official one."""
    return compare(official, planes, scan, sample.kept, sample.features, sample.cells,
                   sample.neighbors, sample.upsample)  # fmt: skip


def compare_steps(official: OfficialSample, planes, scan: Scan, k: int) -> Differences:
    """Each harness step after the crop applied to the official kept points, so that a
    difference in the kept set does not hide or cause differences downstream."""
    kept = official.kept
    xyz = scan.points[kept]
    ring = scan.ring[kept] if scan.ring is not None else None
    search = NeighbourSearch(xyz)
    cells = np.stack([cell_index(xyz, plane, ring) for plane in planes])
    return compare(official, planes, scan, kept, point_features(xyz, scan.intensity[kept]), cells,
                   neighbor_indices(xyz, k, search), upsample_index(search, scan.points, kept))  # fmt: skip


def _same_distances(points, centres, ours, theirs) -> np.ndarray:
    """True where two index sets around each centre have the same sorted distances."""
    if len(centres) == 0:
        return np.zeros(0, dtype=bool)
    centre = points[centres][:, None, :]
    d_ours = np.sort(np.linalg.norm(points[ours] - centre, axis=2), axis=1)
    d_theirs = np.sort(np.linalg.norm(points[theirs] - centre, axis=2), axis=1)
    return np.all(d_ours == d_theirs, axis=1)
