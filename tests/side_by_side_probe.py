"""What a side-by-side process (harness/run/side_by_side.py) holds when its first task starts;
a module of its own because it must load no torch."""

import os
import signal
import sys


def at_start() -> tuple[dict[str, str | None], bool, bool, str]:
    from harness.run.side_by_side import PROCESS_ENVIRONMENT

    variables = {k: os.environ.get(k) for k in PROCESS_ENVIRONMENT}
    ignored = signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    return (
        variables,
        "torch" in sys.modules,
        os.getpgrp() == os.getpid(),
        "ignored" if ignored else "heard",
    )
