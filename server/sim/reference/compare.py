"""Error metrics of a fixed-step run against the variable-step reference of the same profile.

Open loop (`compare_profile`: an open-loop schedule, rows at every step) and closed loop
(`compare_drive_profile`: a drive profile through ECU and driver, `reference_plant.ReferencePlant` as
the reference's plant, rows at every ECU task) are measured alike. On the reference's time grid (every
reference row must also be a row of the run):
- per-signal RMS and max of |run - reference| for engine_speed_rpm, vehicle_speed_kmh and
  charge_air_pressure_bar;
- crank_angle_deg as a phase error wrapped into [-360, 360) deg, so a wrap at 720 deg that one run
  has just passed and the other not yet is no error of 720 deg;
- engine_torque_nm as cycle means: the mean crankshaft torque over each of the reference's 720 deg
  cycles (between its exact crank-angle wraps). A fixed-step row's torque is what the kernel applied
  over the step before it, so the run's torque integral is exact on its grid and linear in between.
Event times: each reference event against the run's nearest one (firing TDCs paired in order per
cylinder). Firing TDCs come from the kernel's crank-event log (step + alpha); shifts and clutch locks
from the rows of every step (in the closed loop read per plant chunk), so one step is their resolution
in a fixed-step run:
a shift start (a gear request, applied at a step start) at the start of the step in
whose row it first shows, a shift end or a clutch lock (located inside a step) at the end of it.
The reference applies scheduled inputs at their exact times, the fixed-step runner at the nearest grid
point: a schedule time off the grid shows up as error of the fixed-step runs. In the closed loop every
input comes from ECU or driver at grid instants, for the reference as for the fixed step; a discrete
decision (a shift, the smoke limiter) that one run takes a task earlier than the other shows up as
error too.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from server.errors import UserInputError
from server.sim.error_metrics import phase_error_deg, rms_max
from server.sim.plant import kernel as md
from server.sim.plant.stepper import (
    CRANK_EVENT_CAPACITY,
    STEP_MAX_S,
    ChunkResult,
    Plant,
    RecordedRun,
    RunResult,
    ScheduleEntry,
    Snapshot,
    run_schedule,
)
from server.sim.reference.integrator import DEFAULT_RTOL, EventTimes, ReferenceResult, run_reference
from server.sim.reference.plant import CLOSED_LOOP_RTOL, run_closed_reference
from server.sim.scenarios import profiles
from server.sim.scenarios.profiles import DriveProfile, OpenLoopProfile
from server.sim.trucks.params import Truck
from server.sim.trucks.presets import DEFAULT_TRUCK, load_truck

ACCURACY_STEP_MIN_S = 1e-6  # the accuracy checks run steps below the bench's 50 us floor
GRID_SIGNALS = ("engine_speed_rpm", "vehicle_speed_kmh", "charge_air_pressure_bar")
WARM_UP_S = 0.02  # simulated time of the runs that compile (or load) the kernels before timing
MAX_TDC_PER_S = 3000.0 / 60.0 / 2.0 * 16  # 3000 rpm, up to 16 cylinders: firing TDCs per second


@dataclass(frozen=True)
class FixedStepRun:
    """A fixed-step run with its event times and its torque integral at the times integral_time_s
    (every step)."""

    run: RecordedRun
    events: EventTimes
    torque_integral_nm_s: np.ndarray
    integral_time_s: np.ndarray


@dataclass(frozen=True)
class LoggedSnapshot(Snapshot):
    """A Plant snapshot plus how long the logs were, so a restore takes back what came after, and the
    step from which the torque integral counts."""

    log_sizes: tuple[int, ...]
    integral_origin_step: int = 0


def logged_snapshot(snap: Snapshot) -> LoggedSnapshot:
    """A fixed-step plant's snapshot as an EventLoggingPlant's, so a logging plant goes on from another
    run's state (a compare window): its logs empty, its torque integral 0 at the snapshot's step."""
    step = int(snap.modes[md.M_STEP])
    return LoggedSnapshot(snap.x.copy(), snap.modes.copy(), snap.z.copy(), snap.u.copy(), (0, 0, 0, 0, step),
                          step)


class EventLoggingPlant(Plant):
    """A Plant that keeps every firing-TDC event the kernel logs (chunks are split so the log never
    overflows) and accepts steps down to ACCURACY_STEP_MIN_S. Driven through `advance_rows` (the closed
    loop) it also keeps the torque integral at every step and the shift and clutch-lock times."""

    def __init__(self, truck: Truck, step_s: float, compensate: bool,
                 road: list[tuple[float, float]] | None) -> None:
        if not (math.isfinite(step_s) and ACCURACY_STEP_MIN_S <= step_s <= STEP_MAX_S):
            raise UserInputError(
                f"step must be within [{ACCURACY_STEP_MIN_S:g}, {STEP_MAX_S:g}] s, got {step_s}")
        super().__init__(truck, step_s=STEP_MAX_S, compensate=compensate, road=road)
        self.step_s = float(step_s)
        self.tdc_times_s: list[tuple[float, float]] = []
        self.transitions: dict[str, list[float]] = {"shift_start": [], "shift_end": [], "lock": []}
        self._integral = np.zeros(1024)  # torque integral at steps origin, origin + 1, ... logged so far
        self._origin = 0
        self._integral_steps = 0  # the step the integral reaches
        self._columns = (self.signal_names.index("engine_torque_nm"), self.signal_names.index("gear"),
                         self.signal_names.index("clutch_locked"))
        self._max_chunk = max(1, int(CRANK_EVENT_CAPACITY / 2 / MAX_TDC_PER_S / self.step_s))

    def snapshot(self) -> LoggedSnapshot:
        base = super().snapshot()
        sizes = (len(self.tdc_times_s), *(len(v) for v in self.transitions.values()), self._integral_steps)
        return LoggedSnapshot(base.x, base.modes, base.z, base.u, sizes, self._origin)

    def restore(self, snap: Snapshot) -> None:
        if not isinstance(snap, LoggedSnapshot):
            raise UserInputError(f"a logging plant restores a LoggedSnapshot, got {type(snap).__name__}")
        super().restore(snap)
        del self.tdc_times_s[snap.log_sizes[0]:]
        for times, size in zip(self.transitions.values(), snap.log_sizes[1:4], strict=True):
            del times[size:]
        if snap.integral_origin_step != self._origin:
            self._origin = snap.integral_origin_step
            self._integral[0] = 0.0
        self._integral_steps = snap.log_sizes[4]

    def advance_rows(self, n_steps: int, out: np.ndarray) -> int:
        """As Plant.advance_rows, logging firing TDCs, the torque integral and shifts and locks."""
        start = self.step_count
        gear_before = float(self.modes[md.M_GEAR])
        locked_before = 1.0 if self.modes[md.M_CLUTCH] == 0 else 0.0
        steps = self.advance(n_steps, out).steps
        torque_col, gear_col, locked_col = self._columns
        if start != self._integral_steps:
            raise RuntimeError(f"the torque integral ends at step {self._integral_steps}, the plant is at "
                               f"step {start}: the plant was advanced outside advance_rows")
        first = start - self._origin
        if first + steps >= self._integral.size:
            grown = max(self._integral.size, first + steps + 1 - self._integral.size)
            self._integral = np.concatenate([self._integral, np.zeros(grown)])
        chunk = self._integral[first + 1: first + 1 + steps]
        np.cumsum(out[:steps, torque_col], out=chunk)
        chunk *= self.step_s
        chunk += self._integral[first]
        self._integral_steps = start + steps
        gear = out[:steps, gear_col]
        locked = out[:steps, locked_col]
        if not (gear.min() == gear.max() == gear_before and locked.min() == locked.max() == locked_before):
            time_s = np.arange(start, start + steps + 1) * self.step_s
            found = transition_times(time_s, np.concatenate([[gear_before], gear]),
                                     np.concatenate([[locked_before], locked]), self.step_s)
            for times, new in zip(self.transitions.values(), found, strict=True):
                times.extend(new.tolist())
        return steps

    def torque_integral(self) -> tuple[np.ndarray, np.ndarray]:
        """(times, torque integral) at every step logged through advance_rows."""
        n = self._integral_steps - self._origin
        return np.arange(self._origin, self._integral_steps + 1) * self.step_s, self._integral[:n + 1].copy()

    def torque_integral_at(self, times_s: np.ndarray) -> np.ndarray:
        """The torque integral at these times (within the steps logged), linear between steps as
        `cycle_mean_torques_nm` reads it."""
        last = self._integral_steps - self._origin
        position = np.asarray(times_s, dtype=np.float64) / self.step_s - self._origin
        if position.size and (position.min() < -1e-6 or position.max() > last + 1e-6):
            raise UserInputError(f"torque integral asked at steps {position.min() + self._origin:g}.."
                                 f"{position.max() + self._origin:g}, logged "
                                 f"{self._origin}..{self._integral_steps}")
        position = np.clip(position, 0.0, last)
        below = np.minimum(np.floor(position).astype(np.int64), last)
        above = np.minimum(below + 1, last)
        share = position - below
        return self._integral[below] * (1.0 - share) + self._integral[above] * share

    def logged_events(self) -> EventTimes:
        """The event times logged through advance_rows."""
        return EventTimes(np.array(self.tdc_times_s, dtype=float).reshape(-1, 2),
                          *(np.array(v, dtype=float) for v in self.transitions.values()))

    def advance(self, n_steps: int, out: np.ndarray | None = None, out_row: int = 0, decimation: int = 1,
                stop_on_crank_event: bool = False) -> ChunkResult:
        done = rows = 0
        logged = []
        while done < n_steps:
            chunk = super().advance(min(self._max_chunk, n_steps - done), out, out_row + rows, decimation,
                                    stop_on_crank_event)
            done += chunk.steps
            rows += chunk.rows
            logged.append(chunk.crank_events)
            for step, cylinder, alpha in chunk.crank_events:
                self.tdc_times_s.append(((step + alpha) * self.step_s, cylinder + 1))
            if stop_on_crank_event and chunk.crank_events.shape[0]:
                break
        events = np.concatenate(logged) if logged else np.zeros((0, 3))
        return ChunkResult(done, rows, events)


def fixed_step_plant(truck: Truck, step_s: float, compensate: bool,
                     road: list[tuple[float, float]] | None = None) -> Plant:
    """A fixed-step plant for comparisons: logs its firing TDCs, steps from ACCURACY_STEP_MIN_S up."""
    return EventLoggingPlant(truck, step_s, compensate, list(road or []))


def run_fixed_step(plant: Plant, schedule: list[ScheduleEntry], duration_s: float) -> FixedStepRun:
    """`run_schedule` at every step on a plant from `fixed_step_plant`, with its event times."""
    if not isinstance(plant, EventLoggingPlant):
        raise UserInputError("run_fixed_step needs a plant from fixed_step_plant (it logs the firing TDCs)")
    result = run_schedule(plant, schedule, duration_s, 1)
    integral = np.concatenate([[0.0], np.cumsum(result.column("engine_torque_nm")[1:]) * result.step_s])
    tdc = np.array(plant.tdc_times_s, dtype=float).reshape(-1, 2)
    return FixedStepRun(result, recorded_events(result, tdc), integral, result.column("time_s"))


def run_fixed_step_loop(profile: DriveProfile, step_s: float, compensate: bool, duration_s: float,
                        truck: str | None = None) -> FixedStepRun:
    """A closed-loop run of a drive profile on a logging fixed-step plant, with its event times and the
    torque integral at every step."""
    loop = profiles.build_loop(profile, truck=truck, step_s=step_s, compensate=compensate,
                                     plant_factory=EventLoggingPlant)
    result = loop.run(duration_s)
    integral_time_s, integral = loop.plant.torque_integral()
    return FixedStepRun(result, loop.plant.logged_events(), integral, integral_time_s)


def transition_times(time_s: np.ndarray, gear: np.ndarray, locked: np.ndarray, step_s: float
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shift starts, shift ends and clutch locks from rows at every step: the start of the step in whose
    row the gear is first left (shift start); the row time at which the gear is first engaged (shift
    end) or the clutch first locked."""
    step_end = time_s[1:]
    return (step_end[(gear[:-1] > 0) & (gear[1:] == 0)] - step_s,
            step_end[(gear[:-1] == 0) & (gear[1:] > 0)],
            step_end[(locked[:-1] == 0) & (locked[1:] == 1)])


def recorded_events(result: RunResult, firing_tdc: np.ndarray) -> EventTimes:
    """Firing TDCs as given; shifts and clutch locks from a recording at every step (`transition_times`)."""
    return EventTimes(firing_tdc, *transition_times(result.column("time_s"), result.column("gear"),
                                                    result.column("clutch_locked"), result.step_s))


def aligned_rows(reference_time_s: np.ndarray, time_s: np.ndarray, step_s: float) -> np.ndarray:
    """Indices of the run's rows at the reference's times; every reference time must be a run row."""
    index = np.clip(np.searchsorted(time_s, reference_time_s - 0.5 * step_s), 0, max(time_s.size - 1, 0))
    if index.size and (time_s.size == 0 or np.max(np.abs(time_s[index] - reference_time_s)) > 1e-3 * step_s):
        raise UserInputError(
            f"the reference's grid must be a multiple of the run's step {step_s:g} s over the same duration"
        )
    return index


def cycle_mean_torques_nm(cycle_start_s: np.ndarray, time_s: np.ndarray, torque_integral_nm_s: np.ndarray
                          ) -> np.ndarray:
    """Mean torque over each window between consecutive cycle starts, from a run's torque integral
    (linear between its rows, exact for a fixed-step run)."""
    at_starts = np.interp(cycle_start_s, time_s, torque_integral_nm_s)
    return np.diff(at_starts) / np.diff(cycle_start_s)


def event_time_errors(reference_s: np.ndarray, run_s: np.ndarray) -> dict[str, float]:
    """For each reference event, the nearest run event's time minus its own: RMS, max, and both counts.
    Nearest rather than in order, so one extra or missing event (a clutch that chatters once more) costs
    its own error and does not shift every pairing after it."""
    if reference_s.size == 0 or run_s.size == 0:
        errors = rms_max(np.zeros(0))
    else:
        ordered = np.sort(run_s)
        right = np.clip(np.searchsorted(ordered, reference_s), 0, ordered.size - 1)
        left = np.clip(right - 1, 0, ordered.size - 1)
        nearest = np.where(np.abs(ordered[left] - reference_s) <= np.abs(ordered[right] - reference_s),
                           ordered[left], ordered[right])
        errors = rms_max(nearest - reference_s)
    return {**errors, "count": int(run_s.size), "reference_count": int(reference_s.size)}


def firing_tdc_errors(reference: np.ndarray, run: np.ndarray) -> dict[str, float]:
    """Firing-TDC time errors paired in order per cylinder (rows: time, cylinder number)."""
    errors = []
    for cylinder in np.unique(reference[:, 1]):
        ref = reference[reference[:, 1] == cylinder, 0]
        got = run[run[:, 1] == cylinder, 0]
        n = min(ref.size, got.size)
        errors.append(got[:n] - ref[:n])
    joined = np.concatenate(errors) if errors else np.zeros(0)
    return {**rms_max(joined), "count": int(run.shape[0]), "reference_count": int(reference.shape[0])}


def errors_against_reference(reference: ReferenceResult, fixed: FixedStepRun) -> dict[str, dict[str, float]]:
    """Every reported error of a fixed-step run against the reference (see the module docstring)."""
    ref = reference.run
    run = fixed.run
    ref_time = ref.column("time_s")
    rows = aligned_rows(ref_time, run.column("time_s"), run.step_s)
    errors = {name: rms_max(run.column(name)[rows] - ref.column(name)) for name in GRID_SIGNALS}
    errors["crank_angle_deg"] = rms_max(phase_error_deg(run.column("crank_angle_deg")[rows],
                                                        ref.column("crank_angle_deg")))
    _, ref_means, run_means = cycle_mean_torques(reference, fixed)
    errors["engine_torque_nm"] = rms_max(run_means - ref_means)
    events = reference.events
    errors["firing_tdc_s"] = firing_tdc_errors(events.firing_tdc, fixed.events.firing_tdc)
    errors["shift_start_s"] = event_time_errors(events.shift_start_s, fixed.events.shift_start_s)
    errors["shift_end_s"] = event_time_errors(events.shift_end_s, fixed.events.shift_end_s)
    errors["clutch_lock_s"] = event_time_errors(events.clutch_lock_s, fixed.events.clutch_lock_s)
    return errors


def trimmed_reference(reference: ReferenceResult, start_s: float) -> ReferenceResult:
    """The reference from start_s on: its rows, its events and the cycles that start there or later."""
    run = reference.run
    keep = run.column("time_s") >= start_s - 0.5 * run.step_s
    events = reference.events
    cycles = reference.cycle_start_s >= start_s
    return replace(reference, run=replace(run, data=run.data[keep]), events=_events_from(events, start_s),
                   cycle_start_s=reference.cycle_start_s[cycles],
                   cycle_torque_integral_nm_s=reference.cycle_torque_integral_nm_s[cycles])


def trimmed_fixed(fixed: FixedStepRun, start_s: float) -> FixedStepRun:
    """A fixed-step run from start_s on (its torque integral stays whole: it is read at cycle starts)."""
    run = fixed.run
    keep = run.column("time_s") >= start_s - 0.5 * run.step_s
    return replace(fixed, run=replace(run, data=run.data[keep]), events=_events_from(fixed.events, start_s))


def _events_from(events: EventTimes, start_s: float) -> EventTimes:
    return EventTimes(events.firing_tdc[events.firing_tdc[:, 0] >= start_s],
                      *(times[times >= start_s] for times in (events.shift_start_s, events.shift_end_s,
                                                              events.clutch_lock_s)))


def window_errors(reference: ReferenceResult, fixed: FixedStepRun, start_s: float) -> dict[str, dict]:
    """`errors_against_reference` over the part of both runs from start_s on (a compare window whose
    runs start a little earlier, at a snapshot)."""
    return errors_against_reference(trimmed_reference(reference, start_s), trimmed_fixed(fixed, start_s))


def cycle_mean_torques(reference: ReferenceResult, fixed: FixedStepRun
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cycle-mean torque of both runs over each of the reference's 720 deg cycles, as `hilbench
    compare` measures it: (the cycles' end times, the reference's means, the run's means)."""
    starts = reference.cycle_start_s
    if starts.size < 2:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    ref_means = np.diff(reference.cycle_torque_integral_nm_s) / np.diff(starts)
    run_means = cycle_mean_torques_nm(starts, fixed.integral_time_s, fixed.torque_integral_nm_s)
    return starts[1:], ref_means, run_means


@dataclass(frozen=True)
class ComparedRuns:
    """The three runs of a comparison: the reference, the compensated and the uncompensated fixed step."""

    profile: str
    truck: str
    step_s: float
    compile_s: float
    reference: ReferenceResult
    compensated: FixedStepRun
    uncompensated: FixedStepRun

    def summary(self) -> dict:
        return comparison_summary(self.profile, self.truck, self.step_s, self.compile_s, self.reference,
                                  self.compensated, self.uncompensated)


def open_loop_runs(profile: OpenLoopProfile, truck: Truck, step_s: float, duration_s: float,
                   rtol: float = DEFAULT_RTOL) -> ComparedRuns:
    """The reference, the compensated and the uncompensated run of one open-loop profile at one step.
    Numba's compilation (or cache load) happens in a short warm-up first and is reported apart."""
    road = list(profile.road)
    schedule = list(profile.schedule)

    def reference_plant() -> Plant:
        plant = Plant(truck, step_s=step_s, road=road)
        profiles.apply_initial(profile, plant)
        return plant

    def fixed_plant(compensate: bool) -> Plant:
        plant = fixed_step_plant(truck, step_s, compensate, road)
        profiles.apply_initial(profile, plant)
        return plant

    profiles.check_schedule(profile, reference_plant())
    warm_up = time.perf_counter()
    warm_s = min(duration_s, WARM_UP_S)
    run_reference(reference_plant(), schedule, warm_s, 1, rtol)
    for compensate in (True, False):
        run_fixed_step(fixed_plant(compensate), schedule, warm_s)
    compile_s = time.perf_counter() - warm_up

    reference = run_reference(reference_plant(), schedule, duration_s, 1, rtol)
    fixed = [run_fixed_step(fixed_plant(compensate), schedule, duration_s) for compensate in (True, False)]
    return ComparedRuns(str(profile.path), truck.name, step_s, compile_s, reference, *fixed)


def compare_profile(profile: OpenLoopProfile, truck: Truck, step_s: float, duration_s: float,
                    rtol: float = DEFAULT_RTOL) -> dict:
    """`open_loop_runs` with every error against the reference, wall times, real-time factors and speed
    gains (JSON-ready)."""
    return open_loop_runs(profile, truck, step_s, duration_s, rtol).summary()


def closed_loop_runs(profile: DriveProfile, step_s: float, duration_s: float, rtol: float = CLOSED_LOOP_RTOL,
                     truck: str | None = None) -> ComparedRuns:
    """The same runs of a closed-loop drive profile: the loop around the reference's plant, then around
    the compensated and the uncompensated fixed-step plant. Each loop compiles (or loads) its kernels in a
    warm-up task before its timed run; their sum is compile_s."""
    reference = run_closed_reference(profile, truck=truck, step_s=step_s, duration_s=duration_s, rtol=rtol)
    fixed = [run_fixed_step_loop(profile, step_s, compensate, duration_s, truck)
             for compensate in (True, False)]
    compile_s = reference.run.compile_time_s + sum(f.run.compile_time_s for f in fixed)
    truck_name = load_truck(truck or profile.truck or DEFAULT_TRUCK).name
    return ComparedRuns(str(profile.path), truck_name, step_s, compile_s, reference, *fixed)


def compare_drive_profile(profile: DriveProfile, step_s: float, duration_s: float,
                          rtol: float = CLOSED_LOOP_RTOL, truck: str | None = None) -> dict:
    """`closed_loop_runs` as the JSON-ready comparison."""
    return closed_loop_runs(profile, step_s, duration_s, rtol, truck).summary()


def comparison_summary(profile: str, truck: str, step_s: float, compile_s: float, reference: ReferenceResult,
                       compensated: FixedStepRun, uncompensated: FixedStepRun) -> dict:
    """The JSON-ready comparison: one row per run (reference first) with wall time, real-time factor,
    speed gain against the reference, outcome and, for the fixed-step runs, every error."""
    ref_run = reference.run
    rows = [{
        "configuration": "reference_variable_step",
        "method": reference.method,
        "rtol": reference.rtol,
        "wall_time_s": ref_run.wall_time_s,
        "realtime_factor": ref_run.real_time_factor,
        "speed_gain": 1.0,
        "rhs_calls": reference.rhs_calls,
        "segments": reference.segments,
        "success": ref_run.success,
        "message": ref_run.message,
    }]
    for name, fixed in (("fixed_step_compensated", compensated), ("fixed_step_uncompensated", uncompensated)):
        rows.append({
            "configuration": name,
            "wall_time_s": fixed.run.wall_time_s,
            "realtime_factor": fixed.run.real_time_factor,
            "speed_gain": ref_run.wall_time_s / max(fixed.run.wall_time_s, 1e-9),
            "success": fixed.run.success,
            "message": fixed.run.message,
            "errors": errors_against_reference(reference, fixed),
        })
    return {
        "profile": profile,
        "truck": truck,
        "step_s": step_s,
        "sim_time_s": ref_run.simulated_time_s,
        "compile_s": compile_s,
        "rows": rows,
    }
