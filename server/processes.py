"""Processes on Linux: a child that ends with the process that started it, and a process's memory as the
kernel counts it."""

from __future__ import annotations

import ctypes
import math
import signal
from pathlib import Path

PR_SET_PDEATHSIG = 1
_LIBC = ctypes.CDLL(None, use_errno=True)  # looked up here: in a forked child only the call runs


def die_with_parent(signum: int = signal.SIGTERM) -> None:
    """Have the kernel send this process `signum` when the thread that started it ends, so a viewer, a
    reference or a campaign process never outlives a service that was killed."""
    _LIBC.prctl(PR_SET_PDEATHSIG, signum)


def memory_mb(field: str, pid: int | str = "self") -> float:
    """A memory figure of /proc/<pid>/status in MB: `VmRSS` (resident now) or `VmHWM` (the peak resident
    set; not getrusage's ru_maxrss, which Linux carries over an exec from the forking parent). NaN when the
    process lacks it (a zombie); OSError when it is gone."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(f"{field}:"):
            return int(line.split()[1]) / 1024.0  # kB
    return math.nan
