import json
import shutil
import zipfile

import numpy as np
import pytest

from harness.cli import main
from harness.data.semantickitti import list_frames
from harness.labels import semantickitti
from harness.splits import split_files

TINY = ["model.depth=2", "model.channels=8", "train.epochs=1"]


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
    assert main(["export", "--method", "waffleiron", "--split", str(split_file), "--part", "val", "--out", str(out),
                 "--results", str(tmp_path / "results"), "--quiet"]) == 0  # fmt: skip
    [record_path] = (tmp_path / "results").glob("runs/*/*/*/*/record.json")
    record = json.loads(record_path.read_text())
    lm = semantickitti()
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
        assert sorted(archive.namelist())[-1] == f"sequences/01/predictions/{frames[-1]:06d}.label"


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
    assert "no finished run of 3pnet on toy" in capsys.readouterr().err
