import json
import shutil
import zipfile

import numpy as np
import pytest

from harness.cli.main import main
from harness.data.semantickitti import label_map, list_frames
from harness.data.splits import split_files

TINY = ["model.depth=2", "model.channels=8", "train.epochs=1", "optim.warmup_epochs=0.5"]


def _train(toy_root, results, split="toy"):
    sets = [a for o in TINY for a in ("--set", o)]
    argv = [
        "run",
        "--method",
        "waffleiron",
        "--split",
        split,
        "--root",
        str(toy_root),
        "--results",
        str(results),
        "--quiet",
    ]
    assert main(argv + sets) == 0


@pytest.fixture()
def data_and_split(toy_root, tmp_path):
    """The toy fixture plus an unlabelled test sequence 11, and a split file without scan counts."""
    root = tmp_path / "data"
    shutil.copytree(toy_root, root)
    shutil.copytree(root / "sequences/01", root / "sequences/11")
    shutil.rmtree(root / "sequences/11/labels")
    for scan in (root / "sequences/11/velodyne").glob("*.bin"):  # other scans than val's
        points = np.fromfile(scan, dtype="<f4").reshape(-1, 4)
        points[:, 0] += 0.5
        points.tofile(scan)
    text = split_files()["toy"].read_text().replace("name: toy", "name: toy_with_test")
    text = text.replace(
        '  val: {sequences: ["01"], scans: 8}',
        '  val: {sequences: ["01"]}\n  test: {sequences: ["11"], labelled: false}',
    )
    text = text.replace('  train: {sequences: ["00"], scans: 16}', '  train: {sequences: ["00"]}')
    split_file = tmp_path / "toy_with_test.yaml"
    split_file.write_text(text)
    return root, split_file


def test_exported_predictions_score_like_the_record(data_and_split, tmp_path, capsys):
    toy_root, split_file = data_and_split
    _train(toy_root, tmp_path / "results", str(split_file))
    out = tmp_path / "export"
    description = tmp_path / "description.txt"
    description.write_text("name: WaffleIron (harness)\npdf url: \ncode url: \n")
    assert main(["export", "--method", "waffleiron", "--split", str(split_file), "--part", "val", "--out", str(out),
                 "--results", str(tmp_path / "results"), "--quiet", "--description", str(description)]) == 0  # fmt: skip
    [record_path] = (tmp_path / "results").glob("runs/*/*/*/*/record.json")
    record = json.loads(record_path.read_text())
    lm = label_map()
    cm = np.zeros((19, 19), np.int64)
    frames = list(map(int, list_frames(toy_root, "01")))  # every validation scan
    for frame in frames:
        raw = np.fromfile(out / f"sequences/01/predictions/{frame:06d}.label", dtype="<u4")
        truth = lm.to_train(
            np.fromfile(toy_root / f"sequences/01/labels/{frame:06d}.label", "<u4") & 0xFFFF, "t"
        )
        assert len(raw) == len(truth) and set(np.unique(raw)) <= set(lm.to_raw_table.tolist())
        keep = truth != -1
        np.add.at(cm, (truth[keep], lm.to_train(raw, "p")[keep]), 1)
    assert cm.tolist() == record["confusion"]
    with zipfile.ZipFile(tmp_path / "export-predictions.zip") as archive:
        # the server's layout: description.txt and sequences/ at the root, each folder an entry
        names = sorted(archive.namelist())
        labels = [f"sequences/01/predictions/{f:06d}.label" for f in frames]
        assert names == sorted(["description.txt", "sequences/", "sequences/01/",
                                "sequences/01/predictions/", *labels])  # fmt: skip
        assert archive.read("description.txt") == description.read_bytes()
    description.write_text("method: WaffleIron\n")  # not a key the server reads: refused first
    assert main(["export", "--method", "waffleiron", "--split", str(split_file), "--part", "val", "--out",
                 str(tmp_path / "refused"), "--results", str(tmp_path / "results"), "--quiet",
                 "--description", str(description)]) == 2  # fmt: skip
    assert "line 1 ('method: WaffleIron') is not one of name: ..." in capsys.readouterr().err
    assert not (tmp_path / "refused").exists()


def test_export_of_an_unlabelled_test_part(data_and_split, tmp_path, capsys):
    root, split_file = data_and_split
    _train(root, tmp_path / "results", str(split_file))
    assert main(["export", "--method", "waffleiron", "--split", str(split_file), "--part", "test",
                 "--out", str(tmp_path / "export"), "--results", str(tmp_path / "results"), "--quiet"]) == 0  # fmt: skip
    predictions = (tmp_path / "export/sequences/11/predictions").glob("*.label")
    assert len(list(predictions)) == len(list_frames(root, "11"))
    assert (
        main(
            [
                "export",
                "--method",
                "3pnet",
                "--split",
                "toy",
                "--out",
                str(tmp_path / "x"),
                "--results",
                str(tmp_path / "results"),
            ]
        )
        == 2
    )
    assert "3pnet on toy, any variant: no finished run set" in capsys.readouterr().err
    # A part whose scan count is not the split's is refused before any prediction is written.
    counted = tmp_path / "counted.yaml"
    counted.write_text(
        split_file.read_text().replace("labelled: false}", "labelled: false, scans: 99}")
    )
    out = tmp_path / "refused"
    assert main(["export", "--method", "waffleiron", "--split", str(counted), "--part", "test",
                 "--out", str(out), "--results", str(tmp_path / "results"), "--quiet"]) == 2  # fmt: skip
    scans = len(list_frames(root, "11"))
    assert (
        f"part test of split toy_with_test: {scans} scans on disk, the split expects 99"
        in capsys.readouterr().err
    )
    assert not list(out.glob("**/*.label"))
    # The zip's place taken by a folder or a file of the user's: refused before predicting.
    blocked = tmp_path / "blocked"
    (tmp_path / "blocked-predictions.zip").mkdir()
    notes = tmp_path / "notes"
    (tmp_path / "notes-predictions.zip").write_text("the user's own")
    for target, why in ((blocked, "a folder where"), (notes, "exists and is not a zip")):
        assert main(["export", "--method", "waffleiron", "--split", str(split_file), "--part", "test",
                     "--out", str(target), "--results", str(tmp_path / "results"), "--quiet"]) == 2  # fmt: skip
        assert why in capsys.readouterr().err
        assert not target.exists()
    assert (tmp_path / "notes-predictions.zip").read_text() == "the user's own"


def test_export_takes_the_best_on_validation_of_one_run_set(tmp_path, capsys):
    # Finding 1: before, the best run over every configuration and part was exported.
    from harness.run.export import choose_run
    from tests.conftest import car_scores, fake_record

    def stored(variant, digest, seed, val, test):
        folder = tmp_path / "runs" / "3pnet" / "toy" / f"{variant}-{digest}" / f"seed-{seed}"
        parts = {"val": car_scores(val), "test": car_scores(test)}
        fake_record(folder, car_scores(val), method="3pnet", variant=variant, seed=seed,
                    run_set={"digest": digest}, parts=parts, config_hash=digest)  # fmt: skip

    stored("default", "aaa", 1, val=10, test=80)
    stored("default", "aaa", 2, val=20, test=5)
    stored("no-gate", "bbb", 3, val=90, test=90)
    assert choose_run(tmp_path, "3pnet", "toy", None, variant="default")["seed"] == 2
    assert choose_run(tmp_path, "3pnet", "toy", None, variant="no-gate")["seed"] == 3
    assert choose_run(tmp_path, "3pnet", "toy", 1, variant="default")["seed"] == 1
    stored("default", "ccc", 4, val=30, test=30)  # a second run set of the same row
    argv = ["export", "--method", "3pnet", "--split", "toy", "--out", str(tmp_path / "x"),
            "--results", str(tmp_path), "--variant", "default"]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "2 run sets fit" in err and "aaa" in err and "ccc" in err
    assert choose_run(tmp_path, "3pnet", "toy", None, "default", choose=["cc"])["seed"] == 4
    assert main(argv[:-2]) == 2  # no variant: all three run sets fit
    assert "3 run sets fit" in capsys.readouterr().err


def test_another_runs_checkpoint_is_refused(toy_root, tmp_path, capsys):
    """The review's swap: seed B's weights copied over seed A's exported as seed A."""
    import shutil

    results = tmp_path / "results"
    sets = [a for o in TINY for a in ("--set", o)]
    argv = ["run", "--method", "waffleiron", "--split", "toy", "--root", str(toy_root),
            "--results", str(results), "--quiet", "--repeats", "2"]  # fmt: skip
    assert main(argv + sets) == 0
    first, second = sorted(results.glob("runs/*/*/*/*/last.pt"))
    shutil.copyfile(second, first)
    seed = int(first.parent.name.removeprefix("seed-"))
    capsys.readouterr()
    assert main(["export", "--method", "waffleiron", "--split", "toy", "--part", "val",
                 "--seed", str(seed), "--out", str(tmp_path / "x"), "--results", str(results),
                 "--quiet"]) == 2  # fmt: skip
    assert "not the checkpoint of" in capsys.readouterr().err
