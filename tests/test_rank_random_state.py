"""Each rank's random state across an interruption: a two-process gloo run stopped after
its first epoch and resumed draws, on every rank, the DropPath masks the uninterrupted run
drew, and the ranks draw different masks. The engine carries no random state in its
checkpoint: each rank seeds each epoch from (run seed, rank, epoch) (engine.epoch_seed),
which this test shows is enough."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.mark.xdist_group("two_rank_runs")
def test_resumed_ranks_draw_their_own_masks_as_if_never_stopped(two_rank_runs):
    def draws(name, rank, phases):
        return np.concatenate(
            [np.load(two_rank_runs / name / f"draws-{rank}-{p}.npy") for p in phases]
        )

    for rank in (0, 1):
        whole, cut = draws("whole", rank, [0]), draws("cut", rank, [0, 1])
        assert len(whole) > 10 and len(cut) == len(whole)
        np.testing.assert_array_equal(cut, whole)
        # the resumed half alone is the uninterrupted run's second epoch
        second = draws("cut", rank, [1])
        np.testing.assert_array_equal(second, whole[-len(second) :])
    first, other = draws("whole", 0, [0]), draws("whole", 1, [0])
    assert not np.array_equal(first, other)
    assert not np.array_equal(first < 0.8, other < 0.8)  # the masks, at drop_path 0.2
