"""The control lease: many clients may watch, one holds control.

A client is an id the server issued (`register`): an unguessable secret that only its holder knows, with a
public name (`cockpit-3`) that everyone may see; the lease and the command log name clients by their
public name, and only the API layer, which maps a request's secret to its name, lets a request act as one.
The lease is taken by a control command that succeeds while it is free (a refused or failed one takes
nothing), and renewed only by the holder's own control commands and keepalives, never by reads. After
`LEASE_S` of silence it lapses; where that releases the pedal (a run driven by hand), the holder's next
control request is refused once (`LeaseLapsed`), so that a script learns it no longer drives; the one after
takes it again.
"""

from __future__ import annotations

import secrets
import threading
import time
from collections import Counter, OrderedDict
from collections.abc import Callable, Iterator
from contextlib import contextmanager

LEASE_S = 10.0
ANONYMOUS = "anonymous"  # an in-process caller of the session (tests, benchmarks); never a client of the API
MAX_CLIENTS = 10_000  # issued ids kept; the oldest that does not hold the lease is forgotten first


class LeaseHeld(Exception):
    """Another client holds the lease (HTTP 409)."""

    reason = "lease_held"

    def __init__(self, holder: str, expires_in_s: float) -> None:
        super().__init__(f"control is held by client {holder!r} (free in {expires_in_s:.1f} s unless it "
                         "acts again); watch, or ask it to release")
        self.holder = holder


class LeaseLapsed(Exception):
    """The asking client held the lease and was silent too long: the pedal was released (HTTP 409)."""

    reason = "lease_lapsed"

    def __init__(self, client: str, lease_s: float) -> None:
        super().__init__(f"the control lease of client {client!r} lapsed (silent over {lease_s:g} s) and the "
                         "pedal was released; nothing was done: send the command again to take control again")


class ControlLease:
    """The issued clients and who may control the session; thread-safe (the session thread, request
    threads and the event loop use it)."""

    def __init__(self, lease_s: float = LEASE_S, clock: Callable[[], float] = time.monotonic) -> None:
        self.lease_s = lease_s
        self.clock = clock
        self._lock = threading.Lock()
        self._holder: str | None = None
        self._seen = 0.0
        self._lapsed: set[str] = set()
        self._acting: Counter[str] = Counter()  # control requests of each client in flight
        self._clients: OrderedDict[str, str] = OrderedDict()  # secret -> public name
        self._issued = 0

    # --- the clients ------------------------------------------------------------------------------------
    def register(self, label: str = "client") -> tuple[str, str]:
        """A new client: (its secret id, its public name `label-N`)."""
        with self._lock:
            self._issued += 1
            secret, name = secrets.token_urlsafe(24), f"{label}-{self._issued}"
            self._clients[secret] = name
            while len(self._clients) > MAX_CLIENTS:
                oldest = next(s for s, n in self._clients.items() if n != self._holder)
                del self._clients[oldest]
            return secret, name

    def forget(self, secret: str) -> None:
        """A client that is gone (a WebSocket's own); one holding the lease is kept until it lapses."""
        with self._lock:
            if self._clients.get(secret) != self._holder:
                self._clients.pop(secret, None)

    def name_of(self, secret: str) -> str | None:
        """The public name of the client with this secret id, None if this server did not issue it."""
        with self._lock:
            return self._clients.get(secret)

    # --- the lease --------------------------------------------------------------------------------------
    def _expired(self, now: float) -> bool:
        """Silent too long: no sign of life for `lease_s`, and no control request of its own in flight (a
        compare window or a long step may take longer than the lease; its client waits, it is not gone)."""
        return (self._holder is not None and now - self._seen > self.lease_s
                and not self._acting[self._holder])

    @contextmanager
    def acting(self, client: str) -> Iterator[None]:
        """While a control request of `client` is in flight."""
        with self._lock:
            self._acting[client] += 1
        try:
            yield
        finally:
            with self._lock:
                self._acting[client] -= 1
                if not self._acting[client]:
                    del self._acting[client]

    def check(self, client: str) -> None:
        """LeaseHeld if another client holds the lease; LeaseLapsed (once) if the client's own lapsed."""
        with self._lock:
            if client in self._lapsed:
                self._lapsed.discard(client)
                raise LeaseLapsed(client, self.lease_s)
            now = self.clock()
            if self._holder is not None and self._holder != client and not self._expired(now):
                raise LeaseHeld(self._holder, self.lease_s - (now - self._seen))

    def take(self, client: str) -> None:
        """After a control command of `client` succeeded: it holds the lease, renewed from now (unless
        another client took it meanwhile)."""
        with self._lock:
            now = self.clock()
            if self._holder is not None and self._holder != client and not self._expired(now):
                return
            self._holder, self._seen = client, now

    def renew(self, client: str) -> bool:
        """A keepalive of `client`: renews the lease if it holds it (True); raises LeaseLapsed once if its
        lease lapsed; False for a client that does not hold it."""
        with self._lock:
            if client in self._lapsed:
                self._lapsed.discard(client)
                raise LeaseLapsed(client, self.lease_s)
            if client != self._holder or self._expired(self.clock()):
                return False
            self._seen = self.clock()
            return True

    def release(self, client: str) -> bool:
        with self._lock:
            self._lapsed.discard(client)
            if client != self._holder:
                return False
            self._holder = None
            return True

    def expire(self, tell_holder: bool) -> str | None:
        """Drop the lease if its holder has been silent too long; returns that holder (else None). With
        `tell_holder` (the lapse released its pedal), the holder's next control request is refused once."""
        with self._lock:
            if self._expired(self.clock()):
                holder, self._holder = self._holder, None
                if tell_holder:
                    self._lapsed.add(holder)
                return holder
            return None

    def view(self) -> tuple[str | None, float | None]:
        """The holder's public name and the seconds left of its lease (None, None while free)."""
        with self._lock:
            if self._holder is None or self._expired(self.clock()):
                return None, None
            return self._holder, max(self.lease_s - (self.clock() - self._seen), 0.0)
