"""The live Rerun stream: a row sink of the session that sends every run to Rerun as it goes, with its
variable-step reference beside it.

The session thread only puts what it hands over (a run's start, its rows, its events, its end) on a
queue; the stream's own thread takes them off, gathers rows, and every BATCH_S of wall time sends the
run's new samples, one column batch per view (a viewer takes a few large chunks a second, not one per
signal and tenth of a second; a live viewer gets each view's min-max envelope, a saved file every row), so
streaming never holds the simulation back. Events are text logs and markers at their instants. A run
that starts from a profile or a VECTO cycle (not a branch) gets its live reference: a
`reference_process.ReferenceProcess` that follows the run's horizon (sent with every batch) and whose
chunks the stream gathers and logs under /reference and /error every REFERENCE_BATCH_S (it runs behind
the run anyway); the recording stays open after the run's end until the reference has caught up (or
failed, or was stopped because a newer run started its own: one live reference at a time, so the two
cores stay the session's). Compare windows run the
same way, for the API, and log under /compare.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from server.service.frames import Event
from server.service.window import WindowChunk, start_of_run
from server.sim.reference.plant import CLOSED_LOOP_RTOL
from server.viz.reference_process import ReferenceProcess, WindowJob
from server.viz.run_recording import RerunTarget, RunRecording

log = logging.getLogger("hilbench.rerun")

BATCH_S = 0.5
REFERENCE_BATCH_S = 1.0
LIVE_SOURCES = ("profile:", "cycle:")


@dataclass
class StreamedRun:
    """What the stream keeps of a run it records."""

    recording: RunRecording
    step_s: float
    pending: list[np.ndarray] = field(default_factory=list)
    last_step: int = 0
    ended: bool = False
    reference: ReferenceProcess | None = None
    compare: ReferenceProcess | None = None
    on_compare: Callable[[str, object], None] | None = None
    reference_chunks: list[WindowChunk] = field(default_factory=list)  # gathered since the last send
    reference_sent_s: float = 0.0  # time.monotonic() of the last send


class RerunStream:
    """The session's Rerun sink (see the module docstring); `close()` ends it."""

    def __init__(self, target: RerunTarget, live_reference: bool = True, rtol: float = CLOSED_LOOP_RTOL,
                 batch_s: float = BATCH_S) -> None:
        self.target = target
        self.live_reference = live_reference
        self.rtol = rtol
        self.batch_s = batch_s
        self.batches = 0
        self.send_s = 0.0  # wall time of the stream thread spent sending
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._runs: dict[str, StreamedRun] = {}
        self._thread = threading.Thread(target=self._serve, name="hilbench-rerun", daemon=True)
        self._thread.start()

    # --- the session's RowSink (session thread: queue and return) ----------------------------------------
    def start_run(self, run_id: str, names: tuple[str, ...], info: dict) -> None:
        self._put(("start", run_id, names, info))

    def rows(self, run_id: str, rows: np.ndarray) -> None:
        self._put(("rows", run_id, rows))

    def event(self, event: Event) -> None:
        self._put(("event", event.run_id, event))

    def end_run(self, run_id: str) -> None:
        self._put(("end", run_id))

    # --- from any thread ----------------------------------------------------------------------------------
    def compare(self, run_id: str, names: tuple[str, ...], step_s: float, process: ReferenceProcess,
                on_message: Callable[[str, object], None]) -> None:
        """Log a compare window's process under /compare of the run's recording (opened again if it is
        closed); `on_message(kind, value)` gets its figures or failure (called from the stream thread)."""
        self._put(("compare", run_id, names, step_s, process, on_message))

    def wait_idle(self, timeout_s: float) -> bool:
        """Until every ended run's recording is closed (its reference done); False on timeout."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            answer: queue.SimpleQueue = queue.SimpleQueue()
            self._put(("ping", answer))
            try:
                if answer.get(timeout=max(deadline - time.monotonic(), 0.0)):
                    return True
            except queue.Empty:
                return False
            time.sleep(0.05)
        return False

    def close(self) -> None:
        """Stop every reference process, close every recording, end the thread."""
        self._put(("close",))
        self._thread.join(30.0)

    def _put(self, item: tuple) -> None:
        self._queue.put(item)

    # --- the stream thread --------------------------------------------------------------------------------
    def _serve(self) -> None:
        """Every batch_s: take everything queued meanwhile, then send the batch. Waking once a batch (not
        once a burst) keeps the thread off the interpreter while the session thread needs it."""
        next_batch = time.monotonic() + self.batch_s
        while True:
            time.sleep(max(next_batch - time.monotonic(), 0.0))
            next_batch += self.batch_s
            if next_batch < time.monotonic():  # a long stall: count from now
                next_batch = time.monotonic() + self.batch_s
            closing = False
            while not closing:
                try:
                    item = self._queue.get_nowait()
                except queue.Empty:
                    break
                closing = item[0] == "close"
                self._guarded(self._take, item, item[0])
            self._guarded(self._batch, None, "batch")
            if closing:
                break
        for run_id in list(self._runs):
            self._close(run_id, "the service stopped")

    def _guarded(self, step, item, what: str) -> None:
        try:
            step() if item is None else step(item)
        except Exception:  # a viewer gone or a bad message must not end the stream of later runs
            log.exception("rerun stream: %s failed", what)

    def _take(self, item: tuple) -> None:
        kind = item[0]
        if kind == "close":
            return
        if kind == "ping":
            item[1].put(not any(r.ended or r.compare for r in self._runs.values()))
            return
        if kind == "start":
            self._start(*item[1:])
            return
        if kind == "compare" and item[1] not in self._runs:
            _, run_id, names, step_s, _, _ = item
            file_name = f"{run_id}.compare-{time.strftime('%Y%m%d-%H%M%S')}.rrd"
            self._runs[run_id] = StreamedRun(self._recording(run_id, names, file_name), step_s, ended=True)
        run = self._runs.get(item[1])
        if run is None:
            return
        if kind == "rows":
            run.pending.append(item[2])
        elif kind == "event":
            run.recording.event(item[2])
        elif kind == "end":
            self._flush(run)
            run.ended = True
            if run.reference is not None:
                run.reference.end(run.last_step)
        elif kind == "compare":
            _, run_id, names, step_s, process, on_message = item
            if run.compare is not None:
                run.compare.stop()
            run.compare, run.on_compare = process, on_message

    def _recording(self, run_id: str, names: tuple[str, ...], file_name: str | None = None) -> RunRecording:
        """A run's recording: live (the following blueprint, decimated) when it goes to a viewer's server."""
        return RunRecording(run_id, names, self.target, file_name, live=self.target.grpc_url is not None)

    def _start(self, run_id: str, names: tuple[str, ...], info: dict) -> None:
        spec = info["spec"]
        run = StreamedRun(self._recording(run_id, names), spec["step_us"] * 1e-6)
        self._runs[run_id] = run
        live = (self.live_reference and info["parent_run"] is None
                and info["source"].startswith(LIVE_SOURCES))
        if not live:
            return
        for other_id, other in list(self._runs.items()):
            if other.reference is not None and not other.reference.done:
                other.reference.stop()
                other.recording.status(other.last_step * other.step_s,
                                       "reference stopped: a newer run started its own")
                other.reference = None
                if other.ended:
                    self._close(other_id, "")
        job = WindowJob(start_of_run(run_id, spec), self.rtol, commands_path=info["commands"])
        run.reference = ReferenceProcess(job)
        run.recording.status(0.0, "reference starting (the variable-step reference runs slower than real "
                                  "time; it follows the run)")

    def _flush(self, run: StreamedRun) -> None:
        if not run.pending:
            return
        rows = np.concatenate(run.pending) if len(run.pending) > 1 else run.pending[0]
        run.pending = []
        start = time.perf_counter()
        run.recording.rows(rows)
        self.send_s += time.perf_counter() - start
        self.batches += 1
        run.last_step = int(round(rows[-1, 0] / run.step_s))
        if run.reference is not None and not run.ended:
            run.reference.horizon(run.last_step)

    def _batch(self) -> None:
        for run_id, run in list(self._runs.items()):
            self._flush(run)
            if run.reference is not None:
                self._reference_messages(run, run.reference, compare=False)
                if run.reference.done:  # caught up, or failed: its figures or why are logged
                    run.reference.stop()
                    run.reference = None
            if run.compare is not None:
                self._reference_messages(run, run.compare, compare=True)
            if run.ended and run.reference is None and run.compare is None:
                self._close(run_id, "")

    def _reference_messages(self, run: StreamedRun, process: ReferenceProcess, compare: bool) -> None:
        for kind, value in process.messages():
            if kind == "chunk":
                if compare:
                    run.recording.window_chunk(value, compare)
                else:
                    run.reference_chunks.append(value)
                continue
            if not compare:
                self._send_reference(run)
            if kind == "figures":
                run.recording.figures(value, compare)
                if not compare:
                    run.recording.status(value["end_s"], f"reference done at {value['end_s']:.2f} s")
            else:
                where = run.last_step * run.step_s
                run.recording.status(where, f"reference failed: {value}")
                log.warning("run %s: %s failed: %s", run.recording.run_id,
                            "compare window" if compare else "live reference", value)
            if compare and kind in ("figures", "failed") and run.on_compare is not None:
                run.on_compare(kind, value)
                run.on_compare = None
        if not compare and time.monotonic() - run.reference_sent_s >= REFERENCE_BATCH_S:
            self._send_reference(run)
        if compare and process.done:
            if run.on_compare is not None:
                run.on_compare("failed", "the compare window's process stopped")
            process.stop()
            run.compare, run.on_compare = None, None

    def _send_reference(self, run: StreamedRun) -> None:
        """The live reference's chunks gathered since the last send, as one, and where it has got."""
        run.reference_sent_s = time.monotonic()
        if not run.reference_chunks:
            return
        chunk = joined(run.reference_chunks)
        run.reference_chunks = []
        run.recording.window_chunk(chunk, compare=False)
        at_s = chunk.step * run.step_s
        behind = run.last_step * run.step_s - at_s
        run.recording.status(at_s, f"reference at {at_s:.2f} s, {behind:.2f} s behind the run")

    def _close(self, run_id: str, why: str) -> None:
        run = self._runs.pop(run_id)
        for process in (run.reference, run.compare):
            if process is not None and not process.done:
                process.stop()
                if why:
                    run.recording.status(run.last_step * run.step_s, f"reference stopped: {why}")
        if run.on_compare is not None:
            run.on_compare("failed", f"the compare window stopped: {why or 'its run was closed'}")
        self._flush(run)
        self._send_reference(run)
        run.recording.close()


def joined(chunks: list[WindowChunk]) -> WindowChunk:
    """Consecutive chunks of one window as one (the last one's step and failure)."""
    if len(chunks) == 1:
        return chunks[0]
    last = chunks[-1]
    return WindowChunk(last.names, np.concatenate([c.twin for c in chunks]),
                       np.concatenate([c.reference for c in chunks]),
                       np.concatenate([c.cycle_end_s for c in chunks]),
                       np.concatenate([c.cycle_mean_reference_nm for c in chunks]),
                       np.concatenate([c.cycle_mean_twin_nm for c in chunks]), last.step, last.failure)
