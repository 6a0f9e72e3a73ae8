"""What the session publishes after each burst: the newest frame, the event log, and row sinks.

Update apart from publish (Drake): only the session thread writes simulation state; it publishes one
immutable `Frame` per burst (time, every signal's newest value, lamps) and appends events to a bounded
log with sequence numbers. Readers (WebSocket senders, `/api/state`, the viser scene) take the newest
frame when they are ready, so a slow reader loses old frames and never holds the simulation back; they
read events from their own cursor. Row sinks (the Rerun stream) get every recorded row of a burst.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

EVENT_LOG_SIZE = 10_000


@dataclass(frozen=True)
class Event:
    seq: int
    run_id: str
    time_s: float
    kind: str
    name: str
    detail: str = ""

    def as_dict(self) -> dict:
        return {"seq": self.seq, "run_id": self.run_id, "time_s": self.time_s, "kind": self.kind,
                "name": self.name, "detail": self.detail}


@dataclass(frozen=True)
class Frame:
    """The session after a burst (or a command): read-only for everyone but its maker."""

    seq: int
    run_id: str | None
    time_s: float
    step: int
    values: dict[str, float]
    state: dict = field(default_factory=dict)  # everything else /api/state shows (lamps, driver, ...)


class RowSink(Protocol):
    """Gets a run's recorded rows as they are made (called from the session thread: must be quick)."""

    def start_run(self, run_id: str, names: tuple[str, ...], info: dict) -> None: ...

    def rows(self, run_id: str, rows: np.ndarray) -> None: ...

    def event(self, event: Event) -> None: ...

    def end_run(self, run_id: str) -> None: ...


class FrameHub:
    """The newest frame and the event log; thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.frame = Frame(0, None, 0.0, 0, {})
        self._events: deque[Event] = deque(maxlen=EVENT_LOG_SIZE)
        self._seq = 0

    def publish(self, frame: Frame) -> None:
        self.frame = frame  # one reference assignment: readers see the old frame or the new one

    def add_event(self, run_id: str, time_s: float, kind: str, name: str, detail: str = "") -> Event:
        with self._lock:
            self._seq += 1
            event = Event(self._seq, run_id, time_s, kind, name, detail)
            self._events.append(event)
        return event

    def events_after(self, seq: int, limit: int = 500) -> list[Event]:
        """Events with a sequence number above `seq` (oldest first, at most `limit`)."""
        with self._lock:
            if not self._events or self._events[-1].seq <= seq:
                return []
            start = max(0, len(self._events) - (self._events[-1].seq - seq))
            return list(self._events)[start:start + limit]

    @property
    def last_event_seq(self) -> int:
        with self._lock:
            return self._seq
