"""A simulated spinning LiDAR ray-cast into procedurally generated streets.

Each sequence is one straight street along +x, built once from the seed: a road
with a dashed centre line, parking strips, raised sidewalks with curbs, terrain,
buildings with fences in the gaps, trees (trunk + crown), bushes, poles, traffic
signs, parked and oncoming cars, trucks, pedestrians and parked bicycles. The
sensor drives along the street; every scan casts one ray per (beam, azimuth step)
against the scene's boxes, vertical cylinders, spheres and the ground plane, then
adds range noise, per-material remission and dropped returns. Files are written in
SemanticKITTI format with raw semantic and instance ids, so the real reader and the
real pipeline run on them. The same seed gives byte-identical files.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from harness import atomic
from harness.data import semantickitti
from harness.errors import ConfigError

# Raw SemanticKITTI ids used by the simulator.
RAW = {
    "outlier": 1, "car": 10, "bicycle": 11, "truck": 18, "person": 30, "road": 40,
    "parking": 44, "sidewalk": 48, "building": 50, "fence": 51, "lane-marking": 60,
    "vegetation": 70, "trunk": 71, "terrain": 72, "pole": 80, "traffic-sign": 81,
}  # fmt: skip

# Mean and spread of remission (0..1) per raw id: what makes flat classes separable.
REMISSION = {
    1: (0.1, 0.05), 10: (0.12, 0.05), 11: (0.3, 0.1), 18: (0.2, 0.05), 30: (0.25, 0.08),
    40: (0.22, 0.04), 44: (0.3, 0.05), 48: (0.35, 0.05), 50: (0.18, 0.06), 51: (0.4, 0.1),
    60: (0.8, 0.08), 70: (0.45, 0.12), 71: (0.3, 0.06), 72: (0.5, 0.08), 80: (0.3, 0.05),
    81: (0.9, 0.05),
}  # fmt: skip

_REMISSION_MEAN = np.zeros(max(REMISSION) + 1)
_REMISSION_SPREAD = np.zeros(max(REMISSION) + 1)
for _raw, (_mean, _spread) in REMISSION.items():
    _REMISSION_MEAN[_raw], _REMISSION_SPREAD[_raw] = _mean, _spread

GROUND_Z = 0.0  # the world frame has the ground at z = 0; the sensor sits at `height`
ROAD_HALF = 4.0
PARKING_OUTER = 6.5
SIDEWALK_OUTER = 9.0
CURB_HEIGHT = 0.15


@dataclass(frozen=True)
class Sensor:
    """A spinning LiDAR; the default is a scaled-down Velodyne HDL-64E."""

    beams: int = 32
    azimuth_steps: int = 512
    fov_up: float = 2.0  # degrees
    fov_down: float = -24.8
    max_range: float = 50.0
    height: float = 1.73
    range_noise: float = 0.02  # metres, standard deviation
    drop_rate: float = 0.04  # fraction of returns lost at random

    def __post_init__(self) -> None:
        if self.beams < 1 or self.azimuth_steps < 1:
            raise ConfigError("toy sensor: beams and azimuth_steps must be at least 1")
        if self.fov_up <= self.fov_down:
            raise ConfigError("toy sensor: fov_up must be above fov_down")


@dataclass(frozen=True)
class ToySequence:
    name: str
    scans: int
    without: tuple[str, ...] = ()  # classes never placed in this sequence


@dataclass(frozen=True)
class ToyConfig:
    seed: int
    sensor: Sensor
    sequences: tuple[ToySequence, ...]
    step: float = 2.0  # metres driven between scans


@dataclass
class Scene:
    """Primitives of one street; each kind is a set of parallel arrays."""

    box_center: np.ndarray  # (B, 3)
    box_half: np.ndarray  # (B, 3)
    box_yaw: np.ndarray  # (B,)
    box_raw: np.ndarray
    box_instance: np.ndarray
    cyl_center: np.ndarray  # (C, 2)
    cyl_z: np.ndarray  # (C, 2) bottom, top
    cyl_radius: np.ndarray
    cyl_raw: np.ndarray
    cyl_instance: np.ndarray
    sph_center: np.ndarray  # (S, 3)
    sph_radius: np.ndarray
    sph_raw: np.ndarray
    parking: list[tuple[float, float, float]] = field(default_factory=list)  # (side, x0, x1)


class _SceneBuilder:
    def __init__(self) -> None:
        self.boxes: list[tuple] = []
        self.cylinders: list[tuple] = []
        self.spheres: list[tuple] = []
        self.parking: list[tuple[float, float, float]] = []
        self.next_instance = 1

    def instance(self) -> int:
        self.next_instance += 1
        return self.next_instance - 1

    def box(self, center, half, yaw, raw, instance=0) -> None:
        self.boxes.append((tuple(center), tuple(half), yaw, raw, instance))

    def cylinder(self, x, y, z0, z1, radius, raw, instance=0) -> None:
        self.cylinders.append(((x, y), (z0, z1), radius, raw, instance))

    def sphere(self, center, radius, raw) -> None:
        self.spheres.append((tuple(center), radius, raw))

    def build(self) -> Scene:
        b, c, s = self.boxes, self.cylinders, self.spheres

        def column(rows, i, dtype, width=None):
            shape = (len(rows), width) if width else (len(rows),)
            return np.array([r[i] for r in rows], dtype=dtype).reshape(shape)

        return Scene(
            column(b, 0, np.float64, 3), column(b, 1, np.float64, 3), column(b, 2, np.float64),
            column(b, 3, np.int64), column(b, 4, np.int64),
            column(c, 0, np.float64, 2), column(c, 1, np.float64, 2), column(c, 2, np.float64),
            column(c, 3, np.int64), column(c, 4, np.int64),
            column(s, 0, np.float64, 3), column(s, 1, np.float64), column(s, 2, np.int64),
            list(self.parking),
        )  # fmt: skip


def generate_scene(rng: np.random.Generator, x_min: float, x_max: float, without=()) -> Scene:
    """A street between x_min and x_max; classes in `without` are never placed."""
    out = _SceneBuilder()
    allowed = set(RAW) - set(without)
    for side in (-1.0, 1.0):
        _street_side(out, rng, side, x_min, x_max, allowed)
    # Oncoming traffic in the far lane; the sensor drives in the near lane (y < 0).
    x = x_min + rng.uniform(0, 15)
    while x < x_max:
        if "truck" in allowed and rng.random() < 0.2:
            _truck(out, rng, x, 2.0, rng.normal(0, 0.05))
        elif "car" in allowed:
            _car(out, rng, x, 2.0, rng.normal(0, 0.05))
        x += rng.uniform(12, 30)
    return out.build()


def _street_side(out: _SceneBuilder, rng, side: float, x_min: float, x_max: float, allowed) -> None:
    # Sidewalk slab: its top and its curb face are both sidewalk.
    width = SIDEWALK_OUTER - PARKING_OUTER
    out.box(
        ((x_min + x_max) / 2, side * (PARKING_OUTER + width / 2), CURB_HEIGHT / 2),
        ((x_max - x_min) / 2, width / 2, CURB_HEIGHT / 2),
        0.0,
        RAW["sidewalk"],
    )
    # Parking strips with parked cars and trucks; the rest of the strip is road.
    x = x_min
    while x < x_max:
        length = rng.uniform(10, 30)
        if rng.random() < 0.5:
            out.parking.append((side, x, x + length))
            spot = x + rng.uniform(0.5, 3)
            while spot + 5 < x + length:
                y = side * (ROAD_HALF + 1.25)
                if "truck" in allowed and rng.random() < 0.15:
                    _truck(out, rng, spot + 4, y, rng.normal(0, 0.03))
                    spot += 10
                elif "car" in allowed and rng.random() < 0.75:
                    _car(out, rng, spot + 2.3, y, rng.normal(0, 0.05))
                spot += rng.uniform(5, 7)
        x += length + rng.uniform(2, 10)
    # Street furniture on the sidewalk.
    x = x_min + rng.uniform(0, 10)
    while x < x_max:
        y = side * (SIDEWALK_OUTER - 0.4)
        kind = rng.random()
        if kind < 0.35:
            _pole(out, rng, x, y, allowed, sign=rng.random() < 0.4)
        elif kind < 0.6 and "person" in allowed:
            _person(
                out,
                rng,
                x + rng.uniform(-1, 1),
                side * rng.uniform(PARKING_OUTER + 0.5, SIDEWALK_OUTER - 0.3),
            )
        elif kind < 0.75 and "bicycle" in allowed:
            _bicycle(out, rng, x, side * (PARKING_OUTER + 0.6))
        elif kind < 0.95:
            _tree(out, rng, x, side * (SIDEWALK_OUTER + rng.uniform(0.8, 2.5)))
        x += rng.uniform(4, 12)
    # Bushes on the terrain band.
    for _ in range(int((x_max - x_min) / 8)):
        r = rng.uniform(0.4, 1.0)
        out.sphere(
            (rng.uniform(x_min, x_max), side * rng.uniform(SIDEWALK_OUTER + 1, 12), r * 0.4),
            r,
            RAW["vegetation"],
        )
    # Building facades with fences in the gaps.
    x = x_min
    while x < x_max:
        length = rng.uniform(8, 25)
        depth, height = rng.uniform(8, 15), rng.uniform(4, 14)
        front = rng.uniform(12.5, 16)
        out.box(
            (x + length / 2, side * (front + depth / 2), height / 2),
            (length / 2, depth / 2, height / 2),
            0.0,
            RAW["building"],
        )
        gap = rng.uniform(3, 12)
        fence_height = rng.uniform(1.0, 2.0)
        out.box(
            (x + length + gap / 2, side * (front + 0.5), fence_height / 2),
            (gap / 2, 0.04, fence_height / 2),
            0.0,
            RAW["fence"],
        )
        x += length + gap


def _car(out: _SceneBuilder, rng, x, y, yaw) -> None:
    inst = out.instance()
    length, width = rng.uniform(3.8, 4.8), rng.uniform(1.7, 1.95)
    body = rng.uniform(0.7, 0.9)
    out.box((x, y, 0.3 + body / 2), (length / 2, width / 2, body / 2), yaw, RAW["car"], inst)
    cabin = rng.uniform(0.45, 0.6)
    shift = rng.uniform(-0.4, 0.0) * length / 4
    out.box(
        (x + shift * np.cos(yaw), y + shift * np.sin(yaw), 0.3 + body + cabin / 2),
        (length * 0.27, width * 0.45, cabin / 2),
        yaw,
        RAW["car"],
        inst,
    )


def _truck(out: _SceneBuilder, rng, x, y, yaw) -> None:
    inst = out.instance()
    length, height = rng.uniform(6.5, 9.0), rng.uniform(2.8, 3.6)
    out.box((x, y, 0.5 + height / 2), (length / 2, 1.25, height / 2), yaw, RAW["truck"], inst)
    cab = 2.2
    offset = length / 2 + cab / 2 + 0.1
    out.box(
        (x + offset * np.cos(yaw), y + offset * np.sin(yaw), 0.5 + 1.2),
        (cab / 2, 1.2, 1.2),
        yaw,
        RAW["truck"],
        inst,
    )


def _person(out: _SceneBuilder, rng, x, y) -> None:
    out.cylinder(
        x, y, 0.0, rng.uniform(1.55, 1.9), rng.uniform(0.2, 0.3), RAW["person"], out.instance()
    )


def _bicycle(out: _SceneBuilder, rng, x, y) -> None:
    out.box((x, y, 0.55), (0.85, 0.06, 0.45), rng.normal(0, 0.2), RAW["bicycle"], out.instance())


def _pole(out: _SceneBuilder, rng, x, y, allowed, sign: bool) -> None:
    # Sign posts are short enough for the upper beams to see the plate.
    height = rng.uniform(2.4, 3.2) if sign else rng.uniform(3.5, 7.0)
    out.cylinder(x, y, 0.0, height, rng.uniform(0.06, 0.12), RAW["pole"])
    if sign and "traffic-sign" in allowed:
        size = rng.uniform(0.3, 0.45)
        out.box((x, y, height - size), (0.03, size, size), rng.normal(0, 0.3), RAW["traffic-sign"])


def _tree(out: _SceneBuilder, rng, x, y) -> None:
    trunk = rng.uniform(1.8, 3.5)
    out.cylinder(x, y, 0.0, trunk, rng.uniform(0.12, 0.3), RAW["trunk"])
    crown = rng.uniform(1.3, 2.8)
    out.sphere((x, y, trunk + crown * 0.8), crown, RAW["vegetation"])


def ground_class(x: np.ndarray, y: np.ndarray, scene: Scene) -> np.ndarray:
    """Raw class of the ground plane at (x, y): road, lane marking, parking or terrain."""
    ay = np.abs(y)
    raw = np.where(ay < PARKING_OUTER, RAW["road"], RAW["terrain"])
    dashes = (ay < 0.1) & (np.mod(x, 6.0) < 3.0)
    raw = np.where(dashes, RAW["lane-marking"], raw)
    for side, x0, x1 in scene.parking:
        inside = (
            (np.sign(y) == side) & (ay >= ROAD_HALF) & (ay < PARKING_OUTER) & (x >= x0) & (x < x1)
        )
        raw = np.where(inside, RAW["parking"], raw)
    return raw


def cast_rays(scene: Scene, origin: np.ndarray, directions: np.ndarray, max_range: float):
    """Nearest hit of each ray: distance (inf where none), raw class and instance of the hit."""
    n = len(directions)
    best_t = np.full(n, np.inf)
    best_raw = np.zeros(n, dtype=np.int64)
    best_inst = np.zeros(n, dtype=np.int64)

    def take(t, raw, inst):
        closer = t < best_t
        best_t[closer], best_raw[closer], best_inst[closer] = t[closer], raw[closer], inst[closer]

    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # Ground plane.
        dz = directions[:, 2]
        t = np.where(dz < -1e-9, (GROUND_Z - origin[2]) / dz, np.inf)
        hit = origin[None, :2] + t[:, None] * directions[:, :2]
        finite = np.isfinite(t)
        raw = np.zeros(n, dtype=np.int64)
        raw[finite] = ground_class(hit[finite, 0], hit[finite, 1], scene)
        take(t, raw, np.zeros(n, dtype=np.int64))

        near = _near(
            scene.box_center[:, :2],
            np.linalg.norm(scene.box_half[:, :2], axis=1),
            origin,
            max_range,
        )
        if near.any():
            t, idx = _hit_boxes(
                origin,
                directions,
                scene.box_center[near],
                scene.box_half[near],
                scene.box_yaw[near],
            )
            take(t, scene.box_raw[near][idx], scene.box_instance[near][idx])
        near = _near(scene.cyl_center, scene.cyl_radius, origin, max_range)
        if near.any():
            t, idx = _hit_cylinders(
                origin,
                directions,
                scene.cyl_center[near],
                scene.cyl_z[near],
                scene.cyl_radius[near],
            )
            take(t, scene.cyl_raw[near][idx], scene.cyl_instance[near][idx])
        near = _near(scene.sph_center[:, :2], scene.sph_radius, origin, max_range)
        if near.any():
            t, idx = _hit_spheres(
                origin, directions, scene.sph_center[near], scene.sph_radius[near]
            )
            take(t, scene.sph_raw[near][idx], np.zeros(len(idx), dtype=np.int64))
    best_t[best_t > max_range] = np.inf
    return best_t, best_raw, best_inst


def _near(center_xy, radius, origin, max_range) -> np.ndarray:
    return np.linalg.norm(center_xy - origin[None, :2], axis=1) - radius < max_range


def _first_positive(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per ray (row): smallest positive distance over primitives (columns) and its column."""
    t = np.where(t > 1e-6, t, np.inf)
    idx = np.argmin(t, axis=1)
    return t[np.arange(len(t)), idx], idx


def _hit_boxes(origin, directions, center, half, yaw):
    # Rotate the rays into each box's frame, then intersect axis-aligned slabs.
    c, s = np.cos(yaw), np.sin(yaw)
    dx, dy, dz = directions[:, 0:1], directions[:, 1:2], directions[:, 2:3]
    ox, oy = origin[0] - center[:, 0], origin[1] - center[:, 1]
    local_d = (dx * c + dy * s, -dx * s + dy * c, np.broadcast_to(dz, (len(directions), len(yaw))))
    local_o = (ox * c + oy * s, -ox * s + oy * c, origin[2] - center[:, 2])
    t_near = np.full((len(directions), len(yaw)), -np.inf)
    t_far = np.full_like(t_near, np.inf)
    for axis in range(3):
        t1 = (-half[:, axis] - local_o[axis]) / local_d[axis]
        t2 = (half[:, axis] - local_o[axis]) / local_d[axis]
        t_near = np.fmax(t_near, np.fmin(t1, t2))
        t_far = np.fmin(t_far, np.fmax(t1, t2))
    t = np.where(t_far >= t_near, t_near, np.inf)
    return _first_positive(t)


def _hit_cylinders(origin, directions, center, z_range, radius):
    ox, oy = origin[0] - center[:, 0], origin[1] - center[:, 1]
    dx, dy = directions[:, 0:1], directions[:, 1:2]
    a = dx * dx + dy * dy
    b = 2 * (dx * ox + dy * oy)
    c = ox * ox + oy * oy - radius * radius
    disc = b * b - 4 * a * c
    t = (-b - np.sqrt(disc)) / (2 * a)
    z = origin[2] + t * directions[:, 2:3]
    valid = (disc >= 0) & (z >= z_range[:, 0]) & (z <= z_range[:, 1])
    return _first_positive(np.where(valid, t, np.inf))


def _hit_spheres(origin, directions, center, radius):
    oc = origin[None, :] - center  # (S, 3)
    b = directions @ oc.T  # (R, S), half of the usual b for unit directions
    c = np.einsum("ij,ij->i", oc, oc) - radius * radius
    disc = b * b - c
    t = -b - np.sqrt(disc)
    return _first_positive(np.where(disc >= 0, t, np.inf))


def beam_directions(sensor: Sensor, azimuth_offset: float) -> np.ndarray:
    """Unit ray directions (beams * azimuth_steps, 3), beam-major from the top beam down."""
    pitch = np.deg2rad(np.linspace(sensor.fov_up, sensor.fov_down, sensor.beams))
    yaw = azimuth_offset + np.linspace(np.pi, -np.pi, sensor.azimuth_steps, endpoint=False)
    pitch, yaw = np.meshgrid(pitch, yaw, indexing="ij")
    cos_p = np.cos(pitch)
    return np.stack([cos_p * np.cos(yaw), cos_p * np.sin(yaw), np.sin(pitch)], axis=-1).reshape(
        -1, 3
    )


def simulate_scan(scene: Scene, sensor: Sensor, position: np.ndarray, rng: np.random.Generator):
    """One sweep from `position` (x, y on the ground): points in the sensor frame, remission, raw, instance."""
    origin = np.array([position[0], position[1], GROUND_Z + sensor.height])
    directions = beam_directions(sensor, rng.uniform(-np.pi, np.pi) / sensor.azimuth_steps)
    t, raw, inst = cast_rays(scene, origin, directions, sensor.max_range)
    keep = np.isfinite(t) & (rng.random(len(t)) >= sensor.drop_rate)
    t, raw, inst, directions = t[keep], raw[keep], inst[keep], directions[keep]
    t = t + rng.normal(0.0, sensor.range_noise, len(t))
    points = t[:, None] * directions
    # A few spurious returns in mid-air, labelled as outliers (ignored in training and scoring).
    n_out = rng.poisson(len(points) * 0.002)
    if n_out:
        pick = rng.integers(0, len(points), n_out)
        points = np.concatenate([points, points[pick] * rng.uniform(0.2, 0.9, (n_out, 1))])
        raw = np.concatenate([raw, np.full(n_out, RAW["outlier"])])
        inst = np.concatenate([inst, np.zeros(n_out, dtype=np.int64)])
    remission = np.clip(
        _REMISSION_MEAN[raw] + _REMISSION_SPREAD[raw] * rng.standard_normal(len(raw)), 0.0, 1.0
    )
    return points.astype(np.float32), remission.astype(np.float32), raw, inst


def toy_config(settings: dict, seed: int | None = None, **sensor_overrides) -> ToyConfig:
    """A ToyConfig from a split's `toy` section; keyword overrides replace sensor fields."""
    sensor_fields = dict(settings.get("sensor", {}))
    sensor_fields.update({k: v for k, v in sensor_overrides.items() if v is not None})
    sequences = tuple(
        ToySequence(str(name), int(spec["scans"]), tuple(spec.get("without", ())))
        for name, spec in settings["sequences"].items()
    )
    return ToyConfig(
        int(settings.get("seed", 0) if seed is None else seed), Sensor(**sensor_fields), sequences
    )


def make_toy(out: str | Path, config: ToyConfig, progress: bool = True) -> dict:
    """Write the toy dataset under `out` in SemanticKITTI layout; returns the manifest written."""
    out = Path(out)
    unknown = {c for s in config.sequences for c in s.without} - set(RAW)
    if unknown:
        raise ConfigError(
            f"toy sequences exclude unknown classes {sorted(unknown)}; known: {sorted(RAW)}"
        )
    total = sum(s.scans for s in config.sequences)
    bar = tqdm(total=total, desc="toy scans", unit="scan", disable=not progress)
    for index, sequence in enumerate(config.sequences):
        length = sequence.scans * config.step
        scene = generate_scene(
            np.random.default_rng([config.seed, index]),
            -config.sensor.max_range - 10,
            length + config.sensor.max_range + 10,
            sequence.without,
        )
        for frame in range(sequence.scans):
            rng = np.random.default_rng([config.seed, index, frame + 1])
            position = np.array([frame * config.step, -2.0 + rng.normal(0, 0.1)])
            points, remission, raw, inst = simulate_scan(scene, config.sensor, position, rng)
            folder = out / "sequences" / sequence.name
            semantickitti.write_points(folder / "velodyne" / f"{frame:06d}.bin", points, remission)
            semantickitti.write_raw_labels(folder / "labels" / f"{frame:06d}.label", raw, inst)
            bar.update()
    bar.close()
    manifest = {"generator": "harness toy LiDAR", "format": "semantickitti", **asdict(config)}
    atomic.write_text(out / "toy.json", json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    return manifest
