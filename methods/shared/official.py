"""The authors' code, driven by the harness: the one loader every official adapter declares
itself over, and the loading of the authors' checkpoints.

Nothing of the official repositories is included here. A user points the harness at a
checkout through the variable its declaration names (HARNESS_OFFICIAL_<METHOD>). Its modules
are imported in isolation: the checkouts put generic top-level packages on the path
(`network`, `utils`, `datasets`, `modules`, ...), and some import libraries that do not
install here (mmdet3d, torch_scatter, ...), given stand-ins (shims) while they import. So
each import starts from a clean module table and puts it back afterwards, and the imported
modules keep working. The adapters then train and evaluate the authors' model with the
harness's own data, seeds, loss and metric, never through the authors' launchers.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import numpy as np
from torch import nn

from harness.errors import HarnessError
from harness.train.engine import safe_torch_load


def no_shims() -> dict[str, ModuleType]:
    return {}


def shim_module(name: str, **attributes) -> ModuleType:
    """A stand-in module `name` holding `attributes`."""
    module = ModuleType(name)
    module.__dict__.update(attributes)
    return module


@dataclass(frozen=True)
class OfficialCode:
    """One of the authors' repositories, as its adapter declares it."""

    name: str  # the repository, as errors name it
    env: str  # the variable naming its checkout
    module: str  # the module the adapter imports (its model lives there)
    marker: str  # a file of the checkout...
    marker_text: str  # ...and a text it must hold
    packages: tuple[str, ...]  # its top-level packages: never left in sys.modules
    shims: Callable[[], dict[str, ModuleType]] = no_shims  # stand-ins while it imports
    parameters: int | None = None  # the authors' SemanticKITTI model's parameter count
    absent_text: str | None = None  # a text the marker must not hold (tells forks apart)

    def checkout(self, path: str | Path | None = None) -> Path:
        """The checkout, from `path` or the environment variable, validated."""
        raw = path or os.environ.get(self.env)
        if not raw:
            raise HarnessError(
                f"the official {self.name} needs a checkout of it: set {self.env}=/path/to/checkout"
            )
        root = Path(raw).expanduser()
        marker = root / self.marker
        if not marker.is_file():
            raise HarnessError(f"{root}: not a checkout of {self.name} (no {self.marker})")
        text = marker.read_text()
        if self.marker_text not in text or (self.absent_text and self.absent_text in text):
            raise HarnessError(
                f"{root}: {self.marker} is not the one of {self.name}; "
                "is it another of the official repositories?"
            )
        return root

    def _purge(self) -> dict[str, ModuleType]:
        names = [n for n in sys.modules if n.split(".")[0] in self.packages]
        return {n: sys.modules.pop(n) for n in names}

    @contextlib.contextmanager
    def isolated(self, checkout: Path) -> Iterator[None]:
        """The checkout's packages importable and the shims in place while the block runs
        (nothing written beside it); afterwards sys.modules and sys.path as before."""
        shims = self.shims()
        saved, saved_path = self._purge(), list(sys.path)
        saved_shims = {n: sys.modules[n] for n in shims if n in sys.modules}
        sys.path.insert(0, str(checkout))
        sys.modules.update(shims)
        try:
            # the official packages print on import
            with contextlib.redirect_stdout(sys.stderr), read_only_import():
                yield
        finally:
            sys.path[:] = saved_path
            self._purge()
            for name in shims:
                sys.modules.pop(name, None)
            sys.modules.update(saved_shims)
            sys.modules.update(saved)

    def import_module(self, checkout: Path, name: str | None = None) -> ModuleType:
        """Module `name` of the checkout (its declared module by default), imported in
        isolation: the module keeps working, nothing of the checkout stays in sys.modules."""
        with self.isolated(checkout):
            return importlib.import_module(name or self.module)


NUMBA_CACHE = Path(tempfile.gettempdir()) / "harness-official-numba-cache"


@contextlib.contextmanager
def read_only_import() -> Iterator[None]:
    """While a checkout's code imports: no Python bytecode and no numba cache beside it
    (the checkouts are read-only, ../shared/official, and permissions do not stop root).
    numba caches where NUMBA_CACHE_DIR says, a temporary folder unless the user named one."""
    from numba.core import config as numba_config  # numba read the variable at its import

    saved = sys.dont_write_bytecode, numba_config.CACHE_DIR
    sys.dont_write_bytecode = True
    numba_config.CACHE_DIR = os.environ.get("NUMBA_CACHE_DIR") or str(NUMBA_CACHE)
    try:
        yield
    finally:
        sys.dont_write_bytecode, numba_config.CACHE_DIR = saved


def commit_of(checkout: Path) -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=checkout, capture_output=True, text=True,
                              timeout=5, check=True).stdout.strip()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None


class OfficialAdapter:
    """Mixin before a harness method: its recipe, options and pipeline, the model of the
    authors' checkout that `official` declares."""

    official: OfficialCode

    def checkout(self) -> Path:
        return self.official.checkout()

    def provenance(self) -> dict:
        checkout = self.checkout()
        facts = (
            {"official_parameters": self.official.parameters} if self.official.parameters else {}
        )
        return {
            **facts,
            **super().provenance(),
            "official_checkout": str(checkout),
            "official_commit": commit_of(checkout),
        }


NUMPY_DTYPES = tuple(
    type(np.dtype(t)) for t in (np.float64, np.float32, np.int64, np.int32, np.bool_)
)


def load_official_checkpoint(model: nn.Module, path: str | Path) -> None:
    """Load a .pth of the official repositories (weights under `net`, optional `module.`)."""
    path = Path(path)
    # The official trainers may store numpy scalars (best mIoU); these classes are data only.
    multiarray = getattr(np, "_core", None) or np.core  # numpy 2 renamed np.core
    numpy_scalars = (multiarray.multiarray.scalar, np.dtype, *NUMPY_DTYPES)
    checkpoint = safe_torch_load(path, "cpu", "an official checkpoint", numpy_scalars)
    state = checkpoint.get("net", checkpoint.get("model")) if isinstance(checkpoint, dict) else None
    if not isinstance(state, dict):
        raise HarnessError(f"{path}: no weights under 'net' (keys: {sorted(checkpoint)[:8]})")
    state = {k.removeprefix("module."): v for k, v in state.items()}
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        raise HarnessError(
            f"{path}: does not fit the model: missing {_few(missing)}; unexpected {_few(unexpected)}"
        )
    wrong = [k for k in expected if tuple(expected[k].shape) != tuple(state[k].shape)]
    if wrong:
        details = ", ".join(
            f"{k} {tuple(state[k].shape)} vs {tuple(expected[k].shape)}" for k in wrong[:5]
        )
        raise HarnessError(f"{path}: shapes differ: {details}")
    model.load_state_dict(state)


def _few(keys: list[str], limit: int = 6) -> str:
    if not keys:
        return "none"
    return ", ".join(keys[:limit]) + (f" and {len(keys) - limit} more" if len(keys) > limit else "")
