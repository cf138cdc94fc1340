import json
import os

import pytest

from harness.cli.main import main
from harness.errors import HarnessError
from harness.run.locks import RunLock
from harness.run.records import load_records, write_record
from harness.run.runner import RunRequest, repeat_seed, run_repeats

TINY = ["model.depth=2", "model.channels=8", "train.epochs=1"]


def test_repeat_seeds_depend_only_on_their_own_names():
    seeds = {(m, r): repeat_seed(0, m, "toy", r) for m in ("3pnet", "waffleiron") for r in range(3)}
    assert len(set(seeds.values())) == 6
    assert (
        repeat_seed(0, "3pnet", "toy", 1) == seeds[("3pnet", 1)]
    )  # adding methods or repeats changes nothing
    assert repeat_seed(1, "3pnet", "toy", 1) != seeds[("3pnet", 1)]


def test_a_finished_record_is_never_overwritten(tmp_path):
    write_record(tmp_path, {"method": "m", "miou_all": 1.0})
    with pytest.raises(HarnessError, match="never overwritten"):
        write_record(tmp_path, {"method": "m", "miou_all": 2.0})
    assert json.loads((tmp_path / "record.json").read_text())["miou_all"] == 1.0


def test_a_run_held_by_another_process_is_left_alone(toy_root, tmp_path):
    request = RunRequest(
        "waffleiron",
        "toy",
        toy_root,
        tmp_path,
        overrides=TINY,
        progress=False,
        cache_dir=tmp_path / "c",
    )
    from tests.conftest import run_folder

    folder = run_folder(request)
    other = RunLock(folder / "lock")
    assert other.acquire()  # another live process (this one) holds it
    [outcome] = run_repeats(request)
    assert outcome.status == "busy" and not (folder / "record.json").exists()
    other.release()
    [outcome] = run_repeats(request)
    assert outcome.status == "finished" and (folder / "record.json").is_file()


def test_stale_lock_of_a_dead_process_is_taken_over(tmp_path):
    import socket
    import subprocess

    dead = subprocess.Popen(["true"])
    dead.wait()
    (tmp_path / "lock").write_text(f"{socket.gethostname()} {dead.pid}\n")
    assert RunLock(tmp_path / "lock").acquire()


def test_corrupt_record_is_named_skipped_and_kept(tmp_path, capsys):
    good = tmp_path / "runs/m/toy/h/seed-1"
    write_record(good, {"method": "m", "split": "toy", "seed": 1, "config_hash": "h", "config": {},
                        "miou_all": 1.0, "miou_present": 1.0, "classes": [], "iou": {}, "class_flags": {}})  # fmt: skip
    bad = tmp_path / "runs/m/toy/h/seed-2/record.json"
    bad.parent.mkdir(parents=True)
    bad.write_text("{not json")
    with pytest.warns(UserWarning, match=r"seed-2/record\.json: corrupt run record"):
        records = load_records(tmp_path)
    assert len(records) == 1 and bad.read_text() == "{not json"


def test_unwritable_results_folder(toy_root, tmp_path, capsys):
    if os.geteuid() == 0:
        target = tmp_path / "file-not-folder"
        target.write_text("")  # root ignores permissions: a file in the way fails for anyone
        results = target / "results"
    else:
        results = tmp_path / "ro"
        results.mkdir()
        results.chmod(0o500)
    argv = [
        "run",
        "--method",
        "waffleiron",
        "--split",
        "toy",
        "--root",
        str(toy_root),
        "--results",
        str(results),
    ]
    assert main(argv) == 2
    assert "results folder is not writable" in capsys.readouterr().err


def test_unknown_method_and_split_list_the_known_ones(capsys):
    assert main(["run", "--method", "pointnet", "--split", "toy"]) == 2
    assert "unknown method 'pointnet'; known methods: 3pnet," in capsys.readouterr().err
    assert main(["run", "--method", "3pnet", "--split", "nuscenes"]) == 2
    assert "unknown split 'nuscenes'; known splits: kitti_small" in capsys.readouterr().err


def test_changed_split_file_or_data_is_not_already_finished(toy_root, tmp_path):
    # Finding 2: the same split name with another content, or another dataset, is another
    # run set: a rerun trains instead of saying "already finished".
    import shutil
    from pathlib import Path

    from tests.conftest import grow_first_scan

    text = (Path(__file__).resolve().parents[1] / "splits" / "toy.yaml").read_text()
    changed = tmp_path / "toy.yaml"
    changed.write_text(text.replace("voxel_size: 0.1", "voxel_size: 0.5"))
    other_root = tmp_path / "copy"
    shutil.copytree(toy_root, other_root)
    grow_first_scan(other_root, "00")
    statuses = []
    for split, root in (
        ("toy", toy_root),
        (str(changed), toy_root),
        ("toy", other_root),
        ("toy", toy_root),
    ):
        request = RunRequest("waffleiron", split, root, tmp_path / "r", overrides=TINY, progress=False,
                             cache_dir=tmp_path / "c")  # fmt: skip
        statuses += [o.status for o in run_repeats(request)]
    assert statuses == ["finished", "finished", "finished", "skipped"]
    assert len({r["run_set"]["digest"] for r in load_records(tmp_path / "r")}) == 3
