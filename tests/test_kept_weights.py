"""Kept weights (harness/run/kept.py): used only where intact and the run's own; else the
refusal names the command that recreates them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from harness.data.content import file_digest
from harness.errors import HarnessError
from harness.run import kept


def _run(tmp_path):
    folder = tmp_path / "results" / "runs" / "m" / "s" / "v-abc" / "seed-7"
    folder.mkdir(parents=True)
    torch.save(
        {"model": {"w": torch.arange(4.0)}, "optimiser": {"m": torch.ones(4)}}, folder / "last.pt"
    )
    return {
        "record_path": str(folder / "record.json"), "checkpoint": "last.pt",
        "checkpoint_sha256": file_digest(folder / "last.pt"), "method": "m", "split": "s",
        "seed": 7, "base_seed": 3, "repeat": 2, "variant": "v", "overrides": ["a.b=1"],
    }  # fmt: skip


def test_kept_weights_are_the_models_alone_and_used_when_the_checkpoint_is_gone(tmp_path):
    run = _run(tmp_path)
    path = kept.keep_weights(run)
    assert path == tmp_path / "results/checkpoints/m/s/v-abc/seed-7/weights.pt"
    assert set(torch.load(path, weights_only=True)) == {"model"}
    assert torch.equal(torch.load(path, weights_only=True)["model"]["w"], torch.arange(4.0))
    assert kept.weights_file(run).name == "last.pt"  # the full checkpoint first
    (tmp_path / "results/runs/m/s/v-abc/seed-7/last.pt").unlink()
    assert kept.weights_file(run) == path


def test_kept_weights_of_another_run_or_altered_are_not_used(tmp_path):
    run = _run(tmp_path)
    path = kept.keep_weights(run)
    (tmp_path / "results/runs/m/s/v-abc/seed-7/last.pt").unlink()
    other = {**run, "checkpoint_sha256": "0" * 64}
    assert kept.kept_weights(other) is None
    torch.save({"model": {"w": torch.zeros(4)}}, path)  # altered after keeping
    assert kept.kept_weights(run) is None
    with pytest.raises(HarnessError, match="recreate it with: harness run --method m --split s"):
        kept.weights_file(run)
    facts = json.loads((path.parent / kept.FACTS).read_text())
    assert facts["checkpoint_sha256"] == run["checkpoint_sha256"]


def test_recreate_command_reruns_the_repeat_with_its_base_seed_and_overrides():
    run = {"method": "m", "split": "s", "base_seed": 3, "repeat": 2, "variant": "v+lr-0.1",
           "overrides": ["a.b=1", "c.d=2", "a.b=3"]}  # fmt: skip
    command = kept.recreate_command(run)
    assert command.startswith(
        "harness run --method m --split s --root DATA --seed 3 --repeats 3 "
        "--results FRESH --set c.d=2 --set a.b=3 && "
    )
    # A budget whose assignments are not the overrides' tail (an older record): all of them
    # set, no --budget, which would scale the warm-up a second time.
    budgeted = dict(run, budget={"steps": 48, "batch": 1}, overrides=["a.b=1", "train.steps=48"])
    assert "--budget" not in kept.recreate_command(budgeted)
    ends = ["train.batch_size=1", "train.steps=48", "train.epochs=1", "optim.warmup_epochs=0.1"]
    command = kept.recreate_command(dict(budgeted, overrides=["a.b=1", *ends]))
    assert "--budget steps=48,batch=1 --results FRESH --set a.b=1 &&" in command


REAL_RECORDS = sorted((Path(__file__).resolve().parents[1] / "results").glob(
    "pandaset_002/runs/*/*/*/*/record.json"))  # fmt: skip


@pytest.mark.skipif(not REAL_RECORDS, reason="no committed pandaset_002 records")
def test_recreate_commands_of_the_committed_runs_give_their_configuration_and_folder(
    shared_data,
):
    """Every committed real run (a family variant and its budget, tuned or --set rates): its
    command, parsed as typed and resolved as `harness run` resolves it, gives the
    configuration and the variant name its record stores, so the run lands in its folder.
    The first version named the derived variant (refused) and set the budget's assignments
    again on top of the budget (a warm-up scaled twice)."""
    import shlex

    from harness.budget import parse_budget
    from harness.cli.main import build_parser
    from harness.data.splits import load_split
    from harness.run.identity import derive_variant
    from harness.run.runner import RunRequest, budgeted
    from harness.train.method import get_method, resolve_config

    root = shared_data / "pandaset-002"
    if not root.is_dir():
        pytest.skip("../shared/data/pandaset-002 is not present")
    for path in REAL_RECORDS:
        run = json.loads(path.read_text())
        argv = shlex.split(kept.recreate_command(run).split(" && ")[0])[1:]
        args = build_parser().parse_args([a if a != "DATA" else str(root) for a in argv])
        request = budgeted(RunRequest(
            method=args.method, split=args.split, root=args.root, results=args.results,
            repeats=args.repeats, base_seed=args.seed, overrides=args.set, variant=args.variant,
            budget=parse_budget(args.budget) if args.budget else None,
        ))  # fmt: skip
        method, split = get_method(args.method), load_split(args.split)
        config = resolve_config(method, split, request.applied_overrides(), request.variant)
        assert config.to_dict() == run["config"], path
        variant = derive_variant(method.default_config(split), config, request.variant,
                                 method.options, request.rescale())  # fmt: skip
        assert variant == run["variant"], path


def _stored_run(tmp_path) -> Path:
    """A finished toy record with a (tiny) full checkpoint beside it; its results folder."""
    from tests.conftest import fake_record

    record = fake_record(tmp_path / "results/runs/waffleiron/toy/h/seed-1")
    torch.save({"model": {"w": torch.arange(4.0)}}, record.parent / "last.pt")
    return tmp_path / "results"


def test_a_refused_report_keeps_no_checkpoint(tmp_path, capsys):
    """--out inside the results: refused, and nothing written beside the records first."""
    from harness.cli.main import main

    results = _stored_run(tmp_path)
    argv = ["report", "--results", str(results), "--keep-checkpoints"]
    assert main(argv + ["--out", str(results / "report")]) == 2
    assert "overlaps --results" in capsys.readouterr().err
    assert not (results / "checkpoints").exists()
    assert main(argv + ["--out", str(tmp_path / "report")]) == 0
    assert "kept " in capsys.readouterr().out
    assert (results / "checkpoints/waffleiron/toy/h/seed-1/weights.pt").is_file()


def test_weights_that_cannot_be_kept_are_an_error(tmp_path, capsys, monkeypatch):
    """A read-only results folder: one line, where the full checkpoint's presence hid it."""
    from harness import atomic
    from harness.cli.main import main

    def read_only(path, payload):
        raise HarnessError(f"{path}: cannot be written (Read-only file system)")

    results = _stored_run(tmp_path)
    monkeypatch.setattr(atomic, "write_bytes", read_only)
    argv = ["report", "--results", str(results), "--keep-checkpoints", "--out", str(tmp_path / "r")]
    assert main(argv) == 2
    assert "weights.pt: cannot be written (Read-only file system)" in capsys.readouterr().err


def test_root_without_html_is_refused(tmp_path, capsys):
    from harness.cli.main import main

    results = _stored_run(tmp_path)
    argv = ["report", "--results", str(results), "--out", str(tmp_path / "r"), "--root", "data"]
    assert main(argv) == 2
    assert "--root data: read by --html's scan renders; add --html" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
