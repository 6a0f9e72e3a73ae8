"""Error metrics of a fixed-step run against the variable-step reference of the same profile.

On the reference's time grid (every reference row must also be a row of the run: the reference grid
step is a whole multiple of the run's step):
- per-signal RMS and max of |run - reference| for engine_speed_rpm, vehicle_speed_kmh and
  charge_air_pressure_bar;
- crank_angle_deg as a phase error wrapped into [-360, 360) deg, so a wrap at 720 deg that one run
  has just passed and the other not yet is no error of 720 deg;
- engine_torque_nm as cycle means: the mean crankshaft torque over each of the reference's 720 deg
  cycles (between its exact crank-angle wraps). A fixed-step row's torque is what the kernel applied
  over the step before it, so the run's torque integral is exact on its grid and linear in between.
Event times, paired in order (firing TDCs per cylinder): firing TDCs come from the kernel's crank-event
log (step + alpha); shifts and clutch locks from the recording, so one step is their resolution in a
fixed-step run: a shift start (a gear request, applied at a step start) at the start of the step in
whose row it first shows, a shift end or a clutch lock (located inside a step) at the end of it.
The reference applies scheduled inputs at their exact times, the fixed-step runner at the nearest grid
point: a schedule time off the grid shows up as error of the fixed-step runs.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from server.errors import UserInputError
from server.sim import profiles
from server.sim.profiles import OpenLoopProfile
from server.sim.reference import DEFAULT_RTOL, EventTimes, ReferenceResult, run_reference
from server.sim.runner import (
    CRANK_EVENT_CAPACITY,
    STEP_MAX_S,
    ChunkResult,
    Plant,
    RunResult,
    ScheduleEntry,
    run_schedule,
)
from server.sim.trucks import Truck

ACCURACY_STEP_MIN_S = 1e-6  # the accuracy checks run steps below the bench's 50 us floor
GRID_SIGNALS = ("engine_speed_rpm", "vehicle_speed_kmh", "charge_air_pressure_bar")
WARM_UP_S = 0.02  # simulated time of the runs that compile (or load) the kernels before timing
MAX_TDC_PER_S = 3000.0 / 60.0 / 2.0 * 16  # 3000 rpm, up to 16 cylinders: firing TDCs per second


@dataclass(frozen=True)
class FixedStepRun:
    """A fixed-step run recorded at every step, with its event times and torque integral per row."""

    run: RunResult
    events: EventTimes
    torque_integral_nm_s: np.ndarray


class _EventLoggingPlant(Plant):
    """A Plant that keeps every firing-TDC event the kernel logs (chunks are split so the log never
    overflows) and accepts steps down to ACCURACY_STEP_MIN_S."""

    def __init__(self, truck: Truck, step_s: float, compensate: bool,
                 road: list[tuple[float, float]]) -> None:
        if not (math.isfinite(step_s) and ACCURACY_STEP_MIN_S <= step_s <= STEP_MAX_S):
            raise UserInputError(
                f"step must be within [{ACCURACY_STEP_MIN_S:g}, {STEP_MAX_S:g}] s, got {step_s}")
        super().__init__(truck, step_s=STEP_MAX_S, compensate=compensate, road=road)
        self.step_s = float(step_s)
        self.tdc_times_s: list[tuple[float, float]] = []
        self._max_chunk = max(1, int(CRANK_EVENT_CAPACITY / 2 / MAX_TDC_PER_S / self.step_s))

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
    return _EventLoggingPlant(truck, step_s, compensate, list(road or []))


def run_fixed_step(plant: Plant, schedule: list[ScheduleEntry], duration_s: float) -> FixedStepRun:
    """`run_schedule` at every step on a plant from `fixed_step_plant`, with its event times."""
    if not isinstance(plant, _EventLoggingPlant):
        raise UserInputError("run_fixed_step needs a plant from fixed_step_plant (it logs the firing TDCs)")
    result = run_schedule(plant, schedule, duration_s, 1)
    integral = np.concatenate([[0.0], np.cumsum(result.column("engine_torque_nm")[1:]) * result.step_s])
    tdc = np.array(plant.tdc_times_s, dtype=float).reshape(-1, 2)
    return FixedStepRun(result, recorded_events(result, tdc), integral)


def recorded_events(result: RunResult, firing_tdc: np.ndarray) -> EventTimes:
    """Shifts and clutch locks from a recording at every step: the start of the step in whose row the
    gear is first left (shift start); the row time at which the gear is first engaged (shift end) or
    the clutch first locked."""
    time_s = result.column("time_s")
    gear = result.column("gear")
    locked = result.column("clutch_locked")
    step_end = time_s[1:]
    return EventTimes(
        firing_tdc=firing_tdc,
        shift_start_s=step_end[(gear[:-1] > 0) & (gear[1:] == 0)] - result.step_s,
        shift_end_s=step_end[(gear[:-1] == 0) & (gear[1:] > 0)],
        clutch_lock_s=step_end[(locked[:-1] == 0) & (locked[1:] == 1)],
    )


def rms_max(errors: np.ndarray) -> dict[str, float]:
    """RMS and max of |errors| (0 for none)."""
    if errors.size == 0:
        return {"rms": 0.0, "max": 0.0}
    return {"rms": float(np.sqrt(np.mean(errors**2))), "max": float(np.max(np.abs(errors)))}


def phase_error_deg(angle_deg: np.ndarray, reference_deg: np.ndarray) -> np.ndarray:
    """Crank-angle difference wrapped into [-360, 360) deg (angles on the 720 deg cycle)."""
    return (angle_deg - reference_deg + 360.0) % 720.0 - 360.0


def aligned_rows(reference_time_s: np.ndarray, time_s: np.ndarray, step_s: float) -> np.ndarray:
    """Indices of the run's rows at the reference's times; every reference time must be a run row."""
    index = np.rint(reference_time_s / step_s).astype(np.int64)
    if index.size and (index[-1] >= time_s.size or np.max(np.abs(time_s[np.minimum(index, time_s.size - 1)]
                                                                 - reference_time_s)) > 1e-3 * step_s):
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
    """Run minus reference event times, paired in order: RMS, max, and both counts."""
    n = min(reference_s.size, run_s.size)
    return {**rms_max(run_s[:n] - reference_s[:n]), "count": int(run_s.size),
            "reference_count": int(reference_s.size)}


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
    starts = reference.cycle_start_s
    ref_means = np.diff(reference.cycle_torque_integral_nm_s) / np.diff(starts)
    run_means = cycle_mean_torques_nm(starts, run.column("time_s"), fixed.torque_integral_nm_s)
    errors["engine_torque_nm"] = rms_max(run_means - ref_means)
    events = reference.events
    errors["firing_tdc_s"] = firing_tdc_errors(events.firing_tdc, fixed.events.firing_tdc)
    errors["shift_start_s"] = event_time_errors(events.shift_start_s, fixed.events.shift_start_s)
    errors["shift_end_s"] = event_time_errors(events.shift_end_s, fixed.events.shift_end_s)
    errors["clutch_lock_s"] = event_time_errors(events.clutch_lock_s, fixed.events.clutch_lock_s)
    return errors


def compare_profile(profile: OpenLoopProfile, truck: Truck, step_s: float, duration_s: float,
                    rtol: float = DEFAULT_RTOL) -> dict:
    """The reference, the compensated and the uncompensated run of one profile at one step, with every
    error against the reference, wall times, real-time factors and speed gains (JSON-ready). Numba's
    compilation (or cache load) happens in a short warm-up first and is reported apart."""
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
    for compensate in (True, False):
        fixed = run_fixed_step(fixed_plant(compensate), schedule, duration_s)
        rows.append({
            "configuration": "fixed_step_compensated" if compensate else "fixed_step_uncompensated",
            "wall_time_s": fixed.run.wall_time_s,
            "realtime_factor": fixed.run.real_time_factor,
            "speed_gain": ref_run.wall_time_s / max(fixed.run.wall_time_s, 1e-9),
            "success": fixed.run.success,
            "message": fixed.run.message,
            "errors": errors_against_reference(reference, fixed),
        })
    return {
        "profile": str(profile.path),
        "truck": truck.name,
        "step_s": step_s,
        "sim_time_s": ref_run.simulated_time_s,
        "compile_s": compile_s,
        "rows": rows,
    }
