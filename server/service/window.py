"""A window of a run, rerun twice from the same state with the same commands at the same steps: the
fixed-step twin and the variable-step reference, so their difference is the fixed step's error.

A window starts at a task boundary of a run: its start (a fresh build of its spec), an auto snapshot
from the session's ring, or the run rerun from its log up to that step (`replay.rerun_chain`). Both
loops are built from the run's spec; the twin's plant logs firing TDCs, shifts, clutch locks and the
torque integral at every step (`reference.compare.EventLoggingPlant`), the reference's integrates the
same equations with solve_ivp (`reference.plant.ReferencePlant`). The start state goes into each as the
session's restore puts a snapshot back (loop, tuned parameters, the person's controls, active faults),
its plant snapshot converted to that plant's kind. Each loop is a `LiveRun` in a scratch folder, so the
run's commands change it exactly as they changed the session (`LiveRun.apply`); rows come out at the
run's recording rate, on the same instants in both. The twin is the run itself, bit for bit.

`WindowComparison.advance(to_step, commands)` moves both loops on and hands back the new rows and the
cycle-mean torques of the reference's cycles completed meanwhile; `figures()` are `hilbench compare`'s
errors over the window (from `report_from_s`) with each loop's speed.
"""

from __future__ import annotations

import copy
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from server.errors import UserInputError
from server.service.errors import Conflict
from server.service.frames import Event, FrameHub
from server.service.live_run import COMMANDS_FILE, LiveRun, PersonControls
from server.service.registry import RunRegistry, check_run_id
from server.service.replay import rerun_chain
from server.service.specs import NotFound, build_run
from server.sim.loop import tuning
from server.sim.loop.closed_loop import ClosedLoop, ClosedLoopResult, ClosedLoopSnapshot
from server.sim.plant.stepper import Snapshot
from server.sim.reference import compare
from server.sim.reference.compare import EventLoggingPlant, FixedStepRun, logged_snapshot
from server.sim.reference.integrator import ReferenceResult, reference_result
from server.sim.reference.plant import CLOSED_LOOP_RTOL, reference_plant_factory, reference_snapshot

KEPT_SIGNALS = ("time_s", *compare.GRID_SIGNALS, "crank_angle_deg")  # what the figures read, kept whole
CHUNK_TASKS = 1000
DEFAULT_WINDOW_S = 20.0
MAX_WINDOW_S = 300.0


@dataclass(frozen=True)
class WindowStart:
    """Where a window's loops start: a run's state at a task boundary, or (loop None) the run's start."""

    run_id: str
    spec: dict
    step: int
    time_s: float
    loop: ClosedLoopSnapshot | None = None
    params: dict[str, float | list] = field(default_factory=dict)  # tuning.current_values: tables too
    person: PersonControls = field(default_factory=PersonControls)
    faults: dict = field(default_factory=dict)
    fault_count: int = 0
    row: np.ndarray | None = None


def start_of_run(run_id: str, spec: dict) -> WindowStart:
    return WindowStart(run_id, spec, 0, 0.0)


def start_from_snapshot(snap) -> WindowStart:
    """A window start from one of the session's stored snapshots (`session.StoredSnapshot`)."""
    return WindowStart(snap.run_id, dict(snap.spec), snap.step, snap.time_s, snap.loop, dict(snap.params),
                       replace(snap.person), copy.deepcopy(snap.faults), snap.fault_count, snap.row.copy())


def start_from_log(registry: RunRegistry, run_id: str, step: int, folder: Path) -> WindowStart:
    """A window start at `step` of a recorded run: the run rerun from its log to there (fixed step)."""
    run, _ = rerun_chain(registry, run_id, folder, stop_step=step)
    loop = run.loop
    start = WindowStart(run_id, dict(run.spec), loop.plant.step_count, loop.time_s, loop.snapshot(),
                        tuning.current_values(loop), replace(run.person), copy.deepcopy(run.faults),
                        run.fault_count, run.last_row.copy())
    run.log.close()
    run.spool.close()
    return start


def resolve_start(start: WindowStart | tuple[str, str, int], folder: Path) -> WindowStart:
    """A window start, or (data folder, run id, step) of a recorded run rerun from its log to there."""
    if isinstance(start, WindowStart):
        return start
    data, run_id, step = start
    return start_from_log(RunRegistry(Path(data)), run_id, step, folder)


class CommandLog:
    """A run's stamped command log (`runs/<id>/commands.jsonl`) read as it grows: complete lines only, so
    a line the session is writing is read once it is whole."""

    def __init__(self, path: str | Path | None) -> None:
        self.path = path
        self.offset = 0
        self.entries: list[dict] = []

    def read(self) -> list[dict]:
        """Every entry so far."""
        if self.path is not None and Path(self.path).exists():
            with open(self.path, "rb") as log:
                log.seek(self.offset)
                data = log.read()
            complete = data[: data.rfind(b"\n") + 1]
            self.offset += len(complete)
            self.entries += [json.loads(line) for line in complete.splitlines() if line.strip()]
        return self.entries


class RowCollector:
    """A row sink for one window loop: the newest rows for the caller, KEPT_SIGNALS of all rows kept."""

    def __init__(self) -> None:
        self.names: tuple[str, ...] = ()
        self.fresh: list[np.ndarray] = []
        self.kept: list[np.ndarray] = []
        self._columns = np.zeros(0, dtype=np.int64)

    def start_run(self, run_id: str, names: tuple[str, ...], info: dict) -> None:
        self.names = names
        self._columns = np.array([names.index(n) for n in KEPT_SIGNALS])

    def rows(self, run_id: str, rows: np.ndarray) -> None:
        self.fresh.append(rows)
        self.kept.append(rows[:, self._columns])

    def event(self, event: Event) -> None:
        pass

    def end_run(self, run_id: str) -> None:
        pass

    def take_fresh(self) -> np.ndarray:
        rows = np.concatenate(self.fresh) if self.fresh else np.zeros((0, len(self.names)))
        self.fresh = []
        return rows


@dataclass(frozen=True)
class PlantKind:
    """How a window loop integrates: its plant factory, and a fixed-step plant snapshot made its kind."""

    name: str
    factory: Callable
    adapt: Callable[[Snapshot, float], Snapshot]


TWIN = PlantKind("twin", EventLoggingPlant, lambda snap, step_s: logged_snapshot(snap))


def reference_kind(rtol: float = CLOSED_LOOP_RTOL) -> PlantKind:
    return PlantKind("reference", reference_plant_factory(rtol), reference_snapshot)


class WindowLoop:
    """One loop of a window (see the module docstring), moved on with the run's commands."""

    def __init__(self, start: WindowStart, kind: PlantKind, folder: Path) -> None:
        setup = build_run(start.spec, plant_factory=kind.factory)
        self.loop: ClosedLoop = setup.loop
        self.collector = RowCollector()
        self.run = LiveRun(f"{start.run_id}-{kind.name}", start.spec, setup, folder, FrameHub(),
                           (self.collector,))
        loop = self.loop
        if start.loop is not None:
            loop.restore(replace(start.loop, plant=kind.adapt(start.loop.plant, loop.step_s)))
            tuning.apply_values(loop, start.params)
            loop.invalidate_cached_terms()
        run = self.run
        run.person = replace(start.person)
        run.faults = copy.deepcopy(start.faults)
        run.fault_count = start.fault_count
        run.tracker = None  # a window judges errors, not the profile's expectations
        run._faults_seen = len(loop.fault_events)
        run._dtcs_seen = [(r.code, r.set_time_s, r.clear_time_s) for r in loop.diagnostics.records]
        self.start_step = loop.plant.step_count
        self.wall_s = 0.0
        self.failure = ""
        run.begin(start.row)

    @property
    def step(self) -> int:
        return self.loop.plant.step_count

    def advance_to(self, step: int, commands: Sequence[dict]) -> np.ndarray:
        """To `step` (whole tasks), each command applied at its step on the way; the rows recorded."""
        wall = time.perf_counter()
        task = self.loop.task_steps
        for entry in sorted(commands, key=lambda e: (e["step"], e["seq"])):
            if self.failure or not self.step <= entry["step"] < step:
                continue
            self._advance(entry["step"], task)
            if entry["command"] in LiveRun.TRACE_COMMANDS and self.step == entry["step"]:
                self.run.apply(entry["command"], entry["body"])
        self._advance(step, task)
        self.wall_s += time.perf_counter() - wall
        return self.collector.take_fresh()

    def _advance(self, step: int, task: int) -> None:
        while not self.failure and self.step + task <= step:
            done, message = self.run.advance(min((step - self.step) // task, CHUNK_TASKS))
            if message != "ok" or done == 0:
                self.failure = message if message != "ok" else "the loop stopped"

    def result(self) -> ClosedLoopResult:
        """The rows so far (KEPT_SIGNALS) as a finished run's result."""
        kept = self.collector.kept
        data = np.concatenate(kept) if kept else np.zeros((0, len(KEPT_SIGNALS)))
        return ClosedLoopResult(KEPT_SIGNALS, data, self.step - self.start_step, self.loop.step_s,
                                self.wall_s, tuple(self.loop.fault_events),
                                tuple(self.loop.diagnostics.records), not self.failure, self.failure or "ok")

    def close(self) -> None:
        self.run.log.close()
        self.run.spool.close()


@dataclass(frozen=True)
class WindowChunk:
    """What one advance of a window made: both loops' new rows (same instants) and the cycle-mean torques
    of the reference's cycles that ended meanwhile (their end times, the reference's, the twin's)."""

    names: tuple[str, ...]
    twin: np.ndarray
    reference: np.ndarray
    cycle_end_s: np.ndarray
    cycle_mean_reference_nm: np.ndarray
    cycle_mean_twin_nm: np.ndarray
    step: int
    failure: str


class WindowComparison:
    """The twin and the reference of one window, moved on together (see the module docstring)."""

    def __init__(self, start: WindowStart, folder: Path, rtol: float = CLOSED_LOOP_RTOL,
                 report_from_s: float | None = None) -> None:
        self.start = start
        self.report_from_s = start.time_s if report_from_s is None else report_from_s
        self.twin = WindowLoop(start, TWIN, folder / "twin")
        self.reference = WindowLoop(start, reference_kind(rtol), folder / "reference")
        self.names = self.twin.run.names
        self._cycles_used = 0

    @property
    def step(self) -> int:
        return min(self.twin.step, self.reference.step)

    @property
    def failure(self) -> str:
        return self.reference.failure or self.twin.failure

    def advance(self, to_step: int, commands: Sequence[dict]) -> WindowChunk:
        twin_rows = self.twin.advance_to(to_step, commands)
        reference_rows = self.reference.advance_to(to_step, commands)
        return WindowChunk(self.names, twin_rows, reference_rows, *self._new_cycle_means(), self.step,
                           self.failure)

    def _new_cycle_means(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The cycle-mean torques of the reference's cycles completed since the last call, as
        `compare.cycle_mean_torques` measures them, without going over the earlier cycles again."""
        cycles = self.reference.loop.plant.integrator.log.cycles  # (wrap time, torque integral there)
        recent = cycles[max(self._cycles_used - 1, 0):]
        self._cycles_used = len(cycles)
        if len(recent) < 2:
            return np.zeros(0), np.zeros(0), np.zeros(0)
        times, integral = np.array(recent).T
        twin = self.twin.loop.plant.torque_integral_at(times)
        return times[1:], np.diff(integral) / np.diff(times), np.diff(twin) / np.diff(times)

    def twin_result(self) -> FixedStepRun:
        plant = self.twin.loop.plant
        times, integral = plant.torque_integral()
        return FixedStepRun(self.twin.result(), plant.logged_events(), integral, times)

    def reference_result(self) -> ReferenceResult:
        return reference_result(self.reference.result(), self.reference.loop.plant.integrator)

    def figures(self) -> dict:
        """`hilbench compare`'s errors of the twin against the reference from report_from_s on, and each
        loop's wall time and real-time factor (JSON-ready)."""
        twin, reference = self.twin_result(), self.reference_result()
        simulated_s = (self.step - self.start.step) * self.twin.loop.step_s
        if simulated_s <= 0.0:
            raise UserInputError("the window is empty: its end must lie after its start")
        return {
            "run_id": self.start.run_id, "start_s": self.report_from_s,
            "end_s": self.step * self.twin.loop.step_s, "from_s": self.start.time_s,
            "simulated_s": simulated_s,
            "compensation": bool(self.start.spec["compensation"]), "rtol": reference.rtol,
            "method": reference.method, "success": not self.failure, "message": self.failure or "ok",
            "wall_time_s": {"reference": self.reference.wall_s, "fixed_step": self.twin.wall_s},
            "real_time_factor": {"reference": simulated_s / max(self.reference.wall_s, 1e-9),
                                 "fixed_step": simulated_s / max(self.twin.wall_s, 1e-9)},
            "errors": compare.window_errors(reference, twin, self.report_from_s),
        }

    def close(self) -> None:
        self.twin.close()
        self.reference.close()


@dataclass(frozen=True)
class WindowPlan:
    """A compare window worked out: where its loops start (a start, or the recorded run's (data folder,
    run id, step) to rerun from its log), where it ends, the commands inside it, the run's columns."""

    run_id: str
    start: WindowStart | tuple[str, str, int]
    start_step: int
    end_step: int
    report_from_s: float
    commands: tuple[dict, ...]
    names: tuple[str, ...]
    step_s: float


def window_bounds(start_s: float | None, end_s: float | None, run_start_s: float, run_end_s: float,
                  where: str, max_s: float | None = MAX_WINDOW_S) -> tuple[float, float]:
    """The window [start_s, end_s] inside the run's [run_start_s, run_end_s]: by default the last
    DEFAULT_WINDOW_S of it; at most max_s long (None: any length)."""
    end = run_end_s if end_s is None else end_s
    start = max(run_start_s, end - DEFAULT_WINDOW_S) if start_s is None else start_s
    if not run_start_s - 1e-9 <= end <= run_end_s + 1e-9:
        raise UserInputError(f"end_s must be within [{run_start_s:g}, {run_end_s:g}] s ({where}), "
                             f"got {end:g}")
    if not run_start_s - 1e-9 <= start < end:
        raise UserInputError(f"start_s must be within [{run_start_s:g}, {end:g}) s ({where}), "
                             f"got {start:g}")
    if max_s is not None and end - start > max_s:
        raise UserInputError(f"the window must be at most {max_s:g} s long (the reference runs slower "
                             f"than real time), got {start:g}..{end:g} s")
    return start, end


def _commands_in(entries: Sequence[dict], start_step: int, end_step: int) -> tuple[dict, ...]:
    return tuple(e for e in entries
                 if start_step <= e["step"] < end_step and e["command"] in LiveRun.TRACE_COMMANDS)


def plan_live_window(session, start_s: float | None, end_s: float | None) -> WindowPlan:
    """A window of the session's present run, up to now: it starts from the latest snapshot (the ring's
    or a person's) at or before start_s, or from the run's start."""
    run = session.run
    if run is None:
        raise Conflict("no run is active: start one, or compare a finished run by its run_id")
    loop = run.loop
    task_s = loop.task_steps * loop.step_s
    now_step = loop.plant.step_count  # read while the session runs: at most this far has been logged
    start, end = window_bounds(start_s, end_s, run.started_step * loop.step_s, now_step * loop.step_s,
                               f"run {run.id} so far")
    end_step = min(int(math.floor(end / task_s + 1e-9)) * loop.task_steps, now_step)
    snapshots = [s for s in (*list(session.ring), *list(session.snapshots.values()))
                 if s.run_id == run.id and s.time_s <= start + 1e-9]
    if snapshots:
        origin = start_from_snapshot(max(snapshots, key=lambda s: s.step))
    elif run.parent_run is None:
        origin = start_of_run(run.id, run.spec)
    else:
        step = run.started_step
        origin = (str(session.registry.path.parent), run.id, step)
    origin_step = origin.step if isinstance(origin, WindowStart) else origin[2]
    entries = CommandLog(run.folder / COMMANDS_FILE).read()
    commands = _commands_in(entries, origin_step, end_step)
    return WindowPlan(run.id, origin, origin_step, end_step, start, commands, run.names, loop.step_s)


def plan_recorded_window(registry: RunRegistry, run_id: str, start_s: float | None, end_s: float | None,
                         max_s: float | None = MAX_WINDOW_S) -> WindowPlan:
    """A window of a finished run of the registry: its loops start from the run rerun from its log up to
    start_s (in the reference process), or from the run's start."""
    row = registry.get(check_run_id(run_id))
    if row is None:
        raise NotFound(f"no run {run_id!r} in the registry at {registry.path}")
    if row.status == "running":
        raise Conflict(f"run {run_id} is still running: compare it without run_id, as the session's run")
    setup = build_run(row.spec)
    loop = setup.loop
    task_s = loop.task_steps * loop.step_s
    run_end_s = float(row.summary.get("time_s", 0.0))
    run_start_s = run_end_s - row.duration_s
    start, end = window_bounds(start_s, end_s, run_start_s, run_end_s, f"run {run_id}", max_s)
    end_step = int(math.floor(end / task_s + 1e-9)) * loop.task_steps
    start_step = int(math.floor(start / task_s + 1e-9)) * loop.task_steps
    if start_step == 0 and row.parent_run is None:
        origin: WindowStart | tuple[str, str, int] = start_of_run(run_id, row.spec)
    else:
        origin = (str(registry.path.parent), run_id, start_step)
    entries = CommandLog(registry.run_dir(run_id) / COMMANDS_FILE).read()
    commands = _commands_in(entries, start_step, end_step)
    return WindowPlan(run_id, origin, start_step, end_step, start, commands, loop.names, loop.step_s)
