"""The allocator policy: freed blocks stay in the process (measured on its resident size)."""

import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc only")

# Writes an 8 MB block, frees it and prints how much the resident size fell.
SCRIPT = """
import os, sys
import numpy as np
from harness.allocator import retain_freed_memory
print(retain_freed_memory() if sys.argv[1] == "on" else "off")
def resident():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
block = np.ones(8 * 2**20, dtype=np.uint8)
before = resident()
del block
print(before - resident())
"""


def _run(mode: str, **env) -> tuple[str, int]:
    environment = {
        k: v for k, v in os.environ.items() if not k.startswith("MALLOC_") and k != "GLIBC_TUNABLES"
    }
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT, mode],
        env={**environment, **env},
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    return out[0], int(out[1])


def test_a_freed_block_stays_in_the_process_only_under_the_policy():
    assert _run("off")[1] >= 7 * 2**20  # glibc's default: unmapped at once
    applied, released = _run("on")
    assert applied == "True" and released < 2**20


@pytest.mark.parametrize(
    "setting",
    [{"MALLOC_TRIM_THRESHOLD_": "0"}, {"GLIBC_TUNABLES": "glibc.malloc.trim_threshold=0"}],
)
def test_the_users_own_malloc_settings_win(setting):
    applied, released = _run("on", **setting)
    assert applied == "False" and released >= 7 * 2**20
