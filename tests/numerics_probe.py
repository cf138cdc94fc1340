"""What the numerics of a process make of the toy data, as one SHA-256 (tests/test_numerics.py).

Run as `python -m tests.numerics_probe SPLIT ROOT SCANS [--train] [--methods A,B] [--threads N]
[--set KEY=VALUE ...] [+ SPLIT ROOT SCANS ...]` with the environment to probe (`--threads`:
torch's count instead of the mode's; `--set`: overrides of each method's recipe for the split;
each probe after a `+` in the same process, a digest a line: a process's imports cost 5 s).
It pins the numerics as the `harness` command does (before numpy, torch or numba load), then
hashes, for every method that the harness trains, the evaluation samples of the first toy
scans (each method's projections: arctan2, arcsin, log, numba kernels) and the loss and
gradients of one training step of its tiny model on them (torch's and oneDNN's kernels). Equal digests mean the same
bytes everywhere a confusion matrix comes from.
"""

from __future__ import annotations

import hashlib
import sys
from dataclasses import fields, is_dataclass

from harness import numerics

# The methods the harness trains itself (the official ones need the authors' checkouts).
METHODS = ("3pnet", "waffleiron", "waffleandrange", "frnet", "cenet", "cylinder3d", "2dpass")


def _feed(digest, value) -> None:
    import numpy as np
    import torch

    if isinstance(value, torch.Tensor):
        digest.update(value.detach().cpu().contiguous().numpy().tobytes())
    elif isinstance(value, np.ndarray):
        digest.update(np.ascontiguousarray(value).tobytes())
    elif is_dataclass(value):
        for item in fields(value):
            _feed(digest, getattr(value, item.name))
    elif isinstance(value, dict):
        for key in sorted(value):
            _feed(digest, value[key])
    elif isinstance(value, list | tuple):
        for item in value:
            _feed(digest, item)
    elif isinstance(value, int | float | str | bool) or value is None:
        digest.update(repr(value).encode())


def probe(
    split_name: str,
    root: str,
    scans: int,
    train: bool,
    methods=METHODS,
    threads=None,
    overrides=(),
) -> str:

    from harness.data.dataset import part_frames
    from harness.data.readers import reader_for
    from harness.data.splits import load_split
    from harness.seeding import seed_everything
    from harness.train.method import get_method, resolve_config

    numerics.configure_torch("cpu")
    if threads is not None:
        import torch

        torch.set_num_threads(threads)
    split = load_split(split_name)
    reader = reader_for(split.dataset)
    frames = part_frames(split, root, ("train",))[:scans]
    read = [reader.read(root, f.sequence, f.frame) for f in frames]
    digest = hashlib.sha256()
    for name in methods:
        method = get_method(name)
        config = resolve_config(method, split, list(overrides))  # toy: a small model
        pipeline = method.pipeline(config, split)
        samples = [pipeline.evaluation_sample(scan, None) for scan in read]
        _feed(digest, samples)
        if not train:
            continue
        seed_everything(0)
        model = method.build_model(config, split)
        batch = pipeline.collate(samples)
        loss = pipeline.loss(pipeline.forward(model, batch), batch)
        loss.backward()
        _feed(digest, [loss] + [p.grad for p in model.parameters() if p.grad is not None])
        digest.update(name.encode())
    return digest.hexdigest()


def _arguments(argv: list[str]) -> dict:
    import argparse

    parser = argparse.ArgumentParser()
    parser.add_argument("split_name")
    parser.add_argument("root")
    parser.add_argument("scans", type=int)
    parser.add_argument("--train", action="store_true")
    parser.add_argument("--methods", type=lambda v: tuple(v.split(",")), default=METHODS)
    parser.add_argument("--threads", type=int)
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    return vars(parser.parse_args(argv))


def _jobs(argv: list[str]) -> list[list[str]]:
    """The probes' arguments, split at each `+`."""
    jobs = [[]]
    for arg in argv:
        if arg == "+":
            jobs.append([])
        else:
            jobs[-1].append(arg)
    return jobs


if __name__ == "__main__":
    numerics.pin_environment()
    for job in _jobs(sys.argv[1:]):
        print(probe(**_arguments(job)), flush=True)
