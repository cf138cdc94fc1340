"""Training augmentations (SPEC section 5): rotation, flip, scale, Instance CutMix with
geometry-aware resampling, PolarMix. All draw from the Generator they are given.

PolarMix and Instance CutMix run on every method's training scans before its pipeline
sees them (harness/data/dataset.py). Rotation, flip and scale are the pipeline's: a method
that owns its input calls `augmented(scan, augment, rng)` in its `training_sample`, the
harness's own draws (docs/plugins.md), or its authors' augmentation switched by the same keys.

Geometry and features normally move together. The official code transforms them
inconsistently (independent rotation angles, flip on geometry only, scale on features
only); `official_variant` reproduces that, which is why an augmented scan carries a
separate `feature_points` array.
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from harness import atomic
from harness.config import AugmentConfig
from harness.data.labels import IGNORE
from harness.data.scan import Scan
from harness.geometry import rotation_z
from harness.names import sanitise

# SPEC section 5: the classes whose instances are pasted, and where they may stand.
CUTMIX_CLASSES = ("bicycle", "motorcycle", "other-vehicle", "person", "bicyclist")
CUTMIX_SURFACES = ("road", "parking", "sidewalk")
MIN_INSTANCE_POINTS = 6  # "more than 5 points"
BEAM_HEIGHT = 0.05  # metres per z bin ("beam") in the geometry-aware resampling


@dataclass
class AugmentedScan:
    scan: Scan
    feature_points: np.ndarray  # (N, 3): the xyz the input features are computed from


def rotate_flip_scale(scan: Scan, config: AugmentConfig, rng: np.random.Generator) -> AugmentedScan:
    points = scan.points.astype(np.float64)
    angle = rng.uniform(-np.pi, np.pi) if config.rotation else 0.0
    flip = _flip_axis(rng) if config.flip else None
    factor = 1.0 + rng.uniform(-0.1, 0.1) if config.scale else 1.0
    if not config.official_variant:
        out = _flip(points @ rotation_z(angle).T, flip) * factor
        moved = replace(scan, points=out.astype(np.float32))
        return AugmentedScan(moved, moved.points)
    geometry = _flip(points @ rotation_z(angle).T, flip)
    feature_angle = rng.uniform(-np.pi, np.pi) if config.rotation else 0.0
    features = (points @ rotation_z(feature_angle).T) * factor
    return AugmentedScan(
        replace(scan, points=geometry.astype(np.float32)), features.astype(np.float32)
    )


def augmented(scan: Scan, config: AugmentConfig, rng: np.random.Generator) -> Scan:
    """`scan` rotated about z (uniform angle), flipped (x or y, 1/3 each, or not) and scaled
    (0.9-1.1), each switched by `config`, geometry and intensity kept together: the harness's
    augmentation for a method's own pipeline; labels, instances and order unchanged."""
    return rotate_flip_scale(scan, replace(config, official_variant=False), rng).scan


def _flip_axis(rng: np.random.Generator) -> int | None:
    """Flip x or y with probability 2/3 in all (1/3 each), else none."""
    choice = rng.integers(3)
    return None if choice == 2 else int(choice)


def _flip(points: np.ndarray, axis: int | None) -> np.ndarray:
    if axis is None:
        return points
    points = points.copy()
    points[:, axis] = -points[:, axis]
    return points


@dataclass
class InstanceBank:
    """Centred instances per class: xyz (xy mean 0, z min 0) and intensity."""

    class_ids: tuple[int, ...]
    instances: dict[int, list[np.ndarray]]  # class id -> list of (n, 4) float32

    def to_bytes(self) -> bytes:
        arrays = {"class_ids": np.array(self.class_ids, dtype=np.int64)}
        for c, items in self.instances.items():
            for i, item in enumerate(items):
                arrays[f"c{c}_{i}"] = item
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)
        return buffer.getvalue()

    @classmethod
    def from_file(cls, path: Path) -> InstanceBank:
        with np.load(path) as data:
            class_ids = tuple(int(c) for c in data["class_ids"])
            instances: dict[int, list[np.ndarray]] = {c: [] for c in class_ids}
            keys = sorted(
                (k for k in data.files if k != "class_ids"),
                key=lambda k: tuple(map(int, k[1:].split("_"))),
            )
            for key in keys:
                instances[int(key[1:].split("_")[0])].append(data[key])
        return cls(class_ids, instances)

    def counts(self) -> dict[int, int]:
        return {c: len(v) for c, v in self.instances.items()}


def extract_instances(scan: Scan, class_ids: tuple[int, ...]) -> dict[int, list[np.ndarray]]:
    """Every (class, instance) of `class_ids` with enough points, centred."""
    found: dict[int, list[np.ndarray]] = {c: [] for c in class_ids}
    if scan.labels is None or scan.instances is None:
        return found
    for c in class_ids:
        of_class = scan.labels == c
        for instance in np.unique(scan.instances[of_class]):
            where = of_class & (scan.instances == instance)
            if where.sum() < MIN_INSTANCE_POINTS:
                continue
            xyz = scan.points[where].astype(np.float32)
            xyz[:, :2] -= xyz[:, :2].mean(axis=0)
            xyz[:, 2] -= xyz[:, 2].min()
            found[c].append(np.column_stack([xyz, scan.intensity[where]]).astype(np.float32))
    return found


def bank_cache_path(
    cache_dir: Path,
    split_name: str,
    data: str,
    frames: list,
    class_ids: tuple[int, ...],
    code: tuple[Path, ...],
) -> Path:
    """The bank's cache file, keyed by everything the bank is built from: the content digest
    of the training frames' files (`data`, harness/data/content.py: relabelled scans build
    another bank), the frame list (a train+val bank is never reused by a train-only run),
    the class ids, the extraction parameters and the source of the `code` that reads and
    extracts them (an edited extraction never reuses an old bank)."""
    content = {
        "data": data,
        "frames": [list(f) for f in frames],
        "class_ids": list(class_ids),
        "min_instance_points": MIN_INSTANCE_POINTS,
        "code": [hashlib.sha256(Path(p).read_bytes()).hexdigest() for p in code],
    }
    key = hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()[:12]
    return Path(cache_dir) / "instance-banks" / f"{sanitise(split_name)}-{key}.npz"


def load_or_build_bank(scans, class_ids: tuple[int, ...], cache_file: Path) -> InstanceBank:
    """The bank from `scans` (an iterable of Scans), cached in `cache_file`."""
    if cache_file.is_file():
        return InstanceBank.from_file(cache_file)
    instances: dict[int, list[np.ndarray]] = {c: [] for c in class_ids}
    for scan in scans:
        for c, items in extract_instances(scan, class_ids).items():
            instances[c] += items
    bank = InstanceBank(class_ids, instances)
    atomic.write_bytes(cache_file, bank.to_bytes())
    return bank


def instance_cutmix(
    scan: Scan,
    bank: InstanceBank,
    surface_ids: tuple[int, ...],
    config: AugmentConfig,
    rng: np.random.Generator,
) -> Scan:
    """Paste bank instances onto random 1 m voxels of the surface classes."""
    if scan.labels is None:
        return scan
    surface = np.where(np.isin(scan.labels, surface_ids))[0]
    if len(surface) == 0:
        return scan
    # One random point per occupied 1 m voxel keeps pasted instances about 1 m apart.
    voxels = np.floor(scan.points[surface] / 1.0).astype(np.int64)
    order = rng.permutation(len(surface))
    _, first = np.unique(voxels[order], axis=0, return_index=True)
    spots = surface[order[first]]
    spots = spots[rng.permutation(len(spots))]
    planar = np.hypot(scan.points[:, 0], scan.points[:, 1])
    d_min, d_max = float(planar.min()), float(planar.max())
    pieces_xyz, pieces_int, pieces_lab, pieces_inst = (
        [scan.points],
        [scan.intensity],
        [scan.labels],
        [],
    )
    next_instance = int(scan.instances.max()) + 1 if scan.instances is not None and len(scan) else 1
    used = 0
    for c in bank.class_ids:
        items = bank.instances.get(c, [])
        if not items:
            continue  # a class with an empty bank is skipped
        wanted = int(rng.integers(config.cutmix_max_per_class))
        for _ in range(min(wanted, len(spots) - used)):
            where = scan.points[spots[used]].astype(np.float64)
            used += 1
            item = _jitter_instance(items[int(rng.integers(len(items)))], rng)
            if config.geometry_aware:
                item = geometry_aware_resample(
                    item, float(np.hypot(where[0], where[1])), d_min, d_max, rng
                )
            if len(item) == 0:
                continue
            pieces_xyz.append((item[:, :3] + where).astype(np.float32))
            pieces_int.append(item[:, 3].astype(np.float32))
            pieces_lab.append(np.full(len(item), c, dtype=np.int64))
            pieces_inst.append(np.full(len(item), next_instance, dtype=np.int64))
            next_instance += 1
    if len(pieces_xyz) == 1:
        return scan
    instances = None if scan.instances is None else np.concatenate([scan.instances] + pieces_inst)
    return _joined(scan, pieces_xyz, pieces_int, pieces_lab, instances)


def _joined(
    scan: Scan, xyz: list, intensity: list, labels: list, instances: np.ndarray | None
) -> Scan:
    """The scan made of the given pieces; pasted points have no laser row."""
    return replace(
        scan, points=np.concatenate(xyz), intensity=np.concatenate(intensity),
        labels=np.concatenate(labels), instances=instances, ring=None,
    )  # fmt: skip


def _jitter_instance(item: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Random flip, z-rotation U(-pi, pi) and scale 1 +- 0.1 of a centred instance."""
    xyz = item[:, :3].astype(np.float64)
    xyz = _flip(xyz, _flip_axis(rng))
    xyz = xyz @ rotation_z(rng.uniform(-np.pi, np.pi)).T
    xyz *= 1.0 + rng.uniform(-0.1, 0.1)
    return np.column_stack([xyz, item[:, 3]])


def geometry_aware_resample(
    item: np.ndarray, r: float, d_min: float, d_max: float, rng: np.random.Generator
) -> np.ndarray:
    """Up- or downsample an instance's beams (z bins) for its planar range r (SPEC section 5)."""
    ref = (d_max - d_min) / 3.0
    bins = np.floor(item[:, 2] / BEAM_HEIGHT).astype(np.int64)
    beams = np.unique(bins)
    if r < ref and ref > d_min:
        rate = (1.0 - (r - d_min) / (ref - d_min)) / 2.0
        chosen = rng.choice(beams, int(len(beams) * rate), replace=False)
        added = []
        for beam in chosen:
            new = item[bins == beam].copy()
            new[:, 2] *= rng.uniform(0.9, 1.1)
            new[:, 3] = 0.0
            added.append(new)
        return np.concatenate([item] + added) if added else item
    if r > ref and d_max > ref:
        rate = ((r - ref) / (d_max - ref)) / 2.0
        chosen = rng.choice(beams, int(len(beams) * rate), replace=False)
        return item[~np.isin(bins, chosen)]
    return item


def polarmix(
    scan: Scan, other: Scan, instance_ids: tuple[int, ...], rng: np.random.Generator
) -> Scan:
    """With p = 0.5 swap a random half-plane with `other`; then paste `other`'s points of
    `instance_ids` three times (as is and two random z-rotations)."""
    if scan.labels is None or other.labels is None:
        return scan
    parts_xyz, parts_int, parts_lab = [scan.points], [scan.intensity], [scan.labels]
    if rng.random() < 0.5:
        start = rng.uniform(-np.pi, np.pi)

        def in_half(points):
            return np.mod(np.arctan2(points[:, 1], points[:, 0]) - start, 2 * np.pi) < np.pi

        keep = ~in_half(scan.points)
        take = in_half(other.points)
        parts_xyz = [scan.points[keep], other.points[take]]
        parts_int = [scan.intensity[keep], other.intensity[take]]
        parts_lab = [scan.labels[keep], other.labels[take]]
    things = np.isin(other.labels, instance_ids) & (other.labels != IGNORE)
    if things.any():
        xyz = other.points[things].astype(np.float64)
        for angle in (0.0, rng.uniform(-np.pi, np.pi), rng.uniform(-np.pi, np.pi)):
            parts_xyz.append((xyz @ rotation_z(angle).T).astype(np.float32))
            parts_int.append(other.intensity[things])
            parts_lab.append(other.labels[things])
    return _joined(scan, parts_xyz, parts_int, parts_lab, None)
