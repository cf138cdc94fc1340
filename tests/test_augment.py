import numpy as np
import pytest

from harness.config import AugmentConfig
from harness.data.augment import (
    BEAM_HEIGHT,
    InstanceBank,
    extract_instances,
    geometry_aware_resample,
    instance_cutmix,
    load_or_build_bank,
    polarmix,
    rotate_flip_scale,
)
from harness.data.scan import Scan


def _scan(n=200, seed=0, labels=None, instances=None):
    rng = np.random.default_rng(seed)
    points = rng.uniform(-20, 20, (n, 3)).astype(np.float32)
    labels = rng.integers(0, 19, n) if labels is None else labels
    instances = np.zeros(n, np.int64) if instances is None else instances
    return Scan(points, rng.uniform(0, 1, n).astype(np.float32), labels, instances, "mem")


def _pairwise(p):
    return np.linalg.norm(p[:, None] - p[None], axis=2)


def test_consistent_transform_scales_all_distances_alike():
    scan = _scan(50)
    moved = rotate_flip_scale(scan, AugmentConfig(), np.random.default_rng(3))
    ratio = _pairwise(moved.scan.points) / np.where(
        _pairwise(scan.points) > 0, _pairwise(scan.points), 1
    )
    off_diagonal = ratio[~np.eye(50, dtype=bool)]
    assert off_diagonal.std() < 1e-5 and 0.9 <= off_diagonal.mean() <= 1.1
    np.testing.assert_array_equal(moved.feature_points, moved.scan.points)
    # z is only scaled, never rotated or flipped
    np.testing.assert_allclose(
        moved.scan.points[:, 2] / scan.points[:, 2], off_diagonal.mean(), rtol=1e-4
    )


def test_official_variant_moves_geometry_and_features_apart():
    scan = _scan(50)
    moved = rotate_flip_scale(scan, AugmentConfig(official_variant=True), np.random.default_rng(5))
    # geometry: rotation and flip only (distances kept); features: rotation and scale
    np.testing.assert_allclose(
        _pairwise(moved.scan.points), _pairwise(scan.points), rtol=1e-4, atol=1e-4
    )
    factor = np.linalg.norm(moved.feature_points, axis=1) / np.linalg.norm(scan.points, axis=1)
    assert factor.std() < 1e-5
    assert not np.allclose(moved.feature_points, moved.scan.points)


def test_flip_happens_two_times_in_three():
    scan = Scan(np.array([[1.0, 2.0, 0.0]], np.float32), np.zeros(1, np.float32), None, None, "mem")
    config = AugmentConfig(rotation=False, scale=False)
    outcomes = [
        tuple(rotate_flip_scale(scan, config, np.random.default_rng(s)).scan.points[0, :2])
        for s in range(3000)
    ]
    share = {o: outcomes.count(o) / 3000 for o in set(outcomes)}
    assert set(share) == {(1.0, 2.0), (-1.0, 2.0), (1.0, -2.0)}
    assert all(abs(v - 1 / 3) < 0.04 for v in share.values())


def test_extract_instances_centres_and_filters():
    labels = np.array([5] * 6 + [5] * 3 + [0] * 6)
    instances = np.array([1] * 6 + [2] * 3 + [3] * 6)
    found = extract_instances(_scan(15, labels=labels, instances=instances), (5,))
    assert len(found[5]) == 1  # instance 2 has only 3 points
    item = found[5][0]
    np.testing.assert_allclose(item[:, :2].mean(axis=0), 0, atol=1e-5)
    assert item[:, 2].min() == 0 and item.shape == (6, 4)


def test_bank_is_cached(tmp_path):
    labels = np.array([5] * 8 + [8] * 8)
    instances = np.array([1] * 8 + [0] * 8)
    scans = [_scan(16, seed=s, labels=labels, instances=instances) for s in range(3)]
    path = tmp_path / "bank.npz"
    bank = load_or_build_bank(iter(scans), (1, 5), path)
    assert bank.counts() == {1: 0, 5: 3} and path.is_file()
    again = load_or_build_bank(iter([]), (1, 5), path)  # read back, nothing rebuilt
    assert again.counts() == bank.counts()
    np.testing.assert_array_equal(again.instances[5][2], bank.instances[5][2])


def test_cutmix_pastes_on_surfaces_only():
    n = 400
    rng = np.random.default_rng(1)
    labels = np.where(rng.random(n) < 0.5, 8, 12)  # road or building
    scan = _scan(n, labels=labels)
    scan.points[:, 2] = 0.0
    item = np.column_stack(
        [rng.normal(0, 0.3, (20, 2)), rng.uniform(0, 1.7, 20), np.ones(20)]
    ).astype(np.float32)
    bank = InstanceBank((1, 5), {1: [], 5: [item]})
    config = AugmentConfig(instance_cutmix=True, cutmix_max_per_class=5)
    out = instance_cutmix(scan, bank, (8, 9, 10), config, np.random.default_rng(2))
    pasted = out.labels[n:]
    assert set(pasted.tolist()) <= {5} and len(pasted) % 20 == 0 and len(pasted) <= 4 * 20
    np.testing.assert_array_equal(out.points[:n], scan.points)
    # every pasted instance stands within 2 m (radius + jitter) of a road point
    road = scan.points[labels == 8]
    for k in range(len(pasted) // 20):
        centre = out.points[n + 20 * k : n + 20 * (k + 1), :2].mean(axis=0)
        assert np.linalg.norm(road[:, :2] - centre, axis=1).min() < 2.0
    assert len(set(out.instances[n:].tolist())) == len(pasted) // 20


def _beams_item(n_beams=20):
    z = np.repeat(np.arange(n_beams) * BEAM_HEIGHT + BEAM_HEIGHT / 2, 3)
    return np.column_stack([np.zeros((len(z), 2)), z, np.ones(len(z))])


@pytest.mark.parametrize(
    "r, expected_beams",
    [
        (0.0, 20 + 10),  # r = d_min: rate 1/2 -> floor(20 * 0.5) = 10 beams duplicated
        (12.0, 20 + int(20 * (1 - 12 / 20) / 2)),  # ref = 20: rate 0.2 -> 4 more
        (20.0, 20),  # at the reference range nothing changes
        (50.0, 20 - int(20 * (30 / 40) / 2)),  # rate 0.375 -> 7 beams removed
    ],
)
def test_geometry_aware_beam_counts(r, expected_beams):
    item = _beams_item()
    out = geometry_aware_resample(item, r, 0.0, 60.0, np.random.default_rng(0))
    assert len(out) == 3 * expected_beams
    if expected_beams > 20:
        assert (out[len(item) :, 3] == 0).all()  # duplicated beams have intensity 0


def test_polarmix_pastes_the_other_scans_things_three_times():
    labels = np.array([5] * 10 + [8] * 90)
    other = _scan(100, seed=4, labels=labels)
    scan = _scan(100, seed=5, labels=np.full(100, 12))
    expected = np.sort(np.tile(np.linalg.norm(other.points[:10, :2], axis=1), 3))
    for seed in range(6):
        out = polarmix(scan, other, (5,), np.random.default_rng(seed))
        tail = out.points[-30:]
        assert (out.labels[-30:] == 5).all()
        # z-rotations keep each point's planar range: three copies of the same ranges
        np.testing.assert_allclose(
            np.sort(np.linalg.norm(tail[:, :2], axis=1)), expected, rtol=1e-5
        )
        np.testing.assert_allclose(np.sort(tail[:, 2]), np.sort(np.tile(other.points[:10, 2], 3)))
