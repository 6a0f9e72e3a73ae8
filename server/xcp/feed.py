"""The session's side of the XCP slave: a row listener the session calls after each burst, in its own
thread, with the run and the burst's rows (every 10 ms task). It keeps what the XCP thread reads (the run's
description and memory map, the newest row; while a master is connected the parameters' and tables' present
values) as whole-object assignments, hands the rows to DAQ through a bounded queue (a
full queue drops them, counted, never waits), and records the calibration-page events the XCP thread asks
for."""

from __future__ import annotations

import logging
import queue
from collections import deque
from dataclasses import dataclass

import numpy as np

from server.sim.loop import tuning
from server.xcp.description import EcuDescription, describe
from server.xcp.memory import MemoryMap

log = logging.getLogger("hilbench.xcp")

QUEUE_BATCHES = 512  # bursts waiting for the DAQ sender (a burst is one task in real time)


@dataclass(frozen=True)
class RunView:
    """A run as XCP sees it: its id (None: no run yet, the default truck), description and memory map."""

    run_id: str | None
    description: EcuDescription
    memory: MemoryMap
    task_s: float = 0.01


class RowFeed:
    """See the module docstring. Call it only from the session thread; read its attributes anywhere."""

    def __init__(self) -> None:
        self.view: RunView | None = None
        self.latest_row: np.ndarray | None = None
        self.params: dict[str, float | list] | None = None  # None: no copy since a master attached
        self.params_copies = 0  # how many copies of the parameters were taken, counting `params`
        self.attached = False  # a master is connected: keep the parameters' values too
        self.daq_active = False
        self.batches: queue.Queue = queue.Queue(maxsize=QUEUE_BATCHES)
        self.dropped_rows = 0
        self.failures = 0
        self._events: deque[tuple[str, float | None, str, str, str]] = deque()

    def __call__(self, run, rows: np.ndarray) -> None:
        try:
            self._take(run, rows)
        except Exception:  # the session must never fail for its XCP reader
            self.failures += 1
            log.exception("XCP row feed failed")

    def _take(self, run, rows: np.ndarray) -> None:
        if self.view is None or self.view.run_id != run.id:
            description = describe(run.loop)
            self.view = RunView(run.id, description, MemoryMap(description), run.task_s)
        self.latest_row = rows[-1].copy()
        if self.attached:
            self.params = tuning.current_values(run.loop)
            self.params_copies += 1
        while self._events:
            run_id, time_s, kind, name, detail = self._events.popleft()
            if run_id == run.id:
                run.event(run.loop.time_s if time_s is None else time_s, kind, name, detail)
        if self.daq_active:
            try:
                self.batches.put_nowait((run.id, rows.copy()))
            except queue.Full:
                if not self.dropped_rows:
                    log.warning("XCP DAQ falls behind the session: rows dropped (counted in dropped_rows)")
                self.dropped_rows += rows.shape[0]

    def record_event(self, run_id: str, time_s: float | None, kind: str, name: str, detail: str) -> None:
        """An event for the run's recording and the frame hub, added at the session's next burst (at
        `time_s`, or at that burst's end)."""
        self._events.append((run_id, time_s, kind, name, detail))
