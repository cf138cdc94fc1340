"""Checkpoints: a run's weights, optimiser state and where training stands, written
atomically; read back refusing anything but tensors, dicts, lists and numbers."""

from __future__ import annotations

import io
import pickle
from pathlib import Path

import numpy as np
import torch

from harness import atomic
from harness.config import RunConfig, config_digest
from harness.errors import HarnessError
from harness.train.evaluation import Evaluation
from harness.train.optimisation import Optimisation

LAST = "last.pt"
BEST = "best.pt"


def unwrap(model: torch.nn.Module) -> torch.nn.Module:
    return model.module if hasattr(model, "module") else model


def save_checkpoint(
    path: Path, model: torch.nn.Module, optimisation: Optimisation, state: dict,
    config: RunConfig, evaluation: Evaluation | None = None,
) -> None:  # fmt: skip
    """Weights, optimiser state, where training stands and the config's digest (which a
    resume checks); `evaluation`: the validation of these weights, reused when they are
    chosen."""
    payload = {
        "model": unwrap(model).state_dict(),
        **optimisation.state_dict(),
        "state": state,
        "config": config.to_dict(),
        "config_hash": config_digest(config),
    }
    if evaluation is not None:
        payload["confusion"] = torch.from_numpy(evaluation.confusion)
        payload["per_sequence"] = {
            k: torch.from_numpy(v) for k, v in evaluation.per_sequence.items()
        }
        payload["eval_seconds"] = evaluation.seconds
        payload["per_distance"] = torch.from_numpy(evaluation.per_distance)
        if evaluation.misses is not None:
            payload["misses"] = torch.from_numpy(evaluation.misses)
            payload["misses_per_sequence"] = {
                k: torch.from_numpy(v) for k, v in evaluation.misses_per_sequence.items()
            }
            payload["misses_per_distance"] = torch.from_numpy(evaluation.misses_per_distance)
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    atomic.write_bytes(path, buffer.getvalue())


def stored_evaluation(payload: dict) -> Evaluation:
    """The validation a checkpoint holds (save_checkpoint's `evaluation`)."""

    def counts(value):
        return np.asarray(value, dtype=np.int64)

    misses = payload.get("misses")
    return Evaluation(
        counts(payload["confusion"]),
        {k: counts(v) for k, v in payload["per_sequence"].items()},
        payload.get("eval_seconds", 0.0),
        counts(payload["per_distance"]),
        misses=None if misses is None else counts(misses),
        misses_per_sequence=None
        if misses is None
        else {k: counts(v) for k, v in payload["misses_per_sequence"].items()},
        misses_per_distance=None if misses is None else counts(payload["misses_per_distance"]),
    )


def load_checkpoint(path: Path, device: torch.device) -> dict:
    """A checkpoint of tensors, dicts, lists and numbers; unpickling anything else (which
    could run code planted in the file) is refused."""
    return safe_torch_load(path, device, "a harness checkpoint")


def safe_torch_load(path: Path, device: torch.device | str, what: str, allowed: tuple = ()):
    """torch.load with weights_only=True; `allowed` adds plain classes (numpy scalars) a
    foreign checkpoint may hold."""
    try:
        with torch.serialization.safe_globals(list(allowed)):
            return torch.load(path, map_location=device, weights_only=True)
    except pickle.UnpicklingError as exc:
        raise HarnessError(
            f"{path}: refused: loading it would unpickle arbitrary objects, which can run code; "
            f"{what} holds only tensors, dicts, lists and numbers"
        ) from exc
    except Exception as exc:  # a truncated or foreign file: say which
        raise HarnessError(f"{path}: cannot be read as {what} ({exc})") from exc
