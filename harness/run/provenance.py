"""Where a result came from: the code (harness version, git commit) and the machine (Python,
library versions, platform, device) a run or a benchmark records under `environment`."""

from __future__ import annotations

import platform
import subprocess
from pathlib import Path

import numpy as np
import scipy
import torch

from harness import __version__, numerics
from harness.compiled import generic_kernel_mode
from harness.errors import HarnessError
from harness.names import stable_hash


def environment(device: torch.device, nondeterministic: tuple[str, ...] = ()) -> dict:
    env = {
        "harness_version": __version__,
        "git_commit": git_commit(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "platform": platform.platform(),
        "device": str(device),
        # The CPU-only kernels, the path a GPU takes or the reference pages: equal numbers
        # (tests/test_generic_kernels.py), so named here and not in the run-set digest.
        "generic_kernels": generic_kernel_mode(),
        "cpu_model": cpu_model(),
        "numerics": numerics.description(device.type, nondeterministic),
        "builds": builds(),
    }
    if device.type == "cuda":
        env["cuda_device"] = torch.cuda.get_device_name(device)
        env["cuda"] = torch.version.cuda
        env["cudnn"] = torch.backends.cudnn.version()
        env["cuda_driver"] = _driver()
    return env


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            for line in info:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def builds() -> dict:
    """The BLAS and oneDNN builds torch and numpy carry (their kernels are the arithmetic)."""
    shown = torch.__config__.show()
    lines = [line.strip(" -") for line in shown.splitlines()]
    try:
        blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
        numpy_blas = f"{blas.get('name')} {blas.get('version')}"
    except (TypeError, KeyError, AttributeError):
        numpy_blas = "unknown"
    return {
        "torch_mkl": next((x for x in lines if "Math Kernel Library" in x), None),
        "torch_onednn": next((x for x in lines if "MKL-DNN" in x or "oneDNN" in x), None),
        "torch_config_digest": stable_hash(shown)[:12],
        "numpy_blas": numpy_blas,
    }


def _driver() -> str | None:
    try:
        return subprocess.run(
            ["nvidia-smi", "--query-gpu=driver_version", "--format=csv,noheader"],
            capture_output=True, text=True, timeout=10, check=True,
        ).stdout.strip().splitlines()[0]  # fmt: skip
    except (OSError, subprocess.SubprocessError, IndexError):
        return None


def git_commit() -> str | None:
    """The commit of the harness's own checkout, `-dirty` when tracked files outside results/
    and reports/ changed; None outside a git checkout (an installed wheel)."""
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            # results/ and reports/ hold what runs write (records being replaced, for one):
            # not the code a record's commit names
            [
                "git",
                "status",
                "--porcelain",
                "--untracked-files=no",
                "--",
                ":(top)",
                ":(top,exclude)results",
                ":(top,exclude)reports",
            ],  # fmt: skip
            cwd=here,
            capture_output=True,
            text=True,
            timeout=5,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("-dirty" if dirty else "")


def require_clean_tree(allow_dirty: bool) -> None:
    """Refuse to reproduce the paper's tables from a checkout with uncommitted changes: its
    records would name a commit whose code is not the code that ran. `allow_dirty` (the
    --allow-dirty flag, which every record of the run names) lets it go ahead."""
    commit = git_commit()
    if commit is not None and commit.endswith("-dirty") and not allow_dirty:
        raise HarnessError(
            f"the harness checkout has uncommitted changes ({commit}): commit them first, or pass "
            "--allow-dirty (every record then says so)"
        )
