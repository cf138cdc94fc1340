"""Fault injection: damaged copies of the toy and PandaSet-like data, hostile files and
settings, a full disk, kills and locks left behind. Each case gives a correct result or a
one-line error naming the file, key or flag (exit code 2), and never a wrong record."""

from __future__ import annotations

import errno
import gzip
import json
import os
import pickle
import random
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

import harness.config as harness_config
import harness.run.records as harness_records
from harness import atomic
from harness.cli.main import main
from harness.config import RunConfig
from harness.data import pandaset
from harness.data import semantickitti as kitti
from harness.errors import ConfigError, DataError, HarnessError
from harness.run.locks import RunLock, process_start
from harness.run.records import load_records, write_record
from harness.run.runner import RunRequest
from tests.conftest import fake_record, run_folder
from tests.test_pandaset import _write_sequence

TOY_SPLIT = Path(__file__).resolve().parents[1] / "splits" / "toy.yaml"
TINY = ["model.depth=2", "model.channels=8", "train.epochs=1", "optim.warmup_epochs=0.5"]


def _copy(toy_root: Path, tmp_path: Path) -> Path:
    root = tmp_path / "data"
    shutil.copytree(toy_root, root)
    return root


def _run(root, results, *extra, method="waffleiron", split="toy", sets=TINY) -> int:
    argv = ["run", "--method", method, "--split", str(split), "--root", str(root),
            "--results", str(results), "--quiet"]  # fmt: skip
    for assignment in sets:
        argv += ["--set", assignment]
    return main(argv + list(extra))


def _error(capsys) -> str:
    err = capsys.readouterr().err
    assert err.startswith("harness: error: ") and err.count("\n") == 1, err
    return err


def _disk_full(*args):
    raise OSError(errno.ENOSPC, "No space left on device")


def _no_records(results: Path) -> None:
    assert not list(Path(results).glob("runs/**/record.json"))


def _split_file(tmp_path: Path, old: str, new: str) -> Path:
    text = TOY_SPLIT.read_text()
    assert old in text
    path = tmp_path / "split.yaml"
    path.write_text(text.replace(old, new))
    return path


# ---------------------------------------------------------------- wrong or lost results


def test_absurd_coordinates_are_refused_not_voxelised(tmp_path):
    points = np.array([[1.0, 2.0, 0.5], [3e38, 0.0, 0.0], [0.0, -1e17, 0.0]], np.float32)
    kitti.write_points(
        tmp_path / "sequences/00/velodyne/000000.bin", points, np.zeros(3, np.float32)
    )
    with pytest.raises(DataError, match=r"000000\.bin: 2 points lie beyond 1000 m"):
        kitti.read_scan(tmp_path, "00", 0)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_pandaset_non_finite_intensity_is_refused(tmp_path, bad):
    import pandas as pd

    folder = _write_sequence(tmp_path)
    path = folder / "lidar/00.pkl.gz"
    frame = pd.read_pickle(path)
    frame.loc[0, "i"] = bad  # row 0 is a Pandar64 point (d == 0)
    frame.to_pickle(path, compression="gzip")
    with pytest.raises(
        DataError, match=r"00\.pkl\.gz: 1 points have non-finite values \(in the intensity\)"
    ):
        pandaset.read_scan(tmp_path, "030", 0)


def test_fewer_scans_than_the_split_says_is_refused(toy_root, tmp_path, capsys):
    root = _copy(toy_root, tmp_path)
    (root / "sequences/01/velodyne/000007.bin").unlink()
    (root / "sequences/01/labels/000007.label").unlink()
    assert _run(root, tmp_path / "results") == 2
    assert "part val of split toy: 7 scans on disk, the split expects 8" in _error(capsys)
    _no_records(tmp_path / "results")


def test_laser_root_must_exist_and_is_pandaset_only(toy_root, tmp_path, capsys):
    assert _run(toy_root, tmp_path, sets=TINY + ["data.laser_root=/nonexistent"]) == 2
    assert "data.laser_root=/nonexistent: laser rows are read for PandaSet only" in _error(capsys)
    from harness.config import DataConfig
    from harness.data.splits import load_split
    from harness.run.preflight import check_laser_root

    config = RunConfig(
        "m", "s", None, DataConfig(None, False, laser_root=str(tmp_path / "no")), None
    )
    with pytest.raises(HarnessError, match=r"data\.laser_root=.*/no: no such folder"):
        check_laser_root(config, load_split("pandaset_small"))
    _no_records(tmp_path)


def _lock_text(**fields) -> str:
    owner = {"user": "u", "host": socket.gethostname(), "pid": os.getpid(),
             "process_start": process_start(os.getpid()), "since": "then"}  # fmt: skip
    return json.dumps({**owner, **fields})


def _dead_pid() -> int:
    child = subprocess.Popen(["true"])
    child.wait()
    return child.pid


@pytest.mark.parametrize(
    "content",
    ["", "{trunc", "\xff\xfe", "pid", "LEGACY_DEAD", "DEAD", "REUSED"],
    ids=["empty", "truncated", "binary", "garbage", "legacy-dead", "dead", "reused-pid"],
)
def test_stale_locks_are_taken_over(tmp_path, content):
    if content == "DEAD":
        content = _lock_text(pid=_dead_pid())
    elif content == "LEGACY_DEAD":
        content = f"{socket.gethostname()} {_dead_pid()}\n"
    elif content == "REUSED":  # pid 1 is alive, but it started at another time than the owner
        if process_start(1) is None:
            pytest.skip("no /proc: start times unknown")
        content = _lock_text(pid=1, process_start=process_start(1) + 12345)
    lock = tmp_path / "lock"
    lock.write_text(content, errors="surrogateescape")
    taker = RunLock(lock)
    assert taker.acquire()
    assert json.loads(lock.read_text())["pid"] == os.getpid()
    taker.release()
    assert not lock.exists()


def test_a_live_lock_is_respected_and_another_hosts_lock_says_how_to_remove_it(tmp_path):
    lock = tmp_path / "lock"
    lock.write_text(_lock_text())
    mine = RunLock(lock)
    assert not mine.acquire() and f"pid {os.getpid()}" in mine.holder
    lock.write_text(_lock_text(host="elsewhere.example", pid=1))
    other = RunLock(lock)
    assert not other.acquire()
    assert "elsewhere.example" in other.holder and f"remove {lock}" in other.holder
    assert lock.exists()


def test_a_failed_lock_write_leaves_no_file(tmp_path, monkeypatch):
    monkeypatch.setattr(atomic.os, "fsync", _disk_full)
    with pytest.raises(HarnessError, match=r"lock: cannot take the lock .*No space left"):
        RunLock(tmp_path / "lock").acquire()
    assert list(tmp_path.iterdir()) == []


def test_busy_stale_lock_is_healed_by_the_next_run(toy_root, tmp_path, capsys):
    folder = run_folder(
        RunRequest("waffleiron", "toy", toy_root, tmp_path, overrides=TINY, progress=False)
    )
    folder.mkdir(parents=True)
    (folder / "lock").write_text("")  # a kill between creating and writing the old lock
    (folder / ".record.json.x1y2.tmp").write_text("half a record")  # killed mid-write
    (folder / ".last.pt.a1b2.tmp").write_bytes(b"\0" * 10)
    (folder / f".lock.{_dead_pid()}.tmp").write_text("{}")  # a lock draft of a killed process
    live_draft = folder / f".lock.{os.getppid()}.tmp"  # another process taking the lock now
    live_draft.write_text("{}")
    assert _run(toy_root, tmp_path) == 0
    record = json.loads((folder / "record.json").read_text())
    assert record["checkpoint"] == "last.pt"  # relative to the run folder
    assert sorted(p.name for p in folder.iterdir() if p.name.startswith(".")) == [live_draft.name]
    assert not (folder / "lock").exists()


def test_finished_meanwhile_is_skipped_after_taking_the_lock(toy_root, tmp_path, monkeypatch):
    from harness.run.runner import run_repeats

    real_acquire = RunLock.acquire

    def other_process_finishes_first(self):
        write_record(self.path.parent, {"method": "waffleiron", "miou_all": 12.5})
        return real_acquire(self)

    monkeypatch.setattr(RunLock, "acquire", other_process_finishes_first)
    request = RunRequest("waffleiron", "toy", toy_root, tmp_path, overrides=TINY, progress=False,
                         cache_dir=tmp_path / "c")  # fmt: skip
    [outcome] = run_repeats(request)
    assert outcome.status == "skipped" and outcome.note == "finished by another process"
    assert json.loads((outcome.folder / "record.json").read_text())["miou_all"] == 12.5
    assert not (outcome.folder / "last.pt").exists() and not (outcome.folder / "lock").exists()


def test_moved_results_folder_still_exports(toy_root, tmp_path, capsys):
    assert _run(toy_root, tmp_path / "results") == 0
    moved = tmp_path / "elsewhere" / "results"
    moved.parent.mkdir()
    (tmp_path / "results").rename(moved)
    out = tmp_path / "export"
    argv = ["export", "--method", "waffleiron", "--split", "toy", "--part", "val", "--out", str(out),
            "--results", str(moved), "--root", str(toy_root), "--quiet"]  # fmt: skip
    assert main(argv) == 0
    assert len(list((out / "sequences/01/predictions").glob("*.label"))) == 8
    # Other data than the run trained on are refused.
    other = _copy(toy_root, tmp_path)
    label = other / "sequences/00/labels/000000.label"
    raw = np.fromfile(label, "<u4")
    raw[:50] = 40  # road
    raw.tofile(label)
    capsys.readouterr()
    assert main(argv[:-3] + ["--root", str(other), "--quiet"]) == 2
    assert f"--root {other}: its training data differ" in _error(capsys)


@pytest.mark.parametrize("named", ["../../../../../../evil.pt", "/etc/passwd"])
def test_export_follows_only_checkpoints_inside_the_run_folder(tmp_path, named):
    path = fake_record(tmp_path / "runs/waffleiron/toy/h/seed-1", checkpoint=named)
    [record] = load_records(tmp_path)
    with pytest.raises(HarnessError, match="lies outside the run folder; refused"):
        harness_records.checkpoint_file(record)
    assert (
        harness_records.checkpoint_file({**record, "checkpoint": "best.pt"})
        == path.parent.resolve() / "best.pt"
    )


@pytest.mark.parametrize("flag", ["--repeats", "--processes"])
@pytest.mark.parametrize("value", ["0", "-2"])
def test_zero_or_negative_repeats_and_processes_are_refused(flag, value, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(
            [
                "run",
                "--method",
                "waffleiron",
                "--split",
                "toy",
                "--results",
                str(tmp_path),
                flag,
                value,
            ]
        )
    assert exc.value.code == 2 and f"argument {flag}: must be at least 1" in capsys.readouterr().err


def test_bench_scans_zero_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["bench", "--method", "waffleiron", "--split", "toy", "--scans", "0"])
    assert exc.value.code == 2 and "argument --scans: must be at least 1" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["tables", "report"])
@pytest.mark.parametrize(
    "flag, value, message",
    [("--delta", "-1", "--delta -1: must be a finite number above 0"), ("--delta", "0", "--delta 0: must be a finite"),
     ("--delta", "nan", "--delta nan: must be a finite"), ("--delta", "inf", "--delta inf: must be a finite"),
     ("--best-of", "0", "--best-of 0: must be at least 1"),
     ("--best-of", "-3", "--best-of -3: must be at least 1")],
)  # fmt: skip
def test_bad_verdict_flags_are_one_line_naming_the_flag(
    command, flag, value, message, tmp_path, capsys
):
    results = tmp_path / "results"
    fake_record(results / "runs/waffleiron/toy/h/seed-1")
    out = tmp_path / "out"
    assert main([command, "--results", str(results), "--out", str(out), flag, value]) == 2
    assert message in _error(capsys) and not out.exists()


@pytest.mark.parametrize("value", ["x", "1.5"])
def test_verdict_flags_that_are_not_numbers_are_usage_errors(value, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["tables", "--out", "o", "--delta" if value == "x" else "--best-of", value])
    assert exc.value.code == 2 and "invalid" in capsys.readouterr().err


def test_tables_without_out_needs_check(tmp_path, capsys):
    assert main(["tables", "--reported"]) == 2
    assert "--out FOLDER is needed" in _error(capsys)


# ---------------------------------------------------------------- security


class _Planted:
    """Unpickling this runs a command: what a hostile checkpoint does."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_planted_last_pt_is_refused_not_run(toy_root, tmp_path, capsys):
    import torch

    folder = run_folder(
        RunRequest("waffleiron", "toy", toy_root, tmp_path, overrides=TINY, progress=False)
    )
    folder.mkdir(parents=True)
    marker = tmp_path / "pwned"
    torch.save({"model": _Planted(marker)}, folder / "last.pt")
    assert _run(toy_root, tmp_path) == 2
    err = _error(capsys)
    assert "last.pt: refused: loading it would unpickle arbitrary objects" in err
    assert not marker.exists()
    _no_records(tmp_path)


def test_official_checkpoints_load_weights_only(tmp_path):
    import torch

    from methods.shared.official import load_official_checkpoint

    model = torch.nn.Linear(2, 3)
    good = tmp_path / "ckpt.pth"  # as the authors' trainer saves it: a numpy best mIoU
    torch.save({"net": {f"module.{k}": v * 0 + 1 for k, v in model.state_dict().items()},
                "best_miou": np.float64(55.5), "epoch": 3}, good)  # fmt: skip
    load_official_checkpoint(model, good)
    assert float(model.weight.detach().sum()) == 6.0
    bad = tmp_path / "planted.pth"
    marker = tmp_path / "pwned"
    torch.save({"net": model.state_dict(), "x": _Planted(marker)}, bad)
    with pytest.raises(HarnessError, match=r"planted\.pth: refused"):
        load_official_checkpoint(model, bad)
    assert not marker.exists()


def test_external_placeholders_are_filled_after_splitting(tmp_path):
    from harness.run.external import command_argv

    values = {"root": "/data/with space; rm -rf x", "seed": "3"}
    argv = command_argv(
        f"{sys.executable} -c 'print(1)' --root {{root}} --seed={{seed}}", values, "train"
    )
    assert argv == [
        sys.executable,
        "-c",
        "print(1)",
        "--root",
        "/data/with space; rm -rf x",
        "--seed=3",
    ]


@pytest.mark.parametrize(
    "template, message",
    [
        ("echo {", "external.train_command: Single '{' encountered"),
        (
            "echo 'unbalanced",
            "external.train_command: cannot be split into words (No closing quotation)",
        ),
        (
            "no-such-program-xyz {root}",
            "external.train_command: program 'no-such-program-xyz' not found",
        ),
        ("", "external.train_command: empty command"),
    ],
)
def test_bad_external_templates(template, message):
    from harness.run.external import command_argv

    with pytest.raises(ConfigError) as exc:
        command_argv(template, {"root": "r"}, "train")
    assert str(exc.value).startswith(message)


def test_a_bad_predict_template_is_refused_before_training(toy_root, tmp_path, capsys):
    marker = tmp_path / "trained"
    train = f"{sys.executable} -c \"open('{marker}', 'w')\""
    sets = [f"external.train_command={train}", "external.predict_command=echo {"]
    assert _run(toy_root, tmp_path / "r", method="external", sets=sets) == 2
    assert "external.predict_command: Single '{'" in _error(capsys)
    assert not marker.exists()


def test_records_are_strict_json(tmp_path):
    path = fake_record(tmp_path, miou_present=float("nan"), history=[{"loss": float("inf")}])
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text

    def refuse(constant):
        raise ValueError(constant)

    data = json.loads(text, parse_constant=refuse)
    assert data["miou_present"] is None and data["history"] == [{"loss": None}]
    from harness.jsontext import dumps as json_dumps

    assert json_dumps({"a": [1.5, float("-inf")]}) == '{"a": [1.5, null]}'


# ---------------------------------------------------------------- tracebacks -> errors


def test_zero_byte_scan(tmp_path):
    path = tmp_path / "sequences/00/velodyne/000000.bin"
    path.parent.mkdir(parents=True)
    path.write_bytes(b"")
    with pytest.raises(DataError, match=r"000000\.bin: empty scan file \(0 bytes\)"):
        kitti.read_scan(tmp_path, "00", 0)


def test_all_points_outside_the_crop(toy_root, tmp_path, capsys):
    from harness.data.preprocess import preprocess
    from harness.data.splits import load_split
    from harness.train.method import get_method, resolve_config

    root = _copy(toy_root, tmp_path)
    path = root / "sequences/01/velodyne/000003.bin"
    points, remission = kitti.read_points(path)
    kitti.write_points(path, points + np.float32(200.0), remission)  # all beyond the 50 m box
    split = load_split("toy")
    method = get_method("waffleiron")
    pp = method.preprocess_config(resolve_config(method, split, TINY), split)
    for rng in (None, np.random.default_rng(0)):
        with pytest.raises(DataError, match=r"000003\.bin: no point strictly inside the crop box"):
            preprocess(kitti.read_scan(root, "01", 3), pp, rng=rng)
    assert _run(root, tmp_path / "results") == 2  # found before training
    assert "000003.bin: no point strictly inside the split's crop box" in _error(capsys)
    _no_records(tmp_path / "results")


def test_stray_file_in_velodyne_and_non_numeric_frame(toy_root, tmp_path, capsys):
    root = _copy(toy_root, tmp_path)
    (root / "sequences/01/velodyne/abc.bin").write_bytes(b"\0" * 16)
    with pytest.raises(DataError, match=r"velodyne/abc\.bin: not a scan of the sequence"):
        kitti.list_frames(root, "01")
    assert main(["data", "inspect", "--dataset", "semantickitti", "--root", str(root),
                 "--sequence", "01", "--frame", "abc"]) == 2  # fmt: skip
    assert "--frame abc: expected a frame number" in _error(capsys)


def test_corrupt_gzip_stream_in_pandaset(tmp_path):
    folder = _write_sequence(tmp_path)
    path = folder / "lidar/00.pkl.gz"
    packed = bytearray(path.read_bytes())
    packed[len(packed) // 2 :: 7] = bytes(len(packed[len(packed) // 2 :: 7]))  # damage the stream
    path.write_bytes(bytes(packed))
    with pytest.raises(DataError, match=r"00\.pkl\.gz: cannot be read as a gzipped pandas pickle"):
        pandaset.read_scan(tmp_path, "030", 0)
    path.write_bytes(gzip.compress(pickle.dumps([1, 2]))[:-12])  # truncated
    with pytest.raises(DataError, match="cannot be read"):
        pandaset.read_scan(tmp_path, "030", 0)


BAD_SETTINGS = [
    ("optim.lr=.nan", "optim.lr: must be a finite number >= 0"),
    ("optim.lr=0", "optim.lr: must be above 0 to train"),
    ("optim.lr=-0.1", "optim.lr: must be a finite number >= 0"),
    ("optim.final_lr=1.0", "optim.final_lr: 1.0 is above optim.lr"),
    ("data.neighbors=0", "data.neighbors: must be a finite number >= 1"),
    ("data.max_points=0", "data.max_points: must be a finite number >= 1"),
    ("train.num_workers=-1", "train.num_workers: must be a finite number >= 0"),
    (
        "model.grids={xy: [-4, 8], xz: [8, 8], yz: [8, 8]}",
        "model.grids: must be a finite number >= 1",
    ),
    ("augment.cutmix_max_per_class=-1", "augment.cutmix_max_per_class: must be"),
    ("augment.cutmix_max_per_class=0", "augment.cutmix_max_per_class: must be"),
    ("model.drop_path=5", "model.drop_path: must be a finite number >= 0 and < 1"),
    ("optim.warmup_epochs=-1", "optim.warmup_epochs: must be a finite number >= 0"),
    ("optim.weight_decay=.inf", "optim.weight_decay: must be a finite number >= 0"),
    ("optim.lovasz_weight=-1", "optim.lovasz_weight: must be"),
    ("train.epochs=0", "train.epochs: must be a finite number >= 1"),
]


@pytest.mark.parametrize("setting, message", BAD_SETTINGS, ids=[s for s, _ in BAD_SETTINGS])
def test_out_of_range_settings_are_refused(setting, message, tmp_path, capsys):
    assert main(["methods", "show", "waffleiron", "--split", "toy", "--set", setting]) == 2
    assert message in _error(capsys)


def test_every_numeric_config_field_has_a_range():
    import dataclasses
    import typing

    from harness.config import _matches

    missing = []
    for section in dataclasses.fields(RunConfig):
        cls = typing.get_type_hints(RunConfig)[section.name]
        if not dataclasses.is_dataclass(cls):
            continue
        for name, hint in typing.get_type_hints(cls).items():
            numeric = any(_matches(v, hint) for v in (1, 1.5, [1], {"k": [1]}))
            if numeric and f"{section.name}.{name}" not in harness_config.RANGES:
                missing.append(f"{section.name}.{name}")
    assert missing == []


def test_runs_folder_not_writable_under_a_writable_results_folder(toy_root, tmp_path, capsys):
    (tmp_path / "runs").write_text("")  # a file where the runs folder goes
    assert _run(toy_root, tmp_path) == 2
    assert f"{tmp_path / 'runs'}: runs folder of the results is not writable" in _error(capsys)


def test_impossible_out_paths(tmp_path, capsys):
    results = tmp_path / "results"
    fake_record(results / "runs/waffleiron/toy/h/seed-1")
    blocker = tmp_path / "file"
    blocker.write_text("")
    for command in ("tables", "report"):
        assert main([command, "--results", str(results), "--out", str(blocker / "out")]) == 2
        assert f"{blocker / 'out'}: --out folder is not writable" in _error(capsys)


def test_disk_full_while_writing_the_record(tmp_path, monkeypatch):
    monkeypatch.setattr(atomic.os, "fsync", _disk_full)
    with pytest.raises(HarnessError, match=r"record\.json: cannot be written \(No space left"):
        fake_record(tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_disk_full_while_saving_a_checkpoint_stores_nothing(
    toy_root, tmp_path, monkeypatch, capsys
):
    write_bytes = atomic.write_bytes

    def full_for_checkpoints(path, payload):
        if not str(path).endswith(".pt"):
            return write_bytes(path, payload)
        with monkeypatch.context() as patch:
            patch.setattr(atomic.os, "fsync", _disk_full)
            return write_bytes(path, payload)

    monkeypatch.setattr(atomic, "write_bytes", full_for_checkpoints)
    assert _run(toy_root, tmp_path) == 2
    assert re.search(
        r"(best|last)\.pt: cannot be written \(No space left on device\)", _error(capsys)
    )
    _no_records(tmp_path)
    assert not list(tmp_path.glob("runs/**/.*.tmp")) and not list(tmp_path.glob("runs/**/lock"))


def test_parquet_into_an_impossible_path(tmp_path, capsys):
    fake_record(tmp_path / "runs/waffleiron/toy/h/seed-1")
    (tmp_path / "notes").write_text("a file, not a folder")
    for target, why in ((tmp_path / "notes/runs.parquet", "there is no folder"),
                        (tmp_path, "not a regular file")):  # fmt: skip
        assert main(["results", "--results", str(tmp_path), "--parquet", str(target)]) == 2
        assert f"--parquet {target}: {why}" in _error(capsys)


def test_parquet_replaces_only_a_parquet_file(tmp_path, capsys):
    """Named by mistake, a run's own record.json (or any file) is refused and kept as it was;
    an earlier table is replaced, whole."""
    import pandas as pd

    record = fake_record(tmp_path / "runs/waffleiron/toy/h/seed-1")
    fake_record(tmp_path / "runs/waffleiron/toy/h/seed-2", seed=2)
    before = record.read_bytes()
    assert main(["results", "--results", str(tmp_path), "--parquet", str(record)]) == 2
    assert "exists and is not a Parquet file; not replaced" in _error(capsys)
    assert record.read_bytes() == before
    table = tmp_path / "runs.parquet"
    pd.DataFrame({"seed": [0]}).to_parquet(table)
    link = tmp_path / "latest.parquet"
    link.symlink_to(table)
    empty = tmp_path / "made-by-mktemp.parquet"
    empty.touch()
    for named in (table, link, empty):  # a link: the table it names is the one replaced
        assert main(["results", "--results", str(tmp_path), "--parquet", str(named)]) == 0
        assert sorted(pd.read_parquet(named)["seed"]) == [1, 2]
    assert link.is_symlink()
    assert not list(tmp_path.glob(".*.tmp"))  # no temporary file left


def test_non_utf8_and_wrong_shape_records_are_skipped_one_by_one(tmp_path):
    good = fake_record(tmp_path / "runs/waffleiron/toy/h/seed-1")
    bad = {
        "seed-2": b"\xff\xfe{not utf-8",
        "seed-3": json.dumps({"method": "w", "miou_all": 1.0}).encode(),  # keys missing
        "seed-4": json.dumps({**json.loads(good.read_text()), "miou_all": "high"}).encode(),
        "seed-5": b"[1, 2]",
        "seed-6": json.dumps({**json.loads(good.read_text()), "run_set": "d1"}).encode(),
        "seed-7": json.dumps({**json.loads(good.read_text()), "parts": {"val": {}}}).encode(),
    }
    for name, payload in bad.items():
        path = tmp_path / f"runs/waffleiron/toy/h/{name}/record.json"
        path.parent.mkdir(parents=True)
        path.write_bytes(payload)
    with pytest.warns(UserWarning) as caught:
        records = load_records(tmp_path)
    assert [r["seed"] for r in records] == [1]
    messages = sorted(str(w.message) for w in caught)
    assert len(messages) == 6 and all(" run record (" in m for m in messages)
    assert [m.split("/")[-2] for m in messages] == [f"seed-{i}" for i in range(2, 8)]


def test_a_record_link_to_no_file_is_skipped_by_name(tmp_path):
    """A git-annex record whose content is not here, a link into a loop: named, not dropped
    silently (the seed vanished from the run set without a word)."""
    fake_record(tmp_path / "runs/waffleiron/toy/h/seed-1")
    for name, target in (("seed-2", tmp_path / "gone.json"), ("seed-3", None)):
        link = tmp_path / f"runs/waffleiron/toy/h/{name}/record.json"
        link.parent.mkdir(parents=True)
        link.symlink_to(target or link)
    (tmp_path / "runs/waffleiron/toy/h/seed-4").mkdir()  # a run still training: no record yet
    with pytest.warns(UserWarning) as caught:
        records = load_records(tmp_path)
    assert [r["seed"] for r in records] == [1]
    messages = sorted(str(w.message) for w in caught)
    assert [m.split("/")[-2] for m in messages] == ["seed-2", "seed-3"]
    assert all(m.endswith("record.json: a symbolic link that leads to no file") for m in messages)


@pytest.mark.parametrize("form", [[], ["--csv"], ["--json"]])
def test_a_results_folder_named_in_other_bytes_than_utf8_is_read(tmp_path, capsys, form):
    """A Latin-1 name (b'r\\xe9s'): pandas' string columns refused its path (a traceback
    from every `harness results`, and from `harness run`'s summary after training)."""
    import os

    results = tmp_path / os.fsdecode(b"r\xe9s")
    fake_record(results / "runs/waffleiron/toy/h/seed-1")
    assert main(["results", "--results", str(results), *form]) == 0
    out = capsys.readouterr().out
    assert "waffleiron" in out and (not form or "r\\xe9s" in out.replace("\\\\", "\\"))


# ---------------------------------------------------------------- silent acceptances


@pytest.mark.parametrize(
    "old, new, key",
    [
        ('val: {sequences: ["01"], scans: 8}', 'val: {sequences: ["01"], scan: 8}', "parts.val.scan"),
        ('val: {sequences: ["01"], scans: 8}', 'val: {sequences: ["01"], labeled: false}', "parts.val.labeled"),
        ("crop: {min: [-50.0, -50.0, -3.0], max: [50.0, 50.0, 2.0]}",
         "crop: {min: [-50.0, -50.0, -3.0], max: [50.0, 50.0, 2.0], mx: [1, 1, 1]}", "crop.mx"),
        ("  sensor:", "  sensr:", "toy.sensr"),
        ("max_range: 50.0}", "max_range: 50.0, beam: 3}", "toy.sensor.beam"),
        ('"01": {scans: 8, without: []}', '"01": {scans: 8, withou: []}', "toy.sequences.01.withou"),
        ("range_image: {fov_up: 2.0, fov_down: -24.8}", "range_image: {fov_up: 2.0, fov_dn: -24.8}",
         "range_image.fov_dn"),
    ],
)  # fmt: skip
def test_unknown_keys_in_split_sections(tmp_path, capsys, old, new, key):
    split = _split_file(tmp_path, old, new)
    assert main(["splits", "show", str(split)]) == 2
    assert f"key '{key}': unknown key" in _error(capsys)


def test_frames_is_a_known_part_key(tmp_path):
    from harness.data.splits import load_split

    split = _split_file(tmp_path, 'val: {sequences: ["01"], scans: 8}',
                        'val: {sequences: ["01"], frames: "0-3", scans: 4}')  # fmt: skip
    assert load_split(split).part("val").frames == ("0", "1", "2", "3")


@pytest.mark.parametrize(
    "old, new, message",
    [
        ("voxel_size: 0.1", "voxel_size: 0.1\nvoxel_size: 0.2", "(line 10: key 'voxel_size' is given twice)"),
        ('val: {sequences: ["01"], scans: 8}', 'val: {sequences: ["01"], scans: 8, scans: 9}',
         "key 'scans' is given twice"),
        ('val: {sequences: ["01"]', 'val: {sequences: ["01", "01"]', "key 'parts.val.sequences': lists ['01'] more than once"),
        ('val: {sequences: ["01"]', 'val: {sequences: ["00"]', "key 'parts.val': sequence '00' (all of its frames) also in part train"),
        ('val: {sequences: ["01"], scans: 8}', 'val: {sequences: ["00"], frames: "0-3", scans: 4}',
         "key 'parts.val': sequence '00' (all of its frames) also in part train"),
        ('train: {sequences: ["00"], scans: 16}\n  val: {sequences: ["01"], scans: 8}',
         'train: {sequences: ["00"], frames: "0-9", scans: 10}\n  val: {sequences: ["00"], frames: "8-9", scans: 2}',
         "key 'parts.val': frames ['8', '9'] of '00' also in part train"),
        ('"01": {scans: 8', '"01": {scans: -1', "key 'toy.sequences.01.scans': expected a non-negative"),
        ('"01": {scans: 8', '"01": {scans: 0', "key 'toy.sequences.01.scans': expected a whole number of at least 1"),
        ("beams: 32", "beams: 0", "key 'toy.sensor': toy sensor: beams and azimuth_steps must be at least 1"),
        ("beams: 32", "beams: 3.5", "key 'toy.sensor.beams': expected a whole number"),
    ],
)  # fmt: skip
def test_split_files_refuse_repeats_and_bad_toy_settings(tmp_path, capsys, old, new, message):
    split = _split_file(tmp_path, old, new)
    assert main(["splits", "show", str(split)]) == 2
    assert message in _error(capsys)


def test_a_failed_toy_generation_is_never_cached(tmp_path, monkeypatch):
    from harness.data import toy
    from harness.data.cache import toy_root
    from harness.data.splits import load_split

    def crash(out, config, progress=True):
        kitti.write_points(
            Path(out) / "sequences/00/velodyne/000000.bin", np.zeros((1, 3)), np.zeros(1)
        )
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(toy, "make_toy", crash)
    with pytest.raises(OSError):
        toy_root(load_split("toy"), tmp_path, progress=False)
    assert list((tmp_path / "toy").iterdir()) == []


def test_splits_check_reports_what_run_refuses(toy_root, tmp_path, capsys):
    root = _copy(toy_root, tmp_path)
    nan_scan = root / "sequences/01/velodyne/000002.bin"
    points, remission = kitti.read_points(nan_scan)
    remission[5] = np.nan
    kitti.write_points(nan_scan, points, remission)
    short = root / "sequences/00/labels/000004.label"
    short.write_bytes(short.read_bytes()[:-8])
    assert main(["splits", "check", "toy", "--root", str(root), "--json", "--quiet"]) == 1
    report = json.loads(capsys.readouterr().out)
    bad = {p["part"]: [b for s in p["sequences"] for b in s["bad_scans"]] for p in report["parts"]}
    assert len(bad["train"]) == 1 and "000004.label: has" in bad["train"][0]
    assert (
        len(bad["val"]) == 1
        and "000002.bin: 1 points have non-finite values (in the remission)" in bad["val"][0]
    )
    # run refuses the evaluation part's scan before training
    assert _run(root, tmp_path / "results") == 2
    assert "part val: " in (err := _error(capsys)) and "000002.bin: 1 points have non-finite" in err
    assert not list((tmp_path / "results").glob("runs/**/last.pt"))


def test_splits_check_reports_short_pandaset_poses(tmp_path):
    from harness.data.inventory import check_split
    from harness.data.splits import parse_split

    _write_sequence(tmp_path / "data", seq="030", frames=2)
    poses = tmp_path / "data/030/lidar/poses.json"
    poses.write_text(json.dumps(json.loads(poses.read_text())[:1]))
    text = (Path(__file__).resolve().parents[1] / "splits/pandaset_small.yaml").read_text()
    split = parse_split(
        text.replace('["030", "072", "115"], scans: 240', '["030"], scans: 2'), "p.yaml"
    )
    report = check_split(split, tmp_path / "data", progress=False)
    [train] = [p for p in report.parts if p.part == "train"]
    assert not train.ok
    assert f"{poses}: no pose entry for frame 1 (the file has 1)" in train.sequences[0].bad_scans


# ---------------------------------------------------------------- kept: kill -9 resumes


def test_kill_9_at_a_random_moment_resumes_to_the_uninterrupted_result(toy_root, tmp_path):
    sets = ["model.depth=2", "model.channels=8", "train.epochs=3", "train.eval_every=3"]
    assert _run(toy_root, tmp_path / "whole", sets=sets) == 0
    [whole] = load_records(tmp_path / "whole")
    cut = tmp_path / "cut"
    argv = [sys.executable, "-m", "harness.cli", "run", "--method", "waffleiron", "--split", "toy",
            "--root", str(toy_root), "--results", str(cut), "--quiet"]  # fmt: skip
    for assignment in sets:
        argv += ["--set", assignment]
    # native, as the in-process runs beside it (the pins must precede torch's import)
    env = dict(os.environ, HARNESS_NUMERICS="native")
    child = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    deadline = time.time() + 60
    while not list(cut.glob("runs/*/*/*/*/lock")) and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(random.Random(os.getpid()).uniform(0.0, 1.5))  # somewhere in training
    child.send_signal(signal.SIGKILL)
    child.wait()
    assert _run(toy_root, cut, sets=sets) == 0  # takes over the dead process's lock
    [resumed] = load_records(cut)
    assert resumed["confusion"] == whole["confusion"] and resumed["miou_all"] == whole["miou_all"]
    assert not list(cut.glob("runs/*/*/*/*/.*.tmp")) and not list(cut.glob("runs/*/*/*/*/lock"))


def test_reproduce_refuses_a_count_below_one(capsys):
    for flag in ("--repeats", "--slurm-minutes"):
        with pytest.raises(SystemExit) as stop:
            main(["reproduce", "toy", flag, "0"])
        assert stop.value.code == 2 and flag in capsys.readouterr().err


@pytest.mark.parametrize("flag, value", [("--slurm-minutes", "30"), ("--slurm-partition", "gpu")])
def test_reproduce_refuses_slurm_flags_without_submitit(tmp_path, capsys, flag, value):
    """Both were ignored by a local reproduction (which then trained for hours)."""
    assert main(["reproduce", "toy", "--results", str(tmp_path / "r"), flag, value]) == 2
    assert f"{flag} applies to --launcher submitit only" in _error(capsys)
    assert not (tmp_path / "r").exists()


def test_scan_check_reads_only_the_selected_frames(toy_root, tmp_path):
    from harness.data.inventory import scan_problems
    from harness.data.splits import load_split

    root = tmp_path / "data"
    shutil.copytree(toy_root, root)
    (root / "sequences" / "00" / "velodyne" / "000015.bin").write_bytes(b"")  # not selected
    split = _split_file(tmp_path, 'train: {sequences: ["00"], scans: 16}',
                        'train: {sequences: ["00"], frames: "000000-000003", scans: 4}')  # fmt: skip
    assert scan_problems(load_split(split), root, "train") == []
    (root / "sequences" / "00" / "velodyne" / "000002.bin").write_bytes(b"")  # selected
    [problem] = scan_problems(load_split(split), root, "train")
    assert "000002.bin" in problem


def test_a_stale_lock_taken_over_meanwhile_is_left_to_its_new_owner(tmp_path, monkeypatch):
    # Two processes judge the same dead lock stale; the first takes it over. The second must
    # then neither remove the first's fresh lock nor take the run.
    path = tmp_path / "lock"
    path.write_text(json.dumps({"host": socket.gethostname(), "pid": _dead_pid()}) + "\n")
    fresh = json.dumps({"host": socket.gethostname(), "pid": os.getppid(), "since": "now"}) + "\n"
    judge = RunLock._stale

    def judged_then_taken_over(self):
        verdict = judge(self)
        taken = tmp_path / "first"
        taken.write_text(fresh)
        os.replace(taken, path)  # the first process's takeover lands here
        return verdict

    monkeypatch.setattr(RunLock, "_stale", judged_then_taken_over)
    second = RunLock(path)
    assert not second.acquire()
    assert path.read_text() == fresh and not second.held
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lock"]


# ---------------------------------------------------------------- names: checked at the door, escaped at every exit

# Every character LaTeX, Markdown or HTML treat specially, a TeX command that reads a file,
# a newline and a climb out of the folder.
HOSTILE = "../../x/y_%#$&{}^~\\input{/etc/hostname}\n|*e* `c` [l](u) <b>h</b> &amp; !<script>"


def _stored(results: Path, record: dict) -> Path:
    """Write an in-memory table record (tests.test_tables._record) as a run would: numbers
    from a confusion matrix that gives its IoUs (1,000 points a class, the misses predicted
    as its first class absent from training), in the folder of its run set and seed."""
    import numpy as np

    from harness.names import sanitise
    from harness.run.records import run_dir
    from tests.conftest import scores_of

    classes = record["classes"]
    flags = record["class_flags"]
    absent = [k for k, c in enumerate(classes) if not flags[c]["in_train"]]
    cm = np.zeros((len(classes), len(classes)), dtype=np.int64)
    for k, c in enumerate(classes):
        if k != absent[0]:
            cm[k, k] = round(10 * (record["iou"][c] or 0.0))
            cm[k, absent[0]] = 1000 - cm[k, k]
    train = [0 if k in absent else 5 for k in range(len(classes))]
    scores = scores_of(cm, classes, train)
    record.update(scores, parts={"val": scores}, train_class_points=dict(zip(classes, train)))
    run_set = f"{sanitise(record['variant'])}-{record['run_set']['digest']}"
    write_record(
        run_dir(results, record["method"], record["split"], run_set, record["seed"]), record
    )
    return results


def _hostile_records(tmp_path: Path) -> Path:
    from tests.test_tables import _record

    results = tmp_path / "results"
    paper = _record("3pnet", 40.0, 95.0)  # fills the paper tables' 3PNet rows
    classes = [HOSTILE + str(i) for i in range(len(paper["classes"]))]
    for i, record in enumerate([paper, _record("waffleiron", 30.0, 90.0, variant=HOSTILE)]):
        if i == 1:  # a record whose every name is hostile (records are files too)
            record.update(split=HOSTILE, method=HOSTILE, classes=classes)
            for scores in (record, record["parts"]["val"]):
                scores["iou"] = dict(zip(classes, scores["iou"].values()))
                scores["class_flags"] = dict(zip(classes, scores["class_flags"].values()))
        _stored(results, record)
    return results


def test_hostile_names_are_escaped_in_every_table_and_report(tmp_path, capsys):
    results = _hostile_records(tmp_path)
    before = {p for p in tmp_path.rglob("*")}
    tables, report = tmp_path / "a" / "b" / "tables", tmp_path / "a" / "b" / "report"
    assert main(["tables", "--results", str(results), "--out", str(tables)]) == 0
    assert main(["report", "--results", str(results), "--out", str(report), "--html"]) == 0
    new = {p for p in tmp_path.rglob("*")} - before
    outside = [p for p in new if tables not in p.parents and report not in p.parents]
    assert sorted(outside) == sorted({tables, report, tables.parent, tables.parent.parent})
    markdown = sorted(tables.glob("*.md")) + sorted(report.rglob("*.md"))
    runs_only = [p for p in tables.glob("runs-*.md") if "waffleiron" not in p.name]
    assert (
        runs_only and (report / "figures").is_dir() and len(list(report.glob("figures/*.png"))) == 6
    )  # per split the per-class bars and the mIoU strip; per run set the IoU by distance
    # The HTML report (tests/test_html_report.py opens it in a browser): no tag from a name.
    pages = sorted((report / "html").glob("*.html"))
    assert len(pages) == 4  # index, tables and the two run sets
    for path in pages:
        text = path.read_text()
        # the page's own scripts are <script src=...>; the name's tag would be <script>
        assert "<b>" not in text and "<script>" not in text, path
        assert "&lt;b&gt;h&lt;/b&gt; &amp;amp; !&lt;script&gt;" in text, path  # shown, escaped
    for path in markdown:
        text = path.read_text()
        assert "<b>" not in text and "<script" not in text and "*e*" not in text, path
        # Each table (a run of "|" lines; summary.md holds several shapes) keeps one shape.
        for table in re.findall(r"(?m)(?:^\|.*\n?)+", text):
            rows = table.splitlines()
            borders = {len(re.findall(r"(?<!\\)\|", row)) for row in rows}  # unescaped ones
            assert len(borders) == 1 and rows[1].count("|") in borders, (path, rows[0])
    # The hostile record's row, one line, shows its name (method and variant) in full,
    # escaped by hand: Markdown's specials with a backslash, HTML's as entities.
    shown = (
        r"../../x/y\_%#$&amp;{}^\~\\input{/etc/hostname} \|\*e\* \`c\` \[l\](u) "
        r"&lt;b&gt;h&lt;/b&gt; &amp;amp; !&lt;script&gt;"
    )
    assert any(f"| {shown} (harness, best of 1) \\[{shown}, d1" in p.read_text() for p in runs_only)
    if shutil.which("pdflatex") is None:
        pytest.skip("pdflatex is not installed (Debian: texlive-latex-base texlive-latex-extra)")
    for folder in (tables, report / "tables"):
        result = subprocess.run(
            ["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "-recorder", "tables.tex"],
            cwd=folder, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert result.returncode == 0, result.stdout[-3000:]
        # -recorder lists every file TeX read: the name's \input never ran.
        read = (folder / "tables.fls").read_text()
        assert "/etc/hostname" not in read and "runs-" in read


@pytest.mark.parametrize(
    "old, new, key",
    [
        ("name: toy", "name: ../../escaped", "'name'"),
        ("name: toy", "name: 'a/b'", "'name'"),
        ("val: {sequences", "'../val': {sequences", "'parts'"),
        ('val: {sequences: ["01"]', 'val: {sequences: ["../01"]', "'parts.val.sequences'"),
        ('"01": {scans: 8', '"0/1": {scans: 8', "'toy.sequences'"),
        ("name: toy", "name: 'to\\x79 {}'", "'name'"),
    ],
)
def test_names_that_become_paths_are_checked_when_loaded(tmp_path, capsys, old, new, key):
    path = _split_file(tmp_path, old, new)
    assert main(["splits", "show", str(path)]) == 2
    err = _error(capsys)
    assert str(path) in err and f"key {key}" in err and "not a plain name" in err


# ---------------------------------------------------------------- flags and plans that match nothing

PLAN = """repeats: 2
tables:
  toy:
    title: t
    kind: runs
    split: toy
    rows:
      - {method: 3pnet, variant: ci}
"""


@pytest.mark.parametrize(
    "old, new, message",
    [
        ("repeats: 2", "repeats: -1", "key 'repeats': expected a whole number of at least 1"),
        ("repeats: 2", "repeats: '5'", "key 'repeats': expected a whole number of at least 1"),
        ("repeats: 2", "repeats: 2\nrepeats: 3", "key 'repeats' is given twice"),
        ("title: t", "title: t\n    extra: 1", "key 'tables.toy.extra': unknown key"),
        (
            "{method: 3pnet, variant: ci}",
            "{variant: ci}",
            "key 'tables.toy.rows[0].method': missing",
        ),
        ("method: 3pnet", "method: nosuch", "key 'tables.toy.rows[0].method': 'nosuch' is not one"),
        ("variant: ci", "variant: nosuch", "key 'tables.toy.rows[0].variant': 'nosuch' is not one"),
        ("split: toy", "split: nosuch", "key 'tables.toy.split': 'nosuch' is not one"),
        ("  toy:\n", "  ../x:\n", "key 'tables': '../x' is not a plain name"),
        (
            "rows:\n      - {method: 3pnet, variant: ci}",
            "rows: []",
            "key 'tables.toy.rows': expected",
        ),
    ],
)
def test_plan_files_are_checked_like_split_files(old, new, message):
    from harness.report.plan import parse_plan

    assert old in PLAN
    assert parse_plan(PLAN, "plan.yaml", "p")["toy"].repeats == 2  # the untouched plan is fine
    with pytest.raises(ConfigError, match=re.escape(message)) as caught:
        parse_plan(PLAN.replace(old, new), "plan.yaml", "p")
    assert str(caught.value).startswith("plan.yaml: ") and "\n" not in str(caught.value)


def test_tables_null_in_a_plan_is_refused():
    from harness.report.plan import parse_plan

    with pytest.raises(ConfigError, match="key 'tables': expected a non-empty mapping, got None"):
        parse_plan("repeats: 2\ntables: null\n", "plan.yaml", "p")


# ---------------------------------------------------------------- runs that diverge are not results


class _Changed(torch.nn.Module):
    """A method's model whose logits pass through `change` (a misbehaving plug-in)."""

    def __init__(self, inner, change):
        super().__init__()
        self.inner, self.change = inner, change

    def forward(self, *inputs):
        return self.change(self.inner(*inputs))


def _patch_logits(monkeypatch, change) -> None:
    from harness.train.method import get_method

    cls = type(get_method("waffleiron"))
    build = cls.build_model
    monkeypatch.setattr(
        cls, "build_model", lambda self, c, s, d: _Changed(build(self, c, s, d), change)
    )


@pytest.mark.parametrize(
    "change, message",
    [
        (  # NaN in training only (the first scan scored before training is clean)
            lambda x: x * float("nan") if torch.is_grad_enabled() else x,
            "training diverged at step 1: loss is nan (the logits hold",
        ),
        (
            lambda x: x * float("nan"),
            "method waffleiron: the model's logits hold non-finite values (NaN or inf) in evaluation",
        ),
        (
            lambda x: x + 0.0 * torch.sqrt(x - x),
            "training diverged at step 1: gradient norm is nan",
        ),
        (  # refused on the first scan scored before training: a batch of 1
            lambda x: x[:, :-1],
            "method waffleiron: the model returned torch.float32 of shape (1, 18,",
        ),
        (lambda x: x.argmax(1), "method waffleiron: the model returned torch.int64 of shape (1, "),
        (lambda x: x.permute(0, 2, 1), "expected floating-point logits of shape (batch, classes"),
    ],
    ids=[
        "nan-logits",
        "nan-before-training",
        "nan-gradient",
        "wrong-classes",
        "integer",
        "transposed",
    ],
)
def test_diverging_or_misshapen_logits_stop_the_run(
    toy_root, tmp_path, capsys, monkeypatch, change, message
):
    _patch_logits(monkeypatch, change)
    assert _run(toy_root, tmp_path / "results") == 2
    assert message in _error(capsys)
    _no_records(tmp_path / "results")


def test_an_evaluation_without_a_labelled_point_is_refused(toy_root, tmp_path, capsys):
    root = _copy(toy_root, tmp_path)
    labels = sorted((root / "sequences" / "01" / "labels").glob("*.label"))
    assert labels
    for path in labels:  # raw id 0 is "unlabelled": every validation point ignored
        path.write_bytes(bytes(path.stat().st_size))
    assert _run(root, tmp_path / "results") == 2
    assert "no labelled point to score" in _error(capsys)
    _no_records(tmp_path / "results")


# ---------------------------------------------------------------- plug-ins fail alone and loudly


@pytest.mark.parametrize(
    "body, shown",
    [
        ("import sys\nsys.exit(0)\n", "SystemExit: 0"),
        ("raise SystemExit('bye')\n", "SystemExit: bye"),
        ("raise RuntimeError('first\\nsecond')\n", "RuntimeError: first"),
    ],
    ids=["exit-0", "exit-text", "two-lines"],
)
def test_a_plugin_that_exits_at_import_fails_alone(tmp_path, capsys, monkeypatch, body, shown):
    from tests.test_plugins import install

    site = tmp_path / "site"
    install(site, "exiting-plugin", "[harness.methods]\nexiting = exiting_plugin:Thing\n",
            {"exiting_plugin/__init__.py": body})  # fmt: skip
    monkeypatch.syspath_prepend(str(site))
    assert main(["methods", "show", "exiting", "--split", "toy"]) == 2
    err = _error(capsys)
    assert "'exiting'" in err and "exiting-plugin 0.1" in err and shown in err
    assert main(["methods", "list"]) == 2  # the healthy ones listed, the broken one named
    out, err = capsys.readouterr()
    assert "3pnet" in out and "waffleiron" in out and "exiting" not in out
    assert err.count("\n") == 1 and "'exiting'" in err and "exiting-plugin 0.1" in err


def test_ctrl_c_while_a_plugin_imports_is_an_interruption(tmp_path, capsys, monkeypatch):
    from tests.test_plugins import install

    site = tmp_path / "site"
    install(site, "slow-plugin", "[harness.methods]\nslow = slow_plugin:Thing\n",
            {"slow_plugin/__init__.py": "raise KeyboardInterrupt\n"})  # fmt: skip
    monkeypatch.syspath_prepend(str(site))
    assert main(["methods", "show", "slow", "--split", "toy"]) == 130


def _one_run_set(tmp_path: Path) -> Path:
    from tests.test_tables import _record

    return _stored(tmp_path / "results", _record("3pnet", 40.0, 95.0))


@pytest.mark.parametrize(
    "command",
    [
        ["tables", "--out", "OUT"],
        ["report", "--out", "OUT"],
        ["reproduce", "--list"],
        ["export", "--method", "3pnet", "--split", "kitti_small", "--part", "val", "--out", "OUT"],
    ],
    ids=lambda c: c[0],
)
def test_choose_that_matches_nothing_is_an_error_listing_the_run_sets(tmp_path, capsys, command):
    results = _one_run_set(tmp_path)  # its one run set: digest d1default (tests.test_tables)
    argv = [str(tmp_path / "out") if a == "OUT" else a for a in command]
    assert main(argv + ["--results", str(results), "--choose", "ffff"]) == 2
    err = _error(capsys)
    assert "--choose 'ffff'" in err and "3pnet/kitti_small/default d1default" in err
    assert not (tmp_path / "out").exists()


def test_results_that_is_a_file_is_refused(tmp_path, capsys):
    results = tmp_path / "results.json"
    results.write_text("{}")
    for argv in (["reproduce", "--list"], ["results"], ["tables", "--out", str(tmp_path / "o")]):
        assert main(argv + ["--results", str(results)]) == 2
        assert f"--results {results}: not a folder" in _error(capsys)


def test_reproduce_an_unknown_table_creates_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["reproduce", "../../nosuch", "--results", str(tmp_path / "r")]) == 2
    assert "no such table in the plans" in _error(capsys)
    assert list(tmp_path.rglob("*")) == []


@pytest.mark.parametrize(
    "sizes, message",
    [
        (["0"], "--sizes: '0': a subset needs at least one of the frames"),
        (["4", "17"], "--sizes: '17' is more than the part's 16 frames"),
        (["8", "0.5"], "--sizes: '8' and '0.5' are both 8 frames: each size once"),
        (["2", "--by", "sequences"], "--sizes: '2' is more than the part's 1 sequences"),
    ],
)
def test_bad_curve_sizes_are_one_line_and_create_nothing(
    toy_root, tmp_path, capsys, sizes, message
):
    argv = ["curve", "--split", "toy", "--root", str(toy_root), "--methods", "waffleiron",
            "--results", str(tmp_path / "r"), "--out", str(tmp_path / "o"), "--sizes", *sizes]  # fmt: skip
    assert main(argv) == 2
    assert message in _error(capsys)
    assert list(tmp_path.rglob("*")) == []


def test_a_bad_generic_kernels_setting_is_refused_before_any_folder(
    toy_root, tmp_path, capsys, monkeypatch
):
    """On a GPU no kernel asks for HARNESS_GENERIC_KERNELS (the CPU-only paths test the
    device first), so only the record's environment read it, after the whole training."""
    monkeypatch.setenv("HARNESS_GENERIC_KERNELS", "yes")
    argv = ["run", "--method", "3pnet", "--split", "toy", "--root", str(toy_root), "--quiet",
            "--results", str(tmp_path / "r"), "--set", "train.epochs=1", "--set", "optim.warmup_epochs=0.5", "--set", "model.depth=1"]  # fmt: skip
    assert main(argv) == 2
    assert "HARNESS_GENERIC_KERNELS='yes': expected 1" in _error(capsys)
    assert list(tmp_path.rglob("*")) == []


# ---------------------------------------------------------------- resources


@pytest.mark.parametrize(
    "frames, message",
    [
        ('"٠٠-٤٩"', "expected digits of equal width"),  # Arabic-Indic digits: isdigit() is True
        ('"²-³"', "expected digits of equal width"),
        ('"0000000000-9999999999"', "selects more than 100000 frames"),
        ('["000000-060000", "060001-099999", "100000-100009"]', "selects more than 100000"),
    ],
)
def test_frame_selections_are_bounded_and_ascii(tmp_path, capsys, frames, message):
    path = _split_file(tmp_path, 'val: {sequences: ["01"], scans: 8}',
                       f'val: {{sequences: ["01"], scans: 8, frames: {frames}}}')  # fmt: skip
    start = time.perf_counter()
    assert main(["splits", "show", str(path)]) == 2
    assert time.perf_counter() - start < 5  # refused before the range is expanded
    err = _error(capsys)
    assert str(path) in err and "parts.val.frames" in err and message in err


@pytest.mark.parametrize(
    "old, new, message",
    [
        ("voxel_size: 0.1", "voxel_size: " + "[" * 5000 + "]" * 5000, "nested more than 40"),
        ("voxel_size: 0.1", "voxel_size: 0.1\n[a, b]: 1", "key ['a', 'b'] is not a string"),
        ("voxel_size: 0.1", "voxel_size: 0.1\n7: 1", "key 7 is not a string"),
    ],
    ids=["deep", "list-key", "number-key"],
)
def test_yaml_depth_is_bounded_and_keys_are_strings(tmp_path, capsys, old, new, message):
    path = _split_file(tmp_path, old, new)
    assert main(["splits", "show", str(path)]) == 2
    err = _error(capsys)
    assert str(path) in err and message in err


@pytest.mark.parametrize("command", ["tables", "report"])
def test_an_out_that_is_a_symlink_loop_is_one_line(tmp_path, capsys, command):
    fake_record(tmp_path / "results/runs/waffleiron/toy/h/seed-1")
    (tmp_path / "loop").symlink_to(tmp_path / "loop")
    argv = [command, "--results", str(tmp_path / "results"), "--out", str(tmp_path / "loop")]
    assert main(argv) == 2
    assert "a symbolic link that leads back to itself" in _error(capsys)


@pytest.mark.parametrize("flag", ["--json", "--estimate"])
def test_options_with_a_model_flag_is_refused(capsys, flag):
    assert main(["methods", "show", "cenet", "--options", flag]) == 2
    assert f"--options lists the options alone, with no model for {flag}" in _error(capsys)


@pytest.mark.parametrize(
    "command",
    [["splits", "show"], ["splits", "check", "--root", "."], ["methods", "show", "3pnet", "--split"],
     ["run", "--method", "3pnet", "--split"], ["data", "make-toy", "--out", "o", "--split"]],
)  # fmt: skip
def test_a_split_file_that_is_not_utf8_is_one_line_naming_it(tmp_path, capsys, command):
    """Every command that takes a split (it was a UnicodeDecodeError traceback)."""
    path = tmp_path / "latin1.yaml"
    path.write_bytes("name: d\u00e9j\u00e0\n".encode("latin-1"))
    argv = (
        command[:2] + [str(path)] + command[2:] if command[0] == "splits" else command + [str(path)]
    )
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert (
        f"{path}: not UTF-8 text (invalid continuation byte at byte 7)" in capsys.readouterr().err
    )


def test_a_deep_set_value_is_one_line(tmp_path, capsys):
    argv = ["methods", "show", "waffleiron", "--split", "toy", "--set"]
    assert main(argv + ["model.depth=" + "[" * 5000 + "]" * 5000]) == 2
    assert "--set model.depth=" in _error(capsys)


@pytest.mark.parametrize("command", ["run", "methods show"])
def test_a_key_set_twice_is_refused_before_any_work(tmp_path, capsys, command):
    """Last-wins would train with 0.2 where the script's first line says 0.1."""
    head = ["run", "--method", "3pnet"] if command == "run" else ["methods", "show", "3pnet"]
    argv = head + ["--split", "toy", "--set", "optim.lr=0.1", "--set", "train.epochs=2"]
    if command == "run":
        argv += ["--results", str(tmp_path / "results")]
    with pytest.raises(SystemExit) as exc:  # argparse's refusal, with the usage line
        main(argv + ["--set", " optim.lr = 0.2"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "optim.lr given twice ('optim.lr=0.1', then ' optim.lr = 0.2')" in err
    assert not (tmp_path / "results").exists()


@pytest.mark.parametrize(
    "content", [b"{", b"{}", b'{"choice": []}', b'{"choice": {"lr": "0.1"}}', b"\xff{}"]
)
def test_a_damaged_tuning_file_is_one_line_naming_it(tmp_path, capsys, content):
    """A merge's conflict, a hand edit: named, before any work (it was a traceback)."""
    path = tmp_path / "tuning/3pnet/toy/default-recipe.json"
    path.parent.mkdir(parents=True)
    path.write_bytes(content)
    argv = ["run", "--method", "3pnet", "--split", "toy", "--results", str(tmp_path / "results")]
    assert main(argv + ["--tuning", str(tmp_path / "tuning")]) == 2
    err = _error(capsys)
    assert err.startswith(f"harness: error: {path}: not a tuning file of `harness tune`")
    assert not (tmp_path / "results").exists()


@pytest.mark.parametrize(
    "sets",
    [
        ["model.depth=100000"],
        ["model.channels=1000000"],
        ["model.depth=4000", "model.channels=4000"],
    ],
)
def test_model_sizes_beyond_memory_are_refused_before_allocating(toy_root, tmp_path, capsys, sets):
    argv = ["methods", "show", "waffleiron", "--split", "toy"]
    start = time.perf_counter()
    assert main(argv + [a for s in sets for a in ("--set", s)]) == 2
    err = _error(capsys)
    assert "model.depth=" in err and "model.channels=" in err and "GiB" in err
    keys = {s.partition("=")[0] for s in sets}  # each key once (--set refuses a repeat)
    tiny = [t for t in TINY if t.partition("=")[0] not in keys]
    assert _run(toy_root, tmp_path / "results", sets=tiny + sets) == 2
    assert "lower model.depth or model.channels" in _error(capsys)
    assert time.perf_counter() - start < 60
    _no_records(tmp_path / "results")


def test_a_voxel_model_beyond_memory_is_refused_from_its_meta_model(capsys):
    """Cylinder3D's weights grow as C^2 (55,853,366 at C = 32): at C = 2000 about
    (2000 / 32)^2 times as many, counted without allocating one."""
    argv = ["methods", "show", "cylinder3d", "--set", "model.channels=2000"]  # the authors' setup
    start = time.perf_counter()
    assert main(argv) == 2
    err = _error(capsys)
    assert "model.channels=2000" in err and "lower model.depth or model.channels" in err
    counted = int(err.split("its ")[1].split(" parameters")[0].replace(",", ""))
    assert abs(counted / (55_853_366 * (2000 / 32) ** 2) - 1) < 0.05
    assert time.perf_counter() - start < 30


def test_results_into_a_closed_pipe_ends_quietly(tmp_path):
    results = _one_run_set(tmp_path)
    command = f"{sys.executable} -m harness.cli results --csv --results {results} | head -c 1"
    done = subprocess.run(["bash", "-c", command], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and len(done.stdout) == 1 and done.stderr == "", done.stderr


# ---------------------------------------------------------------- atomic outputs, shared data


def _tables(results: Path, out: Path) -> int:
    return main(["tables", "--results", str(results), "--out", str(out)])


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


def test_an_interrupted_tables_leaves_the_previous_set_whole(tmp_path, monkeypatch, capsys):
    import harness.report.table_files as table_files

    results = _one_run_set(tmp_path)
    out = tmp_path / "tables"
    assert _tables(results, out) == 0
    before = _snapshot(out)
    assert len(before) > 10
    render = table_files.small_tables.render

    def dies_halfway(*args):  # a few tables written, then the process is interrupted
        raise KeyboardInterrupt

    monkeypatch.setattr(table_files.small_tables, "render", dies_halfway)
    assert _tables(results, out) == 130  # the CLI's exit for an interruption
    assert capsys.readouterr().err == "harness: interrupted\n"
    assert _snapshot(out) == before  # nothing new, nothing lost
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".tables")]
    monkeypatch.setattr(table_files.small_tables, "render", render)
    assert _tables(results, out) == 0 and _snapshot(out) == before  # the same set, rewritten


def test_sigterm_during_tables_leaves_the_previous_set_and_no_temporary(tmp_path):
    import signal
    import subprocess
    import time

    results = _one_run_set(tmp_path)
    out = tmp_path / "tables"
    assert _tables(results, out) == 0
    before = _snapshot(out)
    slow = (
        "import sys, time\n"
        "import harness.report.table_files as t\n"
        "render = t.small_tables.render\n"
        "def slow(*a):\n"
        "    time.sleep(60)\n"
        "    return render(*a)\n"
        "t.small_tables.render = slow\n"
        "from harness.cli.main import main\n"
        f"sys.exit(main(['tables', '--results', {str(results)!r}, '--out', {str(out)!r}]))\n"
    )
    child = subprocess.Popen([sys.executable, "-c", slow], cwd=Path(__file__).parents[1])
    deadline = time.time() + 60
    while not list(tmp_path.glob(".tables.staging-*")) and time.time() < deadline:
        time.sleep(0.1)
    assert list(tmp_path.glob(".tables.staging-*")), "the child never started writing"
    child.send_signal(signal.SIGTERM)
    assert child.wait(timeout=30) == 128 + signal.SIGTERM
    assert _snapshot(out) == before
    assert not list(tmp_path.glob(".tables.staging-*")) and not list(out.rglob("*.tmp"))


def test_two_writers_of_one_folder_each_leave_a_whole_set(tmp_path):
    import threading
    import time

    from harness.atomic import replaced_folder

    out = tmp_path / "out"

    def write(name: str) -> None:
        with replaced_folder(out) as staging:
            for i in range(20):
                (staging / f"{i}.txt").write_text(name)
                time.sleep(0.005)

    writers = [threading.Thread(target=write, args=(n,)) for n in ("a", "b")]
    for w in writers:
        w.start()
    for w in writers:
        w.join()
    written = {p.read_text() for p in out.glob("*.txt")}
    assert len(list(out.glob("*.txt"))) == 20 and written in ({"a"}, {"b"})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_a_folder_the_harness_did_not_write_is_never_replaced(tmp_path, capsys):
    results = _one_run_set(tmp_path)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("months of work")
    for command in ("tables", "report"):
        assert main([command, "--results", str(results), "--out", str(mine)]) == 2
        assert "--out holds thesis.tex, which the harness did not write there" in _error(capsys)
    assert [p.name for p in mine.iterdir()] == ["thesis.tex"]
    # The review's cases: a paper beside tables the harness wrote, the results inside --out.
    tables = tmp_path / "tables"
    assert main(["tables", "--results", str(results), "--out", str(tables)]) == 0
    (tables / "main.tex").write_text("the paper")
    assert main(["tables", "--results", str(results), "--out", str(tables)]) == 2
    assert "--out holds main.tex, which the harness did not write there" in _error(capsys)
    (tables / "main.tex").unlink()
    for out in (results, results / "runs", tmp_path):
        assert main(["tables", "--results", str(results), "--out", str(out)]) == 2
        assert f"--out {out}: overlaps --results" in _error(capsys)
    assert len(list(results.rglob("record.json"))) == 1


def _shared_split(tmp_path: Path, root: Path, val_sequence: str, scans: int) -> Path:
    text = (Path(__file__).resolve().parents[1] / "splits" / "toy.yaml").read_text()
    text = text.replace(
        'val: {sequences: ["01"], scans: 8}',
        f'val: {{sequences: ["{val_sequence}"], scans: {scans}}}',
    )
    path = tmp_path / "shared.yaml"
    path.write_text(text.replace("name: toy", "name: shared"))
    return path


@pytest.mark.parametrize("how", ["symlink", "hard links", "copy"])
def test_a_part_that_shares_the_training_scans_is_refused(toy_root, tmp_path, capsys, how):
    root = _copy(toy_root, tmp_path)
    sequences = root / "sequences"
    if how == "symlink":
        (sequences / "02").symlink_to(sequences / "00", target_is_directory=True)
    elif how == "hard links":
        shutil.copytree(sequences / "00", sequences / "02", copy_function=os.link)
    else:
        shutil.copytree(sequences / "00", sequences / "02")
    split = _shared_split(tmp_path, root, "02", 16)
    assert _run(root, tmp_path / "r", split=split) == 2
    err = _error(capsys)
    assert (
        "holds the points of scan" in err
        and "(val)" in err
        and "(train): two parts share data" in err
    )
    assert not (tmp_path / "r" / "runs").exists() or not list((tmp_path / "r").rglob("record.json"))
    assert main(["splits", "check", str(split), "--root", str(root), "--quiet"]) == 1
    assert capsys.readouterr().out.count("shared between parts:") == 8  # 16 shared, 8 shown


def test_a_killed_writers_staging_is_removed_and_a_linked_out_keeps_its_link(tmp_path):
    import subprocess

    from harness.atomic import OUTPUT_MARK, replaced_folder

    out = tmp_path / "out"
    dies = (
        "import os\nfrom harness.atomic import replaced_folder\n"
        f"with replaced_folder({str(out)!r}) as s:\n"
        "    (s / 'half').write_text('1')\n    os.kill(os.getpid(), 9)\n"
    )
    assert subprocess.run([sys.executable, "-c", dies]).returncode == -9
    [left] = tmp_path.glob(".out.staging-*")  # what kill -9 leaves: no cleanup ran
    with replaced_folder(out) as staging:
        (staging / "whole").write_text("2")
    assert not left.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert sorted(p.name for p in out.iterdir()) == [OUTPUT_MARK, "whole"]
    (tmp_path / "link").symlink_to(out, target_is_directory=True)
    with replaced_folder(tmp_path / "link") as staging:
        (staging / "again").write_text("3")
    assert (tmp_path / "link").is_symlink() and (out / "again").is_file()


# ---------------------------------------------------------------- what a plug-in's pipeline returns


@pytest.fixture
def pointwise(tmp_path, monkeypatch):
    """The per-point plug-in of tests/test_pipeline.py, installed, its pipeline class given."""
    from tests.test_pipeline import POINTWISE, RECIPE
    from tests.test_plugins import install

    site = tmp_path / "site"
    install(
        site, "pointwise-plugin", "[harness.methods]\npointwise = pointwise_plugin:Pointwise\n",
        {"pointwise_plugin/__init__.py": POINTWISE, "pointwise_plugin/pointwise.yaml": RECIPE},
    )  # fmt: skip
    monkeypatch.syspath_prepend(str(site))
    import importlib

    return importlib.import_module("pointwise_plugin").PerPoint


def _shifted_upsample(shift):
    def evaluation_sample(self, scan, rng):
        sample = self._sample(scan)
        sample.upsample = sample.upsample + shift
        return sample

    return evaluation_sample


def _fewer_points(self, scan, rng):
    sample = self._sample(scan)
    sample.upsample = sample.upsample[:-1]
    return sample


def _scores(change):
    from harness.train.pipeline import InputPipeline

    def point_scores(self, probabilities, sample):
        return change(InputPipeline.point_scores(self, probabilities, sample))

    return point_scores


PIPELINE_FAULTS = [
    ("point_scores", _scores(lambda s: s * np.nan), "the point scores hold non-finite values"),
    (
        "point_scores",
        _scores(lambda s: s[:1]),
        "the point scores are float32 of shape (1, 19); expected floating-point scores of shape "
        "(points, classes) = ({points}, 19), one row per point of the scan",
    ),
    ("point_scores", _scores(lambda s: s.astype(np.int64)), "the point scores are int64 of shape"),
    (
        "evaluation_sample",
        _shifted_upsample(-1),
        "an evaluation sample's upsample runs from -1 to {before}; expected output positions 0 to {last}",
    ),
    (
        "evaluation_sample",
        _shifted_upsample(1),
        "an evaluation sample's upsample runs from 1 to {points}; expected output positions 0 to {last}",
    ),
    (
        "evaluation_sample",
        _fewer_points,
        "an evaluation sample's upsample is int64 of shape ({last},); expected integer indices of "
        "shape (points,) = ({points},)",
    ),
]


@pytest.mark.parametrize(
    "attribute, fault, message", PIPELINE_FAULTS,
    ids=["nan-scores", "one-row-broadcast", "integer-scores", "negative-upsample",
         "upsample-past-the-end", "fewer-points-than-the-scan"],
)  # fmt: skip
def test_a_plugins_wrong_point_scores_are_refused_before_training(
    pointwise, toy_root, tmp_path, capsys, monkeypatch, attribute, fault, message
):
    monkeypatch.setattr(pointwise, attribute, fault)
    assert _run(toy_root, tmp_path / "results", method="pointwise", sets=[]) == 2
    err = _error(capsys)
    assert "method pointwise (distribution pointwise-plugin 0.1): " in err
    # The first scan scored: val's first, 16 bytes a point (x, y, z, intensity float32).
    points = (toy_root / "sequences/01/velodyne/000000.bin").stat().st_size // 16
    assert message.format(points=points, last=points - 1, before=points - 2) in err, err
    _no_records(tmp_path / "results")
    assert not list((tmp_path / "results").glob("runs/**/last.pt"))  # refused before an epoch


@pytest.mark.parametrize("shift", [100, -5])
def test_a_plugins_training_labels_out_of_range_are_refused(
    pointwise, toy_root, tmp_path, capsys, monkeypatch, shift
):
    collate = pointwise.collate

    def shifted(self, samples):
        batch = collate(self, samples)
        batch.labels[batch.labels >= 0] += shift
        return batch

    monkeypatch.setattr(pointwise, "collate", shifted)
    assert _run(toy_root, tmp_path / "results", method="pointwise", sets=[]) == 2
    err = _error(capsys)
    assert "the batch's labels" in err and "expected training ids 0 to 18 or -1 (ignored)" in err, (
        err
    )
    _no_records(tmp_path / "results")


# ---------------------------------------------------------------- sparse sites a backend cannot hold


def _sites(*rows) -> torch.Tensor:
    return torch.tensor(rows, dtype=torch.int64)


# Grown by MAX_REACH = 8 cells a side, (2**20 - 16) x (2**21 - 16) x (2**21 - 16) has
# 2**62 keys a scan: a batch of 1 fits int64 (2**63 - 1), a batch of 2 (2**63) does not.
WIDE = [2**20 - 16, 2**21 - 16, 2**21 - 16]


def test_a_spatial_shape_whose_key_would_overflow_int64_is_refused():
    from methods.voxel.sparse import check_sites
    from methods.voxel.sparse.kernel_map import submanifold_map

    far = _sites([0, 0, 0, 0], [0, WIDE[0] - 1, WIDE[1] - 1, WIDE[2] - 1], [0, 1, 0, 0])
    check_sites(far, WIDE, 1)  # the largest batch that fits
    # and there the keys are exact: the corner and its neighbour along d0 pair, the far
    # corner pairs with nothing but itself (2 + 1 identity pairs, 2 neighbour pairs)
    kernel_map = submanifold_map(far.int(), WIDE, (3, 3, 3), (1, 1, 1))
    pairs = {(int(i), int(o)) for ins, outs in zip(kernel_map.in_rows, kernel_map.out_rows)
             for i, o in zip(ins, outs)}  # fmt: skip
    assert pairs == {(0, 0), (1, 1), (2, 2), (0, 2), (2, 0)}
    with pytest.raises(
        ConfigError, match=r"sparse sites: batch 2 x spatial_shape .* more than one int64 key"
    ):
        check_sites(far, WIDE, 2)


@pytest.mark.parametrize(
    "shape, fits", [([1, 1, 2**31 - 1], True), ([1, 1, 2**31], False), ([0, 4, 4], False)]
)
def test_spatial_sizes_past_int32_are_refused(shape, fits):
    from methods.voxel.sparse import check_sites
    from methods.voxel.sparse.tensor import SparseConvTensor

    sites = _sites([0, 0, 0, 0])
    if fits:
        check_sites(sites, shape, 1)
        SparseConvTensor(torch.zeros(1, 1), sites, shape, 1)
        return
    with pytest.raises(ConfigError, match=r"must be 3 sizes from 1 to 2147483647"):
        check_sites(sites, shape, 1)
    with pytest.raises(ConfigError, match=r"must be 3 sizes"):  # the layers' shapes too
        SparseConvTensor(torch.zeros(1, 1), sites, shape, 1)


def test_a_site_past_int32_is_refused_not_wrapped():
    from methods.voxel.sparse import check_sites

    # int32 would store 2**32 + 1 as 1, inside the grid: it must be refused as outside.
    with pytest.raises(
        ConfigError, match=r"sites span \[0, 0, 0, 0\] \.\. \[0, 0, 0, 4294967297\], outside"
    ):
        check_sites(_sites([0, 0, 0, 0], [0, 0, 0, 2**32 + 1]), [1, 1, 2**31 - 1], 1)


def test_duplicate_sites_are_refused_and_one_site_in_two_scans_is_not():
    from methods.voxel.sparse import check_sites

    check_sites(_sites([0, 1, 2, 3], [1, 1, 2, 3]), [4, 4, 4], 2)  # another scan's site
    with pytest.raises(ConfigError, match=r"1 of 3 sites are duplicates"):
        check_sites(_sites([0, 1, 2, 3], [1, 1, 2, 3], [0, 1, 2, 3]), [4, 4, 4], 2)


def test_sites_are_checked_once_a_batch_not_in_every_layer(monkeypatch):
    """Cylinder3D's forward checks its input sites once; its dozens of layers do not."""
    import methods.voxel.cylinder3d_model as model_module
    from methods.voxel.keys import keyed_modules
    from methods.voxel.sparse import sparse_modules

    calls = []
    check = model_module.check_sites
    monkeypatch.setattr(model_module, "check_sites", lambda *a: calls.append(a) or check(*a))
    net = model_module.AsymmetricUNet(keyed_modules(sparse_modules("harness"), "per-shape"), (8, 8, 8), in_channels=9,
                                      init_size=4, classes=3, levels=2)  # fmt: skip
    coords = _sites([0, 1, 1, 1], [0, 2, 3, 1], [1, 5, 5, 5]).int()
    with pytest.raises(ConfigError, match="duplicates"):
        net(torch.zeros(4, 9), torch.cat([coords, coords[:1]]), 2)
    calls.clear()
    net(torch.zeros(3, 9), coords, 2)
    assert len(calls) == 1


# ---------------------------------------------------------------- method options have ranges


def _builtin_options():
    from harness.train.method import get_method, known_methods

    found = {}
    for name in known_methods():
        method = get_method(name)
        if method.options is not None and type(method).__module__.startswith("methods."):
            found[name] = method.options
    return found


def test_every_numeric_method_option_has_a_range():
    import dataclasses
    import typing

    from harness.config import _matches, option_ranges

    options = _builtin_options()
    assert {"frnet", "2dpass", "cylinder3d", "cenet"} <= set(options)
    missing, stray = [], []
    for name, cls in options.items():
        hints = typing.get_type_hints(cls)
        for item in dataclasses.fields(cls):
            numeric = any(_matches(v, hints[item.name]) for v in (1, 1.5, [1], {"k": [1]}))
            if numeric and item.name not in option_ranges(cls):
                missing.append(f"{name}: options.{item.name}")
        stray += [f"{name}: {k}" for k in option_ranges(cls) if k not in hints]
    assert missing == [] and stray == []


BAD_OPTIONS = [
    ("frnet", "options.height=0", "options.height: must be a finite number >= 8, got 0"),
    ("frnet", "options.bn_eps=0", "options.bn_eps: must be a finite number > 0, got 0"),
    ("2dpass", "options.first_scale=0", "options.first_scale: must be a finite number >= 1, got 0"),
    (
        "2dpass",
        "options.grid=[4, 4, 2147483648]",
        "options.grid: each entry must be a finite number >= 2 and <= 2147483647, got 2147483648",
    ),
    (
        "cylinder3d",
        "options.pooled_channels=0",
        "options.pooled_channels: must be a finite number >= 1",
    ),
    (
        "cenet",
        "options.augment_probability=1.5",
        "options.augment_probability: must be a finite number >= 0 and <= 1, got 1.5",
    ),
]


@pytest.mark.parametrize(
    "method, setting, message", BAD_OPTIONS, ids=[s for _, s, _ in BAD_OPTIONS]
)
def test_out_of_range_options_are_refused_in_one_line(method, setting, message, capsys):
    assert main(["methods", "show", method, "--split", "toy", "--set", setting]) == 2
    assert message in _error(capsys)


def test_an_out_of_range_option_in_a_recipe_is_refused_naming_the_file(tmp_path):
    from harness.config import checked_sections
    from methods.voxel.twodpass import TwoDPassOptions

    with pytest.raises(
        ConfigError,
        match=r"^mine\.yaml: key 'options\.first_scale': must be a finite number >= 1, got 0$",
    ):
        checked_sections({"options": {"first_scale": 0}}, "mine.yaml", TwoDPassOptions)


def test_methods_show_options_lists_the_ranges(capsys):
    assert main(["methods", "show", "frnet", "--options"]) == 0
    out = capsys.readouterr().out
    assert "  options.height: int = 64, a finite number >= 8\n" in out
    assert (
        "  options.frustum_mix_bands: list[int] = [3, 4, 5, 6], each entry a finite number >= 1\n"
        in out
    )
    assert "  options.postprocessing: str = 'point-head'\n" in out  # a choice, not a range


def test_methods_show_options_refuses_an_unknown_split(capsys):
    assert main(["methods", "show", "frnet", "--options", "--split", "nosuch"]) == 2
    assert "nosuch" in capsys.readouterr().err


def test_spconv_on_a_cpu_is_refused_before_training(toy_root, tmp_path, capsys):
    sets = ["options.sparse_backend=spconv", "train.epochs=1", "optim.warmup_epochs=0.5"]
    assert _run(toy_root, tmp_path / "results", method="cylinder3d", sets=sets) == 2
    assert "options.sparse_backend=spconv: spconv cannot train on a CPU" in _error(capsys)
    assert not list((tmp_path / "results").glob("runs/**/last.pt"))


# ---------------------------------------------------------------- every --out checked, exports whole


def test_a_refused_export_leaves_the_previous_one_whole(toy_root, tmp_path, capsys, monkeypatch):
    import harness.run.export as export

    assert _run(toy_root, tmp_path / "results") == 0
    out = tmp_path / "export"
    argv = ["export", "--method", "waffleiron", "--split", "toy", "--part", "val", "--out", str(out),
            "--results", str(tmp_path / "results"), "--quiet"]  # fmt: skip
    assert main(argv) == 0
    before = _snapshot(tmp_path / "export")
    archive = tmp_path / "export-predictions.zip"
    zipped = archive.read_bytes()
    assert len([n for n in before if n.endswith(".label")]) == 8

    def refuse(path, scans, raw_ids):
        raise HarnessError(f"{path}: refused as the server would")

    monkeypatch.setattr(export, "check_submission", refuse)
    capsys.readouterr()
    assert main(argv) == 2
    assert "refused as the server would" in _error(capsys)
    assert _snapshot(tmp_path / "export") == before and archive.read_bytes() == zipped
    assert not [
        p.name for p in tmp_path.iterdir() if p.name.startswith(".")
    ]  # no staging, no zip.tmp
    # and --out is checked as every command checks it: not inside the results it reads
    capsys.readouterr()
    inside = (
        argv[: argv.index("--out") + 1]
        + [str(tmp_path / "results" / "x")]
        + argv[argv.index("--out") + 2 :]
    )
    assert main(inside) == 2
    assert "overlaps --results" in _error(capsys)


def test_make_toy_checks_its_out_like_every_command(tmp_path, capsys):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("not the harness's")
    assert main(["data", "make-toy", "--split", "toy", "--out", str(mine), "--quiet"]) == 2
    assert "--out holds notes.txt, which the harness did not write" in _error(capsys)
    assert (mine / "notes.txt").read_text() == "not the harness's"


# ---------------------------------------------------------------- records of another class list, names in plots


def test_a_record_of_another_class_list_is_skipped_with_a_line(tmp_path, capsys):
    from tests.conftest import scores_of

    fake_record(tmp_path / "results/runs/waffleiron/toy/h/seed-1")
    fake_record(tmp_path / "results/runs/waffleiron/toy/h/seed-2", seed=2)
    other = scores_of(
        [[3, 1, 0], [1, 3, 0], [0, 0, 4]], classes=("car", "road", "sky"), train=(5, 5, 5)
    )
    fake_record(tmp_path / "results/runs/waffleiron/toy/h2/seed-3", other, seed=3, config_hash="h2",
                classes=["car", "road", "sky"], train_class_points={"car": 5, "road": 5, "sky": 5})  # fmt: skip
    assert (
        main(["tables", "--results", str(tmp_path / "results"), "--out", str(tmp_path / "tables")])
        == 0
    )
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if "classes are not" in line]
    assert len(lines) == 1 and "seed-3" in lines[0], err
    assert "its 3 classes are not the 2 of split toy (they differ in sky)" in lines[0]
    # the table is the two runs of the split's own class list: best of 2 (car 20 %, road 0 %)
    table = (tmp_path / "tables" / "runs-toy-val.md").read_text()
    assert "best of 2" in table and "best of 3" not in table


def test_names_reach_matplotlib_as_plain_text(tmp_path):
    """A `$` pair in a class name or title is shown as written: the figure is what the
    same names with mathtext's escaped dollars (always plain text) give."""
    from matplotlib.image import imread

    from harness.report.plots import confusion_heatmap

    names, title = ["$\\frac{1}{$", "$x^2$"], "on $\\nosuchcommand{$"
    cm = np.array([[3, 1], [0, 4]])
    confusion_heatmap(cm, names, title, tmp_path / "plain.png")  # mathtext would fail it
    escaped = [n.replace("$", "\\$") for n in names]
    confusion_heatmap.__wrapped__(cm, escaped, title.replace("$", "\\$"), tmp_path / "escaped.png")
    assert (imread(tmp_path / "plain.png") == imread(tmp_path / "escaped.png")).all()


# ---------------------------------------------------------------- bounded work


@pytest.mark.parametrize(
    "extra, message",
    [  # the toy train part: 16 frames of one sequence; C(16, 15) = 16, C(16, 16) = 1
        (["15", "16", "--draws", "17"], "--draws 17: the sizes 15, 16 of 16 frames have at most 16 distinct"),
        (["16", "--draws", "1000000000"], "--draws 1000000000: the sizes 16 of 16 frames have at most 1 distinct"),
        (["1", "--by", "sequences", "--draws", "2"], "the sizes 1 of 1 sequences have at most 1 distinct"),
    ],
)  # fmt: skip
def test_more_draws_than_distinct_subsets_are_refused(toy_root, tmp_path, capsys, extra, message):
    argv = ["curve", "--split", "toy", "--root", str(toy_root), "--methods", "waffleiron",
            "--results", str(tmp_path / "r"), "--out", str(tmp_path / "o"), "--sizes", *extra]  # fmt: skip
    assert main(argv) == 2
    assert message in _error(capsys)
    assert list(tmp_path.rglob("*")) == []


def test_as_many_draws_as_distinct_subsets_are_taken():
    from harness.data.subsets import check_draws

    check_draws(16, 16, (15, 16))  # C(16, 15) = 16
    check_draws(6, 4, (2,))  # C(4, 2) = 6
    with pytest.raises(ConfigError, match="at most 6 distinct"):
        check_draws(7, 4, (2,))


# ---------------------------------------------------------------- the review's leftovers


@pytest.mark.parametrize(
    "setting, key, value",
    [  # as YAML 1.2 reads them (PyYAML's 1.1: 0o10 text, 010 eight, 1e-6 text, 1_000 1000)
        ("train.epochs=0x10", "epochs", 16),
        ("train.epochs=0o10", "epochs", 8),
        ("train.epochs=010", "epochs", 10),
        ("optim.lr=1e-6", "lr", 1e-6),
        ("optim.lr=.5", "lr", 0.5),
        ("optim.lr=1.5E+0", "lr", 1.5),
    ],
)
def test_set_numbers_are_read_as_yaml_1_2_reads_them(setting, key, value):
    from harness.data.splits import load_split
    from harness.train.method import get_method, resolve_config

    sets = ["optim.final_lr=0", setting]  # the recipe's final_lr is above 1e-6
    config = resolve_config(get_method("waffleiron"), load_split("toy"), sets)
    section = config.train if setting.startswith("train.") else config.optim
    assert getattr(section, key) == value and type(getattr(section, key)) is type(value)


@pytest.mark.parametrize("text", ["1_000", "0b11", "1:30"])
def test_yaml_1_1_only_numbers_are_text(text, capsys):
    assert (
        main(["methods", "show", "waffleiron", "--split", "toy", "--set", f"train.epochs={text}"])
        == 2
    )
    assert f"--set train.epochs={text}: expected a whole number" in _error(capsys)


@pytest.mark.parametrize(
    "payload, message",
    [
        ("\ufeffname: Ours\n".encode(), "starts with a byte order mark (U+FEFF)"),
        ("name: Ours\u2028code url: x\n".encode(), "line 1 holds '\\u2028', a line break to some"),
        ("name: Ours\npdf url: a\u2029b\n".encode(), "line 2 holds '\\u2029'"),
    ],
    ids=["bom", "line-separator", "paragraph-separator"],
)
def test_descriptions_are_read_as_the_server_reads_them(tmp_path, payload, message):
    from harness.run.export import _description

    path = tmp_path / "description.txt"
    path.write_bytes(payload)
    with pytest.raises(HarnessError, match=re.escape(f"{path}: {message}")):
        _description(path)
    path.write_bytes(b"name: Ours\r\ncode url: https://example.org\r\n")  # CRLF is fine
    assert _description(path).startswith("name: Ours")


def test_a_curve_waits_for_the_runs_another_process_holds(toy_root, tmp_path, monkeypatch):
    """Two curves at once: the runs the other holds (busy) are waited for, as two `harness
    run`s share work through the run locks, not left out of this curve."""
    import harness.run.curve as curve
    import harness.run.provenance as provenance
    import harness.run.sharing as sharing
    from harness.run.runner import RepeatOutcome

    monkeypatch.setattr(provenance, "git_commit", lambda: "abc123")  # a clean checkout
    monkeypatch.setattr(sharing.time, "sleep", lambda seconds: None)
    asked, held = [], {"busy for": 2}  # size 4's run: busy at its first try and two more looks

    def run_repeats(request, on_outcome=None):
        asked.append(request.subset.size)
        first = request.subset.size == 4
        status = "busy" if first and held["busy for"] >= 0 else "skipped"
        if first:
            held["busy for"] -= 1
        return [RepeatOutcome(0, 1, status, tmp_path)]

    monkeypatch.setattr(sharing, "run_repeats", run_repeats)
    request = curve.CurveRequest("toy", ("waffleiron",), ("4", "8"), 1, toy_root, tmp_path / "r")
    spec, runs, root = curve.plan_curve(request)
    with pytest.raises(HarnessError, match="no finished runs after the curve"):
        curve.run_curve(request, spec, runs, root, tmp_path / "out")
    assert asked == [4, 8, 4, 4, 4]  # each run once, then the held one until it is not busy


@pytest.mark.parametrize("freed, note", [
    ("finished", ""),  # its holder died: this process took the stale lock over and trained it
    ("skipped", "finished by another process"),  # its holder finished it
])  # fmt: skip
def test_a_held_repeat_is_reported_once_held_and_once_freed(tmp_path, monkeypatch, freed, note):
    """Two seeds, the second held for two looks: what the user hears is repeat 0 finished,
    repeat 1 held, then repeat 1 freed, each once (not repeat 0 again at every look), and
    who finished it."""
    import harness.run.sharing as sharing
    from harness.run.runner import RepeatOutcome

    monkeypatch.setattr(sharing.time, "sleep", lambda seconds: None)
    looks = []

    def run_repeats(request, on_outcome=None):
        looks.append(request)
        second = "busy" if len(looks) <= 2 else (freed if len(looks) == 3 else "skipped")
        outcomes = [RepeatOutcome(0, 1, "finished" if len(looks) == 1 else "skipped", tmp_path),
                    RepeatOutcome(1, 2, second, tmp_path)]  # fmt: skip
        for outcome in outcomes:
            if on_outcome is not None:
                on_outcome(outcome)
        return outcomes

    monkeypatch.setattr(sharing, "run_repeats", run_repeats)
    heard = []
    [outcomes] = sharing.run_all(["request"], lambda o: heard.append((o.repeat, o.status, o.note)))
    assert len(looks) == 3 and [o.status for o in outcomes] == ["skipped", freed]
    assert heard == [(0, "finished", ""), (1, "busy", ""), (1, freed, note)]


def test_a_wait_looks_at_the_held_run_without_redoing_the_run_sets_setup(tmp_path, monkeypatch):
    """While this process holds the lock (alive, this host: held for any other process),
    the looks only read it; run_repeats, with the run set's setup, runs again only after
    the lock is released: two calls for four looks."""
    import harness.run.sharing as sharing
    from harness.run.locks import RunLock
    from harness.run.runner import RepeatOutcome

    lock = RunLock(tmp_path / "lock")
    assert lock.acquire() and lock.in_use()
    looks = []

    def sleep(seconds):
        looks.append(seconds)
        if len(looks) == 4:
            lock.release()

    calls = []

    def run_repeats(request, on_outcome=None):
        calls.append(len(looks))
        return [RepeatOutcome(0, 1, "busy" if lock.held else "skipped", tmp_path)]

    monkeypatch.setattr(sharing.time, "sleep", sleep)
    monkeypatch.setattr(sharing, "run_repeats", run_repeats)
    [outcomes] = sharing.run_all(["request"])
    assert calls == [0, 4] and [o.status for o in outcomes] == ["skipped"]
    assert not RunLock(tmp_path / "lock").in_use()  # released: free for the others


@pytest.mark.parametrize("where, message", [
    ("missing.json", "missing.json: no such file"),
    (".", ": a folder, not a record.json"),
])  # fmt: skip
def test_rerun_of_a_record_that_is_not_there_says_so(tmp_path, monkeypatch, capsys, where, message):
    monkeypatch.chdir(tmp_path)
    assert main(["rerun", where]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and message in error[0] and "corrupt" not in error[0]


@pytest.mark.parametrize("command", ["run", "tune"])
@pytest.mark.parametrize("text", ["steps=²", "steps=５", "steps=4,batch=²"])
def test_a_budget_with_a_digit_int_cannot_read_is_refused_by_its_flag(command, text, capsys):
    # "²".isdigit() is true and int("²") raises: was a ValueError traceback.
    argv = [command, "--method", "waffleiron", "--split", "toy", "--budget", text]
    with pytest.raises(SystemExit) as caught:
        main(argv + (["--grid", "optim.lr=1,2"] if command == "tune" else []))
    assert caught.value.code == 2
    assert "argument --budget:" in capsys.readouterr().err


def test_a_plans_budget_with_a_digit_int_cannot_read_is_one_line(tmp_path):
    from harness.report.plan import _budget

    class Get:
        def str(self, key):
            return "steps=²"

    with pytest.raises(ConfigError, match="ASCII digits"):
        _budget(Get(), {"budget": "steps=²"}, "plan.yaml", "budget")


@pytest.mark.parametrize("other", [["--json"], ["--csv"], ["--environment"], ["--parquet", "x.pq"]])
def test_results_power_with_a_format_that_prints_no_pairs_is_refused(tmp_path, capsys, other):
    assert main(["results", "--results", str(tmp_path), "--power", *other]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and f"--power adds to the default tables; {other[0]}" in error[0]


def _rewrite_scans(sequence: Path, keep) -> None:
    """Every scan of a SemanticKITTI-layout sequence and its labels cut to the rows `keep(n,
    rng)` chooses, in its order."""
    rng = np.random.default_rng(0)
    for scan in sorted((sequence / "velodyne").glob("*.bin")):
        points = np.fromfile(scan, dtype=np.float32).reshape(-1, 4)
        label = sequence / "labels" / f"{scan.stem}.label"
        rows = keep(len(points), rng)
        points[rows].tofile(scan)
        np.fromfile(label, dtype=np.uint32)[rows].tofile(label)


def test_a_part_holding_the_training_scans_reordered_is_refused(toy_root, tmp_path, capsys):
    root = _copy(toy_root, tmp_path)
    shutil.copytree(root / "sequences" / "00", root / "sequences" / "02")
    _rewrite_scans(root / "sequences" / "02", lambda n, rng: rng.permutation(n))
    split = _shared_split(tmp_path, root, "02", 16)
    assert _run(root, tmp_path / "r", split=split) == 2
    err = _error(capsys)
    assert "(val) holds the points of scan" in err and "(train) in another order" in err
    assert not list((tmp_path / "r").rglob("record.json"))
    assert main(["splits", "check", str(split), "--root", str(root), "--quiet"]) == 1
    assert capsys.readouterr().out.count("in another order: two parts share data") == 8


def test_a_part_holding_the_training_scans_with_points_dropped_is_warned(
    toy_root, tmp_path, capsys
):
    root = _copy(toy_root, tmp_path)
    shutil.copytree(root / "sequences" / "00", root / "sequences" / "02")
    _rewrite_scans(root / "sequences" / "02", lambda n, rng: rng.permutation(n)[: n - n // 20])
    split = _shared_split(tmp_path, root, "02", 16)
    # A near-copy is a warning, not a refusal: the check passes, each pair named.
    assert main(["splits", "check", str(split), "--root", str(root), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert out.count("warning, near-copy between parts:") == 8 and "16 near-copies in all" in out
    # Every val scan is a subset of its train scan: 100 % of the smaller one's points, as the
    # estimate from the sketches reads it (within its error).
    shares = [int(s) for s in re.findall(r"have about (\d+) % of the smaller", out)]
    assert len(shares) == 8 and all(90 <= s <= 100 for s in shares), shares
    # `harness run` warns before anything else is refused (here an unwritable --results).
    (tmp_path / "file").write_text("")
    assert _run(root, tmp_path / "file", split=split) == 2
    lines = capsys.readouterr().err.splitlines()
    assert sum(line.startswith("harness: warning: ") for line in lines) == 16
    assert "scan 000015 of sequence 02 (val) and scan 000015 of sequence 00 (train)" in lines[-2]
    assert lines[-1].startswith("harness: error: ")


def test_point_fingerprints_estimate_the_shared_share_of_two_point_sets():
    from harness.data.fingerprint import HIGH_OVERLAP, fingerprint, overlaps, shared_share

    rng = np.random.default_rng(3)
    base = rng.uniform(-50, 50, size=(60_000, 3)).astype(np.float32)
    for share in (0.05, 0.3, 0.7):
        common = int(share * 40_000)  # of two 40 000-point scans, `common` points in both
        a = np.concatenate([base[:common], base[common:40_000]])
        b = np.concatenate([base[:common], base[40_000 : 80_000 - common]])
        estimate = shared_share(fingerprint(a), fingerprint(b[::-1]))
        assert abs(estimate - share) < 0.08, (share, estimate)
    a, b = fingerprint(base[:20_000]), fingerprint(base[:30_000])
    assert abs(shared_share(a, b) - 1.0) < 0.08  # a subset: all of the smaller one's points
    assert fingerprint(base[::-1]).digest == fingerprint(base).digest  # order is not content
    assert fingerprint(base[:-1]).digest != fingerprint(base).digest
    # overlaps pairs scans of different parts only, from their sketches
    prints = [fingerprint(base[:20_000]), fingerprint(base[:19_000]), fingerprint(base[30_000:])]
    assert [(i, j) for i, j, _ in overlaps(prints, ["train", "val", "val"])] == [(0, 1)]
    assert overlaps(prints, ["train", "train", "val"]) == []
    assert HIGH_OVERLAP == 0.5


def test_consecutive_real_pandaset_frames_are_not_near_copies(shared_data):
    """Consecutive frames of one drive share more points than any two scans of different
    drives: the most similar real pair, which the threshold must pass with a margin."""
    from harness.data.fingerprint import HIGH_OVERLAP, QUANTUM, fingerprint, shared_share
    from harness.data.inventory import SharedScans, shared_scans
    from harness.data.splits import load_split

    root = shared_data / "pandaset-002"
    if not root.is_dir():
        pytest.skip("../shared/data/pandaset-002 is not present")
    reader = pandaset.DATASET
    for first, second in (("06", "07"), ("49", "50"), ("55", "60")):
        a, b = (reader.read(root, "002", f, with_labels=False).points for f in (first, second))
        cells = [np.unique(np.rint(p.astype(np.float64) / QUANTUM), axis=0) for p in (a, b)]
        both = len(np.unique(np.concatenate(cells), axis=0))
        exact = (len(cells[0]) + len(cells[1]) - both) / min(map(len, cells))
        assert exact < HIGH_OVERLAP / 5, (first, second, exact)  # measured: 6.7 % at most
        assert shared_share(fingerprint(a), fingerprint(b)) < HIGH_OVERLAP / 4
    # train 00-49, tune 50-55 and val 60-79 of one drive: nothing shared, nothing near
    assert shared_scans(load_split("pandaset_002"), root) == SharedScans([], [])
