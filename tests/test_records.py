import json
import os

import pytest

from harness.cli.main import main
from harness.errors import HarnessError
from harness.run.locks import RunLock
from harness.run.records import load_records, write_record
from harness.run.runner import RunRequest, repeat_seed, run_repeats
from tests.conftest import fake_record

TINY = ["model.depth=2", "model.channels=8", "train.epochs=1", "optim.warmup_epochs=0.5"]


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
    fake_record(tmp_path / "runs/waffleiron/toy/h/seed-1")
    bad = tmp_path / "runs/waffleiron/toy/h/seed-2/record.json"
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
    assert (
        "unknown method 'pointnet'; known methods: 2dpass, 2dpass-official, 3pnet,"
        in capsys.readouterr().err
    )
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


# ------------------------------------------------------------- records verified on read
# Two classes, confusion [[4, 1], [0, 8]] (rows truth): car 4 / (5 + 4 - 4) = 80 %, road
# 8 / (8 + 9 - 8) = 88.8889 %, mIoU 84.4444 %, worked out by hand.
HAND = [[4, 1], [0, 8]]
# The same points by distance (bins 0-10, 10-20, 20-30, 30-40, 40-50, >=50 m): 0-10 m car
# 3 / 4 = 75 %, road 0 / 1 = 0 %, mIoU 37.5 %; 10-20 m both 100 %; >= 50 m road 100 %, car
# undefined (no car point there), mIoU 100 %; the bins between are empty (nothing defined).
HAND_BY_DISTANCE = [[[3, 1], [0, 0]], [[1, 0], [0, 5]], *[[[0, 0], [0, 0]]] * 3, [[0, 0], [0, 3]]]


def _hand_record(tmp_path, seed=1):
    from tests.conftest import scores_of

    scores = scores_of(HAND, by_distance=HAND_BY_DISTANCE)
    return fake_record(tmp_path / f"runs/waffleiron/toy/h/seed-{seed}", scores, seed=seed)


def _edit(path, change, redigest=True):
    """Change a stored record as a hand editor would; with `redigest` the content digest is
    made to match, so that only the numbers give the edit away."""
    from harness.run.verify import content_digest

    data = json.loads(path.read_text())
    change(data)
    if redigest:
        data["content_digest"] = content_digest(data)
    path.write_text(json.dumps(data))


def _refused(tmp_path, why):
    with pytest.warns(UserWarning, match=why):
        assert load_records(tmp_path) == []


def test_a_record_is_read_back_with_its_hand_computed_numbers(tmp_path):
    _hand_record(tmp_path)
    [record] = load_records(tmp_path)
    assert record["iou"] == {"car": 80.0, "road": 88.8889} and record["miou_all"] == 84.4444
    assert record["parts"]["val"]["confusion"] == HAND
    bins = {b["bin"]: (b["iou"], b["miou_present"]) for b in record["parts"]["val"]["by_distance"]}
    assert bins == {
        "0-10": ({"car": 75.0, "road": 0.0}, 37.5),
        "10-20": ({"car": 100.0, "road": 100.0}, 100.0),
        "20-30": ({"car": None, "road": None}, None),
        "30-40": ({"car": None, "road": None}, None),
        "40-50": ({"car": None, "road": None}, None),
        ">=50": ({"car": None, "road": 100.0}, 100.0),
    }


@pytest.mark.parametrize(
    "change, why",
    [
        (lambda r: r["iou"].update(road=99.9), "IoU of road .* is 99.9 but its confusion matrix gives 88.8889"),
        (lambda r: r["parts"]["val"]["iou"].update(road=99.9), r"IoU of road \(val\) is 99.9"),
        (lambda r: r.update(miou_all=95), r"miou_all \(headline\) is 95 but"),
        (lambda r: r.update(miou_all=float("nan")), r"miou_all \(headline\) is nan, not a finite"),
        (lambda r: r["iou"].update(car=-80.0), "is -80.0, outside 0-100"),
        (lambda r: r["iou"].update(car=180.0), "is 180.0, outside 0-100"),
        (lambda r: r["iou"].update(car="80"), "is '80', not a finite number"),
        (lambda r: r["iou"].pop("car"), r"must give every class \(missing: \['car'\]\)"),
        (lambda r: r.update(confusion=[[4, 1], [0, 9]]), "IoU of road .* is 88.8889 but its confusion matrix gives 90"),
        (lambda r: r.update(confusion=[[4, 1], [0, -8]]), "must be a 2 x 2 matrix of counts"),
        (lambda r: r.update(confusion=[[0, 0], [0, 0]]), "scores no labelled point"),
        (lambda r: r["class_flags"]["car"].update(in_train=False), "class_flags of part headline disagree"),
        (lambda r: r["train_class_points"].pop("road"), "train_class_points must give every class"),
        (lambda r: r["parts"]["val"].update(confusion_per_sequence={"01": [[4, 1], [0, 7]]}), "do not sum to its own"),
        (lambda r: r["parts"]["val"]["by_distance"][0].update(confusion=[[4, 1], [0, 0]]),
         r"distance bins' confusion matrices of part val do not sum to its own"),
        (lambda r: r["by_distance"][1]["iou"].update(car=90.0),
         r"IoU of car in distance bin 10-20 \(headline\) is 90.0 but its confusion matrix gives 100"),
        (lambda r: r["by_distance"][2].update(miou_present=0.0),
         r"miou_present of distance bin 20-30 \(headline\) is 0.0 but its confusion matrix gives None"),
        (lambda r: r["by_distance"][5]["iou"].update(car=0.0), r"IoU of car in distance bin >=50 .* gives None"),
        (lambda r: r["by_distance"][0]["iou"].pop("road"), r"iou of distance bin 0-10 \(headline\) must give every class"),
        (lambda r: r["by_distance"][0].update(bin="0-5"), r"has bins .*'0-5'"),
        (lambda r: r["by_distance"][5].update(upper_m=60.0), r"has bins .*60.0"),
        (lambda r: r["by_distance"].pop(), "has bins"),
        (lambda r: r["parts"]["val"].pop("by_distance"), "by_distance of part val must be a list of bins"),
        (lambda r: r["by_distance"][3].update(confusion=[[0, 0], [0, -1]]), "bin 30-40 .* must be a 2 x 2 matrix"),
    ],
)  # fmt: skip
def test_an_edited_number_is_refused_naming_the_file(tmp_path, change, why):
    path = _hand_record(tmp_path)
    _edit(path, change)
    with pytest.warns(
        UserWarning, match=str(path).replace("+", r"\+") + ": refused run record"
    ) as w:
        assert load_records(tmp_path) == []
    assert any(__import__("re").search(why, str(m.message)) for m in w), [str(m.message) for m in w]


def test_an_edit_without_its_digest_is_refused(tmp_path):
    path = _hand_record(tmp_path)
    _edit(path, lambda r: r.update(seed=1, finished_at="yesterday"), redigest=False)
    _refused(tmp_path, "content digest does not match")


def test_a_copied_seed_folder_is_refused_naming_both(tmp_path):
    """A seed folder copied under another seed's name: the copy is refused with the folder its
    record belongs in, the original kept (counted once, not as a sixth seed)."""
    import shutil

    first = _hand_record(tmp_path, seed=1)
    copy = tmp_path / "runs/waffleiron/toy/h/seed-6"
    shutil.copytree(first.parent, copy)
    with pytest.warns(
        UserWarning,
        match="describes runs/waffleiron/toy/h/seed-1 but lies in runs/waffleiron/toy/h/seed-6",
    ):
        [kept] = load_records(tmp_path)
    assert kept["record_path"] == str(first)


def test_a_record_of_another_schema_is_refused(tmp_path):
    """A schema-2 record has no content digest to check: setting "schema": 2 must not be a way
    around the check; a schema-3 record has no scores by distance."""
    path = _hand_record(tmp_path)
    _edit(path, lambda r: (r.update(schema=2), r.pop("content_digest")), redigest=False)
    _refused(tmp_path, "schema 2, this harness reads schemas 4, 5")
    _edit(path, lambda r: (r.update(schema=3), r.pop("by_distance")))
    _refused(
        tmp_path,
        "schema 3, this harness reads schemas 4, 5: records before schema 4 lack the scores by distance",
    )


def test_a_schema_4_record_without_misses_still_reads(tmp_path):
    """Schema 4 knew no misses: such a record reads, and verifies, as one with none."""
    path = _hand_record(tmp_path)
    _edit(path, lambda r: r.update(schema=4))
    [record] = load_records(tmp_path)
    assert record["schema"] == 4 and "misses" not in record["parts"]["val"]
    assert record["iou"] == {"car": 80.0, "road": 88.8889} and record["miou_all"] == 84.4444


# The hand record's points with misses (points given no prediction: outside=miss), per class
# [3, 1]: car 4 / (5 + 4 - 4 + 3) = 50 %, road 8 / (8 + 9 - 8 + 1) = 80 %, mIoU 65 %. Per
# sequence (matrices [[3, 1], [0, 2]] and [[1, 0], [0, 6]]) misses [1, 0] and [2, 1]; per
# bin 0-10 m [1, 0]: car 3 / (4 + 3 - 3 + 1) = 60 %, road 0 / 1, mIoU 30 %; 10-20 m [2, 0]:
# car 1 / (1 + 1 - 1 + 2) = 33.3333 %, road 100 %, mIoU 66.6667 %; >= 50 m [0, 1]: road
# 3 / (3 + 3 - 3 + 1) = 75 %, car undefined.
HAND_MISSES = [3, 1]
HAND_SEQUENCES = {"01": ([[3, 1], [0, 2]], [1, 0]), "02": ([[1, 0], [0, 6]], [2, 1])}
HAND_BIN_MISSES = [[1, 0], [2, 0], [0, 0], [0, 0], [0, 0], [0, 1]]


def _missed_record(tmp_path):
    import numpy as np

    from harness.train.distance import summarise_bins
    from harness.train.metrics import summarise

    cm, misses = np.array(HAND), np.array(HAND_MISSES)
    scores = {
        **summarise(cm, ("car", "road"), np.array([5, 5]), misses),
        "confusion": HAND, "misses": HAND_MISSES,
        "confusion_per_sequence": {s: m for s, (m, _) in HAND_SEQUENCES.items()},
        "misses_per_sequence": {s: m for s, (_, m) in HAND_SEQUENCES.items()},
        "by_distance": summarise_bins(np.array(HAND_BY_DISTANCE), ("car", "road"),
                                      np.array(HAND_BIN_MISSES)),
    }  # fmt: skip
    return fake_record(tmp_path / "runs/2dpass/toy/h/seed-1", scores, method="2dpass")


def _no_misses(scores):
    """Every miss count of a part's scores removed, its numbers left as they were."""
    scores.pop("misses"), scores.pop("misses_per_sequence")
    for b in scores["by_distance"]:
        b.pop("misses")


def test_a_record_with_misses_is_read_back_with_its_hand_computed_numbers(tmp_path):
    _missed_record(tmp_path)
    [record] = load_records(tmp_path)
    assert record["schema"] == 5
    assert record["iou"] == {"car": 50.0, "road": 80.0} and record["miou_all"] == 65.0
    assert record["parts"]["val"]["misses"] == HAND_MISSES
    bins = {b["bin"]: (b["iou"], b["miou_present"]) for b in record["by_distance"]}
    assert bins["0-10"] == ({"car": 60.0, "road": 0.0}, 30.0)
    assert bins["10-20"] == ({"car": 33.3333, "road": 100.0}, 66.6667)
    assert bins[">=50"] == ({"car": None, "road": 75.0}, 75.0)


@pytest.mark.parametrize(
    "change, why",
    [
        (lambda r: _no_misses(r), r"IoU of car \(headline\) is 50.0 but its confusion matrix gives 80"),
        (lambda r: _no_misses(r["parts"]["val"]), r"IoU of car \(val\) is 50.0 but"),
        (lambda r: r.update(misses=[3]), "the misses of part headline must be a list of 2 counts"),
        (lambda r: r.update(misses=[3, -1]), "must be a list of 2 counts"),
        (lambda r: r["misses_per_sequence"].update({"02": [2, 2]}), "sequences' misses of part headline do not sum"),
        (lambda r: r["misses_per_sequence"].update({"03": [0, 0]}), "names a sequence it does not score"),
        (lambda r: r["by_distance"][5].pop("misses"), "distance bins' misses of part headline do not sum"),
        (lambda r: r.update(misses=[3, 2], iou={"car": 50.0, "road": 72.7273}, miou_all=61.3636,
                            miou_present=61.3636), "sequences' misses of part headline do not sum"),
    ],
)  # fmt: skip
def test_an_edited_miss_count_is_refused(tmp_path, change, why):
    path = _missed_record(tmp_path)
    _edit(path, change)
    with pytest.warns(UserWarning, match="refused run record") as w:
        assert load_records(tmp_path) == []
    assert any(__import__("re").search(why, str(m.message)) for m in w), [str(m.message) for m in w]


def test_two_runs_of_one_run_set_that_score_other_truth_are_an_error(tmp_path):
    """One run set scores one data set: every run's confusion rows (the truth per class) are
    equal. A record whose matrix was replaced by a better one with other row sums, its
    numbers and digest recomputed, is caught by its sibling."""
    from tests.conftest import scores_of

    first = _hand_record(tmp_path, seed=1)
    forged = fake_record(
        tmp_path / "runs/waffleiron/toy/h/seed-2", scores_of([[6, 0], [0, 8]]), seed=2
    )
    with pytest.raises(
        HarnessError, match=f"{first} and {forged}: one run set, but their confusion"
    ):
        load_records(tmp_path)


def test_a_record_nested_too_deeply_or_with_huge_counts_is_refused(tmp_path):
    path = _hand_record(tmp_path)
    _edit(path, lambda r: r.update(confusion=[[4, 1], [0, 10**30]]))
    _refused(tmp_path, "must be a 2 x 2 matrix of counts")
    path.write_text("[" * 200_000 + "]" * 200_000)
    _refused(tmp_path, "corrupt run record")


def test_a_skipped_record_is_one_line_in_every_command_whatever_pythonwarnings_says(tmp_path):
    import os
    import subprocess
    import sys

    good = _hand_record(tmp_path, seed=1)
    bad = _hand_record(tmp_path, seed=2)
    _edit(bad, lambda r: r["iou"].update(road=99.9))
    commands = [["results"], ["reproduce", "--list"]]
    for setting in ("ignore", "error", "default"):
        env = dict(os.environ, PYTHONWARNINGS=setting)
        for command in commands:
            done = subprocess.run(
                [sys.executable, "-m", "harness.cli", *command, "--results", str(tmp_path)],
                capture_output=True, text=True, env=env, timeout=120,
            )  # fmt: skip
            lines = [line for line in done.stderr.splitlines() if "seed-2" in line]
            assert lines == [
                f"harness: skipped: {bad}: refused run record (IoU of road (headline) is 99.9 but its confusion matrix gives 88.8889)"
            ], (setting, command, done.stderr)
            assert str(good) not in done.stderr
