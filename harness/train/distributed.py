"""Several processes training one run (torchrun or `harness run --processes N`).

Owns joining the process group the environment describes, the device of this process, and
the few collective steps the engine and the runner need: sums of confusion matrices, a
barrier, and rank 0's decision shared with every rank. With one process each is a no-op.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import torch
import torch.distributed as dist


def init_distributed_from_env(device_name: str) -> None:
    """Join the process group torchrun describes in the environment (no-op otherwise)."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1 or dist.is_initialized():
        return
    backend = "nccl" if device_name.startswith("cuda") else "gloo"
    if backend == "nccl":
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
    dist.init_process_group(backend=backend)


def local_device(device: torch.device) -> torch.device:
    """The GPU of this process (LOCAL_RANK) when several processes share the machine's GPUs."""
    if device.type == "cuda" and Distributed.current().world > 1:
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    return device


@dataclass
class Distributed:
    rank: int = 0
    world: int = 1

    @classmethod
    def current(cls) -> Distributed:
        if dist.is_available() and dist.is_initialized():
            return cls(dist.get_rank(), dist.get_world_size())
        return cls()

    @property
    def main(self) -> bool:
        return self.rank == 0

    def sum(self, array: np.ndarray) -> np.ndarray:
        if self.world == 1:
            return array
        tensor = torch.from_numpy(np.ascontiguousarray(array, dtype=np.int64))
        if dist.get_backend() == "nccl":
            tensor = tensor.cuda()
        dist.all_reduce(tensor)
        return tensor.cpu().numpy()

    def barrier(self) -> None:
        if self.world > 1:
            dist.barrier()

    def decide(self, decision):
        """Rank 0's `decision` on every rank (the other ranks pass anything, e.g. None)."""
        if self.world == 1:
            return decision
        box = [decision]
        dist.broadcast_object_list(box, src=0)
        return box[0]
