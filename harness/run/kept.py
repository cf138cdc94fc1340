"""Kept weights: the model weights of a run set's best run, small enough to commit, so that a
fresh clone's `harness report --html --root DATA` renders scans without training.

Layout: RESULTS/checkpoints/METHOD/SPLIT/RUNSET/seed-SEED/weights.pt (the run folder's path
under runs/, mirrored) beside weights.json, which names the SHA-256 of weights.pt and the
SHA-256 of the full checkpoint the weights came from (the record's `checkpoint_sha256`).
Kept weights are used only where both match: the file is intact and it is this run's.
The full checkpoint (optimiser state included) is about three times larger and stays
ignored by git.
"""

from __future__ import annotations

import io
import json
import shlex
from pathlib import Path

import torch

from harness import atomic
from harness.data.content import file_digest
from harness.errors import HarnessError
from harness.run.records import checkpoint_file

WEIGHTS, FACTS = "weights.pt", "weights.json"


def kept_folder(run: dict) -> Path:
    """RESULTS/checkpoints/... of a loaded record (its record_path lies in RESULTS/runs/...)."""
    seed_folder = Path(run["record_path"]).parent
    results = seed_folder.parents[4]  # runs/METHOD/SPLIT/RUNSET/seed-SEED
    return results / "checkpoints" / seed_folder.relative_to(results / "runs")


def keep_weights(run: dict) -> Path:
    """Write the run's model weights (from its verified full checkpoint) into kept_folder."""
    from harness.train.engine import load_checkpoint

    source = checkpoint_file(run)
    if not source.is_file():
        raise HarnessError(f"{source}: not stored, so its weights cannot be kept")
    buffer = io.BytesIO()
    torch.save({"model": load_checkpoint(source, torch.device("cpu"))["model"]}, buffer)
    folder = kept_folder(run)
    atomic.write_bytes(folder / WEIGHTS, buffer.getvalue())
    facts = {"sha256": file_digest(folder / WEIGHTS), "checkpoint_sha256": file_digest(source)}
    atomic.write_text(folder / FACTS, json.dumps(facts, indent=1) + "\n")
    return folder / WEIGHTS


def kept_weights(run: dict) -> Path | None:
    """The run's kept weights where they are intact and its own, else None."""
    folder = kept_folder(run)
    try:
        facts = json.loads((folder / FACTS).read_text())
    except (OSError, ValueError):
        return None
    if facts.get("checkpoint_sha256") != run.get("checkpoint_sha256"):
        return None  # another run's weights
    if not (folder / WEIGHTS).is_file() or file_digest(folder / WEIGHTS) != facts.get("sha256"):
        return None
    return folder / WEIGHTS


def weights_file(run: dict) -> Path:
    """The run's full checkpoint where stored, else its kept weights; refused (with the
    command that recreates it) where neither is."""
    full = checkpoint_file(run)
    if full.is_file():
        return full
    kept = kept_weights(run)
    if kept is not None:
        return kept
    raise HarnessError(
        f"the best run's checkpoint ({run['checkpoint']} beside its record, seed {run['seed']}) "
        f"is not stored, nor its kept weights; recreate it with: {recreate_command(run)}"
    )


def recreate_command(run: dict) -> str:
    """The `harness run` that retrains this run (its seed is repeat `repeat` of the base seed)
    into a fresh results folder under the same run-set folder, keeping its weights.

    A record's overrides are those applied: its named variant's, the user's, a tuning's
    choice, then its budget's. The command names the variant and the budget and sets the
    rest (the tuning's choice as --set, which gives the same configuration): handing back
    all of them would apply the variant's budget a second time."""
    overrides, options = _recreated_settings(run)
    argv = [
        "harness", "run", "--method", run["method"], "--split", run["split"],
        "--root", "DATA", "--seed", str(run.get("base_seed", 0)),
        "--repeats", str(int(run.get("repeat", 0)) + 1), *options, "--results", "FRESH",
    ]  # fmt: skip
    for override in overrides:
        argv += ["--set", override]
    return (
        shlex.join(argv)
        + " && harness report --results FRESH --out FRESH/report --keep-checkpoints"
    )


def _recreated_settings(run: dict) -> tuple[list[str], list[str]]:
    """(the --set assignments, each key once with its last value; --variant and --budget).
    Where the record's overrides do not start with its variant's or end with its budget's
    (an older record, a variant file changed since), they are all set and the variant or
    budget left out: the same configuration, under a name spelt from it."""
    from harness.budget import ASSIGNED, ASSIGNED_EVAL
    from harness.errors import ConfigError
    from harness.variants import DEFAULT_VARIANT, family_budget, known_variants, variant_overrides

    every = list(run.get("overrides") or [])
    overrides, options = every, []
    budget = run.get("budget")
    keys = [o.partition("=")[0] for o in every]
    tail = [*ASSIGNED, ASSIGNED_EVAL][: 5 if keys[-1:] == [ASSIGNED_EVAL] else 4]
    if budget and keys[-len(tail) :] == tail:
        overrides = every[: -len(tail)]
        batch = f",batch={budget['batch']}" if budget.get("batch") else ""
        options = ["--budget", f"steps={budget['steps']}{batch}"]
    named = str(run.get("variant") or "").split("+")[0]
    # A family's variant brings its budget: named only where the budget is given back too.
    if (
        named in known_variants()
        and named != DEFAULT_VARIANT
        and (options or family_budget(named) is None)
    ):
        try:
            own = variant_overrides(named, run["method"])
        except ConfigError:  # no longer written for this method
            own = None
        if own is not None and overrides[: len(own)] == own:
            overrides, options = overrides[len(own) :], ["--variant", named, *options]
    last = {}
    for override in overrides:
        key = override.partition("=")[0].strip()
        last.pop(key, None)  # where its last value was given
        last[key] = override
    return list(last.values()), options
