"""The live session: one thread owns the closed loop; everything else posts commands to it.

Requests never touch simulation state. They post a command (a name and a body checked by the models)
to the session's queue and wait on a future; the session applies commands between bursts, that is at
ECU task boundaries, and stamps each with the simulated instant it took effect. Commands that change
the trace go into the run's log, so the same commands at the same instants give the same run bit for
bit (`hilbench replay`). After each burst the session publishes a frame (`frames.FrameHub`).

At start-up the session compiles (or loads) the kernels before it serves a command, so a start waits
for them rather than failing; `status` says `compiling` meanwhile, with progress.
"""

from __future__ import annotations

import copy
import gc
import logging
import math
import queue
import shutil
import sqlite3
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field, replace
from pathlib import Path

from server.errors import UserInputError
from server.service.data_lock import DataFolderLock
from server.service.errors import Conflict
from server.service.frames import Frame, FrameHub, RowSink
from server.service.lease import ANONYMOUS, LEASE_S, ControlLease, LeaseHeld, LeaseLapsed
from server.service.live_run import LiveRun, PersonControls
from server.service.models import (
    ControlsUpdate,
    FaultRequest,
    ModeRequest,
    ParamsPatch,
    StartRequest,
    StepRequest,
)
from server.service.pacing import Pacer
from server.service.recovery import finish_kept_spool, folder_bytes
from server.service.registry import RunRegistry, new_run_id
from server.service.specs import NotFound, build_run
from server.sim import warmup
from server.sim.ecu import fmr
from server.sim.loop import tuning
from server.sim.loop.closed_loop import ClosedLoop, ClosedLoopSnapshot, loop_signal_names
from server.sim.scenarios.vehicle_bus import open_vehicle_bus
from server.sim.trucks.presets import DEFAULT_TRUCK, load_truck

log = logging.getLogger("hilbench.session")

AUTO_SNAPSHOT_S = 5.0  # a snapshot into the ring every this much simulated time (compare windows)
AUTO_SNAPSHOTS = 64
USER_SNAPSHOTS = 200  # the oldest is dropped beyond this
MAX_BRANCHES = 100  # restores (each a new run) after one start or reset
MAX_RUN_S = 4 * 3600.0  # simulated seconds a run may last (`hilbench serve --max-run-h`)
MAX_DISK_BYTES = 20 * 10**9  # recordings and spools under runs/ (`hilbench serve --max-disk-gb`)
STORAGE_ERRORS = (OSError, sqlite3.Error)  # a data folder that cannot be written: full, gone, read-only
GIL_SWITCH_S = 0.0005
PUBLISH_EVERY_S = 0.004  # frames at most this often in wall time (the fastest client asks 200 Hz)
IDLE_POLL_S = 0.2
DEFAULT_CYLINDERS = 8  # the preset truck's


@dataclass
class StoredSnapshot:
    """A snapshot of the whole session state at a task boundary."""

    id: str
    run_id: str
    spec: dict
    truck: str
    time_s: float
    step: int
    label: str
    loop: ClosedLoopSnapshot
    params: dict[str, float | list]  # tuning.current_values: the parameters and the tables
    person: PersonControls
    faults: dict
    fault_count: int
    tracker: object
    dtcs_seen: list
    row: object  # the run's recorded row at that instant: a branch's first row


class StorageFailure(Conflict):
    """A command that needed the data folder, which could not be written (HTTP 409 with the reason)."""


@dataclass
class CompileState:
    done: int = 0
    total: int = 1
    current: str = ""
    started: float = field(default_factory=time.monotonic)
    seconds: float = 0.0


class Session:
    """See the module docstring. Thread-safe entry points: `start`, `shutdown`, `submit`, `call` and the
    read-only attributes `status`, `hub`, `lease`, `pacer`, `compile`."""

    def __init__(self, data_dir: Path, sinks: tuple[RowSink, ...] = (),
                 warm_up: Callable[[Callable[[int, int, str], None]], object] | None = None,
                 lease_s: float = LEASE_S, max_run_s: float = MAX_RUN_S,
                 max_disk_bytes: int = MAX_DISK_BYTES, ecu: dict | None = None) -> None:
        data_dir.mkdir(parents=True, exist_ok=True)
        self.folder_lock = DataFolderLock(data_dir)  # one service per data folder (DataFolderBusy)
        self.registry = RunRegistry(data_dir)
        self.default_ecu = ecu  # the FMR of a start request that names none (hilbench serve --ecu ...)
        self.max_run_s = max_run_s
        self.max_disk_bytes = max_disk_bytes
        self.hub = FrameHub()
        self.lease = ControlLease(lease_s)
        self.sinks = sinks
        self.pacer = Pacer(task_s=0.01)
        self.compile = CompileState()
        self.status = "compiling"
        self.mode: str | None = None
        self.run: LiveRun | None = None
        self.snapshots: dict[str, StoredSnapshot] = {}
        self.ring: deque[StoredSnapshot] = deque(maxlen=AUTO_SNAPSHOTS)
        self.error: str | None = None  # the session thread died: why
        self.storage_error: str | None = None  # the data folder failed a write: why (until a run starts)
        self._unwritten_rows: dict[str, dict] = {}  # registry updates a failing data folder refused
        self._stored_bytes = 0  # recordings and spools under runs/ when the live run began
        self._branches = 0
        self.signal_names = loop_signal_names(DEFAULT_CYLINDERS)  # until a run says otherwise
        self.viewers: dict[str, str | None] = {}  # name -> URL of a viewer running beside the service
        self.row_listeners: list[Callable] = []  # (run, rows) after every burst, in this thread: be quick
        self._warm_up = warm_up or default_warm_up
        self._queue: queue.Queue = queue.Queue()
        self._stopping = threading.Event()
        self._snapshot_count = 0
        self._last_publish = 0.0
        self._next_auto_snapshot_s = 0.0
        self._resume_mode = "realtime"
        self._thread = threading.Thread(target=self._main, name="hilbench-session", daemon=True)

    # --- from any thread ----------------------------------------------------------------------------
    def start(self) -> None:
        self.recover_interrupted()
        self._thread.start()

    def shutdown(self, timeout_s: float = 60.0) -> None:
        """Finish the running run's recording, stop the thread and give the data folder up."""
        if self._thread.is_alive():
            self._stopping.set()
            self._queue.put(None)
            self._thread.join(timeout_s)
        self.folder_lock.release()

    @property
    def problem(self) -> str | None:
        """What keeps the session from recording (a data folder that failed a write) or from running at
        all; None when it is well."""
        return self.error or self.storage_error

    def submit(self, command: str, body: dict | None = None, client: str = ANONYMOUS,
               control: bool = True) -> Future:
        """Post a command; a control command needs the lease free or the client's own (LeaseHeld otherwise),
        and takes it once it has succeeded. The future's result is the command's, or its exception
        (UserInputError, NotFound, Conflict, LeaseHeld)."""
        if control:
            self.lease.check(client)
        future: Future = Future()
        if self._stopping.is_set() or self.error:
            future.set_exception(Conflict(self.error or "the session is shutting down"))
            return future
        self._queue.put((command, body or {}, client, control, future))
        return future

    def call(self, command: str, body: dict | None = None, client: str = ANONYMOUS, control: bool = True,
             timeout_s: float | None = None):
        return self.submit(command, body, client, control).result(timeout_s)

    def recover_interrupted(self) -> list[str]:
        """Runs a killed server left `running`: finish their spools into recordings with the duration and
        the figures the recording gives, mark `interrupted`."""
        recovered = []
        for row in self.registry.with_status("running"):
            try:
                fields = finish_kept_spool(self.registry, row)
            except STORAGE_ERRORS as exc:  # no room for the recording: the spool waits for the next start
                self._note_storage_error(exc)
                fields = {}
            self._write_row(row.id, status="interrupted", **fields)
            recovered.append(row.id)
        return recovered

    def _retry_unfinished(self) -> None:
        """Once the data folder takes writes again: the registry updates it refused, then the spools a
        failing data folder left, finished into their recordings as far as there is room (their status
        stays `error` or `interrupted`)."""
        for run_id, fields in list(self._unwritten_rows.items()):
            self.registry.update(run_id, **fields)
            del self._unwritten_rows[run_id]
        for row in (*self.registry.with_status("error"), *self.registry.with_status("interrupted")):
            if row.recording is not None or not (self.registry.run_dir(row.id) / "spool").is_dir():
                continue
            try:
                fields = finish_kept_spool(self.registry, row, summary=row.status == "interrupted")
            except STORAGE_ERRORS as exc:
                log.warning("run %s: spool kept, its recording does not fit yet: %s", row.id, exc)
                continue
            self.registry.update(row.id, **fields)

    # --- the thread -----------------------------------------------------------------------------------
    def _main(self) -> None:
        try:
            self._compile()
            gc.collect()
            gc.freeze()  # what start-up made lives on; the full collections skip it (pauses of tens of ms)
            # a thread waiting for the GIL asks for it after this long: the session, back from each compiled
            # call, waits at most this for the event loop's frames and requests (Python's default is 5 ms)
            sys.setswitchinterval(GIL_SWITCH_S)
            self.status = "idle"
            self._publish(force=True)
            while not self._stopping.is_set():
                self._serve_commands()
                try:
                    self._expire_lease()
                    if self.run is not None and self.mode in ("realtime", "fast"):
                        self._burst()
                except STORAGE_ERRORS as exc:
                    self._storage_failed(exc)
        except BaseException as exc:  # the session must say why it died, not hang its clients
            self.error = f"session stopped: {exc!r}"
            log.error("session thread failed\n%s", traceback.format_exc())
        finally:
            if self.run is not None:
                self._end_run("finished")
            self._fail_pending()

    def _compile(self) -> None:
        def progress(done: int, total: int, name: str) -> None:
            self.compile.done, self.compile.total, self.compile.current = done, total, name
            self.compile.seconds = time.monotonic() - self.compile.started

        self._warm_up(progress)
        self.compile.seconds = time.monotonic() - self.compile.started
        self.compile.done = self.compile.total

    def _fail_pending(self) -> None:
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return
            if item is not None:
                item[-1].set_exception(Conflict(self.error or "the session has stopped"))

    def _serve_commands(self) -> None:
        """Apply every queued command; wait for one when nothing is due."""
        timeout = IDLE_POLL_S
        if self.run is not None and self.mode in ("realtime", "fast"):
            tasks, wait_s = self.pacer.due_tasks(self.run.loop.time_s)
            timeout = 0.0 if tasks else min(wait_s, IDLE_POLL_S)
        while True:
            try:
                item = self._queue.get(timeout=timeout) if timeout > 0 else self._queue.get_nowait()
            except queue.Empty:
                return
            if item is None:
                return
            command, body, client, control, future = item
            try:
                if control:  # again here: another client's command may have taken the lease meanwhile
                    self.lease.check(client)
                result = self._apply(command, body, client)
                if control:
                    self.lease.take(client)
            except STORAGE_ERRORS as exc:
                self._storage_failed(exc)
                future.set_exception(StorageFailure(self.storage_error))
            except (UserInputError, Conflict, LeaseHeld, LeaseLapsed) as exc:
                future.set_exception(exc)
            except Exception as exc:  # a bug in one command must not kill the session
                log.error("command %s failed\n%s", command, traceback.format_exc())
                future.set_exception(exc)
            else:
                self._publish(force=True)  # before the answer: a read right after it sees the effect
                future.set_result(result)
            timeout = 0.0

    def _burst(self) -> None:
        run = self.run
        loop = run.loop
        tasks, _ = self.pacer.due_tasks(loop.time_s)
        if tasks == 0:
            return
        remaining = self._remaining_tasks()
        if remaining is not None:
            tasks = min(tasks, remaining)
        done, message = run.advance(tasks)
        self.pacer.burst_done(loop.time_s)
        if loop.time_s >= self._next_auto_snapshot_s and loop.remote is None:  # an FMR elsewhere: none
            self.ring.append(self._snapshot("", auto=True))
            self._next_auto_snapshot_s = loop.time_s + AUTO_SNAPSHOT_S
        limit = self._limit_reached()
        if message != "ok":
            run.event(loop.time_s, "run", "failed", message)
            self._end_run("failed")
        elif limit is not None:
            run.event(loop.time_s, "run", "limit", limit)
            self._end_run("finished", stopped=limit)
        elif self._run_is_over():
            self._end_run("finished")
        self._publish(force=self.run is None)

    def _run_s(self) -> float:
        """Simulated seconds since the live run began (a branch's since its snapshot)."""
        return self.run.loop.time_s - self.run.started_step * self.run.loop.step_s

    def _tasks_to_limit(self) -> int:
        """ECU tasks the live run has left before the run length limit."""
        return max(int(round((self.max_run_s - self._run_s()) / self.run.task_s)), 0)

    def _remaining_tasks(self) -> int:
        """ECU tasks the live run has left: to the limit, or to the profile's duration when it has one."""
        run = self.run
        tasks = self._tasks_to_limit()
        if run.setup.duration_s is not None and not run.loop.driver.taken_over:
            tasks = min(tasks, max(int(round((run.setup.duration_s - run.loop.time_s) / run.task_s)), 0))
        return tasks

    def _run_is_over(self) -> bool:
        run = self.run
        if run.setup.duration_s is None or run.loop.driver.taken_over:
            return False
        ends_with_cycle = run.setup.profile is not None and run.setup.profile.duration_s is None
        finished = ends_with_cycle and run.loop.driver.phase_name == "finished"
        return finished or self._remaining_tasks() == 0

    def _limit_reached(self) -> str | None:
        """Why the live run must stop here by the service's limits (README, "Limits"), or None."""
        if self._run_s() >= self.max_run_s - self.run.task_s / 2:
            return f"stopped at the run length limit of {self.max_run_s:g} s simulated"
        used = self._stored_bytes + self.run.spool_bytes
        if used >= self.max_disk_bytes:
            return (f"stopped at the disk limit: the data folder's recordings use {used / 1e9:.3g} GB of "
                    f"{self.max_disk_bytes / 1e9:.3g} GB; delete runs (DELETE /api/runs/{{id}})")
        return None

    def _expire_lease(self) -> None:
        driven = self.run is not None and self.run.loop.driver.is_manual
        holder = self.lease.expire(tell_holder=driven)
        if holder is not None and driven:
            # the holder went silent: the pedal is released (and logged, so replay does the same)
            body = {"pedal": 0.0, "retarder": 0.0}
            self.run.apply("controls", body)
            self.run.log_command("server", "controls", body)
            self.run.event(self.run.loop.time_s, "lease", "expired", f"holder {holder}")
            self._publish(force=True)  # a paused run publishes no burst: the state shows the release now

    # --- commands -----------------------------------------------------------------------------------
    def _apply(self, command: str, body: dict, client: str):
        handler = getattr(self, f"_cmd_{command}", None)
        if handler is None:
            raise UserInputError(f"unknown command {command!r}")
        return handler(body, client)

    def _need_run(self) -> LiveRun:
        if self.run is None:
            raise Conflict("no run is active: POST /api/sim/start first")
        return self.run

    def _stamp(self, result: dict | None = None) -> dict:
        run = self.run
        return {"run_id": run.id if run else None, "time_s": run.loop.time_s if run else 0.0,
                "step": run.loop.plant.step_count if run else 0, "result": result or {}}

    def _cmd_start(self, body: dict, client: str) -> dict:
        defaults = {"ecu": self.default_ecu} if self.default_ecu else {}
        spec = StartRequest.model_validate({**defaults, **body}).model_dump()
        setup = build_run(spec)  # a bad spec fails here and leaves the present run as it is
        bus = open_run_bus(spec)  # as does a vehicle bus that does not open
        if self.run is not None:
            self._end_run("finished")
        self.mode = spec["mode"]
        self._branches = 0
        self._begin_run(spec, setup, bus=bus)
        self.pacer.reset_figures()
        self.pacer.restart(self.run.loop.time_s, realtime=self.mode == "realtime", rate=spec["rate"])
        return self._stamp({"source": setup.source, "truck": setup.truck})

    def _begin_run(self, spec: dict, setup, parent_run: str | None = None, parent_snapshot: str | None = None,
                   command_seq: int = 0, first_row=None, bus=None) -> None:
        """A new live run; a data folder that cannot take it leaves none (StorageFailure), one that holds
        as much as the disk limit allows neither (Conflict). `bus`: its vehicle bus, opened (else opened
        here when the spec asks for one)."""
        if bus is None:
            bus = open_run_bus(spec)
        if self.storage_error or self._unwritten_rows:
            self._retry_unfinished()
        self._stored_bytes = folder_bytes(self.registry.runs_dir)
        if self._stored_bytes >= self.max_disk_bytes:
            self.status, self.mode = "idle", None
            close_run_bus(bus)
            raise Conflict(f"the data folder's recordings use {self._stored_bytes / 1e9:.3g} GB, at the disk "
                           f"limit of {self.max_disk_bytes / 1e9:.3g} GB (hilbench serve --max-disk-gb): "
                           "delete runs (DELETE /api/runs/{id}) to start another")
        run_id = new_run_id()
        folder = self.registry.run_dir(run_id)
        added = False
        try:
            folder.mkdir(parents=True)
            self.registry.add(run_id, setup.source, setup.truck, spec, parent_run, parent_snapshot)
            added = True
            self.run = LiveRun(run_id, spec, setup, folder, self.hub, self.sinks, parent_run, parent_snapshot,
                               command_seq, row_listeners=self.row_listeners,
                               client_name=self.lease.name_of,
                               vehicle_bus=bus,
                               on_bus_clear=self._bus_clear)
            self.run.begin(first_row)
            self.run.spool.flush()  # a data folder that takes no rows says so now, not a second later
        except STORAGE_ERRORS as exc:
            if self.run is None:  # nothing recorded: no run left behind
                close_run_bus(bus)
                self._note_storage_error(exc)
                if added:
                    self._write_row(run_id, status="error", summary={"error": self.storage_error})
                shutil.rmtree(folder, ignore_errors=True)
                self.status, self.mode = "idle", None
            else:
                self._storage_failed(exc)
            raise StorageFailure(self.storage_error) from None
        self.storage_error = None
        self.status = "paused" if self.mode == "paused" else "running"
        self._next_auto_snapshot_s = self.run.loop.time_s

    def _end_run(self, status: str, stopped: str | None = None) -> None:
        """Finish the live run's recording and its registry row; a data folder that fails leaves the spool
        (finished once it takes writes again) and marks the row `error`."""
        run, self.run = self.run, None
        summary = run.summary()
        run.loop.close()  # the FMR process of the run, if it had one
        recording = None
        try:
            recording = str(run.finish())
        except UserInputError as exc:
            log.warning("run %s: recording not written: %s", run.id, exc)
        except Exception as exc:  # a full disk can reach asammdf's writer as more than an OSError
            self._note_storage_error(exc)
            run.abandon()
        if self.storage_error is not None:  # set by this run's failure: a healthy run begins without one
            status = "error"
            summary["error"] = self.storage_error
        if stopped is not None:
            summary["stopped"] = stopped
        self._write_row(run.id, status=status, duration_s=self._span_s(run), summary=summary,
                        recording=recording)
        self.status = "idle"
        self.mode = None

    @staticmethod
    def _span_s(run: LiveRun) -> float:
        return run.loop.time_s - run.started_step * run.loop.step_s

    def _write_row(self, run_id: str, **fields) -> None:
        """Update a run's registry row; one the data folder refuses is kept and written once it takes
        writes again (at the next start)."""
        try:
            self.registry.update(run_id, **fields)
        except STORAGE_ERRORS as exc:
            self._note_storage_error(exc)
            self._unwritten_rows[run_id] = {**self._unwritten_rows.get(run_id, {}), **fields}

    def _note_storage_error(self, exc: BaseException) -> None:
        if self.storage_error is None:
            reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
            self.storage_error = (f"data folder {self.registry.data_dir} cannot be written ({reason}); the "
                                  "run was stopped with what it recorded; free space and start a new run")
            log.error("%s\n%s", self.storage_error, traceback.format_exc())

    def _storage_failed(self, exc: BaseException) -> None:
        """A write of the live run failed: stop it, keeping what it recorded, and say why."""
        self._note_storage_error(exc)
        if self.run is not None:
            self._end_run("error")
        self._publish(force=True)

    def _cmd_stop(self, body: dict, client: str) -> dict:
        run = self._need_run()
        stamp = self._stamp({"stopped": run.id})
        self._end_run("finished")
        return stamp

    def _cmd_reset(self, body: dict, client: str) -> dict:
        run = self._need_run()
        spec, mode = dict(run.spec), self.mode
        setup = build_run(spec)
        self._end_run("finished")
        self.mode = mode
        self._branches = 0
        self._begin_run(spec, setup)
        self.pacer.restart(0.0, realtime=self.mode == "realtime")
        return self._stamp({"reset_from": run.id})

    def _cmd_pause(self, body: dict, client: str) -> dict:
        run = self._need_run()
        if self.mode != "paused":
            self._resume_mode = self.mode
            self.mode, self.status = "paused", "paused"
            run.log_command(client, "pause", {})
        return self._stamp()

    def _cmd_resume(self, body: dict, client: str) -> dict:
        run = self._need_run()
        if self.mode == "paused":
            self.mode, self.status = self._resume_mode, "running"
            self.pacer.restart(run.loop.time_s, realtime=self.mode == "realtime")
            run.log_command(client, "resume", {"mode": self.mode})
        return self._stamp()

    def _cmd_mode(self, body: dict, client: str) -> dict:
        request = ModeRequest.model_validate(body)
        run = self._need_run()
        self.mode, self.status = request.mode, "running"
        self.pacer.restart(run.loop.time_s, realtime=request.mode == "realtime", rate=request.rate)
        run.log_command(client, "mode", {"mode": request.mode, "rate": self.pacer.rate})
        return self._stamp({"mode": self.mode, "rate": self.pacer.rate})

    def _cmd_step(self, body: dict, client: str) -> dict:
        request = StepRequest.model_validate(body)
        run = self._need_run()
        if self.mode != "paused":
            raise Conflict(f"step needs a paused run; the run is in {self.mode} mode (POST /api/sim/pause)")
        left = request.tasks
        while left > 0 and self.run is run:
            limit = self._limit_reached()
            if limit is not None:
                run.event(run.loop.time_s, "run", "limit", limit)
                self._end_run("finished", stopped=limit)
                break
            done, message = run.advance(min(left, 1000, self._tasks_to_limit()))
            left -= done
            if message != "ok" or done == 0:
                run.event(run.loop.time_s, "run", "failed", message)
                self._end_run("failed")
                break
        return self._stamp({"tasks": request.tasks - left})

    def _trace_command(self, command: str, body: dict, client: str) -> dict:
        run = self._need_run()
        result = run.apply(command, body)
        run.log_command(client, command, body)
        return self._stamp(result)

    def _cmd_controls(self, body: dict, client: str) -> dict:
        update = ControlsUpdate.model_validate(body).model_dump(exclude_none=True)
        return self._trace_command("controls", update, client)

    def _cmd_fault_add(self, body: dict, client: str) -> dict:
        request = FaultRequest.model_validate(body)
        return self._trace_command("fault_add", request.model_dump(), client)

    def _cmd_fault_remove(self, body: dict, client: str) -> dict:
        run = self._need_run()
        fault = next((f for f in run.faults.values() if f.id == body.get("id")), None)
        if fault is None:
            raise NotFound(f"no active fault {body.get('id')!r}; active: "
                           f"{', '.join(f.id for f in run.faults.values()) or 'none'}")
        return self._trace_command("fault_remove", {"target": fault.target, "id": fault.id}, client)

    def _bus_clear(self, requester: int) -> None:
        """A DM11 from a node on the vehicle bus: the cockpit's Clear DTCs, queued as any client's command
        (applied at the next task, stamped and logged with the node's address as its client)."""
        self.submit("dtcs_clear", {}, f"j1939:{requester}", control=False)

    def _cmd_dtcs_clear(self, body: dict, client: str) -> dict:
        return self._trace_command("dtcs_clear", {}, client)

    def _cmd_params(self, body: dict, client: str) -> dict:
        values = ParamsPatch.model_validate(body).values
        return self._trace_command("params", values, client)

    def _cmd_release(self, body: dict, client: str) -> dict:
        return {"released": self.lease.release(client)}

    # --- snapshots --------------------------------------------------------------------------------------
    def _snapshot(self, label: str, auto: bool = False) -> StoredSnapshot:
        run = self.run
        loop = run.loop
        if not auto:
            self._snapshot_count += 1
        return StoredSnapshot(
            id=f"s{self._snapshot_count}" if not auto else f"auto{loop.plant.step_count}", run_id=run.id,
            spec=dict(run.spec), truck=run.setup.truck, time_s=loop.time_s, step=loop.plant.step_count,
            label=label, loop=loop.snapshot(), params=tuning.current_values(loop),
            person=replace(run.person), faults=copy.deepcopy(run.faults), fault_count=run.fault_count,
            tracker=copy.deepcopy(run.tracker), dtcs_seen=list(run._dtcs_seen), row=run.last_row.copy())

    def _cmd_snapshot(self, body: dict, client: str) -> dict:
        run = self._need_run()
        label = str(body.get("label", ""))
        snap = self._snapshot(label)
        if len(self.snapshots) >= USER_SNAPSHOTS:
            self.snapshots.pop(next(iter(self.snapshots)))
        self.snapshots[snap.id] = snap
        run.log_command(client, "snapshot", {"id": snap.id, "label": label})
        run.event(snap.time_s, "snapshot", snap.id, label)
        return self._stamp({"snapshot": snapshot_view(snap)})

    def _cmd_restore(self, body: dict, client: str) -> dict:
        snap = self.snapshots.get(body.get("id", ""))
        if snap is None:
            known = ", ".join(self.snapshots) or "none"
            raise NotFound(f"no snapshot {body.get('id')!r}; snapshots: {known}")
        run = self._need_run()
        if snap.spec != run.spec:
            origin = snap.spec.get("profile") or snap.spec.get("cycle") or "manual"
            raise Conflict(f"snapshot {snap.id} belongs to a run of another set-up ({origin}, {snap.truck}); "
                           "start that set-up to restore it")
        previous = run.id
        run.event(run.loop.time_s, "restore", snap.id, f"branch from {snap.run_id} at {snap.time_s:g} s")
        run.log_command(client, "restore", {"id": snap.id})
        if self._branches >= MAX_BRANCHES:
            raise Conflict(f"at most {MAX_BRANCHES} branches (restores) after one start: start again")
        self._branches += 1
        loop, setup, seq, mode = run.loop, run.setup, run.command_seq, self.mode
        self._end_run("branched")
        loop.restore(snap.loop)
        tuning.apply_values(loop, snap.params)
        loop.invalidate_cached_terms()
        self.mode = mode
        self._begin_run(snap.spec, setup, parent_run=snap.run_id, parent_snapshot=snap.id, command_seq=seq,
                        first_row=snap.row)
        branch = self.run
        branch.person = replace(snap.person)
        branch.faults = copy.deepcopy(snap.faults)
        branch.fault_count = snap.fault_count
        branch.tracker = copy.deepcopy(snap.tracker)
        branch._dtcs_seen = list(snap.dtcs_seen)
        branch._faults_seen = len(loop.fault_events)
        branch.log_command(client, "restore", {"id": snap.id, "from_run": previous})
        self.pacer.restart(loop.time_s, realtime=self.mode == "realtime")
        return self._stamp({"branch_of": snap.run_id, "previous_run": previous, "snapshot": snap.id})

    # --- queries (read the state in the session thread; not logged) --------------------------------------
    def _cmd_query(self, body: dict, client: str):
        what = body.get("what")
        run = self.run
        if what == "snapshots":
            return [snapshot_view(s) for s in self.snapshots.values()]
        if run is None:
            raise Conflict("no run is active: POST /api/sim/start first")
        if what == "faults":
            return [vars(f) for f in run.faults.values()]
        if what == "dtcs":
            return [vars(r) for r in run.loop.diagnostics.records]
        if what == "params":
            return tuning.current_values(run.loop)
        if what == "axes":
            return tuning.axis_points(run.loop)
        if what == "can":
            return can_view(run)
        if what == "vehicle_network":
            return run.vehicle_monitor.view()
        raise UserInputError(f"unknown query {what!r}")

    # --- frames ---------------------------------------------------------------------------------------
    def _publish(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_publish < PUBLISH_EVERY_S:
            return
        self._last_publish = now
        run = self.run
        if run is None:
            self.hub.publish(Frame(self.hub.frame.seq + 1, None, 0.0, 0, {}, {"status": self.status}))
            return
        values = {name: float(v) for name, v in zip(run.names, run.last_row, strict=True)}
        self.hub.publish(Frame(self.hub.frame.seq + 1, run.id, run.loop.time_s, run.loop.plant.step_count,
                               values, frame_state(self, run)))


def open_run_bus(spec: dict):
    """The python-can bus of a start request's `vehicle_bus`, or None when it asks for none."""
    where = spec.get("vehicle_bus")
    return open_vehicle_bus(where["interface"], where["channel"]) if where else None


def close_run_bus(bus) -> None:
    """Give up a vehicle bus no run took."""
    if bus is not None:
        bus.shutdown()


def snapshot_view(s: StoredSnapshot) -> dict:
    return {"id": s.id, "run_id": s.run_id, "time_s": s.time_s, "step": s.step, "label": s.label}


def frame_state(session: Session, run: LiveRun) -> dict:
    """What /api/state shows beside the signal values, as the session thread sees it after a burst."""
    loop = run.loop
    out = loop.fmr.out
    driver = loop.driver
    cycle = None
    profile = run.setup.profile
    if profile is not None and profile.cycle is not None:
        c = profile.cycle
        position = c.position_of(loop.time_s, float(run.last_row[run.column["distance_m"]]))
        cycle = {"kind": "distance" if c.is_distance_based else "time", "position": position, "end": c.end,
                 "target_speed_kmh": c.target_speed_at(min(position, c.end)), "phase": driver.phase_name}
    verdicts = run.tracker.verdicts if run.tracker is not None else []
    expectations = []
    for e, verdict in zip(run.tracker.expectations if run.tracker else (), verdicts, strict=True):
        expectations.append({"expectation": e.describe(),
                             "passed": None if verdict is None else verdict["passed"],
                             "value": None if verdict is None else _finite(verdict["value"]),
                             "min": _finite(e.min), "max": _finite(e.max), "note": e.note})
    person = run.person
    selector = "auto" if not driver.is_manual else (
        str(person.gear) if person.clutch == "auto" else f"{person.gear} (clutch pedal)")
    return {
        "status": session.status, "run_id": run.id, "branch_of": run.parent_run, "source": run.setup.source,
        "truck": run.setup.truck, "mode": session.mode,
        "rate": session.pacer.rate if session.mode == "realtime" else None,
        "selector": selector, "controls": dict(vars(person)), "driver": driver.phase_name, "cycle": cycle,
        "expectations": expectations,
        "lamps": {"dtc": bool(loop.diagnostics.active), "limp_home": loop.diagnostics.limp_home,
                  "smoke_limit": bool(run.last_row[run.column["smoke_limited"]]),
                  "speed_limit": bool(out[fmr.O_SPEED_LIMITED]),
                  "cruise": int(out[fmr.O_CRUISE_STATE]) == fmr.CRUISE_ACTIVE,
                  "ecu_silent": loop.fmr_silent},
        "ecu": loop.ecu.as_dict(),
        "ecu_link": loop.remote.counts.counters() if loop.remote is not None else None,
        "vehicle_bus": run.vehicle_bus.figures() if run.vehicle_bus is not None else None,
    }


def _finite(value):
    if isinstance(value, list):
        return [_finite(v) for v in value]
    return value if isinstance(value, int | float) and math.isfinite(value) else None


def can_view(run: LiveRun) -> list[dict]:
    """Every message of the DBC with its latest decoded signals as the receiving unit got them."""
    loop = run.loop
    messages = []
    received = {**loop.fmr.mailbox.values, **loop.pld.mailbox.values}
    arrived = {**loop.fmr.mailbox.arrived_step, **loop.pld.mailbox.arrived_step}
    for m in loop.codec.messages:
        step = arrived.get(m.name, -1)
        messages.append({"name": m.name, "frame_id": m.frame_id, "sender": m.sender,
                         "period_ms": m.cycle_time_ms,
                         "rate_hz": 1000.0 / m.cycle_time_ms if m.cycle_time_ms else 0.0,
                         "last_arrival_s": step * loop.step_s if step >= 0 else None,
                         "signals": {k: float(v) for k, v in received.get(m.name, {}).items()}})
    return messages


def default_warm_up(progress: Callable[[int, int, str], None]) -> None:
    """Compile (or load) every kernel the bench runs (`server.sim.warmup`), each reported as it is ready;
    then build one loop of the default truck, so that what a loop's construction imports and caches once
    per process (scipy's interpolators, the smoke-limit calibration) is not paid by a running session."""
    warmup.warm_up(progress)
    ClosedLoop(load_truck(DEFAULT_TRUCK))
