"""Whether a process of this machine still runs: how a lock or a staging folder left by a
killed process is told from one whose owner is at work."""

from __future__ import annotations

import os


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # exists, owned by someone else
    return True
