"""The same random draws on both sides of a comparison with the authors' code.

`recorded_draws` patches the random calls the authors' data code makes (numpy's legacy
`np.random.*` and Python's `random.*`), answers them from seeded generators and records each
draw in order. `Replay` hands the recorded draws to the harness's code where it asks a
`numpy.random.Generator` for the same quantity, and checks that it asks for the same kind of
draw with the same bounds, in the same order (a harness that drew in another order, or for
another range, fails there rather than comparing other numbers).
"""

from __future__ import annotations

import contextlib
import random as python_random
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np


@dataclass
class Draw:
    kind: str  # random, uniform, normal, choice, randint, rand
    args: tuple  # the bounds / sizes the call gave
    value: object


@contextlib.contextmanager
def recorded_draws(monkeypatch, seed: int) -> Iterator[list[Draw]]:
    state, stream, draws = np.random.RandomState(seed), python_random.Random(seed), []

    def recording(kind, source):
        def call(*args, **kwargs):
            value = source(*args, **kwargs)
            draws.append(Draw(kind, tuple(args) + tuple(kwargs.values()), value))
            return value

        return call

    with monkeypatch.context() as patch:
        for kind in ("random", "uniform", "normal", "choice", "randint", "rand"):
            patch.setattr(np.random, kind, recording(kind, getattr(state, kind)))
        patch.setattr(python_random, "random", recording("random", stream.random))
        patch.setattr(python_random, "uniform", recording("uniform", stream.uniform))
        yield draws


class Replay:
    """A stand-in for numpy's Generator giving out `draws` in order."""

    def __init__(self, draws: list[Draw]):
        self.draws = list(draws)

    def _next(self, kind: str, args: tuple | None = None):
        assert self.draws, f"the harness draws more than the authors' code ({kind} {args})"
        draw = self.draws.pop(0)
        assert draw.kind == kind, f"the harness draws {kind} {args}, the authors {draw}"
        if args is not None:
            np.testing.assert_allclose(np.asarray(draw.args, float), np.asarray(args, float))
        return draw.value

    def random(self, size=None):
        return self._next("random", None if size is None else (size,))

    def uniform(self, low=0.0, high=1.0, size=None):
        if np.ndim(low) == 0 and size is None:
            return self._next("uniform", (low, high))
        # one per axis: the authors draw each axis on its own
        return np.array([self._next("uniform", (a, b)) for a, b in zip(low, high)])

    def normal(self, loc=0.0, scale=1.0, size=None):
        if size is None:
            return float(self._next("normal", (loc, scale, 1))[0])
        return np.concatenate([self._next("normal", (loc, scale, 1)) for _ in range(size)])

    def integers(self, low, high=None, size=None):
        if high is None and size is None:  # one of `low` choices: np.random.choice(low, 1)
            return int(self._next("choice", (low, 1))[0])
        return self._next("randint", (low, high, size))

    def left(self) -> list[str]:
        return [d.kind for d in self.draws]
