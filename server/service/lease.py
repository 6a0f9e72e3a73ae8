"""The control lease: many clients may watch, one holds control.

A client (told apart by its `X-Client-Id`, or its WebSocket connection; without one it is the anonymous
client) takes the lease with its first control request while the lease is free. Control requests from
any other client are refused, naming the holder, until the holder releases it or has been silent for
`LEASE_S`; any request of the holder counts as a sign of life.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

LEASE_S = 10.0
ANONYMOUS = "anonymous"


class LeaseHeld(Exception):
    """Another client holds the lease (HTTP 409)."""

    def __init__(self, holder: str, expires_in_s: float) -> None:
        super().__init__(f"control is held by client {holder!r} (free in {expires_in_s:.1f} s unless it "
                         "acts again); watch, or ask it to release")
        self.holder = holder


class ControlLease:
    """Who may control the session; thread-safe (request threads and the event loop use it)."""

    def __init__(self, lease_s: float = LEASE_S, clock: Callable[[], float] = time.monotonic) -> None:
        self.lease_s = lease_s
        self.clock = clock
        self._lock = threading.Lock()
        self._holder: str | None = None
        self._seen = 0.0

    def _expired(self, now: float) -> bool:
        return self._holder is not None and now - self._seen > self.lease_s

    def acquire(self, client: str) -> None:
        """Take or renew the lease for `client`, or raise LeaseHeld."""
        with self._lock:
            now = self.clock()
            if self._holder is None or self._holder == client or self._expired(now):
                self._holder, self._seen = client, now
                return
            raise LeaseHeld(self._holder, self.lease_s - (now - self._seen))

    def seen(self, client: str) -> None:
        """Any request of the holder keeps the lease alive."""
        with self._lock:
            if client == self._holder:
                self._seen = self.clock()

    def release(self, client: str) -> bool:
        with self._lock:
            if client != self._holder:
                return False
            self._holder = None
            return True

    def expire(self) -> str | None:
        """Drop the lease if its holder has been silent too long; returns that holder (else None)."""
        with self._lock:
            if self._expired(self.clock()):
                holder, self._holder = self._holder, None
                return holder
            return None

    def view(self) -> tuple[str | None, float | None]:
        with self._lock:
            if self._holder is None:
                return None, None
            return self._holder, max(self.lease_s - (self.clock() - self._seen), 0.0)
