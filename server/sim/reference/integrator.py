"""Variable-step reference of the plant: the fixed-step kernel's equations integrated by scipy's solve_ivp.

One definition of each equation: the right-hand side is `kernel.plant_derivatives` with the pointwise
crankshaft torque `kernel.crank_torque_nm` and the slowly varying terms `kernel.held_terms` evaluated at
every call (the kernel holds them over a step); the transitions are the model's own `apply_clutch_event`,
`apply_motion_event`, `check_mode_holds`, `start_gear_change` and `end_shift`; recorded rows come from
`kernel.record_row`, so the columns and names are those of `hilbench run`.

Integration. DOP853 (explicit Runge-Kutta of order 8 with 7th-order dense output) at rtol 1e-9 by
default (`DEFAULT_RTOL`), atol = rtol times a per-state scale (`ATOL_SCALE`). Why DOP853: between two
events the right-hand side is smooth and not stiff (the drive chain's fastest mode, the gearbox input
on the shaft while the clutch slips, is a few hundred rad/s, against steps of a few hundred microseconds
that the crank torque needs anyway), so a high-order explicit method takes the fewest right-hand-side
calls at tight tolerances; Radau or LSODA would add a finite-difference Jacobian and an LU
factorisation per step for no stability they are needed for.

Events, each located by solve_ivp's root finder and applied at its instant, after which the integration
restarts from the new state (terminal events):
- every stroke boundary of every cylinder (for the V8: each 90 deg of crank angle), so no step spans a
  stroke change or a combustion start; at a firing TDC the cylinder latches its quantity; at 720 deg
  the crank angle wraps to 0;
- clutch lock (`kernel.clutch_event_g`), truck at rest (`kernel.motion_event_g`), and the breakaway of a
  locked clutch or of a truck at rest (the conditions of `kernel.check_mode_holds` as crossings);
- scheduled inputs and the end of a shift at their exact times (integration stops there).

`ReferenceIntegrator` is that integration advanced piece by piece; `run_reference` drives it through an
open-loop schedule, `reference_plant.ReferencePlant` through the closed loop's plant chunks.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.integrate import solve_ivp

from server.errors import UserInputError
from server.sim.plant import engine as en
from server.sim.plant import kernel as md
from server.sim.plant.stepper import Plant, RecordedRun, RunResult, ScheduleEntry

METHOD = "DOP853"
DEFAULT_RTOL = 1e-9
RTOL_RANGE = (1e-13, 1e-6)
Y_TORQUE_INTEGRAL_NM_S = md.X_SIZE  # extra state: integral of the crankshaft torque over time
Y_SIZE = md.X_SIZE + 1
NO_EVENT = -1.0
BOUNDARY_TOLERANCE_RAD = 1e-9  # crank angles closer than this are the same boundary
BOUNDARY_OFFSET_RAD = 1e-12  # a crank event leaves the angle this far past its boundary (strokes unambiguous)
BREAKAWAY_MARGIN = 1e-9  # relative: the limit a located breakaway is checked against
EVENT_KINDS = ("crank_up", "crank_down", "clutch_lock", "truck_at_rest", "breakaway")

# absolute tolerance = rtol * this scale, per state (units of the state)
ATOL_SCALE = np.ones(Y_SIZE)
ATOL_SCALE[md.X_SHAFT_TWIST_RAD] = 1e-3
ATOL_SCALE[md.X_CHARGE_AIR_PRESSURE_PA] = 1e5
ATOL_SCALE[md.X_ENGINE_WORK_J:md.X_FUEL_G] = 1e3
ATOL_SCALE[Y_TORQUE_INTEGRAL_NM_S] = 1e2


@dataclass(frozen=True)
class EventTimes:
    """When a run put its transitions, s: firing TDCs as (time, cylinder number) rows, the starts of
    shifts (gear left) and their ends (gear engaged), clutch locks."""

    firing_tdc: np.ndarray
    shift_start_s: np.ndarray
    shift_end_s: np.ndarray
    clutch_lock_s: np.ndarray


@dataclass(frozen=True)
class ReferenceResult:
    """The reference run: the recorded rows (same names and grid as `hilbench run`), the exact event
    times, the 720 deg cycle starts (crank angle wraps) with the torque integral there (for cycle-mean
    torques), and what the solver did."""

    run: RecordedRun
    events: EventTimes
    cycle_start_s: np.ndarray
    cycle_torque_integral_nm_s: np.ndarray
    rtol: float
    method: str
    rhs_calls: int
    segments: int


def check_rtol(rtol: float) -> float:
    """The relative tolerance, within RTOL_RANGE."""
    lo, hi = RTOL_RANGE
    if not (math.isfinite(rtol) and lo <= rtol <= hi):
        raise UserInputError(f"rtol must be within [{lo:g}, {hi:g}], got {rtol}")
    return float(rtol)


@njit(cache=True, nogil=True)
def reference_derivatives(y, modes, z, u, t, held, cylinder_torque, aux):
    """dy/dt at y: the plant's derivatives with the pointwise crank torque and the held terms evaluated
    here, plus the fuel flow and the torque integral. Returns a new array (the solver keeps it)."""
    md.held_terms(y, modes, u, t, held)
    torque = md.crank_torque_nm(y, modes, z, u, t, cylinder_torque)
    dy = np.empty(Y_SIZE)
    md.plant_derivatives(y, modes, u, torque, held, t.ep, t.dp, t.vp, t.gear_ratio, dy, aux)
    dy[md.X_FUEL_G] = md.fuel_rate_gph(y, z, t) / 3600.0
    dy[Y_TORQUE_INTEGRAL_NM_S] = torque
    return dy


@njit(cache=True, nogil=True)
def breakaway_g(y, modes, z, u, t, held, cylinder_torque, aux):
    """Zero-crossing function (rising through 0) of `check_mode_holds`' conditions: a locked clutch's
    torque beyond its capacity, a resting truck's drive force beyond what holds it; NO_EVENT otherwise."""
    reference_derivatives(y, modes, z, u, t, held, cylinder_torque, aux)
    g = NO_EVENT
    if modes[md.M_CLUTCH] == 0 and modes[md.M_SHIFT_TARGET] < 0:
        g = abs(aux[md.A_CLUTCH_TORQUE_NM]) - aux[md.A_CLUTCH_CAPACITY_NM]
    if modes[md.M_MOTION] == 0:
        g = max(g, abs(aux[md.A_WHEEL_DRIVE_FORCE_N]) - aux[md.A_HOLDING_FORCE_N])
    return g


@njit(cache=True, nogil=True)
def record_rows(ys, first_step, decimation, modes, z, u, t, step_s, held, cylinder_torque, aux, out, out_row):
    """Rows for the states ys (columns are samples) at steps first_step, first_step + decimation, ...;
    the torques are pointwise at each sample. Leaves modes[M_STEP] at the last sample's step."""
    x = np.empty(Y_SIZE)
    for k in range(ys.shape[1]):
        for i in range(Y_SIZE):
            x[i] = ys[i, k]
        modes[md.M_STEP] = first_step + k * decimation
        md.held_terms(x, modes, u, t, held)
        torque = md.crank_torque_nm(x, modes, z, u, t, cylinder_torque)
        md.plant_derivatives(x, modes, u, torque, held, t.ep, t.dp, t.vp, t.gear_ratio, aux[md.A_SIZE:], aux)
        md.record_row(x, modes, z, u, t, step_s, torque, cylinder_torque, aux, out[out_row + k])


def shift_end_s(modes: np.ndarray, z: np.ndarray, step_s: float) -> float:
    """When the shift in progress ends (inf when none is): the kernel's end, at alpha of step
    M_SHIFT_END_STEP + 1 (the step from n dt to (n + 1) dt); on the grid the same product as the grid
    instant, so an ECU task there sees the gear engaged."""
    if modes[md.M_SHIFT_TARGET] < 0:
        return math.inf
    end_step = modes[md.M_SHIFT_END_STEP]
    alpha = z[md.Z_SHIFT_END_ALPHA]
    return (end_step + 1) * step_s if alpha == 1.0 else (end_step + alpha) * step_s


def stroke_boundaries_rad(cylinder_offset_rad: np.ndarray) -> np.ndarray:
    """Every crank angle at which some cylinder changes stroke, over three cycles around [0, 4 pi), so a
    boundary below and one above any angle in [0, 4 pi) are found by search."""
    four_pi = 4.0 * math.pi
    angles = np.sort(np.concatenate([(cylinder_offset_rad + k * math.pi) % four_pi for k in range(4)]))
    one_cycle = angles[np.concatenate([[True], np.diff(angles) > BOUNDARY_TOLERANCE_RAD])]
    return np.concatenate([one_cycle - four_pi, one_cycle, one_cycle + four_pi])


class EventLog:
    """The transitions an integration has put so far, in order; `sizes()` and `truncate()` let a
    snapshot and its restore take back what a run did after the snapshot."""

    def __init__(self) -> None:
        self.firing_tdc: list[tuple[float, int]] = []  # (time, cylinder number)
        self.shift_start_s: list[float] = []
        self.shift_end_s: list[float] = []
        self.clutch_lock_s: list[float] = []
        self.cycles: list[tuple[float, float]] = []  # (crank-angle wrap time, torque integral there)

    def _lists(self) -> tuple[list, ...]:
        return self.firing_tdc, self.shift_start_s, self.shift_end_s, self.clutch_lock_s, self.cycles

    def sizes(self) -> tuple[int, ...]:
        return tuple(len(entries) for entries in self._lists())

    def truncate(self, sizes: tuple[int, ...]) -> None:
        for entries, size in zip(self._lists(), sizes, strict=True):
            del entries[size:]

    def event_times(self) -> EventTimes:
        return EventTimes(
            firing_tdc=np.array(self.firing_tdc, dtype=float).reshape(-1, 2),
            shift_start_s=np.array(self.shift_start_s, dtype=float),
            shift_end_s=np.array(self.shift_end_s, dtype=float),
            clutch_lock_s=np.array(self.clutch_lock_s, dtype=float),
        )

    def cycle_starts(self) -> tuple[np.ndarray, np.ndarray]:
        """The crank-angle wrap times and the torque integral at each."""
        cycles = np.array(self.cycles, dtype=float).reshape(-1, 2)
        return cycles[:, 0].copy(), cycles[:, 1].copy()


class ReferenceIntegrator:
    """solve_ivp over the plant's equations, advanced piece by piece from `now_s`: the plant's own arrays
    (modes, z, u) are the discrete state, `y` the continuous one (the plant's x and the torque
    integral). A caller that changed the plant's inputs calls `take_inputs()` before the next piece,
    as the kernel imposes its inputs at every step start; `advance(stop_s, ...)` then integrates to
    stop_s, recording rows on the step grid, and leaves the plant's x at the new state."""

    def __init__(self, plant: Plant, rtol: float) -> None:
        self.plant = plant
        self.t = plant.tables
        self.rtol = check_rtol(rtol)
        self.atol = self.rtol * ATOL_SCALE
        self.y = np.zeros(Y_SIZE)
        self.y[:md.X_SIZE] = plant.x
        self.held = np.zeros(md.H_SIZE)
        self.cylinder_torque = np.zeros(plant.cylinders)
        self.aux = np.zeros(md.A_SIZE + Y_SIZE)  # aux, then room for a derivative vector
        self.boundaries = stroke_boundaries_rad(self.t.cylinder_offset_rad)
        self.firing_angle = (self.t.cylinder_offset_rad + 2.0 * math.pi) % (4.0 * math.pi)
        self.now_s = plant.time_s
        self.shift_end_s = math.inf  # when the shift in progress ends
        self.log = EventLog()
        self.failure = ""  # why the solver stopped ("" while it runs)
        self.rhs_calls = 0
        self.segments = 0
        self._load_kernels()

    def _load_kernels(self) -> None:
        """Call every compiled function the integration calls once, on scratch copies of the state, so
        numba compiles (or loads) them here and not at the first clutch lock, stop or shift of a timed
        run."""
        p = self.plant
        y, modes, z, u = self.y.copy(), p.modes.copy(), p.z.copy(), p.u.copy()
        held, torques, aux = self.held.copy(), self.cylinder_torque.copy(), self.aux.copy()
        reference_derivatives(y, modes, z, u, self.t, held, torques, aux)
        breakaway_g(y, modes, z, u, self.t, held, torques, aux)
        torque = md.crank_torque_nm(y, modes, z, u, self.t, torques)
        md.held_terms(y, modes, u, self.t, held)
        md.apply_held_inputs(y, modes, u)
        md.check_mode_holds(y, modes, aux)
        md.start_gear_change(y, modes, z, int(u[md.U_GEAR]), p.step_s, self.t)
        md.apply_clutch_event(y, modes, u, self.t, torque, held, aux[md.A_SIZE:], aux)
        md.apply_motion_event(y, modes, u, self.t, torque, held, aux[md.A_SIZE:], aux)
        modes[md.M_SHIFT_TARGET] = 1
        md.end_shift(y, modes, self.t)
        en.indicated_torque_from_quantity_nm(u[md.U_QUANTITY_BASE], self.t.ep)
        record_rows(y[:, None], 0, 1, modes, z, u, self.t, p.step_s, held, torques, aux,
                    np.zeros((1, len(p.signal_names))), 0)

    def derivatives(self, _time_s: float, y: np.ndarray) -> np.ndarray:
        p = self.plant
        return reference_derivatives(y, p.modes, p.z, p.u, self.t, self.held, self.cylinder_torque, self.aux)

    def refresh_aux(self) -> None:
        """aux at the present state (for the mode checks and the clutch capacity of this segment)."""
        self.derivatives(0.0, self.y)

    def pointwise_torque_nm(self) -> float:
        p = self.plant
        return md.crank_torque_nm(self.y, p.modes, p.z, p.u, self.t, self.cylinder_torque)

    def take_inputs(self) -> None:
        """After an input change, at now_s: what the kernel imposes at a step start (`apply_held_inputs`,
        a gear request), then the mode holds."""
        p = self.plant
        y = self.y
        md.apply_held_inputs(y, p.modes, p.u)
        gear_before = p.modes[md.M_GEAR]
        target_before = p.modes[md.M_SHIFT_TARGET]
        md.start_gear_change(y, p.modes, p.z, int(p.u[md.U_GEAR]), p.step_s, self.t)
        if gear_before > 0 and p.modes[md.M_GEAR] == 0:
            self.log.shift_start_s.append(self.now_s)
        if p.modes[md.M_SHIFT_TARGET] < 0 or p.modes[md.M_SHIFT_TARGET] != target_before:
            self.shift_end_s = shift_end_s(p.modes, p.z, p.step_s)
        self.refresh_aux()
        if md.check_mode_holds(y, p.modes, self.aux):
            self.refresh_aux()

    def record_now(self, out: np.ndarray, out_row: int, step: int) -> None:
        """The row of the present state (at grid step `step`) into out[out_row]."""
        p = self.plant
        record_rows(self.y[:, None], step, 1, p.modes, p.z, p.u, self.t, p.step_s, self.held,
                    self.cylinder_torque, self.aux, out, out_row)

    def advance(self, stop_s: float, out: np.ndarray, out_row: int, first_row_step: int, decimation: int,
                stop_after_tdc: bool = False) -> int:
        """Integrate from now_s to stop_s with every event on the way; rows at the grid steps
        first_row_step, + decimation, ... up to stop_s go to out[out_row:] (while it has room). With
        stop_after_tdc the piece ends at the first grid point after a firing TDC. A solver failure or
        a non-finite state ends it early with `failure` set. Returns the rows written."""
        p = self.plant
        step_s = p.step_s
        rows = 0
        next_step = first_row_step
        while self.now_s < stop_s and not self.failure:
            piece_stop_s = min(stop_s, self.shift_end_s)
            last_step = int(round(piece_stop_s / step_s))
            if last_step * step_s > piece_stop_s:
                last_step -= 1
            steps = np.arange(next_step, last_step + 1, decimation)[:max(out.shape[0] - out_row - rows, 0)]
            on_grid = steps * step_s
            t_eval = on_grid if on_grid.size and on_grid[-1] == piece_stop_s else np.append(on_grid,
                                                                                              piece_stop_s)
            sol, upper, lower = _integrate_segment(self, self.now_s, piece_stop_s, t_eval)
            self.segments += 1
            self.rhs_calls += sol.nfev
            if sol.status < 0:
                self.failure = f"solver failed at t = {self.now_s:.6f} s: {sol.message}"
                break
            samples = min(len(sol.t), on_grid.size)
            if samples:
                # contiguous, as the single-state calls' y[:, None]: one specialization of record_rows
                states = np.ascontiguousarray(sol.y[:, :samples])
                record_rows(states, int(steps[0]), decimation, p.modes, p.z, p.u, self.t, step_s, self.held,
                            self.cylinder_torque, self.aux, out, out_row + rows)
                rows += samples
                next_step += samples * decimation
            if sol.status == 1:
                kind, self.now_s, y_event = _first_event(sol)
                self.y[:] = y_event
                fired = _apply_event(self, kind, upper if kind == "crank_up" else lower)
                if stop_after_tdc and fired:
                    stop_s = min(stop_s, (math.floor(self.now_s / step_s) + 1) * step_s)
            else:
                self.now_s = piece_stop_s
                self.y[:] = sol.y[:, -1]
                if self.now_s >= self.shift_end_s:
                    md.end_shift(self.y, p.modes, self.t)
                    self.log.shift_end_s.append(self.now_s)
                    self.shift_end_s = math.inf
                    self.take_inputs()
                    if samples and on_grid[samples - 1] == self.now_s:  # the row after it, as the kernel's
                        self.record_now(out, out_row + rows - 1, int(steps[samples - 1]))
            if not np.all(np.isfinite(self.y)):
                self.failure = f"state became non-finite at t = {self.now_s:.6f} s"
        p.x[:] = self.y[:md.X_SIZE]
        return rows


def run_reference(plant: Plant, schedule: list[ScheduleEntry], duration_s: float, decimation: int = 1,
                  rtol: float = DEFAULT_RTOL) -> ReferenceResult:
    """Integrate the plant from its present state (as `profiles.apply_initial` left it, at step 0) for
    duration_s with the schedule applied at its exact times. Rows on the grid of `run_schedule` with the
    same plant: the start, then every `decimation` steps of `plant.step_s`. The plant ends in the final
    state (its step counter at the last row)."""
    if plant.step_count != 0:
        raise UserInputError(f"the reference starts at step 0, the plant is at step {plant.step_count}")
    if not (math.isfinite(duration_s) and 0.0 < duration_s <= 36000.0):
        raise UserInputError(f"duration must be within (0, 36000] s, got {duration_s}")
    if decimation < 1:
        raise UserInputError(f"decimation must be >= 1, got {decimation}")
    rtol = check_rtol(rtol)
    step_s = plant.step_s
    total_steps = int(round(duration_s / step_s))
    end_s = total_steps * step_s
    entries = sorted((e for e in schedule if e.time_s < end_s), key=lambda e: e.time_s)
    wall = time.perf_counter()
    run = ReferenceIntegrator(plant, rtol)
    n_rows = total_steps // decimation + 1
    out = np.zeros((n_rows, len(plant.signal_names)))
    stops = sorted({e.time_s for e in entries if e.time_s > 0.0} | {end_s})
    for entry in entries:
        if entry.time_s <= 0.0:
            _apply_entry(plant, entry)
    plant.latch_quantities()
    run.take_inputs()
    run.record_now(out, 0, 0)
    rows = 1
    for stop_s in stops:
        rows += run.advance(stop_s, out, rows, rows * decimation, decimation)
        if run.failure:
            break
        for entry in entries:
            if entry.time_s == stop_s:
                _apply_entry(plant, entry)
        run.take_inputs()
    wall = time.perf_counter() - wall
    success = not run.failure
    result = RunResult(plant.signal_names, out[:rows], (rows - 1) * decimation, step_s, wall, success,
                       run.failure or "ok", len(run.log.firing_tdc))
    return reference_result(result, run)


def reference_result(run_result: RecordedRun, run: ReferenceIntegrator) -> ReferenceResult:
    """A finished run's rows with the integrator's event times, cycle starts and solver figures."""
    cycle_start_s, cycle_integral = run.log.cycle_starts()
    return ReferenceResult(run_result, run.log.event_times(), cycle_start_s, cycle_integral, run.rtol, METHOD,
                           run.rhs_calls, run.segments)


def _apply_entry(plant: Plant, entry: ScheduleEntry) -> None:
    for name, value in entry.inputs.items():
        plant.set_input(name, value)
    plant.cut_cylinders(list(entry.cut_cylinders))


def _integrate_segment(run: ReferenceIntegrator, start_s: float, stop_s: float, t_eval: np.ndarray):
    """solve_ivp from start_s to stop_s in the present modes, stopping at the first event; returns the
    solution and the stroke boundaries above and below the crank angle at the start."""
    p = run.plant
    modes = p.modes
    theta = run.y[md.X_CRANK_ANGLE_RAD]
    b = run.boundaries
    upper = b[np.searchsorted(b, theta, side="right")]
    lower = b[np.searchsorted(b, theta, side="left") - 1]
    segment_aux = run.aux[:md.A_SIZE].copy()

    def crank_up(_t, y):
        return y[md.X_CRANK_ANGLE_RAD] - upper

    def crank_down(_t, y):
        return y[md.X_CRANK_ANGLE_RAD] - lower

    def clutch_lock(_t, y):
        return md.clutch_event_g.py_func(y, modes, segment_aux)

    def truck_at_rest(_t, y):
        return md.motion_event_g.py_func(y, modes)

    locked_or_resting = (modes[md.M_CLUTCH] == 0 and modes[md.M_SHIFT_TARGET] < 0) or modes[md.M_MOTION] == 0

    def breakaway(_t, y):
        if not locked_or_resting:
            return NO_EVENT
        return breakaway_g(y, modes, p.z, p.u, run.t, run.held, run.cylinder_torque, run.aux)

    events = [crank_up, crank_down, clutch_lock, truck_at_rest, breakaway]
    for event, direction in zip(events, (1.0, -1.0, -1.0, -1.0, 1.0), strict=True):
        event.terminal = True
        event.direction = direction
    sol = solve_ivp(run.derivatives, (start_s, stop_s), run.y, method=METHOD, t_eval=t_eval, events=events,
                    rtol=run.rtol, atol=run.atol, dense_output=False)
    return sol, upper, lower


def _first_event(sol) -> tuple[str, float, np.ndarray]:
    """The terminal event that ended the segment: (kind, time, state)."""
    best = None
    for kind, times, states in zip(EVENT_KINDS, sol.t_events, sol.y_events, strict=True):
        if times.size and (best is None or times[0] < best[1]):
            best = (kind, float(times[0]), states[0])
    return best


def _apply_event(run: ReferenceIntegrator, kind: str, angle: float) -> bool:
    """The transition of a located event at run.now_s; `angle` is the stroke boundary a crank event
    reached. Returns True when a cylinder latched its quantity (a firing TDC)."""
    p = run.plant
    y = run.y
    modes = p.modes
    now_s = run.now_s
    if kind in ("crank_up", "crank_down"):
        four_pi = 4.0 * math.pi
        boundary = angle
        if boundary >= four_pi - BOUNDARY_TOLERANCE_RAD:
            boundary -= four_pi
            run.log.cycles.append((now_s, y[Y_TORQUE_INTEGRAL_NM_S]))
        elif boundary < -BOUNDARY_TOLERANCE_RAD:
            boundary += four_pi
        past = BOUNDARY_OFFSET_RAD if kind == "crank_up" else -BOUNDARY_OFFSET_RAD
        y[md.X_CRANK_ANGLE_RAD] = (boundary + past) % four_pi
        fired = False
        if kind == "crank_up":
            for i in range(p.cylinders):
                if abs(run.firing_angle[i] - boundary) < BOUNDARY_TOLERANCE_RAD:
                    p.z[md.Z_INDICATED_TORQUE_BASE + i] = en.indicated_torque_from_quantity_nm(
                        p.u[md.U_QUANTITY_BASE + i], run.t.ep)
                    modes[md.M_CRANK_EVENTS] += 1
                    run.log.firing_tdc.append((now_s, i + 1))
                    fired = True
        return fired
    torque = run.pointwise_torque_nm()
    md.held_terms(y, modes, p.u, run.t, run.held)
    scratch = run.aux[md.A_SIZE:]
    if kind == "clutch_lock":
        md.apply_clutch_event(y, modes, p.u, run.t, torque, run.held, scratch, run.aux)
        if modes[md.M_CLUTCH] == 0:
            run.log.clutch_lock_s.append(now_s)
    elif kind == "truck_at_rest":
        md.apply_motion_event(y, modes, p.u, run.t, torque, run.held, scratch, run.aux)
    else:
        # at the located root the torque (or force) equals its limit to within the root finder's
        # tolerance; the limits are shaved by BREAKAWAY_MARGIN so `check_mode_holds` sees the crossing
        run.refresh_aux()
        run.aux[md.A_CLUTCH_CAPACITY_NM] *= 1.0 - BREAKAWAY_MARGIN
        run.aux[md.A_HOLDING_FORCE_N] *= 1.0 - BREAKAWAY_MARGIN
        if not md.check_mode_holds(y, modes, run.aux):
            raise RuntimeError(f"breakaway located at t = {now_s} s but no mode changed")
    md.apply_held_inputs(y, modes, p.u)
    run.refresh_aux()
    return False
