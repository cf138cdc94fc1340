"""The voxel methods' volumes per dataset, what their score does with points outside them
(options.outside), and the per-dataset values `harness splits measure` gives."""

from __future__ import annotations

import numpy as np
import pytest

from harness.cli.main import main
from harness.data.labels import IGNORE
from harness.data.measure import measure_points
from harness.data.scan import Scan
from harness.data.splits import load_split
from harness.errors import ConfigError
from harness.train.method import get_method, resolve_config


def scan_of(points, labels) -> Scan:
    points = np.asarray(points, np.float32)
    return Scan(points, np.zeros(len(points), np.float32), np.asarray(labels, np.int64), None, "t")


def pipeline(method: str, split: str = "kitti_small", overrides=()):
    m = get_method(method)
    return m.pipeline(resolve_config(m, load_split(split), list(overrides)), load_split(split))


# inside KITTI's volumes; beyond 50 m; above 2 m; below -4 m (both methods' volumes)
POINTS = [[10.0, 0.0, 0.0], [12.0, 1.0, -1.0], [60.0, 0.0, 0.0], [5.0, 5.0, 3.0], [3.0, 0.0, -5.0]]
LABELS = [1, 2, 3, 4, 5]
OUT = np.array([False, False, True, True, True])


@pytest.mark.parametrize(
    "method, overrides, unscored, missed",
    [("2dpass", [], True, False), ("2dpass", ["options.outside=nearest"], False, False),
     ("2dpass", ["options.outside=miss"], False, True),
     ("cylinder3d", [], False, False), ("cylinder3d", ["options.outside=unscored"], True, False),
     ("cylinder3d", ["options.outside=miss"], False, True)],
)  # fmt: skip
def test_points_outside_the_volume_are_scored_as_the_switch_says(
    method, overrides, unscored, missed
):
    p = pipeline(method, overrides=overrides)
    sample = p.evaluation_sample(scan_of(POINTS, LABELS), None)
    np.testing.assert_array_equal(sample.outside, OUT)
    scored = p.scored_labels(np.array(LABELS), sample)
    expected = np.where(OUT, IGNORE, LABELS) if unscored else np.array(LABELS)
    np.testing.assert_array_equal(scored, expected)
    # a miss keeps its label (it is scored) and is named as given no prediction
    assert p.counts_misses == missed
    if missed:
        np.testing.assert_array_equal(p.missed_points(sample), OUT)
    else:
        assert p.missed_points(sample) is None
    # the record's protocol says it (harness/run/schema.py reads the method's `scoring_for`)
    m = get_method(method)
    config = resolve_config(m, load_split("kitti_small"), list(overrides))
    assert ("left out of the score" in m.scoring_for(config)) == unscored
    assert ("counted as a miss" in m.scoring_for(config)) == missed


def test_the_authors_behaviour_is_each_methods_default_and_others_are_refused():
    assert pipeline("2dpass").outside == "unscored"  # their validation leaves them out
    assert pipeline("cylinder3d").outside == "clip"  # their partition clips them in
    for method, bad in (("2dpass", "clip"), ("cylinder3d", "nearest"), ("2dpass", "drop")):
        with pytest.raises(ConfigError, match="options.outside"):
            pipeline(method, overrides=[f"options.outside={bad}"])
    for choice in ("unscored", "miss"):  # a scan's own bounds leave nothing outside
        with pytest.raises(ConfigError, match=f"options.outside={choice} needs options.fixed_vo"):
            pipeline(
                "cylinder3d", overrides=["options.fixed_volume=false", f"options.outside={choice}"]
            )
    assert pipeline("cylinder3d", overrides=["options.fixed_volume=false"]).outside == "clip"


def test_a_dataset_gets_its_volume_from_the_recipe_and_a_setup_still_applies():
    m = get_method("cylinder3d")
    kitti = m.options_of(resolve_config(m, load_split("kitti_small")))
    panda = m.options_of(resolve_config(m, load_split("pandaset_002")))
    assert (kitti.max_volume[0], kitti.min_volume[2], kitti.max_volume[2]) == (50.0, -4.0, 2.0)
    assert (panda.max_volume[0], panda.min_volume[2], panda.max_volume[2]) == (97.0, -2.0, 8.0)
    two = get_method("2dpass")
    options = two.options_of(resolve_config(two, load_split("pandaset_002")))
    # the authors' 0.1 m voxels over the measured box
    cells = (np.array(options.max_volume) - options.min_volume) / np.array(options.grid)
    np.testing.assert_allclose(cells, 0.1)
    toy = m.options_of(resolve_config(m, load_split("toy")))
    assert toy.grid == [60, 45, 8]  # the toy setup, over the dataset layer


def test_measured_values_equal_their_definitions_on_known_points():
    rng = np.random.default_rng(0)
    rho = np.arange(1, 10_001) / 100.0  # 0.01 .. 100 m, evenly
    angle = rng.uniform(-np.pi, np.pi, len(rho))
    z = np.linspace(-3.0, 7.0, len(rho))
    points = np.c_[rho * np.cos(angle), rho * np.sin(angle), z]
    intensity = np.full(len(rho), 4.0)
    labels = np.r_[np.zeros(6000, int), np.ones(3000, int), np.full(1000, IGNORE)]
    m = measure_points("train", 2, points, intensity, labels, ("a", "b", "c"))
    assert m.range_max == 100.0  # the 99 % quantile, 99.0x m, rounded up
    assert m.height == (-3.0, 7.0)  # 0.5 %: -2.95 -> -3; 99.5 %: 6.95 -> 7
    assert m.class_points == {"a": 6000, "b": 3000, "c": 0}
    assert m.means["intensity"] == 4.0 and m.spreads["intensity"] == 0.0
    assert m.means["z"] == pytest.approx(2.0)
    assert m.spreads["z"] == pytest.approx(10.0 * np.sqrt((len(z) + 1) / (12.0 * (len(z) - 1))))


def test_splits_check_states_each_methods_share_outside_its_volume(capsys, toy_root):
    from harness.data.dataset import part_frames, read_frame

    code = main(["splits", "check", "toy", "--root", str(toy_root)])
    out = capsys.readouterr().out
    assert code == 0
    split = load_split("toy")
    scans = [read_frame(split, toy_root, r) for r in part_frames(split, toy_root, ("val",))]
    points = np.concatenate([s.points for s in scans]).astype(np.float64)
    rho, z = np.hypot(points[:, 0], points[:, 1]), points[:, 2]
    c3d = get_method("cylinder3d").options_of(resolve_config(get_method("cylinder3d"), split))
    outside = (rho > c3d.max_volume[0]) | (z < c3d.min_volume[2]) | (z > c3d.max_volume[2])
    assert f"val    cylinder3d: {100 * outside.mean():.1f} % of the points outside" in out
    low, high = np.array([-50.0, -50.0, -4.0]), np.array([50.0, 50.0, 2.0])
    dropped = ~np.all((points > low) & (points < high), axis=1)
    assert (
        f"val    2dpass: {100 * dropped.mean():.1f} % of the points outside its volume (it drops;"
        " options.outside=unscored: left out of the score)" in out
    )


def _shown_by_hand(points: np.ndarray, rows: int, columns: int, up: float, down: float):
    """The nearest point of each pixel, pixel by pixel in a loop (SPEC's spherical projection)."""
    depth = np.linalg.norm(points, axis=1)
    pitch = np.arcsin(points[:, 2] / depth)
    up, down = np.deg2rad(up), np.deg2rad(down)
    row = np.floor((1 - (pitch + abs(down)) / (abs(up) + abs(down))) * rows).clip(0, rows - 1)
    column = np.floor(0.5 * (1 - np.arctan2(points[:, 1], points[:, 0]) / np.pi) * columns)
    nearest: dict[tuple[int, int], int] = {}
    for i, key in enumerate(zip(row.astype(int), column.clip(0, columns - 1).astype(int))):
        if key not in nearest or depth[i] < depth[nearest[key]]:
            nearest[key] = i
    return sorted(nearest.values())


def test_splits_measure_gives_the_recipe_values_of_a_training_part(capsys, toy_root):
    import json

    from harness.data.dataset import part_frames, read_frame

    split = load_split("toy")
    assert main(["splits", "measure", "toy", "--root", str(toy_root), "--image", "32x512",
                 "--json"]) == 0  # fmt: skip
    options = json.loads(capsys.readouterr().out)["recipe"]["datasets"]["semantickitti"]["options"]
    scans = [read_frame(split, toy_root, r) for r in part_frames(split, toy_root, ("train",))]
    shown = []
    for s in scans:
        points = np.asarray(s.points, np.float32)
        keep = _shown_by_hand(points, 32, 512, split.range_fov_up, split.range_fov_down)
        values = np.c_[np.linalg.norm(points, axis=1), points, s.intensity][keep]
        shown.append(values.astype(np.float64))
    shown = np.concatenate(shown)
    # range, x, y, z, intensity over the shown pixels, to the recipe's 6 significant digits
    assert options["sensor_means"] == pytest.approx(shown.mean(axis=0).tolist(), rel=1e-5, abs=1e-9)
    assert options["sensor_spreads"] == pytest.approx(shown.std(axis=0).tolist(), rel=1e-5)
    labels = np.concatenate([s.labels for s in scans])
    counts = {c: int((labels == i).sum()) for i, c in enumerate(split.classes)}
    assert options["class_counts"] == counts
    shares = {c: n / len(labels) for c, n in counts.items()}  # of all points, unlabelled too
    assert options["class_frequencies"] == pytest.approx(shares, rel=1e-5)
    # without --image: over every point
    assert main(["splits", "measure", "toy", "--root", str(toy_root), "--json"]) == 0
    every = json.loads(capsys.readouterr().out)["recipe"]["datasets"]["semantickitti"]["options"]
    z = np.concatenate([s.points[:, 2] for s in scans]).astype(np.float64)
    assert every["sensor_means"][3] == pytest.approx(z.mean(), rel=1e-5)


def test_a_toy_run_counts_each_point_outside_as_a_miss_of_its_class(toy_root, tmp_path):
    """2DPASS* with options.outside=miss on the toy, in a tiny setup of two steps, in a box
    smaller than the toy's range: its record
    reads back verified (IoU from the matrices and the misses), and every part's misses per
    class are the labelled points outside the volume, counted here from the scans with the
    volume's open bounds."""
    from harness.data.dataset import part_frames, read_frame
    from harness.run.records import load_records
    from harness.run.runner import RunRequest, run_repeats

    # a 40 m box, at 0.1 m cells, so that the toy (50 m of range) has points outside it
    overrides = [
        "model.depth=2",
        "model.channels=4",
        "train.epochs=1",
        "train.steps=2",
        "options.outside=miss",
        "options.min_volume=[-20, -20, -4]",
        "options.max_volume=[20, 20, 2]",
        "options.grid=[400, 400, 60]",
    ]
    request = RunRequest("2dpass", "toy", toy_root, tmp_path / "r", overrides=overrides,
                         progress=False, cache_dir=tmp_path / "c")  # fmt: skip
    run_repeats(request)
    [record] = load_records(tmp_path / "r")
    split = load_split("toy")
    options = record["config"]["options"]
    low, high = np.array(options["min_volume"]), np.array(options["max_volume"])
    assert "counted as a miss" in record["protocol"]["evaluated_points"]

    def missed(scans):
        points = np.concatenate([s.points for s in scans]).astype(np.float64)
        labels = np.concatenate([s.labels for s in scans])
        outside = ~np.all((points > low) & (points < high), axis=1) & (labels != IGNORE)
        return np.bincount(labels[outside], minlength=len(split.classes)), labels, outside

    for part, scores in record["parts"].items():
        refs = part_frames(split, toy_root, (part,))
        scans = [read_frame(split, toy_root, r) for r in refs]
        expected, labels, outside = missed(scans)
        assert outside.sum() > 0 and scores["misses"] == expected.tolist()
        for sequence, counts in scores["misses_per_sequence"].items():
            own = [s for s, r in zip(scans, refs, strict=True) if r.sequence == sequence]
            assert counts == missed(own)[0].tolist(), sequence
        inside = np.bincount(labels[(labels != IGNORE) & ~outside], minlength=len(split.classes))
        assert np.asarray(scores["confusion"]).sum(axis=1).tolist() == inside.tolist()
        bins = np.sum([b["misses"] for b in scores["by_distance"]], axis=0)
        assert bins.tolist() == expected.tolist()


def test_the_method_check_counts_a_missed_point_as_scored(tmp_path):
    """`harness methods check`'s rule, every labelled point scored, with the misses of
    options.outside=miss among the scored (a 40 m box on the toy's 50 m of range)."""
    from harness.run.testing import check_method

    overrides = ("model.depth=2", "model.channels=4", "train.steps=2", "options.outside=miss",
                 "options.min_volume=[-20, -20, -4]", "options.max_volume=[20, 20, 2]",
                 "options.grid=[400, 400, 60]")  # fmt: skip
    check = check_method("2dpass", tmp_path, overrides)
    assert check.scored_points == check.labelled_points > 0
