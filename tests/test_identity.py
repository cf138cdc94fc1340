"""Run identity (issue 10, finding 2): the run set digest follows the split's content and the
data, not bookkeeping fields; variants are named; folder names stay inside the results."""

import hashlib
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
    method, split_, config, root_, device = prepare(request)
    return run_identity(request, method, split_, config, root_, device)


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


def test_a_method_option_is_another_run_set_and_its_default_is_not(toy_root, tmp_path):
    base = _identity(toy_root, tmp_path)
    other = _identity(toy_root, tmp_path, overrides=["options.training_order=augment-first"])
    assert other.digest != base.digest and other.config_digest != base.config_digest
    assert other.variant == "training_order-augment-first"
    spelt = _identity(toy_root, tmp_path, overrides=["options.training_order=voxelise-first"])
    assert (spelt.digest, spelt.variant) == (base.digest, "default")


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
    from harness.errors import ConfigError

    evil = _split_file(tmp_path, "name: toy", "name: ../../../../escaped")
    with pytest.raises(ConfigError, match="key 'name': '../../../../escaped' is not a plain name"):
        _identity(toy_root, tmp_path, evil)
    # A name that reaches run_dir another way (a crafted record) is still made folder-safe.
    identity = _identity(toy_root, tmp_path)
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


def _pandaset(tmp_path, frames=3):
    from tests.test_pandaset import _write_sequence

    root = tmp_path / "pandaset"
    _write_sequence(root, "030", frames=frames)
    split_file = tmp_path / "p.yaml"
    split_file.write_text(
        "name: p\ndataset: pandaset\ndescription: three frames\n"
        "parts:\n  train: {sequences: ['030']}\n"
    )
    return root, load_split(str(split_file))


def _swap_bytes(path: Path, first: bytes, second: bytes) -> None:
    """Exchange two byte strings of equal length in a file: other content, the same size."""
    data = path.read_bytes()
    assert len(first) == len(second) and first in data and second in data
    path.write_bytes(
        data.replace(first, b"\0TMP\0").replace(second, first).replace(b"\0TMP\0", second)
    )


def test_a_pandaset_sequence_poses_are_part_of_its_data(tmp_path):
    # The poses bring every PandaSet scan to the ego frame: other poses, other numbers, even
    # when the file keeps its size.
    from harness.run.identity import data_fingerprint

    root, split = _pandaset(tmp_path)
    before = data_fingerprint(split, root, ("train",), tmp_path / "cache")
    poses = root / "030" / "lidar" / "poses.json"
    _swap_bytes(poses, b'"x"', b'"y"')
    after = data_fingerprint(split, root, ("train",), tmp_path / "cache")
    assert after["train"]["scans"] == 3 and after["train"]["content"] != before["train"]["content"]
    assert after["train"]["bytes"] == before["train"]["bytes"]
    # Every file of the sequence, the poses counted once and not once per frame.
    assert after["train"]["bytes"] == sum(f.stat().st_size for f in root.rglob("*") if f.is_file())


def test_swapped_labels_of_the_same_size_are_other_data(toy_root, tmp_path):
    """The review's copy: car and road exchanged in every label file, sizes unchanged."""
    import numpy as np

    other = tmp_path / "swapped"
    shutil.copytree(toy_root, other)
    assert _identity(toy_root, tmp_path).digest == _identity(toy_root, tmp_path, root=other).digest
    car, road = 10, 40  # SemanticKITTI raw ids
    for path in (other / "sequences" / "00" / "labels").glob("*.label"):
        labels = np.fromfile(path, dtype="<u4")
        semantic = labels & 0xFFFF
        swapped = np.where(semantic == car, road, np.where(semantic == road, car, semantic))
        assert (swapped != semantic).any()
        ((labels & ~np.uint32(0xFFFF)) | swapped.astype("<u4")).astype("<u4").tofile(path)
    changed = _identity(toy_root, tmp_path, root=other)
    base = _identity(toy_root, tmp_path)
    assert changed.data["train"]["bytes"] == base.data["train"]["bytes"]
    assert changed.data["train"]["content"] != base.data["train"]["content"]
    assert changed.data["val"] == base.data["val"] and changed.digest != base.digest


def test_a_file_rewritten_in_place_is_hashed_again(tmp_path):
    from harness.data.content import DigestCache, file_digest

    path = tmp_path / "scan.bin"
    path.write_bytes(b"a" * 10)
    cache = DigestCache(tmp_path / "cache")
    size, first = cache.digest(path)
    assert (size, first) == (10, hashlib.sha256(b"a" * 10).hexdigest())
    path.write_bytes(b"b" * 10)
    assert (
        cache.digest(path) == (10, hashlib.sha256(b"b" * 10).hexdigest()) == (10, file_digest(path))
    )
    # A cache that cannot be written costs time only.
    assert DigestCache(path / "not-a-folder").digest(path)[1] == file_digest(path)


def test_laser_rows_are_part_of_the_data(tmp_path):
    from harness.data.pandaset import laser_path
    from harness.run.identity import data_fingerprint

    root, split = _pandaset(tmp_path, frames=2)
    lasers = tmp_path / "lasers"
    for frame in ("00", "01"):
        laser_path(lasers, "030", frame).parent.mkdir(parents=True, exist_ok=True)
        laser_path(lasers, "030", frame).write_bytes(bytes(20 * 20))
    plain = data_fingerprint(split, root, ("train",))
    with_rows = data_fingerprint(split, root, ("train",), laser_root=str(lasers))
    assert with_rows["train"]["bytes"] == plain["train"]["bytes"] + 2 * 400
    laser_path(lasers, "030", "01").write_bytes(bytes([1]) + bytes(399))
    other_rows = data_fingerprint(split, root, ("train",), laser_root=str(lasers))
    assert other_rows["train"]["content"] != with_rows["train"]["content"]


def test_device_precision_and_processes_are_part_of_the_run_set(toy_root, tmp_path, monkeypatch):
    import torch

    from harness.train.distributed import Distributed

    request = RunRequest("3pnet", "toy", toy_root, tmp_path / "results", progress=False)
    method, split, config, root, device = prepare(request)
    cpu = run_identity(request, method, split, config, root, device)
    # torch.device("cuda") is only a name here: the identity reads its type, nothing runs.
    cuda = run_identity(request, method, split, config, root, torch.device("cuda"))
    assert (cpu.execution["device"], cpu.execution["precision"]) == ("cpu", "fp32")
    assert config.train.amp and cuda.execution["precision"] == "mixed"
    monkeypatch.setattr(Distributed, "current", classmethod(lambda cls: cls(0, 2)))
    two = run_identity(request, method, split, config, root, device)
    assert two.execution["processes"] == 2
    assert len({cpu.digest, cuda.digest, two.digest}) == 3
    assert cpu.config_digest == cuda.config_digest == two.config_digest


def _code_copy(tmp_path) -> Path:
    from harness.run.code_digest import CODE_ROOT

    copy = tmp_path / "code"
    for name in ("harness", "methods"):
        shutil.copytree(CODE_ROOT / name, copy / name, ignore=shutil.ignore_patterns("__pycache__"))
    (copy / "README.md").write_text("the docs\n")
    return copy


def test_a_change_of_code_is_a_new_run_set_and_a_comment_is_not(tmp_path):
    import tests.external_method  # noqa: F401  (a plug-in's module, imported as a run would)
    from harness.run.code_digest import CODE_ROOT, code_digest

    copy = _code_copy(tmp_path)
    base = code_digest.__wrapped__((), copy)
    assert base == code_digest((), CODE_ROOT)  # a checkout may move
    loss = copy / "harness" / "train" / "losses.py"
    text = loss.read_text()

    def digest_with(new_text: str) -> str:
        loss.write_text(new_text)
        return code_digest.__wrapped__((), copy)

    # A comment, a docstring, a blank line and the README change nothing that runs.
    (copy / "README.md").write_text("other docs\n")
    assert (
        digest_with("# why this loss\n" + text.replace('"""', '"""Reworded. ', 1) + "\n\n") == base
    )
    # One statement more, one constant changed, a recipe value: each a new digest.
    digests = {
        digest_with(text + "\nUNUSED = 1\n"),
        digest_with(text.replace("1.0", "1.5", 1)),
    }
    loss.write_text(text)
    recipe = copy / "methods" / "recipes" / "3pnet.yaml"
    recipe.write_text(recipe.read_text() + "\n# a comment\n")
    assert code_digest.__wrapped__((), copy) == base
    recipe.write_text(recipe.read_text().replace("recipe:", "recipe:\n  extra_key: 1", 1))
    digests.add(code_digest.__wrapped__((), copy))
    assert len(digests) == 3 and base not in digests
    # A plug-in's own module, outside the harness's folders, counts too.
    assert code_digest.__wrapped__(("tests.external_method",), copy) != base


def test_a_model_without_its_backbone_is_another_run_set(toy_root, tmp_path):
    """The review's case: the backbone deleted gave the digest of the real model."""
    from harness.run.code_digest import code_digest

    base = _identity(toy_root, tmp_path)
    copy = _code_copy(tmp_path)
    assert code_digest.__wrapped__(("methods.waffleiron.threepnet",), copy) == base.code_digest
    segmenter = copy / "methods" / "waffleiron" / "segmenter.py"
    call = "        tokens = self.waffleiron(tokens, cells, occupied)\n"
    assert call in segmenter.read_text()
    segmenter.write_text(segmenter.read_text().replace(call, ""))
    assert code_digest.__wrapped__(("methods.waffleiron.threepnet",), copy) != base.code_digest


def test_every_loaded_module_of_a_plug_ins_package_counts(tmp_path, monkeypatch):
    """The review's plug-in: its method module imports its model from a second module; a
    change there computed other numbers under the same run set."""
    import importlib

    from harness.run.code_digest import code_digest

    package = tmp_path / "plug" / "myplug"
    package.mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "model.py").write_text("SCALE = 1.0\n")
    (package / "method.py").write_text("from myplug.model import SCALE\n")
    monkeypatch.syspath_prepend(str(tmp_path / "plug"))
    importlib.import_module("myplug.method")
    before = code_digest.__wrapped__(("myplug.method",))
    (package / "model.py").write_text("SCALE = -1.0\n")
    assert code_digest.__wrapped__(("myplug.method",)) != before
    for name in ("myplug", "myplug.model", "myplug.method"):
        monkeypatch.delitem(__import__("sys").modules, name)
