"""The whole real-data path on the 74 real PandaSet frames of ../shared/data/pandaset-002:
reader, ego-frame transform, preprocessing, model, loss, metric and run record.

Skipped when ../shared is absent. Kept cheap: a few frames, tiny models, no full epoch
over the split.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

from harness.cli.main import main
from harness.data import pandaset
from harness.data.batch import collate
from harness.data.inventory import check_split
from harness.data.preprocess import preprocess
from harness.data.projections import PlaneSpec, cell_index
from harness.data.splits import load_split, split_files
from harness.run.records import load_records
from harness.run.runner import RunRequest, run_repeats
from harness.train.losses import segmentation_loss
from harness.train.method import get_method, resolve_config
from harness.train.metrics import confusion_matrix, iou_per_class

SMALL_GRIDS = (
    "model.grids={polar: [32, 256], xy: [100, 100], xz: [100, 8], yz: [100, 8], range: [32, 512]}"
)


@pytest.fixture(scope="module")
def root(shared_data):
    folder = shared_data / "pandaset-002"
    if not folder.is_dir():
        pytest.skip("../shared/data/pandaset-002 is not present")
    return folder


def _raw_train_ids(root, frame: str) -> np.ndarray:
    """Training ids of a frame's Pandar64 points, read straight from the pickles."""
    lidar = pd.read_pickle(root / "002" / "lidar" / f"{frame}.pkl.gz", compression="gzip")
    semseg = pd.read_pickle(
        root / "002" / "annotations" / "semseg" / f"{frame}.pkl.gz", compression="gzip"
    )
    raw = semseg["class"].to_numpy()[lidar["d"].to_numpy() == 0]
    return pandaset.label_map().to_train(raw.astype(np.int64), frame)


def test_pandaset_002_split_matches_the_frames_on_disk(root, capsys):
    report = check_split(load_split("pandaset_002"), root, progress=False)
    assert report.ok
    # frames 50-55 on disk are the tuning part (01, 02, 56-58 and 71 are not in the data)
    assert [(p.part, p.scans) for p in report.parts] == [("train", 48), ("val", 19), ("tune", 6)]
    assert main(["splits", "check", "pandaset_002", "--root", str(root), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert (
        "train  48 scans (expected 48) — ok" in out and "val    19 scans (expected 19) — ok" in out
    )
    # Bicycle is in none of the 74 frames (README of the data set: raw ids 25, 26 absent).
    assert "classes absent from the training part: bicycle\n" in out


def test_run_on_a_few_real_frames_writes_a_record(root, tmp_path):
    text = split_files()["pandaset_002"].read_text()
    text = text.replace('frames: "00-49", scans: 48', 'frames: ["03", "04"], scans: 2')
    text = text.replace('frames: "60-79", scans: 19', 'frames: ["01", "60"], scans: 1')
    split_file = tmp_path / "few.yaml"
    split_file.write_text(text)
    request = RunRequest(
        "waffleiron", str(split_file), root, tmp_path / "results", progress=False,
        cache_dir=tmp_path / "cache",
        overrides=["model.depth=2", "model.channels=8", SMALL_GRIDS, "data.max_points=2000",
                   "train.epochs=1", "optim.warmup_epochs=0.5", "train.batch_size=2"],
    )  # fmt: skip
    [outcome] = run_repeats(request)
    [record] = load_records(tmp_path / "results")
    assert record["config_hash"] == outcome.record["config_hash"]
    classes = load_split("pandaset_002").classes
    train = np.concatenate([_raw_train_ids(root, f) for f in ("03", "04")])
    val = _raw_train_ids(root, "60")
    for k, name in enumerate(classes):
        flags = record["class_flags"][name]
        assert record["train_class_points"][name] == int((train == k).sum()), name
        assert flags["in_train"] == bool((train == k).any()), name
        assert flags["in_eval_truth"] == bool((val == k).any()), name
    # Every Pandar64 point of the one validation frame is scored, each exactly once.
    assert np.array(record["confusion"]).sum() == int((val >= 0).sum())
    assert not record["class_flags"]["bicycle"]["in_train"]  # absent from frames 03-04
    assert record["class_flags"]["road"]["in_train"] and record["class_flags"]["car"]["in_train"]


# Measured (seed 0, 2 CPU cores): 81.8 mIoU after 25 steps, 99.2 after 50, 100 after 100;
# about 0.1 s a step.
STEPS = 60
OVERFIT_MIOU = 90.0


def test_a_small_model_overfits_one_real_frame(root):
    """Reader, ego transform, preprocessing, model, loss and metric fit together: a tiny
    3PNet memorises a 3000-point crop of a real frame."""
    split, method = load_split("pandaset_002"), get_method("3pnet")
    config = resolve_config(
        method, split,
        ["model.depth=3", "model.channels=32", SMALL_GRIDS, "model.drop_path=0.0",
         "data.max_points=3000"],
    )  # fmt: skip
    sample = preprocess(
        pandaset.read_scan(root, "002", "40"), method.preprocess_config(config, split),
        rng=np.random.default_rng(0),
    )  # fmt: skip
    batch = collate([sample])
    truth = batch.labels.numpy().ravel()
    assert len(np.unique(truth)) >= 4  # a crop with several classes, not road alone
    torch.manual_seed(0)
    model = method.build_model(config, split)
    optimizer = torch.optim.AdamW(model.parameters(), lr=0.01)
    args = (batch.features, batch.cells, batch.occupied, batch.neighbors)
    for _ in range(STEPS):
        model.train()
        loss = segmentation_loss(model(*args), batch.labels, 1.0)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    model.eval()
    with torch.no_grad():
        predicted = model(*args).argmax(dim=1).numpy().ravel()
    ious = iou_per_class(confusion_matrix(truth, predicted, len(split.classes)))
    assert 100 * np.nanmean(ious) > OVERFIT_MIOU


def _row_shares(root, frame: str) -> np.ndarray:
    split = load_split("pandaset_002")
    plane = PlaneSpec("range", (64, 1024), fov_up=split.range_fov_up,
                      fov_down=split.range_fov_down, origin_z=split.range_origin_z)  # fmt: skip
    scan = pandaset.read_scan(root, "002", frame, with_labels=False)
    rows = cell_index(scan.points, plane) // 1024
    return np.bincount(rows, minlength=64) / len(rows)


def test_range_image_rows_from_elevation_are_plausible(root):
    """64 rows over the Pandar64's +15..-25 degrees. Its beams are uneven (dense from
    -6 to +2 degrees, sparse elsewhere), so uniform elevation rows cannot all be hit:
    the real frames occupy 32-36 rows. Below the top row no row holds more than 7.4 %
    of a frame's points (measured on all 74 frames); a wrong FOV, unit or transform
    piles points into a few rows or leaves most empty."""
    for frame in pandaset.list_frames(root, "002")[::8]:
        shares = _row_shares(root, frame)
        assert (shares > 0).sum() >= 30, frame
        assert shares[1:].max() < 0.10, frame
        # Rows 20-33 span +2..-6 degrees, where about 48 of the 64 beams are; they hold
        # 38-46 % of the points (measured), a uniform spread would give 22 %.
        assert shares[20:34].sum() > 0.3, frame


def test_no_range_row_holds_a_large_share(root):
    """From the pose's origin (the authors' arithmetic, the default) up to 20 % of a frame's
    points (frames 59-79) lie above +15 degrees and pile into row 0; seen from the sensor's
    height (1.5 m up, model.range_origin=sensor) at most 1 % of a frame's points leave the
    field of view, counted here with numpy's own arctan."""
    split = load_split("pandaset_002")
    assert split.range_origin_z == 1.5
    for frame in pandaset.list_frames(root, "002"):
        assert _row_shares(root, frame).max() < 0.10, frame
        p = pandaset.read_scan(root, "002", frame, with_labels=False).points.astype(np.float64)
        elevation = np.degrees(np.arctan2(p[:, 2] - 1.5, np.hypot(p[:, 0], p[:, 1])))
        assert ((elevation > 15) | (elevation < -25)).mean() < 0.01, frame


def test_cpu_real_variant_resolves_for_every_method():
    from importlib import resources

    import yaml

    variants = yaml.safe_load((resources.files("harness") / "variants.yaml").read_text())
    overrides = variants["cpu-real"]["overrides"]
    split = load_split("pandaset_002")
    for name in ("3pnet", "waffleiron", "waffleandrange"):
        config = resolve_config(get_method(name), split, overrides)
        assert config.model.grids["range"] == [32, 512] and config.data.max_points == 5000
        # One evaluation, after the last epoch (policy last, no eval_every).
        assert config.train.checkpoint_policy == "last" and config.train.eval_every is None
