"""Recipes are data (methods/recipes/*.yaml): what they resolve to must not move.

The fixture was generated ONCE from main before the recipes left the code; it is a
regression fixture, not a computation of the code under test. A difference here is a
changed recipe, which would change every run-set digest and orphan stored records.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from harness.data.splits import known_splits, load_split
from harness.train.method import get_method, known_methods, resolve_config

FIXTURE = json.loads((Path(__file__).parent / "fixtures" / "resolved_configs.json").read_text())
CONFIGS = FIXTURE["configs"]


def test_the_fixture_covers_every_method_and_split():
    pairs = {f"{m} {s}" for m in known_methods() for s in known_splits()}
    assert pairs == set(CONFIGS)


@pytest.mark.parametrize("pair", sorted(CONFIGS))
def test_resolved_configs_are_byte_identical_to_main(pair):
    method, split = pair.split()
    config = resolve_config(get_method(method), load_split(split))
    # JSON text, not dict equality: 1 == 1.0 in Python, not in a digest.
    assert json.dumps(config.to_dict(), sort_keys=True) == json.dumps(CONFIGS[pair], sort_keys=True)
