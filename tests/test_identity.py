"""Run identity (issue 10, finding 2): the run set digest follows the split's content and the
data, not bookkeeping fields; variants are named; folder names stay inside the results."""

import shutil
from pathlib import Path

import pytest

from harness.data.splits import load_split
from harness.names import sanitise
from harness.run.identity import derive_variant
from harness.run.records import run_dir
from harness.run.runner import RunRequest, prepare, run_identity
from harness.train.method import get_method, resolve_config
from harness.variants import known_variants
from tests.conftest import grow_first_scan

TOY_YAML = Path(__file__).resolve().parents[1] / "splits" / "toy.yaml"


def _identity(toy_root, tmp_path, split="toy", overrides=(), variant=None, root=None):
    request = RunRequest("3pnet", str(split), root or toy_root, tmp_path / "results",
                         overrides=list(overrides), progress=False, variant=variant)  # fmt: skip
    method, split_, config, root_, _ = prepare(request)
    return run_identity(request, method, split_, config, root_)


def _split_file(tmp_path, old: str, new: str) -> Path:
    path = tmp_path / f"split-{abs(hash(new))}.yaml"
    text = TOY_YAML.read_text()
    assert old in text
    path.write_text(text.replace(old, new))
    return path


def test_split_content_changes_the_run_set(toy_root, tmp_path):
    base = _identity(toy_root, tmp_path)
    coarse = _identity(
        toy_root, tmp_path, _split_file(tmp_path, "voxel_size: 0.1", "voxel_size: 5.0")
    )
    lower_crop = _identity(
        toy_root,
        tmp_path,
        _split_file(tmp_path, "max: [50.0, 50.0, 2.0]", "max: [50.0, 50.0, 1.0]"),
    )
    assert len({base.digest, coarse.digest, lower_crop.digest}) == 3
    assert base.config_digest == coarse.config_digest  # the configuration itself is the same


def test_another_dataset_root_changes_the_run_set(toy_root, tmp_path):
    other = tmp_path / "other"
    shutil.copytree(toy_root, other)
    assert _identity(toy_root, tmp_path).digest == _identity(toy_root, tmp_path, root=other).digest
    # One validation point more: another dataset, another run set.
    grow_first_scan(other, "01")
    changed = _identity(toy_root, tmp_path, root=other)
    assert changed.digest != _identity(toy_root, tmp_path).digest
    assert changed.data["val"]["scans"] == 8


def test_bookkeeping_fields_keep_the_run_set(toy_root, tmp_path):
    base = _identity(toy_root, tmp_path)
    same = _identity(toy_root, tmp_path, overrides=["train.num_workers=2", "train.eval_every=3"])
    assert same.digest == base.digest
    # Under policy best, eval_every says which epochs compete: it is part of the run set.
    best = ["train.checkpoint_policy=best"]
    assert (
        _identity(toy_root, tmp_path, overrides=best).digest
        != _identity(toy_root, tmp_path, overrides=best + ["train.eval_every=3"]).digest
    )


def test_variants_named_or_derived(toy_root, tmp_path):
    assert _identity(toy_root, tmp_path).variant == "default"
    assert _identity(toy_root, tmp_path, overrides=["model.gate=false"]).variant == "no-gate"
    ga = ["augment.instance_cutmix=true", "augment.geometry_aware=true"]
    assert _identity(toy_root, tmp_path, overrides=ga).variant == "ga-cutmix"
    plain = _identity(toy_root, tmp_path, overrides=["augment.instance_cutmix=true"])
    assert plain.variant == "cutmix"
    named = _identity(toy_root, tmp_path, variant="ga-cutmix")
    assert (
        named.variant == "ga-cutmix"
        and named.digest == _identity(toy_root, tmp_path, overrides=ga).digest
    )
    assert (
        _identity(toy_root, tmp_path, variant="ci", overrides=["optim.lr=0.1"]).variant
        == "ci+lr-0.1"
    )
    method, split = get_method("3pnet"), load_split("toy")
    config = resolve_config(method, split, ["train.epochs=3", "model.depth=2"])
    assert derive_variant(method.default_config(split), config) == "depth-2+epochs-3"
    assert "cpu-real" not in known_variants() or known_variants()["cpu-real"].overrides


def test_unknown_variant_is_refused(toy_root, tmp_path):
    from harness.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown variant; known: default, ci"):
        _identity(toy_root, tmp_path, variant="no-such")


def test_folder_names_never_leave_the_results(toy_root, tmp_path):
    evil = _split_file(tmp_path, "name: toy", "name: ../../../../escaped")
    identity = _identity(toy_root, tmp_path, evil)
    results = tmp_path / "results"
    folder = run_dir(results, "3pnet", "../../../../escaped", identity.folder, 1)
    assert folder.resolve().is_relative_to(results.resolve())
    assert sanitise("/etc/passwd") == "etc_passwd" and sanitise("..") == "unnamed"
    assert sanitise("ci+lr-0.1") == "ci+lr-0.1"


def test_another_training_protocol_is_another_run_set(toy_root, tmp_path, monkeypatch):
    import harness.run.identity as identity

    base = _identity(toy_root, tmp_path)
    assert base.protocol_version == identity.PROTOCOL_VERSION
    monkeypatch.setattr(identity, "PROTOCOL_VERSION", identity.PROTOCOL_VERSION + 1)
    newer = _identity(toy_root, tmp_path)
    # Same configuration, split and data, run by code that draws other numbers from them:
    # its runs go to their own folder, and a finished run of the old code is not reused.
    assert newer.config_digest == base.config_digest and newer.data == base.data
    assert newer.digest != base.digest and newer.folder != base.folder
    assert newer.to_dict()["protocol_version"] == base.protocol_version + 1


def test_a_pandaset_sequence_poses_are_part_of_its_data(tmp_path):
    # The poses bring every PandaSet scan to the ego frame: other poses, other numbers.
    from harness.data.splits import load_split
    from harness.run.identity import data_fingerprint
    from tests.test_pandaset import _write_sequence

    root = tmp_path / "pandaset"
    _write_sequence(root, "030", frames=3)
    split_file = tmp_path / "p.yaml"
    split_file.write_text(
        "name: p\ndataset: pandaset\ndescription: three frames\n"
        "parts:\n  train: {sequences: ['030']}\n"
    )
    split = load_split(str(split_file))
    before = data_fingerprint(split, root, ("train",))
    poses = root / "030" / "lidar" / "poses.json"
    poses.write_text(poses.read_text() + " ")
    after = data_fingerprint(split, root, ("train",))
    assert after["train"]["scans"] == 3 and after["train"]["files"] != before["train"]["files"]
    # Every file of the sequence, the poses counted once and not once per frame.
    assert after["train"]["bytes"] == sum(f.stat().st_size for f in root.rglob("*") if f.is_file())
