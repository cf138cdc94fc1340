"""Two-process gloo runs of the TINY 3PNet (tests/test_engine.py), uninterrupted and stopped
after its first epoch then resumed, recorded once for the tests that read them: each rank's
DropPath draws (tests/test_rank_random_state.py) and rank 0's losses (tests/test_engine.py).
Three spawns of two ranks are the suite's costliest runs after the toy regression's, so the
two tests share them (conftest's `two_rank_runs`, one xdist group)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from harness.train.engine import TrainingInterrupted
from methods.waffleiron.layers import DropPath

from .test_engine import _train


def harness_checkout() -> Path:
    """The checkout whose harness this process imported."""
    import harness

    return Path(harness.__file__).resolve().parents[1]


def check_one_checkout(parent: Path) -> None:
    """Refuse a rank whose harness is another checkout's than its parent's (`parent`, from
    harness_checkout there): Python 3.11's forkserver imports the preloaded modules with
    its own sys.path (PYTHONPATH, the installed package), not the parent's, so a rank could
    train another checkout's code unnoticed."""
    if (code := harness_checkout()) != parent:
        raise RuntimeError(f"this rank imported the harness of {code}, its parent {parent}'s: "
                           f"put {parent} first on PYTHONPATH")  # fmt: skip


def _recording_worker(rank, toy_root, folder, cache, port, stop, phase, parent):
    """One rank of a run: trains (until `stop`), writing the uniform draws behind every
    DropPath mask it made to folder/draws-{rank}-{phase}.npy, and rank 0 the losses of a
    run that finishes to folder/losses.npy."""
    from harness.train.distributed import init_distributed_from_env

    check_one_checkout(parent)

    os.environ.update({"RANK": str(rank), "LOCAL_RANK": str(rank), "WORLD_SIZE": "2",
                       "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port)})  # fmt: skip
    init_distributed_from_env("cpu")
    draws = []
    original = DropPath._factor

    def recorded(self, x):
        if self.training and self.p:
            state = torch.get_rng_state()
            draws.append(torch.rand((x.shape[0],), dtype=x.dtype).numpy().copy())
            torch.set_rng_state(state)  # the mask itself draws the same numbers again
        return original(self, x)

    DropPath._factor = recorded
    try:
        outcome = _train(toy_root, folder, cache, stop_after_epoch=stop)
        if rank == 0:
            np.save(folder / "losses.npy", [h["loss"] for h in outcome.history])
    except TrainingInterrupted:
        pass
    finally:
        np.save(folder / f"draws-{rank}-{phase}.npy", np.concatenate(draws))
        # Both ranks leave the group together: a rank that tears it down while its peer is
        # still in a collective aborts the peer (seen once in CI: SIGABRT in rank 1).
        torch.distributed.barrier()
        torch.distributed.destroy_process_group()


def record_two_rank_runs(toy_root: Path, base: Path) -> Path:
    """base/whole: one uninterrupted run (phase 0); base/cut: stopped after epoch 1 (phase 0),
    then resumed (phase 1)."""
    import multiprocessing

    from torch.multiprocessing import start_processes

    from harness.run.launch import free_port

    # Every rank forked from one server that has imported this module (torch, the harness)
    # and run nothing: spawned, each of the six ranks paid those imports itself (4 s each).
    multiprocessing.set_forkserver_preload([__name__])

    cache = base / "cache"
    # One run in this process first: it compiles the numba kernels into the on-disk cache,
    # which each spawned rank then loads. Where the cache is cold (a fresh CI) the first
    # two ranks would both compile them: 98 s of CPU for the three spawns, 57 s warm.
    _train(toy_root, base / "warm-up", cache, extra=["train.epochs=1", "optim.warmup_epochs=0.5"])
    for name, stops in (("whole", [None]), ("cut", [1, None])):
        folder = base / name
        folder.mkdir()
        for phase, stop in enumerate(stops):
            start_processes(_recording_worker, nprocs=2, join=True, start_method="forkserver",
                            args=(toy_root, folder, cache, free_port(), stop, phase,
                                  harness_checkout()))  # fmt: skip
    return base
