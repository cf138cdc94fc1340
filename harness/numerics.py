"""Numerics modes: which kernels a CPU run's arithmetic takes, so that a record can be redone
bit for bit on another machine.

`portable` (the default) pins the instruction set that torch's own kernels, oneDNN, MKL,
numba and numpy's ufuncs dispatch to at AVX2, turns MKL's conditional numerical reproducibility on (COMPATIBLE,
the branch MKL keeps bitwise equal on every x86-64 CPU, Intel or not), caps oneDNN at AVX2
and fixes the intra-op thread count: full reductions and the weight gradients' long
products split their sums by thread count (measured: 3 and 8 threads differ from 1 and 2;
docs/performance.md). `native` lets every library take the fastest path of this CPU, a choice
the record and the run-set digest name with the CPU's instruction-set class.

The libraries read these variables once, when they load, so `pin_environment` runs before
torch or numba is imported (the `harness` command's first step); a process that imported torch
earlier runs natively, and its records say so (`in_force`). Child processes inherit the
variables. This module imports neither library at its top for that reason.
"""

from __future__ import annotations

import os
import re
import sys
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from harness.errors import HarnessError

MODE_VARIABLE = "HARNESS_NUMERICS"
PORTABLE, NATIVE = "portable", "native"
MODES = (PORTABLE, NATIVE)

# The thread count of torch's intra-op pool in the portable mode: the cores of this project's
# machines, so it costs nothing there; elsewhere the sums split the same way.
PORTABLE_THREADS = 2

# Haswell's features (the AVX2 class): what numba's LLVM may use. NUMBA_CPU_NAME alone keeps
# the host's features, AVX-512 included.
_HASWELL_FEATURES = (
    "+64bit,+aes,+avx,+avx2,+bmi,+bmi2,+cmov,+cx16,+cx8,+f16c,+fma,+fsgsbase,+fxsr,+lzcnt,"
    "+mmx,+movbe,+pclmul,+popcnt,+rdrnd,+sahf,+sse,+sse2,+sse3,+sse4.1,+sse4.2,+ssse3,+xsave,"
    "+xsaveopt,-avx512f,-avx512bw,-avx512cd,-avx512dq,-avx512vl,-amx-tile"
)


def _numpy_avx512_targets() -> str:
    """numpy's own dispatch targets above AVX2, by the names its version reads (2.4 groups them
    as X86_V4), found without importing numpy (this runs before it loads)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        major, minor = (int(n) for n in version("numpy").split(".")[:2])
    except (PackageNotFoundError, ValueError):
        major, minor = 0, 0
    if (major, minor) >= (2, 4):
        return "X86_V4 AVX512_ICL AVX512_SPR"
    return "AVX512F AVX512CD AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL AVX512_SPR"


PORTABLE_ENVIRONMENT = {
    "ATEN_CPU_CAPABILITY": "avx2",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
    "MKL_CBWR": "COMPATIBLE",
    "MKL_ENABLE_INSTRUCTIONS": "AVX2",
    "MKL_DYNAMIC": "FALSE",  # MKL would otherwise use fewer threads than asked
    "OMP_DYNAMIC": "FALSE",
    "OPENBLAS_CORETYPE": "Haswell",  # numpy's OpenBLAS picks its kernels by CPU too
    # numpy's own ufuncs dispatch too: on an AVX-512 CPU its float32 arctan2 differed from the
    # AVX2 path in 40 % of a real scan's points and arcsin in 2.6 %, which the projections use
    # (tests/test_numerics.py, docs/performance.md).
    "NPY_DISABLE_CPU_FEATURES": _numpy_avx512_targets(),
    "NUMBA_CPU_NAME": "haswell",
    "NUMBA_CPU_FEATURES": _HASWELL_FEATURES,
}
# cuBLAS's deterministic workspace, read when CUDA initialises: a GPU run is deterministic in
# both modes.
CUBLAS = {"CUBLAS_WORKSPACE_CONFIG": ":4096:8"}

# Flags of /proc/cpuinfo whose presence lets a library take another vector width (numbers).
ISA_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512_bf16", "avx512_vnni", "avx_vnni",
             "amx_tile", "amx_bf16")  # fmt: skip


def requested_mode(value: str | None = None) -> str:
    """--numerics, else HARNESS_NUMERICS, else portable; anything else is an error."""
    mode = value if value is not None else os.environ.get(MODE_VARIABLE, "") or PORTABLE
    if mode not in MODES:
        raise HarnessError(f"{MODE_VARIABLE}={mode!r} (or --numerics): expected one of {MODES}")
    return mode


def pin_environment(mode: str | None = None) -> str:
    """Set the mode's variables for this process and its children, before torch and numba
    load. Where either has loaded already (the harness called from a Python session or a
    test), nothing is changed: the libraries would not read the variables, and the process's
    records name the native numerics it really runs with."""
    mode = requested_mode(mode)
    if "torch" in sys.modules or "numba" in sys.modules:
        return mode
    os.environ[MODE_VARIABLE] = mode
    for key, value in CUBLAS.items():
        os.environ.setdefault(key, value)
    if mode == PORTABLE:
        os.environ.update(PORTABLE_ENVIRONMENT)
    return mode


def cpu_flags() -> set[str]:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            for line in info:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def isa_class(flags: set[str] | None = None) -> str:
    """The widest vector class this CPU offers: what a native run's numbers depend on."""
    flags = cpu_flags() if flags is None else flags
    if "amx_tile" in flags:
        return "amx"
    for name, flag in (("avx512", "avx512f"), ("avx2", "avx2"), ("avx", "avx")):
        if flag in flags:
            return name
    return "default"


def _pinned() -> bool:
    """The portable variables are set and the libraries that can say so took them: torch's
    kernels at AVX2, numba's target Haswell (both read their variable once)."""
    import numba
    import torch

    return (
        os.environ.get(MODE_VARIABLE) == PORTABLE
        and all(os.environ.get(k) == v for k, v in PORTABLE_ENVIRONMENT.items())
        and torch.backends.cpu.get_cpu_capability() == "AVX2"
        and numba.config.CPU_NAME == PORTABLE_ENVIRONMENT["NUMBA_CPU_NAME"]
    )


def in_force() -> bool:
    """Whether the portable mode governs this process: pinned, and configure_torch fixed the
    thread count."""
    import torch

    return _pinned() and torch.get_num_threads() == PORTABLE_THREADS


def configure_torch(device_type: str) -> None:
    """The settings torch takes after import: the portable mode's threads and deterministic
    algorithms on a CPU; on CUDA, deterministic algorithms in both modes (a GPU has no
    portable form, only a deterministic one).

    oneDNN stays on, capped at AVX2 by ONEDNN_MAX_CPU_ISA: turning it off made a real
    pandaset_002 step 4.5 times slower (docs/performance.md). Its blocking follows the cache
    sizes of the CPU, which no variable pins; that its results agree across CPUs of other cache
    sizes is not shown (docs/performance.md, "The portable numerics' cost")."""
    import torch

    if _pinned():
        torch.set_num_threads(PORTABLE_THREADS)
    # torch's CPU index_put_(accumulate=True), the backward of every `x[index]` gather, adds
    # floats atomically across threads above its grain size: 2DPASS*'s point gathers then
    # gave other gradients in every process. The deterministic flag takes its serial path.
    if _pinned() or device_type == "cuda":
        torch.use_deterministic_algorithms(True, warn_only=True)
        # The flag also fills every torch.empty with NaN, which only code reading memory it
        # never wrote would notice, and such code is wrong in any mode; the fill cost real
        # 2DPASS* and FRNet steps 3 % (docs/performance.md, "The portable numerics' cost").
        torch.utils.deterministic.fill_uninitialized_memory = False
    if device_type == "cuda":
        torch.backends.cudnn.benchmark = False


# torch's alert (warn_only=True) for an operation without a deterministic implementation.
_ALERT = re.compile(r"^(\S+) does not have a deterministic implementation")


@contextmanager
def nondeterministic_alerts() -> Iterator[list[str]]:
    """The operations torch warned had no deterministic form while the block ran, by name,
    in order of first warning; every other warning goes on to wherever it went before
    (Python forgets which it showed once per place when the block ends: one a repeat shows
    is shown again in the next repeat of the same process)."""
    found: list[str] = []
    with warnings.catch_warnings():  # restores the showwarning and filters set here
        # an alert is recorded whatever the filters say: one a filter ignored would leave
        # the record saying none, one it turned into an error would stop the run
        warnings.filterwarnings("always", message=_ALERT.pattern[1:])
        shown = warnings.showwarning

        def show(message, category, filename, lineno, file=None, line=None):
            alert = _ALERT.match(str(message))
            if alert is None:
                shown(message, category, filename, lineno, file, line)
            elif alert[1] not in found:
                found.append(alert[1])

        warnings.showwarning = show
        yield found


def effective_mode() -> str:
    return PORTABLE if in_force() else NATIVE


def identity(device_type: str) -> dict[str, Any]:
    """What of the numerics enters the run-set digest: the mode in force, and where it is
    native the CPU's instruction-set class (a CUDA run's numbers follow the GPU)."""
    if device_type != "cpu":
        return {}
    mode = effective_mode()
    return {"numerics": mode} if mode == PORTABLE else {"numerics": mode, "isa": isa_class()}


def description(device_type: str, nondeterministic: tuple[str, ...] = ()) -> dict[str, Any]:
    """The numerics of this process for the record's environment."""
    import numba
    import torch

    flags = cpu_flags()
    facts: dict[str, Any] = {
        "mode": effective_mode(),
        "requested": os.environ.get(MODE_VARIABLE, PORTABLE),
        "isa_class": isa_class(flags),
        "isa_flags": sorted(f for f in ISA_FLAGS if f in flags),
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch_threads": torch.get_num_threads(),
        "torch_interop_threads": torch.get_num_interop_threads(),
        "onednn_enabled": bool(torch.backends.mkldnn.enabled),
        "numba_threads": int(numba.config.NUMBA_NUM_THREADS),
        "numba_threading_layer": str(numba.config.THREADING_LAYER),
        "numba_cpu_name": numba.config.CPU_NAME,
        "variables": {
            k: os.environ[k] for k in {**PORTABLE_ENVIRONMENT, **CUBLAS} if k in os.environ
        },
        "deterministic_algorithms": torch.are_deterministic_algorithms_enabled(),
        # torch fills only under the deterministic flag, whatever its setting says
        "fill_uninitialized_memory": torch.are_deterministic_algorithms_enabled()
        and bool(torch.utils.deterministic.fill_uninitialized_memory),
        # Operations without a deterministic form in the run: a sparse library's atomics, and
        # those torch warned about (nondeterministic_alerts).
        "nondeterministic_ops": list(nondeterministic),
    }
    if device_type == "cuda":
        facts["cudnn_deterministic"] = bool(torch.backends.cudnn.deterministic)
        facts["cudnn_benchmark"] = bool(torch.backends.cudnn.benchmark)
    return facts
