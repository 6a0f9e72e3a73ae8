"""The driver model (seeds/001 §3.5): follows a speed cycle by operating pedal, brake, clutch and gears.

`Driver.update(obs)` is called by the closed loop at a fixed period (`DriverParams.period_s`) with what a
driver sees (`controls.Observation`) and returns the `controls.DriverControls` to apply. It works in phases:

- standing: at rest in neutral with the brake held; waits out a cycle stop, then starts off;
- engaging: clutch pressed, the start gear requested, waiting for the gearbox to engage it;
- releasing: the clutch released progressively until it locks; at a start-off the pedal holds a fixed
  engine speed, after a shift the speed controller drives; the release pauses and the clutch goes back
  down when the engine speed falls toward idle, so the engine never stalls;
- driving: a PI on the speed error plus feed-forward of the grade, the driving resistances and the
  acceleration (limited by the truck's acceleration limits, VECTO Truck.vacc) sets the wheel force;
  the engine torque that gives it becomes the pedal through the engine's curves (the FMR's pedal map),
  a force below what the engine's drag gives becomes service brake. The shift strategy is VECTO's
  (Shift.md) with the AMT's foresight: up above the polygon's upshift line (or early, inside it, when the
  next gear keeps the gearbox's torque reserve), skipping gears that keep the reserve too, but only into a
  gear the truck can pull at the speed it will have when that gear pulls (the traction interruption
  costs speed on a grade); down below the downshift line, or at full load below the full-load plateau,
  into the highest gear that puts the engine back on the plateau; the gearbox's least time between
  shifts, and a delay before shifting back the other way, keep it from hunting;
- shifting: pedal released and clutch pressed while the gearbox changes gear (it interrupts the torque
  for its shift time), then releasing;
- stopping: clutch pressed near a stop (or the end of the cycle), braking with the planned deceleration
  until the truck is at rest.

Start-off and hill hold: the start gear is VECTO's (the highest gear with the start torque reserve for the
start acceleration up the present grade); the brake holds the truck on the grade until the clutch, as it
closes, transmits enough torque to hold it, then lets go; a truck rolling against its gear (backward) is
braked with all the brake, the clutch pressed, and started again from rest; on a grade the engine cannot
hold in the start gear the truck stays on the brake.

Physics guard: the task reports a run that leaves physics (`kernels.TASK_GUARD`): the truck moving
backward faster than 3 km/h for more than 5 s, the driver not doing what the cycle asks (standing or
starting off while it asks to drive) for more than 30 s, or the engine stalled with a gear in and the
clutch engaged (held below three quarters of idle for more than 2 s); a person's driving (a manual driver,
by hand or through the automated gearbox) is judged on the stalled engine alone (`kernels.manual_guard`).
`Driver.guard_message` names the instant, place, phase and cause.

With `cruise_kmh` set the driver presses the FMR's SET button near that speed and, while the cruise
control holds the speed, keeps its feet off the pedals (it still shifts and brakes for stops ahead).

The target speed is the lower of the cycle's speed and the look-ahead speed from which braking with the
planned deceleration meets every lower speed and stop ahead (`SpeedCycle.lookahead_target_kmh`).

The task itself is compiled (`kernels.driver_update`, on two state arrays), so the closed loop's
compiled periods run it without returning to Python; `Driver.update` runs the same kernel for every other
caller. A snapshot is a frozen `DriverState`, so a run is deterministic and restorable. A manual driver
(`Driver.manual(truck)`) takes the controls given with `set_controls`: through unchanged (clutch pedal and
gear as given), or through the automated gearbox (`automated`: a selected gear, or D). A person can take
over from the cycle-following driver at any moment (`take_over`); from then on the driver is manual.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from server.errors import UserInputError
from server.sim.driver import kernels as dk
from server.sim.driver.automated import (
    AMT_ENGAGED,
    AMT_NEUTRAL,
    AMT_SHIFTING,
    SELECT_DRIVE,
    TransmissionState,
    automated_controls,
)
from server.sim.driver.controls import DriverControls, Observation
from server.sim.driver.cycles import DISTANCE_BASED, SpeedCycle
from server.sim.driver.kernels import (
    DRIVING,
    ENGAGING,
    FINISHED,
    MANUAL,
    RELEASING,
    SHIFTING,
    STANDING,
    STOPPING,
    DriverTables,
)
from server.sim.ecu.fmr import fmr_params_for_engine
from server.sim.plant.vehicle import rolling_resistance_coefficient
from server.sim.trucks.params import Engine, Truck

__all__ = ["DRIVING", "ENGAGING", "FINISHED", "MANUAL", "RELEASING", "SHIFTING", "STANDING", "STOPPING",
           "Driver", "DriverParams", "DriverState"]
PHASE_NAMES = ("standing", "engaging", "releasing", "driving", "shifting", "stopping", "finished", "manual")


@dataclass(frozen=True)
class DriverParams:
    """Driver settings; every value is checked against its range, and against the truck by `Driver`."""

    period_s: float = 0.05  # the closed loop calls `update` this often, s
    speed_time_constant_s: float = 1.5  # P part: accelerate by speed error / this, 1/s
    speed_ki_per_s2: float = 0.05  # I part: m/s^2 of force per (m/s error * s)
    integral_limit_m_s2: float = 0.5  # anti-windup bound of the I part, m/s^2
    follow_acceleration_limits: bool = True  # limit the accel/decel asked for to the truck's vacc table
    brake_decel_m_s2: float = 0.5  # planned deceleration for stops and lower speeds ahead (<= vacc), m/s^2
    drivetrain_efficiency: float = 0.95  # the driver's estimate of gearbox and axle efficiency
    start_gear: int = 0  # 0: the start gear by the gearbox's start torque reserve (VECTO); else this gear
    start_engine_speed_rpm: float = 900.0  # engine speed the pedal holds while the clutch slips at start-off
    start_pedal_per_rpm: float = 0.002  # start-off pedal: P gain on the engine speed error, 1/rpm
    start_pedal_ki_per_rpm_s: float = 0.004  # start-off pedal: I gain, 1/(rpm s)
    start_max_pedal: float = 0.6
    clutch_release_s: float = 2.0  # clutch from pressed to released at start-off, s
    shift_clutch_release_s: float = 0.4  # the same after a shift, s
    anti_stall_margin_rpm: float = 80.0  # clutch goes down when the engine falls below idle + this, rpm
    anti_stall_press_s: float = 0.3  # ... at this pace (pressed from released), s
    upshift_speed_rpm: float = 1600.0  # thresholds used when the truck has no shift polygon, rpm
    downshift_speed_rpm: float = 900.0
    shift_margin_rpm: float = 100.0  # a gear chosen must run the engine this far above the downshift line
    max_gear_step: int = 2  # gears skipped at most per shift (with the gearbox's gear skipping)
    upshift_min_accel_m_s2: float = 0.1  # the gear shifted up to must still give this (VECTO's minimum)
    shift_delay_s: float = 6.0  # no shift back the other way this soon (VECTO's delays), unless forced
    stopping_speed_kmh: float = 6.0  # below this, with a stop ahead, clutch down and brake to rest
    stop_capture_m: float = 15.0  # at rest this close before a stop counts as at the stop, m
    hold_brake: float = 0.4  # brake held while standing (more on a grade, as it needs)
    start_threshold_kmh: float = 1.0  # start off when the target exceeds this, km/h
    cruise_kmh: float = 0.0  # > 0: press SET within 1 km/h of this speed, then leave the pedal to the FMR

    def __post_init__(self) -> None:
        ranges = {
            "period_s": (0.005, 1.0), "speed_time_constant_s": (0.1, 20.0), "speed_ki_per_s2": (0.0, 5.0),
            "integral_limit_m_s2": (0.0, 5.0), "brake_decel_m_s2": (0.05, 5.0),
            "drivetrain_efficiency": (0.5, 1.0), "start_engine_speed_rpm": (300.0, 3000.0),
            "start_pedal_per_rpm": (0.0, 0.1), "start_pedal_ki_per_rpm_s": (0.0, 0.1),
            "start_max_pedal": (0.05, 1.0), "clutch_release_s": (0.05, 20.0),
            "shift_clutch_release_s": (0.01, 10.0), "anti_stall_margin_rpm": (0.0, 1000.0),
            "anti_stall_press_s": (0.01, 10.0),
            "upshift_speed_rpm": (300.0, 5000.0), "downshift_speed_rpm": (200.0, 5000.0),
            "shift_margin_rpm": (0.0, 1000.0), "upshift_min_accel_m_s2": (0.0, 2.0),
            "shift_delay_s": (0.0, 60.0), "stopping_speed_kmh": (0.5, 30.0),
            "stop_capture_m": (0.0, 200.0), "hold_brake": (0.0, 1.0), "start_threshold_kmh": (0.1, 20.0),
            "cruise_kmh": (0.0, 130.0),
        }
        for name, (lo, hi) in ranges.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not (
                    math.isfinite(value) and lo <= value <= hi):
                raise UserInputError(f"driver.{name} must be within [{lo:g}, {hi:g}], got {value!r}")
        for name, lo, hi in (("start_gear", 0, 24), ("max_gear_step", 1, 6)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
                raise UserInputError(f"driver.{name} must be an integer within [{lo}, {hi}], got {value!r}")
        if not isinstance(self.follow_acceleration_limits, bool):
            raise UserInputError(
                f"driver.follow_acceleration_limits must be true or false, "
                f"got {self.follow_acceleration_limits!r}"
            )
        if self.downshift_speed_rpm >= self.upshift_speed_rpm:
            raise UserInputError(
                f"driver.downshift_speed_rpm must be below driver.upshift_speed_rpm "
                f"({self.upshift_speed_rpm:g}), got {self.downshift_speed_rpm:g}"
            )

    @classmethod
    def from_mapping(cls, values: dict, where: str = "driver") -> DriverParams:
        """Settings from a profile's mapping; an unknown key is an error naming `where` and the keys."""
        if not isinstance(values, dict):
            raise UserInputError(f"{where}: expected a mapping of driver settings")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise UserInputError(f"{where}: unknown key {unknown[0]!r}; keys are {', '.join(sorted(known))}")
        try:
            return cls(**values)
        except UserInputError as exc:
            raise UserInputError(f"{where}: {exc}") from None


@dataclass(frozen=True)
class DriverState:
    """Everything the driver remembers between updates (immutable: a snapshot is this value)."""

    phase: int = STANDING
    gear: int = 0  # gear requested from the gearbox
    pedal: float = 0.0
    brake: float = 0.0
    clutch_pedal: float = 0.0
    speed_integral_m_s2: float = 0.0
    start_integral: float = 0.0  # start-off pedal integrator
    start_off: bool = False  # releasing at a start-off (pedal holds engine speed) rather than after a shift
    last_time_s: float = math.nan
    last_shift_s: float = -math.inf
    last_upshift_s: float = -math.inf
    last_downshift_s: float = -math.inf
    served_stop_m: float = -math.inf  # the last stop waited out
    stop_until_s: float = math.nan  # end of the stop being waited out
    cruise_buttons: int = 0  # FMR cruise buttons pressed at this task
    cruise_pressed_s: float = -math.inf  # when SET was last pressed
    backward_since_s: float = math.nan  # the physics guard: since when the truck rolls back
    stalled_since_s: float = math.nan  # ... the engine has stalled
    content_s: float = math.nan  # ... the driver last did what the cycle asks
    cycle_ended: bool = False  # the truck has reached the cycle's end
    guard: int = 0  # the guard's verdict (kernels.GUARD_*) and where it tripped
    guard_phase: int = 0
    guard_gear: int = 0
    guard_time_s: float = math.nan
    guard_distance_m: float = math.nan
    guard_speed_kmh: float = math.nan
    acceleration_m_s2: float = 0.0  # the truck's acceleration, filtered (the shift strategy judges it)
    manual_controls: DriverControls = DriverControls()
    selector: int | None = None  # manual: None clutch pedal and gear as given, else automated.SELECT_*
    transmission: TransmissionState = TransmissionState()  # the automated gearbox's state
    taken_over: bool = False  # a person took over from the cycle-following driver


# DriverState's fields in the kernels' arrays
_FLOAT_FIELDS = (("pedal", dk.F_PEDAL), ("brake", dk.F_BRAKE), ("clutch_pedal", dk.F_CLUTCH_PEDAL),
                 ("speed_integral_m_s2", dk.F_SPEED_INTEGRAL_M_S2), ("start_integral", dk.F_START_INTEGRAL),
                 ("last_time_s", dk.F_LAST_TIME_S), ("last_shift_s", dk.F_LAST_SHIFT_S),
                 ("last_upshift_s", dk.F_LAST_UPSHIFT_S), ("last_downshift_s", dk.F_LAST_DOWNSHIFT_S),
                 ("served_stop_m", dk.F_SERVED_STOP_M), ("stop_until_s", dk.F_STOP_UNTIL_S),
                 ("cruise_pressed_s", dk.F_CRUISE_PRESSED_S), ("backward_since_s", dk.F_BACKWARD_SINCE_S),
                 ("stalled_since_s", dk.F_STALLED_SINCE_S), ("content_s", dk.F_CONTENT_S),
                 ("guard_time_s", dk.F_GUARD_TIME_S), ("guard_distance_m", dk.F_GUARD_DISTANCE_M),
                 ("guard_speed_kmh", dk.F_GUARD_SPEED_KMH), ("acceleration_m_s2", dk.F_ACCELERATION_M_S2))
_INT_FIELDS = (("phase", dk.I_PHASE), ("gear", dk.I_GEAR), ("start_off", dk.I_START_OFF),
               ("cruise_buttons", dk.I_CRUISE_BUTTONS), ("guard", dk.I_GUARD),
               ("guard_phase", dk.I_GUARD_PHASE), ("guard_gear", dk.I_GUARD_GEAR),
               ("cycle_ended", dk.I_CYCLE_ENDED))
_EMPTY = np.zeros(0)


def driver_tables(params: DriverParams, truck: Truck, cycle: SpeedCycle | None) -> DriverTables:
    """The kernels' view of the settings, the truck and the cycle (an empty cycle for a manual driver)."""
    engine, vehicle, gearbox = truck.engine, truck.vehicle, truck.gearbox
    radius = vehicle.dynamic_radius_m
    ratios = np.array([1.0] + [g.ratio * truck.axle.ratio for g in gearbox.gears])  # index 0: neutral
    rotating = engine.inertia_kg_m2 + gearbox.input_inertia_kg_m2
    equivalent_mass_kg = (vehicle.total_mass_kg + vehicle.wheel_inertia_kg_m2 / radius**2
                          + rotating * ratios**2 / radius**2)
    equivalent_mass_kg[0] = vehicle.total_mass_kg + vehicle.wheel_inertia_kg_m2 / radius**2
    limits = truck.acceleration_limits
    max_decel = np.asarray(limits.max_decel_m_s2, dtype=np.float64)
    planned_decel_m_s2 = min(params.brake_decel_m_s2, min(abs(float(a)) for a in max_decel))
    distance_based = cycle is not None and cycle.kind == DISTANCE_BASED
    horizon = 0.0 if cycle is None else cycle.lookahead_horizon(planned_decel_m_s2)
    values = np.zeros(dk.PARAMS_SIZE)
    for index, name in enumerate(dk.SETTING_NAMES):  # P_PERIOD_S .. P_CRUISE_KMH
        values[index] = float(getattr(params, name))
    for index, value in (
        (dk.P_IDLE_SPEED_RPM, engine.idle_speed_rpm), (dk.P_DYNAMIC_RADIUS_M, radius),
        (dk.P_SERVICE_BRAKE_MAX_FORCE_N, vehicle.service_brake_max_force_n),
        (dk.P_TOTAL_MASS_KG, vehicle.total_mass_kg), (dk.P_GRAVITY_M_S2, vehicle.gravity_m_s2),
        (dk.P_ROLLING_COEFFICIENT, rolling_resistance_coefficient(truck)),
        (dk.P_DRAG_FACTOR_KG_M, 0.5 * vehicle.air_density_kg_m3 * vehicle.cdxa_m2),
        (dk.P_PLANNED_DECEL_M_S2, planned_decel_m_s2), (dk.P_GEAR_COUNT, len(gearbox.gears)),
        (dk.P_DISTANCE_BASED, 1.0 if distance_based else 0.0), (dk.P_LOOKAHEAD_HORIZON, horizon),
        (dk.P_TORQUE_RESERVE, gearbox.torque_reserve),
        (dk.P_START_TORQUE_RESERVE, gearbox.start_torque_reserve),
        (dk.P_START_SPEED_KMH, gearbox.start_speed_m_s * 3.6),
        (dk.P_START_ACCEL_M_S2, gearbox.start_acceleration_m_s2),
        (dk.P_MIN_SHIFT_INTERVAL_S, gearbox.min_shift_interval_s),
        (dk.P_SKIP_GEARS, 1.0 if gearbox.skip_gears else 0.0),
        (dk.P_EARLY_UPSHIFT, 1.0 if gearbox.early_upshift else 0.0),
        (dk.P_TRACTION_INTERRUPTION_S, gearbox.shift_time_s),
        (dk.P_CLUTCH_MAX_TORQUE_NM, truck.clutch.max_torque_nm),
        (dk.P_PLATEAU_LOW_RPM, plateau_low_rpm(engine)), (dk.P_HIGH_SPEED_RPM, high_speed_rpm(engine)),
        (dk.P_ENGINE_BRAKE_SPEED_RPM, engine_brake_speed_rpm(engine)),
    ):
        values[index] = float(value)
    curves = engine.curves
    polygon = gearbox.shift_polygon
    polygon_rows = (_EMPTY, _EMPTY, _EMPTY) if polygon is None else (
        _floats(polygon.torque_nm), _floats(polygon.downshift_speed_rpm), _floats(polygon.upshift_speed_rpm))
    cycle_rows = (_EMPTY, _EMPTY, _EMPTY, np.zeros(0, dtype=np.bool_), _EMPTY) if cycle is None else (
        _floats(cycle.position), _floats(cycle.drive_speed_kmh), _floats(cycle.target_speed_kmh),
        np.ascontiguousarray(cycle.is_stop, dtype=np.bool_), _floats(cycle.stop_time_s))
    return DriverTables(
        values, ratios, equivalent_mass_kg, _floats(curves.speed_rpm), _floats(curves.full_load_torque_nm),
        _floats(curves.drag_torque_nm), _floats(limits.speed_kmh), _floats(limits.max_accel_m_s2), max_decel,
        *polygon_rows, *cycle_rows,
    )


def _floats(values) -> np.ndarray:
    return np.ascontiguousarray(values, dtype=np.float64)


def plateau_low_rpm(engine: Engine) -> float:
    """Where the full-load plateau begins: the lowest speed with 99 % of the highest full-load torque
    (VECTO's n_Tq99l), on the curve's linear interpolation."""
    curves = engine.curves
    speed = np.linspace(curves.speed_rpm[0], curves.speed_rpm[-1], 2001)
    torque = np.interp(speed, curves.speed_rpm, curves.full_load_torque_nm)
    return float(speed[np.argmax(torque >= 0.99 * torque.max())])


def engine_brake_speed_rpm(engine: Engine) -> float:
    """Where the engine brake works: the lowest speed of its curve with half its highest torque (0 for an
    engine without one)."""
    speeds, torques = np.asarray(engine.engine_brake_speed_rpm), np.asarray(engine.engine_brake_torque_nm)
    if torques.max() <= 0.0:
        return 0.0
    grid = np.linspace(speeds[0], speeds[-1], 2001)
    return float(grid[np.argmax(np.interp(grid, speeds, torques) >= 0.5 * torques.max())])


def high_speed_rpm(engine: Engine) -> float:
    """The highest speed with 95 % of the engine's full-load power (VECTO's n_95h): the driver does not
    shift down into a gear that would run the engine faster, and shifts up above it whatever the delays."""
    curves = engine.curves
    speed = np.linspace(curves.speed_rpm[0], curves.speed_rpm[-1], 2001)
    power = speed * np.interp(speed, curves.speed_rpm, curves.full_load_torque_nm)
    return float(speed[np.nonzero(power >= 0.95 * power.max())[0][-1]])


# Observation's and DriverControls' fields in the kernels' arrays
_OBSERVATION_FIELDS = (
    ("time_s", dk.B_TIME_S), ("distance_m", dk.B_DISTANCE_M), ("vehicle_speed_kmh", dk.B_VEHICLE_SPEED_KMH),
    ("vehicle_acceleration_m_s2", dk.B_VEHICLE_ACCELERATION_M_S2),
    ("engine_speed_rpm", dk.B_ENGINE_SPEED_RPM),
    ("gear", dk.B_GEAR), ("shifting", dk.B_SHIFTING), ("clutch_locked", dk.B_CLUTCH_LOCKED),
    ("road_gradient_pct", dk.B_ROAD_GRADIENT_PCT), ("cruise_set_kmh", dk.B_CRUISE_SET_KMH),
)
_CONTROL_FIELDS = (
    ("pedal", dk.K_PEDAL, float), ("brake", dk.K_BRAKE, float), ("clutch_pedal", dk.K_CLUTCH_PEDAL, float),
    ("gear", dk.K_GEAR, int), ("cruise_buttons", dk.K_CRUISE_BUTTONS, int),
    ("engine_brake_stage", dk.K_ENGINE_BRAKE_STAGE, int), ("retarder", dk.K_RETARDER, float),
)


def observation_array(obs: Observation, out: np.ndarray) -> np.ndarray:
    """An `Observation` as the kernels' `obs` array (B_* order; booleans as 0/1)."""
    for name, k in _OBSERVATION_FIELDS:
        out[k] = getattr(obs, name)
    return out


def controls_array(controls: DriverControls, out: np.ndarray) -> np.ndarray:
    """`DriverControls` as the kernels' controls array (K_* order)."""
    for name, k, _ in _CONTROL_FIELDS:
        out[k] = getattr(controls, name)
    return out


def controls_from_array(controls: np.ndarray) -> DriverControls:
    """The controls a task wrote (K_* order) as `DriverControls`."""
    return DriverControls(**{name: kind(controls[k]) for name, k, kind in _CONTROL_FIELDS})


class Driver:
    """A driver for one truck along one cycle (or a manual pass-through when `cycle` is None)."""

    def __init__(self, params: DriverParams, truck: Truck, cycle: SpeedCycle | None) -> None:
        self.params = params
        self.cycle = cycle
        self.gear_count = len(truck.gearbox.gears)
        if params.start_gear > self.gear_count:
            raise UserInputError(
                f"driver.start_gear must be within [0, {self.gear_count}] for truck {truck.name} (0: chosen "
                f"by the start torque reserve), got {params.start_gear}"
            )
        engine = truck.engine
        if params.start_engine_speed_rpm <= engine.idle_speed_rpm + params.anti_stall_margin_rpm:
            raise UserInputError(
                f"driver.start_engine_speed_rpm must exceed idle + anti_stall_margin_rpm "
                f"({engine.idle_speed_rpm + params.anti_stall_margin_rpm:g} rpm), "
                f"got {params.start_engine_speed_rpm:g}"
            )
        self.set_truck(truck)
        self.engine_brake_stages = fmr_params_for_engine(engine).engine_brake_stages
        # the kernels' state, updated in place (the closed loop's compiled periods hold views of them)
        self.state_f = np.zeros(dk.STATE_FLOATS)
        self.state_i = np.zeros(dk.STATE_INTS, dtype=np.int64)
        self.manual_controls = DriverControls()
        self.selector: int | None = None
        self.transmission = TransmissionState()
        self.taken_over = False
        self._obs = np.zeros(dk.OBS_SIZE)
        self._controls = np.zeros(dk.CONTROLS_SIZE)
        self.restore(DriverState(phase=MANUAL if cycle is None else STANDING))

    def set_truck(self, truck: Truck) -> None:
        """The truck the driver knows (built, or its payload changed while running): the kernels' tables."""
        self.truck = truck
        self.tables = driver_tables(self.params, truck, self.cycle)
        self.ratios = self.tables.ratios
        self.equivalent_mass_kg = self.tables.equivalent_mass_kg

    @classmethod
    def manual(cls, truck: Truck, params: DriverParams | None = None) -> Driver:
        """A driver whose controls come from outside (cockpit, API) and pass through unchanged."""
        return cls(params or DriverParams(), truck, None)

    @property
    def is_manual(self) -> bool:
        return self.cycle is None or self.taken_over

    @property
    def phase_name(self) -> str:
        return "manual" if self.taken_over else PHASE_NAMES[int(self.state_i[dk.I_PHASE])]

    @property
    def cycle_ended(self) -> bool:
        """The truck has reached the end of its cycle (the last row's distance or time, or its last stop
        served); a run until the cycle ends stops there."""
        return bool(self.state_i[dk.I_CYCLE_ENDED])

    # --- snapshot ------------------------------------------------------------------------------------
    @property
    def state(self) -> DriverState:
        """The driver's whole state as an immutable value."""
        # NaN as the one `math.nan`, so equal snapshots compare equal (a tuple compares identity first)
        values = {name: float(v) if v == v else math.nan for name, v in
                  ((name, self.state_f[k]) for name, k in _FLOAT_FIELDS)}
        values.update({name: int(self.state_i[k]) for name, k in _INT_FIELDS})
        values["start_off"] = bool(values["start_off"])
        values["cycle_ended"] = bool(values["cycle_ended"])
        return DriverState(**values, manual_controls=self.manual_controls, selector=self.selector,
                           transmission=self.transmission, taken_over=self.taken_over)

    def snapshot(self) -> DriverState:
        return self.state

    def restore(self, snapshot: DriverState) -> None:
        if not isinstance(snapshot, DriverState):
            raise UserInputError(f"driver snapshot must be a DriverState, got {type(snapshot).__name__}")
        for name, k in _FLOAT_FIELDS:
            self.state_f[k] = getattr(snapshot, name)
        for name, k in _INT_FIELDS:
            self.state_i[k] = int(getattr(snapshot, name))
        self.manual_controls = snapshot.manual_controls
        self.selector = snapshot.selector
        self.transmission = snapshot.transmission
        self.taken_over = snapshot.taken_over

    # --- manual mode ---------------------------------------------------------------------------------
    def set_controls(self, controls: DriverControls, selector: int | None = None) -> None:
        """Controls for a manual driver, checked against the truck; `selector` None: clutch pedal and gear
        as given; automated.SELECT_GEAR: the automated clutch with the gear given; SELECT_DRIVE: D."""
        if not self.is_manual:
            raise UserInputError("set_controls is for a manual driver; this driver follows a cycle")
        self.manual_controls = controls.validate(self.gear_count, self.engine_brake_stages)
        if selector != self.selector and selector is not None and self.selector is None:
            self.transmission = TransmissionState(AMT_NEUTRAL)  # the gearbox takes over from the clutch pedal
        self.selector = selector

    def controls_now(self, applied: DriverControls) -> DriverControls:
        """A manual driver's controls between two tasks, right after `set_controls`: pedal, brake and
        levers act at once; with the automated gearbox, gear and clutch stay as it last set them (and the
        pedal stays cut while it shifts)."""
        controls = self.manual_controls
        if self.selector is not None:
            shifting = self.transmission.phase == AMT_SHIFTING
            controls = replace(controls, gear=applied.gear, clutch_pedal=applied.clutch_pedal,
                               pedal=0.0 if shifting else controls.pedal)
        return self._take_buttons(controls)

    def _take_buttons(self, controls: DriverControls) -> DriverControls:
        """Cruise buttons are pressed once: the controls that carry them, and none after."""
        if self.manual_controls.cruise_buttons:
            self.manual_controls = replace(self.manual_controls, cruise_buttons=0)
        return controls

    def take_over(self, controls: DriverControls, gear_engaged: int) -> None:
        """A person takes over from the cycle-following driver, in D, from the controls as they are."""
        if self.is_manual:
            return
        self.taken_over = True
        self.manual_controls = controls
        self.selector = SELECT_DRIVE
        self.transmission = (TransmissionState(AMT_ENGAGED, gear_engaged) if gear_engaged > 0
                             else TransmissionState(AMT_NEUTRAL))

    # --- the truck as the driver knows it (driver_kernels) -------------------------------------------
    def full_load_nm(self, engine_speed_rpm: float) -> float:
        return dk.full_load_nm(engine_speed_rpm, self.tables)

    def drag_nm(self, engine_speed_rpm: float) -> float:
        return dk.drag_nm(engine_speed_rpm, self.tables)

    def pedal_torque_nm(self, pedal: float, engine_speed_rpm: float) -> float:
        return dk.pedal_torque_nm(pedal, engine_speed_rpm, self.tables)

    def acceleration_limits(self, speed_kmh: float) -> tuple[float, float]:
        return dk.acceleration_limits(speed_kmh, self.tables)

    def resistance_n(self, speed_kmh: float, gradient_pct: float) -> float:
        return dk.resistance_n(speed_kmh, gradient_pct, self.tables)

    def shift_lines_rpm(self, engine_torque_nm: float) -> tuple[float, float]:
        return dk.shift_lines_rpm(engine_torque_nm, self.tables)

    def gearbox_speed_rpm(self, speed_kmh: float, gear: int) -> float:
        return dk.gearbox_speed_rpm(speed_kmh, gear, self.tables)

    def gear_for_speed(self, speed_kmh: float, gradient_pct: float = 0.0) -> int:
        """The gear to drive on in at a speed and grade, holding it (the resistances' force)."""
        force_n = dk.resistance_n(speed_kmh, gradient_pct, self.tables)
        return dk.gear_for_speed(speed_kmh, gradient_pct, force_n, self.tables)

    def start_gear(self, gradient_pct: float) -> int:
        return dk.start_gear(gradient_pct, self.tables)

    def full_load_force(self, speed_kmh: float, gear: int) -> float:
        return dk.full_load_force_n(speed_kmh, gear, self.tables)

    @property
    def high_speed_rpm(self) -> float:
        return float(self.tables.params[dk.P_HIGH_SPEED_RPM])

    def can_start(self, gear: int, gradient_pct: float) -> bool:
        return dk.can_start(gear, gradient_pct, self.tables)

    def can_pull(self, gear: int, speed_kmh: float, gradient_pct: float) -> bool:
        return dk.can_pull(gear, speed_kmh, gradient_pct, self.tables)

    def speed_after_shift_kmh(self, speed_kmh: float, gradient_pct: float) -> float:
        return dk.speed_after_shift_kmh(speed_kmh, gradient_pct, self.tables)

    def estimated_engine_torque_nm(self, obs: Observation) -> float:
        return dk.estimated_engine_torque_nm(observation_array(obs, self._obs), self.tables)

    def guard_message(self) -> str | None:
        """What the physics guard found (None while it has not tripped): the instant, place, speed, gear
        and phase, and the cause."""
        i, f = self.state_i, self.state_f
        verdict = int(i[dk.I_GUARD])
        if verdict == dk.GUARD_NONE:
            return None
        where = (f"t = {f[dk.F_GUARD_TIME_S]:.2f} s, {f[dk.F_GUARD_DISTANCE_M]:.1f} m, "
                 f"{f[dk.F_GUARD_SPEED_KMH]:.1f} km/h in gear {int(i[dk.I_GUARD_GEAR])}, "
                 f"phase {PHASE_NAMES[int(i[dk.I_GUARD_PHASE])]}")
        if verdict == dk.GUARD_ROLLED_BACK:
            cause = (f"the truck has moved backward faster than {dk.GUARD_BACKWARD_KMH:g} km/h for more than "
                     f"{dk.GUARD_BACKWARD_S:g} s")
        elif verdict == dk.GUARD_STALLED:
            idle_rpm = self.truck.engine.idle_speed_rpm
            cause = (f"the engine has stalled (held below {dk.GUARD_STALL_SHARE * idle_rpm:g} rpm, "
                     f"{dk.GUARD_STALL_SHARE:.0%} of its {idle_rpm:g} rpm idle, with a gear in and the "
                     f"clutch engaged for more than {dk.GUARD_STALL_S:g} s)")
        else:
            cause = (f"the driver has been standing or starting off for more than {dk.GUARD_STUCK_S:g} s "
                     f"while the cycle asks to drive")
        return f"physics guard: {where}: {cause}"

    # --- the driver's task ---------------------------------------------------------------------------
    def update(self, obs: Observation) -> DriverControls:
        """One driver task: read the observation, return the controls to apply until the next one."""
        if not self.is_manual:
            for name in ("time_s", "distance_m", "vehicle_speed_kmh", "engine_speed_rpm",
                         "road_gradient_pct"):
                if not math.isfinite(getattr(obs, name)):
                    raise UserInputError(f"observation.{name} must be finite, got {getattr(obs, name)!r}")
        return self.update_array(observation_array(obs, self._obs))

    def update_array(self, obs: np.ndarray) -> DriverControls:
        """`update` on the kernels' observation array (B_* order); a non-finite observation (a plant
        whose state became non-finite: the loop stops on its row) leaves the driver and its controls as
        they were."""
        if self.is_manual:
            self.state_f[dk.F_LAST_TIME_S] = obs[dk.B_TIME_S]
            if self.selector is None:
                dk.manual_guard(obs, self.state_f, self.state_i, self.tables,
                                self.manual_controls.clutch_pedal)
                return self._take_buttons(self.manual_controls)
            self.transmission, controls = automated_controls(self.transmission, self.manual_controls,
                                                             self.selector, obs, self.tables,
                                                             self.params.period_s)
            dk.manual_guard(obs, self.state_f, self.state_i, self.tables, controls.clutch_pedal)
            return self._take_buttons(controls)
        dk.driver_update(obs, self.state_f, self.state_i, self.tables, self._controls)
        return controls_from_array(self._controls)
