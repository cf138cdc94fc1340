"""Seeds: one per run, derived from names, and applied to every random number source."""

from __future__ import annotations

import hashlib
import random

import numpy as np


def derive_seed(*parts: object) -> int:
    """A 31-bit seed from the given parts (names and numbers), stable across machines.

    The seed of a repeat depends only on (base seed, method, split, repeat index), so
    adding a method or a repeat never changes another run's seed.
    """
    text = "\x1f".join(str(p) for p in parts)
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "little") & 0x7FFFFFFF


def seed_everything(seed: int) -> None:
    import torch  # here: reading records (tables, report) checks seeds, never needs torch

    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def worker_init(worker_id: int) -> None:
    """DataLoader worker seeding: torch already gives each worker base_seed + id."""
    import torch

    seed = torch.initial_seed() % 2**31
    random.seed(seed)
    np.random.seed(seed)


def item_rng(seed: int, epoch: int, index: int) -> np.random.Generator:
    """The Generator of one training item: independent of worker count and order."""
    return np.random.default_rng([seed, epoch, index])


def vote_rng(seed: int, vote: int, index: int) -> np.random.Generator:
    """The Generator of one test-time augmentation vote (a stream apart from training's)."""
    return np.random.default_rng([seed, index, vote, 0x77A])
