"""A window comparison (`service.window`) in a process of its own, so the variable-step reference, which
runs slower than real time, never takes the session's interpreter or its core.

The process starts with `spawn` (a fresh interpreter: no copy of the session's threads or locks) in
Linux's idle scheduling class (set by the parent at once, so its imports run in it too: it gets a core only
when nothing else wants one), builds the window's twin and reference, and sends what each step of the way
made to its parent over a queue: `("chunk", WindowChunk)` about every CHUNK_S of simulated time, then
`("figures", dict)` at the end, or `("failed", message)`.

Two kinds of job. A window with a known end (`end_step`) and its commands listed up front (a compare
window of a finished stretch of a run). A live reference (`end_step` None) of a run still going: it
follows the run's horizon, the step up to which the parent has seen rows, sent as `("horizon", step)`,
and ends at `("end", step)`; it reads the run's commands from the run's log file as they are stamped.
The session writes a command to the log before it simulates past the command's step, so once the
horizon has passed a step every command at that step is in the file; the reference therefore never
goes past the horizon and reads the log before each stretch.
"""

from __future__ import annotations

import multiprocessing
import os
import queue
import signal
import tempfile
from dataclasses import dataclass
from pathlib import Path

from server.processes import die_with_parent
from server.service.window import CommandLog, WindowComparison, WindowStart, resolve_start

CHUNK_S = 0.1
IDLE_WAIT_S = 0.5


@dataclass(frozen=True)
class WindowJob:
    """What a reference process computes (see the module docstring); `start` a window start, or
    (data folder, run id, step) of a recorded run to rerun from its log up to that step first."""

    start: WindowStart | tuple[str, str, int]
    rtol: float
    report_from_s: float | None = None
    end_step: int | None = None
    commands: tuple[dict, ...] = ()
    commands_path: str | None = None


def run_job(job: WindowJob, inbox, outbox) -> None:
    """The process's body: the window moved on in chunks, each sent to `outbox` (see the docstring)."""
    die_with_parent(signal.SIGKILL)
    parent = multiprocessing.parent_process()
    if parent is not None and not parent.is_alive():
        return  # the service ended before this process asked to end with it
    try:
        with tempfile.TemporaryDirectory(prefix="hilbench-reference-") as tmp:
            start = resolve_start(job.start, Path(tmp) / "log")
            window = WindowComparison(start, Path(tmp), job.rtol, job.report_from_s)
            try:
                _follow(window, job, inbox, outbox)
            finally:
                window.close()
    except Exception as exc:  # the parent shows why the reference stopped; it must not just vanish
        outbox.put(("failed", f"{type(exc).__name__}: {exc}"))


def _follow(window: WindowComparison, job: WindowJob, inbox, outbox) -> None:
    task = window.twin.loop.task_steps
    chunk_steps = max(1, round(CHUNK_S / (window.twin.loop.step_s * task))) * task
    tail = CommandLog(job.commands_path)
    end, horizon = job.end_step, job.end_step if job.end_step is not None else window.step
    while end is None or window.step + task <= end:
        limit = end if end is not None else horizon
        if window.step + task > limit:
            try:
                kind, step = inbox.get(timeout=IDLE_WAIT_S)
            except queue.Empty:
                parent = multiprocessing.parent_process()
                if parent is not None and not parent.is_alive():
                    return  # the service is gone: nobody waits for the rest
                continue
            horizon = max(horizon, step)
            end = step if kind == "end" else end
            continue
        end, horizon = _drain(inbox, end, horizon)
        commands = (*job.commands, *tail.read())
        chunk = window.advance(min(window.step + chunk_steps, limit), commands)
        outbox.put(("chunk", chunk))
        if chunk.failure:
            outbox.put(("failed", chunk.failure))
            return
    outbox.put(("figures", window.figures()))


def _drain(inbox, end: int | None, horizon: int) -> tuple[int | None, int]:
    while True:
        try:
            kind, step = inbox.get_nowait()
        except queue.Empty:
            return end, horizon
        horizon = max(horizon, step)
        if kind == "end":
            end = step


class ReferenceProcess:
    """A running reference process and its two queues (the parent's side)."""

    def __init__(self, job: WindowJob) -> None:
        context = multiprocessing.get_context("spawn")
        self.inbox = context.Queue()
        self.outbox = context.Queue()
        self.process = context.Process(target=run_job, args=(job, self.inbox, self.outbox), daemon=True,
                                       name="hilbench-reference")
        self.process.start()
        # the idle scheduling class now, before its interpreter imports the bench (the costly part of a
        # start): it runs only on a core nothing else wants, so it never slows the session; the threads it
        # starts later inherit it
        os.sched_setscheduler(self.process.pid, os.SCHED_IDLE, os.sched_param(0))
        self.done = False

    def horizon(self, step: int) -> None:
        self.inbox.put(("horizon", step))

    def end(self, step: int) -> None:
        self.inbox.put(("end", step))

    def messages(self) -> list[tuple[str, object]]:
        """What the process has sent since the last call (never blocks; nothing once it is done)."""
        out = []
        if self.done:
            return out
        while True:
            try:
                message = self.outbox.get_nowait()
            except queue.Empty:
                break
            out.append(message)
            if message[0] in ("figures", "failed"):
                self.done = True
        if not self.done and not self.process.is_alive() and self.outbox.empty():
            self.done = True
            out.append(("failed", f"the reference process ended with exit code {self.process.exitcode}"))
        return out

    def stop(self) -> None:
        """End the process now (it may be inside a long solver piece)."""
        if self.process.is_alive():
            self.process.terminate()
        self.process.join(5.0)
        for q in (self.inbox, self.outbox):
            q.cancel_join_thread()
            q.close()
        self.done = True
