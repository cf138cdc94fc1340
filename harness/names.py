"""Folder-safe names, the check every name read from a file or flag passes, and stable
digests: what every stored path and run set is built from."""

from __future__ import annotations

import hashlib
import json
import re
from typing import Any

from harness.errors import ConfigError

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


# Every name read from a file or flag that becomes part of a path (split, part, sequence,
# variant, method, plan, table): one path component of plain ASCII, so it can never climb
# out of a folder, hide as a dot file or carry markup into a table.
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]{0,59}")


def check_name(value: object, where: str) -> str:
    """`value` when it is a plain name, else a ConfigError naming `where` (file and key, or flag)."""
    if not isinstance(value, str) or not NAME_PATTERN.fullmatch(value) or ".." in value:
        raise ConfigError(
            f"{where}: {value!r} is not a plain name (1-60 of A-Z a-z 0-9 . _ + -, starting "
            "with a letter or digit, no '..')"
        )
    return value
