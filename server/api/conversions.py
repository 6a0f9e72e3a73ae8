"""A run's recording in another format (CSV, Rerun .rrd) or its bus log in another (BLF, ASC), made in a
worker process off the session's way and kept beside the recording.

A conversion of a large recording is seconds to a minute of Python work: in a request handler it held
the GIL against the session thread (overruns in a real-time run) and the event loop (every other request
waited). Here it runs in one worker process at reduced priority, one conversion at a time; a request for
a file already being made waits for that conversion and gets its result, and a file made once is served
from where it was put. The worker starts with the first conversion and ends with the service.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

from server.processes import die_with_parent

WORKER_NICE = 10  # below the session (which keeps its real-time pacing) and the reference processes' level


def _worker_setup() -> None:
    """The worker ends with the service however that ends, yields the cores to it, and imports what a
    conversion needs now (numba with server.sim, asammdf: seconds) rather than at the first download."""
    die_with_parent()
    os.nice(WORKER_NICE)
    import asammdf  # noqa: F401

    import server.sim.scenarios.recorder  # noqa: F401


def _ready() -> None:
    """A task that only starts the worker."""


def make_csv(mf4: Path) -> Path:
    """The MDF4 recording as `recording.csv` beside it (with its units-and-events sidecar)."""
    import numpy as np

    from server.sim.scenarios.recorder import RecordingStream
    from server.sim.scenarios.recording import read_recording

    target = mf4.with_suffix(".csv")
    source = read_recording(mf4)
    stream = RecordingStream(target, ["time_s", *source.signals], source.units)
    stream.write(np.column_stack([source.time_s, *source.signals.values()]))
    stream.add_events(source.events)
    return stream.close()


def make_bus_log(mf4: Path, target: Path) -> Path:
    """A run's MDF4 bus log (`can.mf4`) in python-can's format of `target`'s suffix (.blf, .asc) beside it."""
    from server.sim.scenarios.can_log import CanLog, read_can_log

    log = CanLog(target)
    try:
        log.write(read_can_log(mf4))
        return log.close()
    except BaseException:
        log.abort()
        raise


def make_rrd(run_id: str, mf4: Path) -> Path:
    """The MDF4 recording as `recording.rrd` beside it (signals, events, the blueprint)."""
    from server.viz.recorded import recording_rrd

    return recording_rrd(run_id, mf4)


class Conversions:
    """The worker and the conversions in flight, by target file (see the module docstring). The worker
    dies with the thread that started it (`die_with_parent`): an app's event loop, so one per app."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pool: ProcessPoolExecutor | None = None
        self._running: dict[Path, Future] = {}
        self.made = 0  # conversions started: a file served from the cache or an awaited one counts none

    def warm(self) -> None:
        """Start the worker now, so the first download waits for its conversion alone."""
        with self._lock:
            self._worker().submit(_ready)

    def csv(self, mf4: Path) -> Future:
        return self._get(mf4.with_suffix(".csv"), make_csv, mf4)

    def bus_log(self, mf4: Path, suffix: str) -> Future:
        target = mf4.with_suffix(suffix)
        return self._get(target, make_bus_log, mf4, target)

    def rrd(self, run_id: str, mf4: Path) -> Future:
        return self._get(mf4.with_suffix(".rrd"), make_rrd, run_id, mf4)

    def _get(self, target: Path, make, *args) -> Future:
        with self._lock:
            running = self._running.get(target)
            if running is not None:
                return running
            if target.exists():
                done: Future = Future()
                done.set_result(target)
                return done
            try:
                future = self._worker().submit(make, *args)
            except BrokenProcessPool:  # the worker died (killed, out of memory): a new one
                self._pool = None
                future = self._worker().submit(make, *args)
            self.made += 1
            self._running[target] = future
        future.add_done_callback(lambda _: self._done(target))
        return future

    def _worker(self) -> ProcessPoolExecutor:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                             initializer=_worker_setup)
        return self._pool

    def _done(self, target: Path) -> None:
        with self._lock:
            self._running.pop(target, None)
