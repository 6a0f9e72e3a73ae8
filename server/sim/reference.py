"""Variable-step reference of the plant: the fixed-step kernel's equations integrated by scipy's solve_ivp.

One definition of each equation: the right-hand side is `model.plant_derivatives` with the pointwise
crankshaft torque `model.crank_torque_nm` and the slowly varying terms `model.held_terms` evaluated at
every call (the kernel holds them over a step); the transitions are the model's own `apply_clutch_event`,
`apply_motion_event`, `check_mode_holds`, `start_gear_change` and `end_shift`; recorded rows come from
`model.record_row`, so the columns and names are those of `hilbench run`.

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
- clutch lock (`model.clutch_event_g`), truck at rest (`model.motion_event_g`), and the breakaway of a
  locked clutch or of a truck at rest (the conditions of `model.check_mode_holds` as crossings);
- scheduled inputs and the end of a shift at their exact times (integration stops there).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.integrate import solve_ivp

from server.errors import UserInputError
from server.sim import engine as en
from server.sim import model as md
from server.sim.runner import Plant, RunResult, ScheduleEntry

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

    run: RunResult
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


def stroke_boundaries_rad(cylinder_offset_rad: np.ndarray) -> np.ndarray:
    """Every crank angle at which some cylinder changes stroke, over three cycles around [0, 4 pi), so a
    boundary below and one above any angle in [0, 4 pi) are found by search."""
    four_pi = 4.0 * math.pi
    angles = np.sort(np.concatenate([(cylinder_offset_rad + k * math.pi) % four_pi for k in range(4)]))
    one_cycle = angles[np.concatenate([[True], np.diff(angles) > BOUNDARY_TOLERANCE_RAD])]
    return np.concatenate([one_cycle - four_pi, one_cycle, one_cycle + four_pi])


class _Integration:
    """The state of one reference run between events (the Plant's arrays, the torque integral)."""

    def __init__(self, plant: Plant, rtol: float) -> None:
        self.plant = plant
        self.t = plant.tables
        self.rtol = rtol
        self.atol = rtol * ATOL_SCALE
        self.y = np.zeros(Y_SIZE)
        self.y[:md.X_SIZE] = plant.x
        self.held = np.zeros(md.H_SIZE)
        self.cylinder_torque = np.zeros(plant.cylinders)
        self.aux = np.zeros(md.A_SIZE + Y_SIZE)  # aux, then room for a derivative vector
        self.boundaries = stroke_boundaries_rad(self.t.cylinder_offset_rad)
        self.firing_angle = (self.t.cylinder_offset_rad + 2.0 * math.pi) % (4.0 * math.pi)
        self.rhs_calls = 0
        self.segments = 0

    def derivatives(self, _time_s: float, y: np.ndarray) -> np.ndarray:
        p = self.plant
        return reference_derivatives(y, p.modes, p.z, p.u, self.t, self.held, self.cylinder_torque, self.aux)

    def refresh_aux(self) -> None:
        """aux at the present state (for the mode checks and the clutch capacity of this segment)."""
        self.derivatives(0.0, self.y)

    def pointwise_torque_nm(self) -> float:
        p = self.plant
        return md.crank_torque_nm(self.y, p.modes, p.z, p.u, self.t, self.cylinder_torque)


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
    run = _Integration(plant, rtol)
    log: dict[str, list] = {"tdc": [], "shift_start": [], "shift_end": [], "lock": [], "cycle": []}
    n_rows = total_steps // decimation + 1
    out = np.zeros((n_rows, len(plant.signal_names)))

    now_s = 0.0
    pending = 0
    while pending < len(entries) and entries[pending].time_s <= 0.0:
        _apply_entry(plant, entries[pending])
        pending += 1
    plant.latch_quantities()
    shift_end_s = _apply_inputs(run, now_s, step_s, math.inf, log)
    record_rows(run.y[:, None], 0, decimation, plant.modes, plant.z, plant.u, run.t, step_s, run.held,
                run.cylinder_torque, run.aux, out, 0)
    rows = 1
    success, message = True, "ok"
    while now_s < end_s:
        stop_s = min(end_s, shift_end_s, entries[pending].time_s if pending < len(entries) else math.inf)
        grid_s = np.arange(rows, n_rows) * (decimation * step_s)
        on_grid = grid_s[(grid_s > now_s) & (grid_s <= stop_s)]
        t_eval = on_grid if on_grid.size and on_grid[-1] == stop_s else np.append(on_grid, stop_s)
        sol, upper, lower = _integrate_segment(run, now_s, stop_s, t_eval)
        run.segments += 1
        run.rhs_calls += sol.nfev
        if sol.status < 0:
            success, message = False, f"solver failed at t = {now_s:.6f} s: {sol.message}"
            break
        samples = min(len(sol.t), on_grid.size)
        if samples:
            record_rows(sol.y[:, :samples], rows * decimation, decimation, plant.modes, plant.z, plant.u,
                        run.t, step_s, run.held, run.cylinder_torque, run.aux, out, rows)
            rows += samples
        if sol.status == 1:
            kind, now_s, y_event = _first_event(sol)
            run.y[:] = y_event
            _apply_event(run, kind, upper if kind == "crank_up" else lower, now_s, log)
        else:
            now_s = stop_s
            run.y[:] = sol.y[:, -1]
            if now_s >= shift_end_s:
                md.end_shift(run.y, plant.modes, run.t)
                log["shift_end"].append(now_s)
            while pending < len(entries) and entries[pending].time_s <= now_s:
                _apply_entry(plant, entries[pending])
                pending += 1
            shift_end_s = _apply_inputs(run, now_s, step_s, shift_end_s, log)
        if not np.all(np.isfinite(run.y)):
            success, message = False, f"state became non-finite at t = {now_s:.6f} s"
            break
    plant.x[:] = run.y[:md.X_SIZE]
    wall = time.perf_counter() - wall
    events = EventTimes(
        firing_tdc=np.array(log["tdc"], dtype=float).reshape(-1, 2),
        shift_start_s=np.array(log["shift_start"]),
        shift_end_s=np.array(log["shift_end"]),
        clutch_lock_s=np.array(log["lock"]),
    )
    cycles = np.array(log["cycle"], dtype=float).reshape(-1, 2)
    result = RunResult(plant.signal_names, out[:rows], (rows - 1) * decimation, step_s, wall, success,
                       message, len(log["tdc"]))
    return ReferenceResult(result, events, cycles[:, 0], cycles[:, 1], rtol, METHOD, run.rhs_calls,
                           run.segments)


def _apply_entry(plant: Plant, entry: ScheduleEntry) -> None:
    for name, value in entry.inputs.items():
        plant.set_input(name, value)
    plant.cut_cylinders(list(entry.cut_cylinders))


def _apply_inputs(run: _Integration, now_s: float, step_s: float, shift_end_s: float, log: dict) -> float:
    """After an input change: the inputs the kernel applies at a step start (charge-air pressure, the
    engine speed hold, a gear request), then the mode holds. Returns the time the shift in progress
    ends (inf when none)."""
    p = run.plant
    y = run.y
    _apply_held_inputs(run)
    gear_before = p.modes[md.M_GEAR]
    target_before = p.modes[md.M_SHIFT_TARGET]
    md.start_gear_change(y, p.modes, p.z, int(p.u[md.U_GEAR]), step_s, run.t)
    if gear_before > 0 and p.modes[md.M_GEAR] == 0:
        log["shift_start"].append(now_s)
    if p.modes[md.M_SHIFT_TARGET] < 0:
        shift_end_s = math.inf
    elif p.modes[md.M_SHIFT_TARGET] != target_before:
        steps = (p.modes[md.M_SHIFT_END_STEP] - p.modes[md.M_STEP]) + p.z[md.Z_SHIFT_END_ALPHA]
        shift_end_s = now_s + steps * step_s
    run.refresh_aux()
    if md.check_mode_holds(y, p.modes, run.aux):
        run.refresh_aux()
    return shift_end_s


def _apply_held_inputs(run: _Integration) -> None:
    """What the kernel imposes at every step start (`model.apply_held_inputs`)."""
    md.apply_held_inputs(run.y, run.plant.modes, run.plant.u)


def _integrate_segment(run: _Integration, start_s: float, stop_s: float, t_eval: np.ndarray):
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


def _apply_event(run: _Integration, kind: str, angle: float, now_s: float, log: dict) -> None:
    """The transition of a located event; `angle` is the stroke boundary a crank event reached."""
    p = run.plant
    y = run.y
    modes = p.modes
    if kind in ("crank_up", "crank_down"):
        four_pi = 4.0 * math.pi
        boundary = angle
        if boundary >= four_pi - BOUNDARY_TOLERANCE_RAD:
            boundary -= four_pi
            log["cycle"].append((now_s, y[Y_TORQUE_INTEGRAL_NM_S]))
        elif boundary < -BOUNDARY_TOLERANCE_RAD:
            boundary += four_pi
        past = BOUNDARY_OFFSET_RAD if kind == "crank_up" else -BOUNDARY_OFFSET_RAD
        y[md.X_CRANK_ANGLE_RAD] = (boundary + past) % four_pi
        if kind == "crank_up":
            for i in range(p.cylinders):
                if abs(run.firing_angle[i] - boundary) < BOUNDARY_TOLERANCE_RAD:
                    p.z[md.Z_INDICATED_TORQUE_BASE + i] = en.indicated_torque_from_quantity_nm(
                        p.u[md.U_QUANTITY_BASE + i], run.t.ep)
                    modes[md.M_CRANK_EVENTS] += 1
                    log["tdc"].append((now_s, i + 1))
        return
    torque = run.pointwise_torque_nm()
    md.held_terms(y, modes, p.u, run.t, run.held)
    scratch = run.aux[md.A_SIZE:]
    if kind == "clutch_lock":
        md.apply_clutch_event(y, modes, p.u, run.t, torque, run.held, scratch, run.aux)
        if modes[md.M_CLUTCH] == 0:
            log["lock"].append(now_s)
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
    _apply_held_inputs(run)
    run.refresh_aux()
