"""Folder-safe names and stable digests: the two things every stored path and run set is built from."""

from __future__ import annotations

import hashlib
import json
import re
from typing import Any

_NAME_LIMIT = 60


def stable_hash(value: Any) -> str:
    """SHA-256 of the canonical JSON of `value` (sorted keys, no spaces): equal values, equal hash."""
    text = json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def sanitise(name: str) -> str:
    """A folder-safe identifier: letters, digits, '.', '_', '+', '-'; never '.', '..' or empty."""
    text = re.sub(r"[^A-Za-z0-9._+=-]+", "_", name).replace("=", "-").strip("._")
    if not text:
        text = "unnamed"
    if len(text) > _NAME_LIMIT:
        text = text[: _NAME_LIMIT - 9] + "-" + stable_hash(name)[:8]
    return text
