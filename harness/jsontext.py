"""JSON text that every JSON parser accepts: NaN and infinities become null.

Python's json module writes bare NaN and Infinity by default, which is not JSON; a
record or a printed summary must load in any language.
"""

from __future__ import annotations

import json
import math
from typing import Any


def finite_or_null(value: Any) -> Any:
    """`value` with every non-finite float, at any depth, replaced by None."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite_or_null(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_or_null(v) for v in value]
    return value


def dumps(value: Any, **options) -> str:
    return json.dumps(finite_or_null(value), allow_nan=False, **options)
