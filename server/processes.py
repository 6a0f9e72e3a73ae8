"""What the service's child processes share: they end with the process that started them (Linux)."""

from __future__ import annotations

import ctypes
import signal

PR_SET_PDEATHSIG = 1
_LIBC = ctypes.CDLL(None, use_errno=True)  # looked up here: in a forked child only the call runs


def die_with_parent(signum: int = signal.SIGTERM) -> None:
    """Have the kernel send this process `signum` when the thread that started it ends, so a viewer, a
    reference or a campaign process never outlives a service that was killed."""
    _LIBC.prctl(PR_SET_PDEATHSIG, signum)
