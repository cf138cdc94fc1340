"""`harness export`: predictions of a finished run in the official evaluation server's layout.

SemanticKITTI's server (Codabench since 2026) takes a zip of
`sequences/SS/predictions/FFFFFF.label`, one raw-id uint32 per point of every test scan, and
an optional description.txt: written and checked by harness/run/submission.py. The run comes
from exactly one run set (method, split, variant; harness/report/selection.py): by seed, or
else the best on validation (the paper's convention).
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path

from harness import atomic
from harness.config import run_config_from_dict
from harness.data.dataset import EvaluationSet, part_frames
from harness.data.inventory import labelled_points
from harness.data.splits import load_split
from harness.errors import HarnessError
from harness.report.selection import RowSpec, select
from harness.run.records import load_records
from harness.run.submission import (
    check_description,
    check_submission,
    check_zip_target,
    label_file,
    write_submission,
    zip_path,
)
from harness.train.engine import iter_predictions, load_checkpoint, resolve_device
from harness.train.method import get_method
from harness.train.outputs import method_origin


def choose_run(
    results: Path, method: str, split: str, seed: int | None, variant: str | None = None, choose=()
) -> dict:
    """By seed, else the best on validation, of the one run set of (method, split, variant);
    without a variant, the one run set of method and split, whatever its variant."""
    run_set = select(load_records(results), RowSpec(method, split, variant), choose)
    if seed is None:
        return run_set.best_run()
    runs = [r for r in run_set.runs if r["seed"] == seed]
    if not runs:
        seeds = ", ".join(str(r["seed"]) for r in run_set.runs)
        raise HarnessError(
            f"{results}: run set {run_set.describe()} has no seed {seed}; it has {seeds}"
        )
    return runs[0]


def check_same_training_data(run: dict, split, root: Path) -> None:
    """The labelled training points per class under `root` must be those the run trained on."""
    recorded = run.get("train_class_points")
    if not isinstance(recorded, dict):
        return  # an older record: nothing to compare with
    frames = part_frames(split, root, run_config_from_dict(run["config"]).train.parts)
    counts = labelled_points(split, root, [(f.sequence, f.frame) for f in frames])
    now = {name: int(n) for name, n in zip(split.classes, counts)}
    if now != {name: recorded.get(name) for name in split.classes}:
        differ = [n for n in split.classes if now[n] != recorded.get(n)]
        raise HarnessError(
            f"--root {root}: its training data differ from the run's ({run['record_path']}) "
            f"in the labelled points of {', '.join(differ[:5])}"
        )


def predict_part(run: dict, split, method, root: Path, part: str, device_name="cpu", progress=True):
    """(frames, the method's pipeline, iterator of (item, training-id prediction of every
    point)) of every scan of `part`, from the run's stored checkpoint: what the export writes
    and the report renders (scoring each scan through the pipeline as the record does)."""
    from harness.run.kept import weights_file

    checkpoint = weights_file(run)  # the full checkpoint, else the committed kept weights
    config = run_config_from_dict(run["config"])
    device = resolve_device(device_name)
    model = method.build_model(config, split, device).to(device)
    model.load_state_dict(load_checkpoint(checkpoint, device)["model"])
    frames = part_frames(split, root, (part,))  # as many as the split expects, or refused
    dataset = EvaluationSet(
        split,
        root,
        frames,
        method.pipeline(config, split),
        config.eval.tta_votes,
        run["seed"],
        config.data.laser_root,
    )
    return (
        frames,
        dataset.pipeline,
        iter_predictions(
            model, dataset, config, device, progress=progress, method=method_origin(method.name)
        ),
    )


def export_predictions(
    results: Path, method_name: str, split_name: str, part: str, out: Path,
    seed: int | None = None, device_name: str = "cpu", root: Path | None = None, progress: bool = True,
    variant: str | None = None, choose=(), description: Path | None = None, check_out=None,
) -> dict:  # fmt: skip
    """`description`: a description.txt for the server's leaderboard (harness/run/submission.py).
    `check_out(out)`: the command's --out check, once the cheap checks pass and before any
    prediction (it creates the folder, which a refused description should not leave)."""
    text = _description(description)
    split, method = load_split(split_name), get_method(method_name)
    run = choose_run(results, method.name, split.name, seed, variant, choose)
    root = Path(root or run["dataset_root"])
    check_same_training_data(run, split, root)
    check_zip_target(zip_path(out))
    if check_out is not None:
        check_out(out)
    frames, _, predictions = predict_part(run, split, method, root, part, device_name, progress)
    # The folder is staged and the zip written beside its place under another name: a
    # refused export (a check below, a crash, Ctrl-C) leaves the previous folder and zip whole.
    with atomic.replaced_folder(out) as staging:
        folder = staging / "sequences"
        written: dict[str, int] = {}
        scans: dict[str, dict[str, int]] = {}  # sequence -> frame -> points of the scan read
        for item, predicted in predictions:
            path = staging / label_file(item.ref.sequence, item.ref.frame)
            atomic.write_bytes(path, split.label_map.to_raw(predicted).astype("<u4").tobytes())
            written[item.ref.sequence] = written.get(item.ref.sequence, 0) + 1
            scans.setdefault(item.ref.sequence, {})[item.ref.frame] = len(item.distances)
        expected = {s: sum(f.sequence == s for f in frames) for s in split.part(part).sequences}
        on_disk = {s: len(list((folder / s / "predictions").glob("*.label"))) for s in expected}
        if on_disk != expected:
            raise HarnessError(
                f"{out}: prediction files per sequence {on_disk} differ from the scans {expected}"
            )
        archive = zip_path(out)
        candidate = archive.with_name(f".{archive.name}.{uuid.uuid4().hex[:8]}.tmp")
        try:
            write_submission(candidate, staging, text)
            check_submission(candidate, scans, split.label_map.to_raw_table)
            os.replace(candidate, archive)
        finally:
            candidate.unlink(missing_ok=True)
    return {
        "run": run["record_path"],
        "seed": run["seed"],
        "scans": sum(written.values()),
        "per_sequence": written,
        "zip": str(archive),
    }


# Three lines of a name and two addresses; far more is no description.
DESCRIPTION_MAX_BYTES = 64 * 1024


def _description(path: Path | None) -> str | None:
    """The description file's text, checked before anything is predicted."""
    if path is None:
        return None
    try:  # a bounded read: --description /dev/zero would otherwise fill the memory
        with open(path, "rb") as file:
            data = file.read(DESCRIPTION_MAX_BYTES + 1)
        text = data.decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise HarnessError(f"--description {path}: cannot be read ({exc})") from exc
    if len(data) > DESCRIPTION_MAX_BYTES:
        raise HarnessError(
            f"--description {path}: more than {DESCRIPTION_MAX_BYTES:,} bytes; the server "
            "reads three short lines (name, pdf url, code url)"
        )
    check_description(text, path)
    return text
