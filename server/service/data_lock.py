"""One service per data folder: an exclusive `flock` on `serve.lock` in it, holding the holder's pid.

Two servers on one folder would each take the other's live run for a dead server's (the registry says
`running`) and finish its spool under it. The lock is the kernel's, so it goes with the process however
that ends (SIGKILL included) and a stale pid in the file never blocks a start. Readers of the registry
(`hilbench replay`, `compare`, `rerun`) take no lock: SQLite's own locking keeps their reads whole.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

from server.errors import UserInputError

LOCK_FILE = "serve.lock"


class DataFolderBusy(UserInputError):
    """Another process holds the data folder's lock."""


class DataFolderLock:
    """The data folder's lock, taken on construction (or DataFolderBusy naming the holder's pid) and held
    until `release`."""

    def __init__(self, folder: Path) -> None:
        self.path = folder / LOCK_FILE
        self._fd: int | None = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(self._fd, 32, 0).decode("ascii", "replace").strip() or "unknown"
            os.close(self._fd)
            self._fd = None
            raise DataFolderBusy(f"data folder {folder} is in use by another hilbench server (pid {holder}); "
                                 "stop it or set HILBENCH_DATA_DIR to another folder") from None
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, f"{os.getpid()}\n".encode("ascii"), 0)

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor drops the lock
            self._fd = None

    def __del__(self) -> None:
        self.release()
