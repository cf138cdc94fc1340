import json

import pytest

from harness.cli.main import main


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_splits_list_and_show(capsys):
    code, out, _ = run(capsys, "splits", "list")
    assert code == 0 and [line.split()[0] for line in out.splitlines()] == [
        "kitti_small", "kitti_standard", "pandaset_002", "pandaset_small", "pandaset_standard",
        "toy",
    ]  # fmt: skip
    code, out, _ = run(capsys, "splits", "show", "kitti_small", "--json")
    data = json.loads(out)
    assert data["parts"]["train"]["sequences"] == ["04"] and len(data["classes"]) == 19


def test_splits_check_reports_counts_and_absent_classes(capsys, toy_root):
    code, out, _ = run(
        capsys, "splits", "check", "toy", "--root", str(toy_root), "--json", "--quiet"
    )
    data = json.loads(out)
    assert code == 0  # the fixture has the scans the split expects
    assert [p["scans"] for p in data["parts"]] == [16, 8]
    assert {"truck", "bicycle"} <= set(data["absent_from_train"])


def test_splits_check_missing_label_and_extra_label(capsys, toy_root, tmp_path):
    import shutil

    root = tmp_path / "toy"
    shutil.copytree(toy_root, root)
    (root / "sequences/00/labels/000001.label").unlink()
    shutil.copy(
        root / "sequences/01/labels/000000.label", root / "sequences/01/labels/000009.label"
    )
    code, out, _ = run(capsys, "splits", "check", "toy", "--root", str(root), "--quiet")
    assert code == 1
    assert "scans without labels: 000001" in out and "label files without a scan: 000009" in out
    assert "000001.label" not in out  # listed once, not again among the refused scans


def test_splits_check_missing_sequence(capsys, tmp_path):
    (tmp_path / "sequences").mkdir()
    code, out, _ = run(capsys, "splits", "check", "kitti_small", "--root", str(tmp_path), "--quiet")
    assert code == 1 and "missing sequence 04" in out


def test_inspect_real_pandaset_sample(capsys, shared_data):
    code, out, _ = run(
        capsys, "data", "inspect", "--dataset", "pandaset", "--root", str(shared_data / "pandaset-sample"),
        "--sequence", "002", "--frame", "0", "--json",
    )  # fmt: skip
    info = json.loads(out)
    assert code == 0 and info["points"] == 106_169
    assert info["ignored_points"] + sum(info["class_points"].values()) == 106_169


def test_inspect_missing_frame_is_one_line(capsys, shared_data):
    code, _, err = run(
        capsys, "data", "inspect", "--dataset", "semantickitti",
        "--root", str(shared_data / "semantickitti-sample"), "--sequence", "00", "--frame", "5",
    )  # fmt: skip
    assert code == 2 and err.count("\n") == 1 and "000005.bin: missing scan file" in err


def test_make_toy_rejects_bad_sensor(capsys, tmp_path):
    code, _, err = run(capsys, "data", "make-toy", "--out", str(tmp_path), "--fov-up", "-30")
    assert code == 2 and "fov_up must be above fov_down" in err


@pytest.mark.parametrize(
    "flag, value, message",
    [
        ("--seed", "-1", "must be at least 0, got -1"),  # was numpy's traceback
        ("--beams", "1000000000", "must be at most 256"),  # was a 3.7 TiB allocation
        ("--azimuth-steps", "5000", "must be at most 4096"),
        ("--fov-up", "nan", "must be between -90 and 90 degrees, got nan"),  # 500-point scans
        ("--fov-down", "-1e308", "must be between -90 and 90 degrees"),
    ],
)
def test_make_toy_refuses_absurd_values_naming_the_flag(capsys, tmp_path, flag, value, message):
    with pytest.raises(SystemExit) as exc:
        main(["data", "make-toy", "--out", str(tmp_path / "toy"), f"{flag}={value}"])
    assert exc.value.code == 2
    assert f"argument {flag}: {message}" in capsys.readouterr().err
    assert not (tmp_path / "toy").exists()


@pytest.mark.parametrize("argv", [["splits"], ["data", "inspect"]])
def test_usage_errors(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
