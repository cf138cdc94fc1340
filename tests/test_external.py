import json
import re
import sys
from pathlib import Path

import numpy as np

from harness.cli.main import main
from harness.data.semantickitti import label_map, list_frames

SCRIPT = Path(__file__).with_name("external_method.py")
PY = sys.executable


def _run(toy_root, results, train, predict):
    return main([
        "run", "--method", "external", "--split", "toy", "--root", str(toy_root), "--results", str(results),
        "--quiet", "--set", f"external.train_command={train}", "--set", f"external.predict_command={predict}",
    ])  # fmt: skip


def test_external_method_is_scored_like_any_other(toy_root, tmp_path):
    train = f"{PY} {SCRIPT} train {{train_list}} {{workdir}}"
    predict = f"{PY} {SCRIPT} predict {{eval_list}} {{workdir}} {{predictions}}"
    assert _run(toy_root, tmp_path, train, predict) == 0
    [path] = tmp_path.glob("runs/external/toy/*/*/record.json")
    record = json.loads(path.read_text())
    # Recount the confusion matrix from the written predictions, independently; a point
    # predicted as an ignored id is a miss of its true class.
    lm = label_map()
    cm = np.zeros((19, 19), np.int64)
    misses = np.zeros(19, np.int64)
    for frame in map(int, list_frames(toy_root, "01")):  # every validation scan
        truth = lm.to_train(
            np.fromfile(toy_root / f"sequences/01/labels/{frame:06d}.label", "<u4") & 0xFFFF, "t"
        )
        pred = lm.to_train(
            np.fromfile(
                path.parent / f"predictions/sequences/01/predictions/{frame:06d}.label", "<u4"
            )
            & 0xFFFF,
            "p",
        )
        keep, missed = (truth != -1) & (pred != -1), (truth != -1) & (pred == -1)
        np.add.at(cm, (truth[keep], pred[keep]), 1)
        np.add.at(misses, truth[missed], 1)
    assert misses.sum() > 0 and record["misses"] == misses.tolist()
    assert record["confusion"] == cm.tolist()
    assert record["miou_all"] > 5  # the height rule finds road and buildings
    assert record["protocol"]["checkpoint_policy"] == "external"


def _error(capsys, toy_root, results, train, predict) -> str:
    assert _run(toy_root, results, train, predict) == 2
    return capsys.readouterr().err


def test_failing_command_is_reported(toy_root, tmp_path, capsys):
    err = _error(capsys, toy_root, tmp_path, f"{PY} {SCRIPT} fly", "true")
    assert "external train command failed with exit code 3" in err and "external.log" in err


def test_missing_and_malformed_predictions(toy_root, tmp_path, capsys):
    train = f"{PY} {SCRIPT} train {{train_list}} {{workdir}}"
    assert "000000.label: missing predictions file" in _error(
        capsys, toy_root, tmp_path / "a", train, "true"
    )
    short = f"{PY} {SCRIPT} predict {{eval_list}} {{workdir}} {{predictions}} --short"
    err = _error(capsys, toy_root, tmp_path / "b", train, short)
    assert re.search(r"000000\.label: has \d+ predictions but the scan has \d+ points", err)


def test_unknown_placeholder(toy_root, tmp_path, capsys):
    assert "unknown placeholder 'checkpoint'" in _error(
        capsys, toy_root, tmp_path, "echo {checkpoint}", "true"
    )
