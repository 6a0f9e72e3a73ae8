"""Fixed-step executor of the plant: named inputs, chunks, snapshots, open-loop schedules.

`Plant` owns one compiled truck (`kernel.PlantTables`) and its state arrays; it checks every input at the
edge and hands arrays to `kernel.advance_chunk`. `run_schedule` plays an open-loop schedule (input
changes at given times, rounded to the step grid) and returns a `RunResult` with one column per signal.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from server.errors import UserInputError
from server.sim.plant import drivetrain as dt
from server.sim.plant import engine as en
from server.sim.plant import kernel as md
from server.sim.plant import turbo as tb
from server.sim.plant import vehicle as vh
from server.sim.trucks.params import AMBIENT_PRESSURE_BAR, Truck

STEP_MIN_S = 50e-6
FINE_STEP_MIN_S = 5e-6  # with fine_step: convergence studies, 100 times finer than the default step
STEP_MAX_S = 2e-3
DEFAULT_STEP_S = 500e-6
CRANK_EVENT_CAPACITY = 4096

# name -> (index in u, lowest, highest); quantities are per cylinder and handled apart
SCALAR_INPUTS = {
    "clutch": (md.U_CLUTCH, 0.0, 1.0),
    "brake": (md.U_BRAKE, 0.0, 1.0),
    "retarder": (md.U_RETARDER, 0.0, 1.0),
    "engine_brake": (md.U_ENGINE_BRAKE, 0.0, 1.0),
    "charge_air_pressure_bar": (md.U_CHARGE_AIR_PRESSURE_BAR, 0.5, 5.0),
    "engine_speed_hold_rpm": (md.U_ENGINE_SPEED_HOLD_RPM, 0.0, 3000.0),
}
QUANTITY_MAX_MG = 500.0


def check_step_s(step_s: float, fine_step: bool = False) -> float:
    """The base step, within 50 us .. 2 ms (from 5 us with `fine_step`, for convergence studies)."""
    low = FINE_STEP_MIN_S if fine_step else STEP_MIN_S
    if not (math.isfinite(step_s) and low <= step_s <= STEP_MAX_S):
        raise UserInputError(f"step must be within [{low:g}, {STEP_MAX_S:g}] s, got {step_s}")
    return float(step_s)


@dataclass(frozen=True)
class Snapshot:
    """A copy of the whole plant state (continuous, modes, latched values, inputs)."""

    x: np.ndarray
    modes: np.ndarray
    z: np.ndarray
    u: np.ndarray


@dataclass(frozen=True)
class ChunkResult:
    """What one call of the kernel did: steps, recorded rows, firing-TDC events (step, cylinder, alpha)."""

    steps: int
    rows: int
    crank_events: np.ndarray


class Plant:
    """One truck's plant at a fixed step, advanced in chunks with held inputs."""

    def __init__(self, truck: Truck, *, step_s: float = DEFAULT_STEP_S, compensate: bool = True,
                 road: list[tuple[float, float]] | None = None, fine_step: bool = False) -> None:
        self.truck = truck
        self.step_s = check_step_s(step_s, fine_step)
        self.compensate = bool(compensate)
        self.tables = md.compile_truck(truck, road)
        self.cylinders = truck.engine.cylinders
        self.turbo_params = tb.turbo_params_for(truck.engine)
        self.turbo_model = md.TURBO_INPUT
        n_x, n_m, n_z, n_u = md.state_sizes(self.cylinders)
        self.x = np.zeros(n_x)
        self.modes = np.zeros(n_m, dtype=np.int64)
        self.z = np.zeros(n_z)
        self.u = np.zeros(n_u)
        self.signal_names = md.signal_names(self.cylinders)
        self._events = np.zeros((CRANK_EVENT_CAPACITY, 3))
        self._work = md.work_array(self.cylinders)
        self.reset()

    # --- inputs ----------------------------------------------------------------------------------
    def set_input(self, name: str, value: float | list[float]) -> None:
        """Set one named input (checked): a SCALAR_INPUTS name, `gear`, or `injection_quantity_mg`
        (one value for every cylinder or a list with one per cylinder)."""
        if name == "injection_quantity_mg":
            values = list(value) if isinstance(value, list | tuple | np.ndarray) else [value] * self.cylinders
            if len(values) != self.cylinders:
                raise UserInputError(
                    f"injection_quantity_mg needs one value or {self.cylinders} values, got {len(values)}"
                )
            for i, q in enumerate(values):
                q = _finite(f"injection_quantity_mg[{i}]", q)
                if not 0.0 <= q <= QUANTITY_MAX_MG:
                    raise UserInputError(
                        f"injection_quantity_mg[{i}] must be within [0, {QUANTITY_MAX_MG:g}], got {q}"
                    )
                self.u[md.U_QUANTITY_BASE + i] = q
            return
        if name == "gear":
            gears = len(self.truck.gearbox.gears)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or not 0 <= value <= gears:
                raise UserInputError(f"gear must be an integer within [0, {gears}], got {value!r}")
            self.u[md.U_GEAR] = int(value)
            return
        if name not in SCALAR_INPUTS:
            allowed = ", ".join(sorted([*SCALAR_INPUTS, "gear", "injection_quantity_mg"]))
            raise UserInputError(f"unknown input {name!r}; inputs are {allowed}")
        index, lo, hi = SCALAR_INPUTS[name]
        number = _finite(name, value)
        if not lo <= number <= hi:
            raise UserInputError(f"{name} must be within [{lo:g}, {hi:g}], got {number}")
        self.u[index] = number

    def cut_cylinders(self, cylinders: list[int]) -> None:
        """Zero the quantity of the named cylinders (1-based numbers)."""
        for c in cylinders:
            if isinstance(c, bool) or not isinstance(c, int) or not 1 <= c <= self.cylinders:
                raise UserInputError(
                    f"cut_cylinders entries must be integers within [1, {self.cylinders}], got {c!r}"
                )
            self.u[md.U_QUANTITY_BASE + c - 1] = 0.0

    def set_turbo_model(self, physical: bool) -> None:
        """Physical: the mean-value turbocharger is integrated with the plant and gives the charge-air
        pressure (settled now at the present quantity and speed); otherwise the pressure is the input
        `charge_air_pressure_bar` (an open-loop profile, or a sampled model such as LOLIMOT)."""
        self.turbo_model = md.TURBO_PHYSICAL if physical else md.TURBO_INPUT
        self.modes[md.M_TURBO_MODEL] = self.turbo_model
        if physical:
            self.settle_turbo()
        else:
            self.x[md.X_TURBO_START:md.X_TURBO_END] = 0.0
            self.x[md.X_CHARGE_AIR_PRESSURE_PA] = self.u[md.U_CHARGE_AIR_PRESSURE_BAR] * en.PA_PER_BAR

    def settle_turbo(self) -> None:
        """The physical turbo's states at their equilibrium for the present mean quantity input and
        engine speed (a quiet start); the engine speed counts from 300 rpm, the turbo model's floor."""
        quantity = float(np.mean(self.u[md.U_QUANTITY_BASE:md.U_QUANTITY_BASE + self.cylinders]))
        lo, hi = tb.QUANTITY_RANGE_MG
        speed_rpm = self.x[md.X_ENGINE_SPEED_RAD_S] * md.RPM_PER_RAD_S
        speed_rpm = min(max(speed_rpm, tb.SPEED_RANGE_RPM[0]), tb.SPEED_RANGE_RPM[1])
        self.x[md.X_TURBO_START:md.X_TURBO_END] = tb.steady_state(
            self.turbo_params, min(max(quantity, lo), hi), speed_rpm)

    # --- state -----------------------------------------------------------------------------------
    def reset(self, *, engine_speed_rpm: float | None = None, vehicle_speed_kmh: float = 0.0, gear: int = 0,
              inputs: dict | None = None) -> None:
        """Time 0, crank angle 0 (the turbo model kept; a physical turbo settled). The inputs given are
        set first. With a gear engaged and the truck moving the gearbox input turns with the wheels; the
        engine speed defaults to that speed (clutch locked) or, in neutral or at rest, to idle."""
        self.x[:] = 0.0
        self.modes[:] = 0
        self.z[:] = 0.0
        self.u[:] = 0.0
        self.u[md.U_CLUTCH] = 1.0
        self.u[md.U_CHARGE_AIR_PRESSURE_BAR] = AMBIENT_PRESSURE_BAR
        self.set_input("gear", gear)
        for name, value in (inputs or {}).items():
            self.set_input(name, value)
        speed_m_s = _finite("vehicle_speed_kmh", vehicle_speed_kmh) / 3.6
        if not 0.0 <= speed_m_s <= 150.0 / 3.6:
            raise UserInputError(f"vehicle_speed_kmh must be within [0, 150], got {vehicle_speed_kmh}")
        t = self.tables
        wheel = speed_m_s / t.vp[vh.VP_DYNAMIC_RADIUS_M]
        gearbox = wheel * t.gear_ratio[gear, dt.GEAR_RATIO] * t.dp[dt.DP_AXLE_RATIO] if gear > 0 else 0.0
        if engine_speed_rpm is None:
            idle = self.truck.engine.idle_speed_rpm * math.pi / 30.0
            engine = gearbox if gear > 0 and speed_m_s > 0.0 else idle
        else:
            rpm = _finite("engine_speed_rpm", engine_speed_rpm)
            if not 0.0 <= rpm <= 3000.0:
                raise UserInputError(f"engine_speed_rpm must be within [0, 3000], got {rpm}")
            engine = rpm * math.pi / 30.0
        if gear == 0:
            gearbox = engine
        self.x[md.X_ENGINE_SPEED_RAD_S] = engine
        self.x[md.X_GEARBOX_INPUT_SPEED_RAD_S] = gearbox
        self.x[md.X_VEHICLE_SPEED_M_S] = speed_m_s
        self.modes[md.M_TURBO_MODEL] = self.turbo_model
        if self.turbo_model == md.TURBO_PHYSICAL:
            self.settle_turbo()
        else:
            self.x[md.X_CHARGE_AIR_PRESSURE_PA] = self.u[md.U_CHARGE_AIR_PRESSURE_BAR] * en.PA_PER_BAR
        self.modes[md.M_GEAR] = gear
        self.modes[md.M_SHIFT_TARGET] = -1
        self.modes[md.M_MOTION] = 1 if speed_m_s > 0.0 else 0
        if abs(engine - gearbox) < 1e-9 and self.u[md.U_CLUTCH] > 0.0:
            self.modes[md.M_CLUTCH] = 0
        else:
            self.modes[md.M_CLUTCH] = 1 if engine >= gearbox else -1
        self.latch_quantities()

    def latch_quantities(self) -> None:
        """Take the present quantity inputs as every cylinder's latched quantity (a steady start);
        cylinders past their firing TDC count as fired in this cycle."""
        t = self.tables
        for i in range(self.cylinders):
            q = self.u[md.U_QUANTITY_BASE + i]
            self.z[md.Z_INDICATED_TORQUE_BASE + i] = en.indicated_torque_from_quantity_nm(q, t.ep)
            phi = (self.x[md.X_CRANK_ANGLE_RAD] - t.cylinder_offset_rad[i]) % (4.0 * math.pi)
            self.modes[md.M_FIRED_BASE + i] = 1 if phi >= 2.0 * math.pi else 0

    def snapshot(self) -> Snapshot:
        """A copy of the whole state."""
        return Snapshot(self.x.copy(), self.modes.copy(), self.z.copy(), self.u.copy())

    def restore(self, snap: Snapshot) -> None:
        """Copy a snapshot back."""
        self.x[:] = snap.x
        self.modes[:] = snap.modes
        self.z[:] = snap.z
        self.u[:] = snap.u

    @property
    def step_count(self) -> int:
        return int(self.modes[md.M_STEP])

    @property
    def time_s(self) -> float:
        return self.step_count * self.step_s

    # --- stepping --------------------------------------------------------------------------------
    def _checked_advance(self, n_steps: int, out: np.ndarray | None, decimation: int) -> np.ndarray:
        """`advance`'s argument checks (shared by every plant class); returns out, or no rows."""
        if n_steps < 0:
            raise UserInputError(f"n_steps must be >= 0, got {n_steps}")
        if decimation < 1:
            raise UserInputError(f"decimation must be >= 1, got {decimation}")
        return np.zeros((0, len(self.signal_names))) if out is None else out

    def advance(self, n_steps: int, out: np.ndarray | None = None, out_row: int = 0, decimation: int = 1,
                stop_on_crank_event: bool = False) -> ChunkResult:
        """Advance n_steps (or to the first firing-TDC event), recording rows into out."""
        out = self._checked_advance(n_steps, out, decimation)
        steps, rows, n_events = md.advance_chunk(
            self.x, self.modes, self.z, self.u, self.tables, int(n_steps), self.step_s, self.compensate,
            out, int(out_row), int(decimation), self._events, bool(stop_on_crank_event), self._work,
        )
        kept = min(n_events, CRANK_EVENT_CAPACITY)
        return ChunkResult(int(steps), int(rows), self._events[:kept].copy())

    def advance_rows(self, n_steps: int, out: np.ndarray) -> int:
        """Advance n_steps >= 1 recording every step into out (rows >= n_steps) and return the steps done;
        the lean form of `advance` for a closed loop that calls it several times per ECU task (no
        argument checks beyond the shape, no copy of the crank-event log)."""
        if not 1 <= n_steps <= out.shape[0] or out.shape[1] != len(self.signal_names):
            raise UserInputError(f"advance_rows needs 1 <= n_steps <= {out.shape[0]} rows of "
                                 f"{len(self.signal_names)} signals, got n_steps={n_steps}, out {out.shape}")
        steps, _, _ = md.advance_chunk(
            self.x, self.modes, self.z, self.u, self.tables, n_steps, self.step_s, self.compensate,
            out, 0, 1, self._events, False, self._work,
        )
        return steps

    def observe(self) -> dict[str, float]:
        """The present value of every recorded signal (torques pointwise at the present crank angle),
        for code that samples the plant between chunks, such as an ECU task."""
        row = np.zeros(len(self.signal_names))
        _record_initial(self, row)
        return {name: float(value) for name, value in zip(self.signal_names, row, strict=True)}

    def energy_balance_j(self) -> dict[str, float]:
        """Every energy account since reset, J: engine work and where it went."""
        x = self.x
        t = self.tables
        je = t.ep[en.EP_INERTIA_KG_M2]
        jg = t.dp[dt.DP_GEARBOX_INERTIA_KG_M2]
        kinetic = 0.5 * (je * x[md.X_ENGINE_SPEED_RAD_S] ** 2 + jg * x[md.X_GEARBOX_INPUT_SPEED_RAD_S] ** 2
                         + t.vp[vh.VP_EQUIVALENT_MASS_KG] * x[md.X_VEHICLE_SPEED_M_S] ** 2)
        return {
            "engine_work_j": x[md.X_ENGINE_WORK_J],
            "kinetic_j": kinetic,
            "potential_j": t.vp[vh.VP_MASS_KG] * t.vp[vh.VP_GRAVITY_M_S2] * x[md.X_ALTITUDE_M],
            "shaft_elastic_j": 0.5 * t.dp[dt.DP_SHAFT_STIFFNESS_NM_RAD] * x[md.X_SHAFT_TWIST_RAD] ** 2,
            "engine_brake_j": x[md.X_ENGINE_BRAKE_WORK_J],
            "clutch_loss_j": x[md.X_CLUTCH_LOSS_J],
            "driveline_loss_j": x[md.X_DRIVELINE_LOSS_J],
            "shaft_damping_j": x[md.X_SHAFT_DAMPING_J],
            "retarder_j": x[md.X_RETARDER_WORK_J],
            "service_brake_j": x[md.X_SERVICE_BRAKE_WORK_J],
            "rolling_j": x[md.X_ROLLING_WORK_J],
            "aero_j": x[md.X_AERO_WORK_J],
            "event_j": x[md.X_EVENT_LOSS_J],
        }


def _finite(name: str, value: object) -> float:
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise UserInputError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise UserInputError(f"{name} must be finite, got {value!r}")
    return number


@dataclass(frozen=True)
class ScheduleEntry:
    """Inputs that change at time_s (applied at the grid point nearest to it)."""

    time_s: float
    inputs: dict = field(default_factory=dict)
    cut_cylinders: tuple[int, ...] = ()


class RecordedRun:
    """What every finished run offers: its `names` and `data` rows (time first), steps and wall time."""

    names: tuple[str, ...]
    data: np.ndarray
    steps: int
    step_s: float
    wall_time_s: float
    success: bool
    message: str
    compile_time_s: float

    @property
    def simulated_time_s(self) -> float:
        return self.steps * self.step_s

    @property
    def real_time_factor(self) -> float:
        return self.simulated_time_s / self.wall_time_s if self.wall_time_s > 0 else math.inf

    def column(self, name: str) -> np.ndarray:
        """One signal over time."""
        if name not in self.names:
            raise UserInputError(f"no signal {name!r}; signals are {', '.join(self.names)}")
        return self.data[:, self.names.index(name)]

    def timing_summary(self) -> dict[str, object]:
        """The keys every `--json` run summary shares: step, steps, times, real-time factor, outcome."""
        return {
            "step_s": self.step_s,
            "steps": self.steps,
            "simulated_time_s": self.simulated_time_s,
            "wall_time_s": self.wall_time_s,
            "compile_time_s": self.compile_time_s,
            "real_time_factor": self.real_time_factor,
            "success": self.success,
            "message": self.message,
        }

    def signals(self) -> dict[str, np.ndarray]:
        """Every column after time, by name: what `recording.write_recording` takes."""
        return {name: self.data[:, i] for i, name in enumerate(self.names) if i > 0}

    def final_values(self) -> dict[str, float]:
        """The last row by signal name."""
        if self.data.shape[0] == 0:
            return {}
        return {n: float(v) for n, v in zip(self.names, self.data[-1], strict=True)}


@dataclass(frozen=True)
class RunResult(RecordedRun):
    """A finished run: time first, one named column per signal, and how it went."""

    names: tuple[str, ...]
    data: np.ndarray  # rows x len(names)
    steps: int
    step_s: float
    wall_time_s: float
    success: bool
    message: str
    crank_events: int
    compile_time_s: float = 0.0  # kernel compile or cache load before the timed run


def run_schedule(
    plant: Plant, schedule: list[ScheduleEntry], duration_s: float, decimation: int = 1
) -> RunResult:
    """Play the schedule from the plant's current state for duration_s; the first row is the state at
    the start, then one row every `decimation` steps."""
    if not (math.isfinite(duration_s) and 0.0 < duration_s <= 36000.0):
        raise UserInputError(f"duration must be within (0, 36000] s, got {duration_s}")
    total = int(round(duration_s / plant.step_s))
    changes: dict[int, list[ScheduleEntry]] = {}
    for entry in schedule:
        changes.setdefault(int(round(entry.time_s / plant.step_s)), []).append(entry)
    start = plant.step_count
    n_rows = total // decimation + 1
    out = np.zeros((n_rows, len(plant.signal_names)))
    bounds = sorted({0, total, *[k for k in changes if 0 <= k < total]})
    if plant.step_count == 0:
        _apply(plant, changes.pop(0, []))
        plant.latch_quantities()
    _record_initial(plant, out[0])
    row = 1
    events = 0
    compile_start = time.perf_counter()
    plant.advance(0)  # compiles the kernel (or loads it from numba's cache) outside the timed run
    compile_s = time.perf_counter() - compile_start
    wall = time.perf_counter()
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        _apply(plant, changes.get(a, []))
        chunk = plant.advance(b - a, out, row, decimation)
        row += chunk.rows
        events += chunk.crank_events.shape[0]
    wall = time.perf_counter() - wall
    finite = bool(np.all(np.isfinite(out[:row])))
    message = "ok" if finite else "state became non-finite"
    return RunResult(plant.signal_names, out[:row], plant.step_count - start, plant.step_s, wall, finite,
                     message, events, compile_s)


def _apply(plant: Plant, entries: list[ScheduleEntry]) -> None:
    for entry in entries:
        for name, value in entry.inputs.items():
            plant.set_input(name, value)
        plant.cut_cylinders(list(entry.cut_cylinders))


def _record_initial(plant: Plant, row: np.ndarray) -> None:
    """The row at the start: torques pointwise at the initial crank angle."""
    cylinder_torque = np.zeros(plant.cylinders)
    torque = md.crank_torque_nm(plant.x, plant.modes, plant.z, plant.u, plant.tables, cylinder_torque)
    dx = np.zeros_like(plant.x)
    aux = np.zeros(md.A_SIZE)
    held = np.zeros(md.H_SIZE)
    md.held_terms(plant.x, plant.modes, plant.u, plant.tables, held)
    t = plant.tables
    md.plant_derivatives(plant.x, plant.modes, plant.u, torque, held, t.ep, t.dp, t.vp, t.gear_ratio, dx, aux)
    md.record_row(plant.x, plant.modes, plant.z, plant.u, plant.tables, plant.step_s, torque, cylinder_torque,
                  aux, row)
