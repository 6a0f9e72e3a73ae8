"""The truck engine's two control units (seeds/001, 3.5): vehicle unit FMR and injection unit PLD.

FMR, every 10 ms: accelerator pedal map to torque demand; cruise control (set, resume, +/-, off; brake
suspends it; above the set speed downhill it asks for engine brake, then retarder); road speed limiter
(85 km/h); engine brake control; torque reduction on an anti-slip request; engine speed reference for
accessories (PTO). It sends torque demand, brake requests and speed reference over CAN.

PLD: every 10 ms from the FMR's frames and its sensors: idle (or PTO) speed governor, PI with conditional
integration (anti-windup); total torque -> quantity per cylinder through the inverse torque map; full-load
limit; smoke limit from charge-air pressure (boost -> air mass per stroke -> minimum air/fuel ratio). At
each cylinder's crank event (located inside the step by the caller): start of injection and pulse width
from maps (pulse width from quantity, pump pressure and fuel density).

Parameters are frozen dataclasses compiled to arrays; state lives in float and int arrays, so a snapshot
is a copy. The map and controller arithmetic are numba kernels with plain-Python twins.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numba import njit

from server.errors import UserInputError
from server.sim.can_bus import CanBus, CanMailbox, TruckCan
from server.sim.sensors import pulse_width_for_quantity_ms
from server.sim.trucks import Engine

AIR_GAS_CONSTANT_J_KG_K = 287.05
KELVIN = 273.15


# Map kernels ----------------------------------------------------------------------------------------


@njit(cache=True, nogil=True)
def axis_position(x: float, axis: np.ndarray) -> tuple[int, float]:
    """Index i and fraction f with x = axis[i] + f * (axis[i+1] - axis[i]), clamped to the axis ends."""
    n = axis.shape[0]
    if x <= axis[0]:
        return 0, 0.0
    if x >= axis[n - 1]:
        return n - 2, 1.0
    i = np.searchsorted(axis, x, side="right") - 1
    return i, (x - axis[i]) / (axis[i + 1] - axis[i])


@njit(cache=True, nogil=True)
def interp1(x: float, axis: np.ndarray, values: np.ndarray) -> float:
    """Linear interpolation, held constant beyond the ends."""
    i, f = axis_position(x, axis)
    return values[i] + f * (values[i + 1] - values[i])


@njit(cache=True, nogil=True)
def interp2(x: float, y: float, x_axis: np.ndarray, y_axis: np.ndarray, table: np.ndarray) -> float:
    """Bilinear interpolation of table[x index, y index], held constant beyond the axes."""
    i, fx = axis_position(x, x_axis)
    j, fy = axis_position(y, y_axis)
    low = table[i, j] + fy * (table[i, j + 1] - table[i, j])
    high = table[i + 1, j] + fy * (table[i + 1, j + 1] - table[i + 1, j])
    return low + fx * (high - low)


@njit(cache=True, nogil=True)
def inverse_torque_map(
    torque_nm: float,
    speed_rpm: float,
    quantity_axis_mg: np.ndarray,
    speed_axis_rpm: np.ndarray,
    torque_map_nm: np.ndarray,
) -> float:
    """The quantity per cylinder that gives `torque_nm` at `speed_rpm`: the exact inverse of `interp2`
    along the quantity axis (the map rises with quantity). Below the q = 0 torque: 0 (fuel cut-off);
    above the last node: the last quantity."""
    j, fy = axis_position(speed_rpm, speed_axis_rpm)
    n = quantity_axis_mg.shape[0]
    previous = torque_map_nm[0, j] + fy * (torque_map_nm[0, j + 1] - torque_map_nm[0, j])
    if torque_nm <= previous:
        return quantity_axis_mg[0]
    for i in range(1, n):
        current = torque_map_nm[i, j] + fy * (torque_map_nm[i, j + 1] - torque_map_nm[i, j])
        if torque_nm <= current:
            fraction = (torque_nm - previous) / (current - previous)
            return quantity_axis_mg[i - 1] + fraction * (quantity_axis_mg[i] - quantity_axis_mg[i - 1])
        previous = current
    return quantity_axis_mg[n - 1]


@njit(cache=True, nogil=True)
def smoke_limit_quantity_mg(
    charge_air_pressure_bar: float,
    charge_air_temperature_degc: float,
    cylinder_displacement_m3: float,
    volumetric_efficiency: float,
    min_air_fuel_ratio: float,
) -> float:
    """Largest quantity per stroke the trapped air can burn without smoke: m_air / (A/F)_min, mg."""
    density_kg_m3 = (
        charge_air_pressure_bar * 1e5 / (AIR_GAS_CONSTANT_J_KG_K * (charge_air_temperature_degc + KELVIN))
    )
    air_mg = density_kg_m3 * cylinder_displacement_m3 * volumetric_efficiency * 1e6
    return air_mg / min_air_fuel_ratio


@njit(cache=True, nogil=True)
def governor_step(
    setpoint_rpm: float,
    speed_rpm: float,
    integrator_nm: np.ndarray,
    kp_nm_per_rpm: float,
    ki_nm_per_rpm_s: float,
    max_torque_nm: float,
    dt_s: float,
    available_nm: float,
) -> float:
    """Speed governor PI; returns its torque in [0, max_torque_nm].

    Anti-windup by clamping: while the output would pass the ceiling (max_torque_nm, or less when a
    limiter downstream delivers only `available_nm`), the integrator grows no further than what brings
    the output to the ceiling; it always stays within [0, max_torque_nm].
    """
    error = setpoint_rpm - speed_rpm
    proportional = kp_nm_per_rpm * error
    candidate = integrator_nm[0] + ki_nm_per_rpm_s * error * dt_s
    ceiling = min(max_torque_nm, max(available_nm, 0.0))
    if error > 0.0 and proportional + candidate > ceiling:
        candidate = min(candidate, max(integrator_nm[0], ceiling - proportional))
    integrator_nm[0] = min(max(candidate, 0.0), max_torque_nm)
    return min(max(proportional + integrator_nm[0], 0.0), max_torque_nm)


# PLD ------------------------------------------------------------------------------------------------


def _check_axis(owner: str, name: str, axis: np.ndarray) -> None:
    if axis.ndim != 1 or axis.size < 2 or not np.all(np.isfinite(axis)) or not np.all(np.diff(axis) > 0):
        raise UserInputError(f"{owner}.{name} must be a strictly increasing 1-D array of >= 2 finite values")


def _check_table(owner: str, name: str, table: np.ndarray, shape: tuple[int, ...]) -> None:
    if table.shape != shape or not np.all(np.isfinite(table)):
        raise UserInputError(f"{owner}.{name} must be a finite array of shape {shape}, got {table.shape}")


def _floats(values) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(values, dtype=np.float64))


@dataclass(frozen=True)
class PldParams:
    """Injection unit calibration. Maps are indexed [quantity node, speed node].

    torque_map_nm: mean crankshaft torque of the engine when every cylinder gets that quantity per stroke
    (indicated torque less friction), strictly rising with quantity; soi_map_deg: start of injection
    before firing TDC; pressure_map_bar: pump (line) pressure at the nozzle.
    """

    speed_axis_rpm: np.ndarray
    quantity_axis_mg: np.ndarray
    torque_map_nm: np.ndarray
    full_load_speed_rpm: np.ndarray
    full_load_torque_nm: np.ndarray
    soi_map_deg: np.ndarray
    pressure_map_bar: np.ndarray
    firing_tdc_deg: np.ndarray  # firing TDC of cylinder 1, 2, ... in the 720 deg cycle
    displacement_m3: float = 0.0159
    volumetric_efficiency: float = 0.9
    min_air_fuel_ratio: float = 20.0
    idle_speed_rpm: float = 600.0
    governor_kp_nm_per_rpm: float = 4.0
    governor_ki_nm_per_rpm_s: float = 8.0
    governor_max_torque_nm: float = 900.0
    event_before_tdc_deg: float = 60.0
    nozzle_flow_area_mm2: float = 0.25
    valve_opening_delay_ms: float = 0.25
    fuel_density_15c_kg_m3: float = 830.0
    fuel_density_per_k: float = 0.00083
    cold_soi_advance_deg_per_k: float = 0.05
    warm_coolant_degc: float = 70.0
    limp_home_torque_nm: float = 800.0
    fmr_timeout_s: float = 0.1
    task_s: float = 0.01

    def __post_init__(self) -> None:
        for name in (
            "speed_axis_rpm",
            "quantity_axis_mg",
            "full_load_speed_rpm",
            "full_load_torque_nm",
            "torque_map_nm",
            "soi_map_deg",
            "pressure_map_bar",
            "firing_tdc_deg",
        ):
            object.__setattr__(self, name, _floats(getattr(self, name)))
        _check_axis("PldParams", "speed_axis_rpm", self.speed_axis_rpm)
        _check_axis("PldParams", "quantity_axis_mg", self.quantity_axis_mg)
        _check_axis("PldParams", "full_load_speed_rpm", self.full_load_speed_rpm)
        if self.quantity_axis_mg[0] != 0.0:
            raise UserInputError("PldParams.quantity_axis_mg must start at 0 mg (fuel cut-off)")
        shape = (self.quantity_axis_mg.size, self.speed_axis_rpm.size)
        for name in ("torque_map_nm", "soi_map_deg", "pressure_map_bar"):
            _check_table("PldParams", name, getattr(self, name), shape)
        _check_table(
            "PldParams", "full_load_torque_nm", self.full_load_torque_nm, self.full_load_speed_rpm.shape
        )
        if not np.all(np.diff(self.torque_map_nm, axis=0) > 0):
            raise UserInputError("PldParams.torque_map_nm must rise strictly with quantity at every speed")
        if np.any(self.pressure_map_bar <= 0):
            raise UserInputError("PldParams.pressure_map_bar must be > 0 bar everywhere")
        if self.firing_tdc_deg.ndim != 1 or np.any((self.firing_tdc_deg < 0) | (self.firing_tdc_deg >= 720)):
            raise UserInputError(
                "PldParams.firing_tdc_deg must be angles within [0, 720) deg, one per cylinder"
            )
        checks = {
            "displacement_m3": (1e-3, 0.1),
            "volumetric_efficiency": (0.3, 1.2),
            "min_air_fuel_ratio": (10, 40),
            "idle_speed_rpm": (300, 1200),
            "governor_max_torque_nm": (1, 5000),
            "event_before_tdc_deg": (30, 90),
            "task_s": (1e-4, 0.1),
        }
        for name, (lo, hi) in checks.items():
            value = getattr(self, name)
            if not (math.isfinite(value) and lo <= value <= hi):
                raise UserInputError(f"PldParams.{name} must be within [{lo:g}, {hi:g}], got {value}")

    @property
    def cylinders(self) -> int:
        return int(self.firing_tdc_deg.size)

    @property
    def cylinder_displacement_m3(self) -> float:
        return self.displacement_m3 / self.cylinders

    def crank_event_angles_deg(self) -> np.ndarray:
        """Where each cylinder's injection is computed: `event_before_tdc_deg` before its firing TDC."""
        return (self.firing_tdc_deg - self.event_before_tdc_deg) % 720.0

    def calibration(self) -> np.ndarray:
        """The scalars the crank-event kernel needs, in its order."""
        return np.array(
            [
                self.nozzle_flow_area_mm2,
                self.valve_opening_delay_ms,
                self.fuel_density_15c_kg_m3,
                self.fuel_density_per_k,
                self.cold_soi_advance_deg_per_k,
                self.warm_coolant_degc,
            ]
        )


def torque_map_from_efficiency(
    speed_axis_rpm: np.ndarray,
    quantity_axis_mg: np.ndarray,
    indicated_efficiency: np.ndarray,
    drag_torque_nm: np.ndarray,
    cylinders: int,
    lower_heating_value_j_kg: float = 42.7e6,
) -> np.ndarray:
    """Torque map from indicated efficiency: M = z * eta_i * q * H_u / (4 pi) + drag (drag <= 0, per speed).

    indicated_efficiency is a scalar or an array [quantity node, speed node]."""
    q_kg = _floats(quantity_axis_mg)[:, None] * 1e-6
    eta = np.broadcast_to(_floats(indicated_efficiency), (len(quantity_axis_mg), len(speed_axis_rpm)))
    indicated = cylinders * eta * q_kg * lower_heating_value_j_kg / (4.0 * math.pi)
    return indicated + _floats(drag_torque_nm)[None, :]


def firing_tdc_deg(engine: Engine) -> np.ndarray:
    """Each cylinder's firing TDC in the 720 deg cycle, in the plant's convention (server.sim.engine):
    the cylinder in firing slot k has its gas-exchange TDC at k * interval and fires 360 deg later."""
    tdc = np.zeros(engine.cylinders)
    for slot, cylinder in enumerate(engine.firing_order):
        tdc[cylinder - 1] = (slot * engine.firing_interval_deg + 360.0) % 720.0
    return tdc


def pld_params_for_engine(engine: Engine, quantity_step_mg: float = 10.0, **settings) -> PldParams:
    """The PLD calibrated to a truck's engine: torque map from its indicated efficiency and drag curve (the
    plant's own mean-torque relation), its full-load curve, firing TDCs, idle speed and displacement;
    start of injection 4..12 deg before TDC rising with speed and load, pump pressure 300..1500 bar."""
    curves = engine.curves
    speed = _floats(curves.speed_rpm)
    drag = _floats(curves.drag_torque_nm)
    full = _floats(curves.full_load_torque_nm)
    per_mg_nm = engine.cylinders * engine.indicated_efficiency * 1e-6 * engine.fuel_lower_heating_value_j_kg
    top_mg = 1.2 * float(np.max(full - drag)) / (per_mg_nm / (4.0 * math.pi))
    quantity = np.arange(0.0, top_mg + quantity_step_mg, quantity_step_mg)
    torque = torque_map_from_efficiency(
        speed,
        quantity,
        engine.indicated_efficiency,
        drag,
        engine.cylinders,
        engine.fuel_lower_heating_value_j_kg,
    )
    q, n = np.meshgrid(quantity / quantity[-1], speed / speed[-1], indexing="ij")
    defaults = {
        "displacement_m3": engine.displacement_l * 1e-3,
        "idle_speed_rpm": engine.idle_speed_rpm,
    }
    return PldParams(
        speed_axis_rpm=speed,
        quantity_axis_mg=quantity,
        torque_map_nm=torque,
        full_load_speed_rpm=speed,
        full_load_torque_nm=full,
        soi_map_deg=4.0 + 4.0 * n + 4.0 * q,
        pressure_map_bar=300.0 + 600.0 * n + 600.0 * q,
        firing_tdc_deg=firing_tdc_deg(engine),
        **(defaults | settings),
    )


# PLD state: float slots
P_GOVERNOR_I, P_QUANTITY_MG, P_TORQUE_REQUEST_NM, P_TORQUE_NM, P_SPEED_RPM, P_SMOKE_MG, P_FULL_LOAD_MG = (
    range(7)
)
PLD_FLOATS = 7
# int slots
P_SMOKE_LIMITED, P_FULL_LOAD_LIMITED, P_GOVERNOR_ACTIVE, P_ENGINE_BRAKE, P_FMR_TIMEOUT, P_COUNTER = range(6)
PLD_INTS = 6


@njit(cache=True, nogil=True)
def pld_quantity_task(
    torque_demand_nm: float,
    speed_reference_rpm: float,
    engine_brake_request: float,
    limp_home: bool,
    speed_rpm: float,
    charge_air_pressure_bar: float,
    charge_air_temperature_degc: float,
    quantity_axis_mg: np.ndarray,
    speed_axis_rpm: np.ndarray,
    torque_map_nm: np.ndarray,
    full_load_speed_rpm: np.ndarray,
    full_load_torque_nm: np.ndarray,
    scalars: np.ndarray,
    state_f: np.ndarray,
    state_i: np.ndarray,
) -> float:
    """The PLD's 10 ms torque path; returns the quantity per cylinder (also in state_f[P_QUANTITY_MG]).

    scalars = (idle_rpm, kp, ki, governor_max_nm, dt_s, cylinder_displacement_m3, volumetric_efficiency,
    min_air_fuel_ratio, limp_home_torque_nm).
    """
    idle_rpm, kp, ki, governor_max, dt_s, cylinder_m3, vol_eff, min_afr, limp_nm = scalars
    setpoint = max(idle_rpm, speed_reference_rpm)
    full_load_nm = interp1(speed_rpm, full_load_speed_rpm, full_load_torque_nm)
    q_full = inverse_torque_map(full_load_nm, speed_rpm, quantity_axis_mg, speed_axis_rpm, torque_map_nm)
    q_smoke = smoke_limit_quantity_mg(
        charge_air_pressure_bar, charge_air_temperature_degc, cylinder_m3, vol_eff, min_afr
    )
    governor_view = state_f[P_GOVERNOR_I : P_GOVERNOR_I + 1]
    # the governor asks for torque above the drag (q = 0) torque; full load and smoke cap what it can get
    drag_nm = interp2(0.0, speed_rpm, quantity_axis_mg, speed_axis_rpm, torque_map_nm)
    cap_nm = interp2(min(q_full, q_smoke), speed_rpm, quantity_axis_mg, speed_axis_rpm, torque_map_nm)
    governor_nm = governor_step(
        setpoint, speed_rpm, governor_view, kp, ki, governor_max, dt_s, cap_nm - drag_nm
    )
    braking = engine_brake_request > 0.0
    request = -1e9 if braking else max(torque_demand_nm, drag_nm + governor_nm)
    if limp_home:
        request = min(request, limp_nm)
    q_request = inverse_torque_map(request, speed_rpm, quantity_axis_mg, speed_axis_rpm, torque_map_nm)
    quantity = min(q_request, q_full, q_smoke)
    state_i[P_FULL_LOAD_LIMITED] = 1 if q_full < q_request and q_full <= q_smoke else 0
    state_i[P_SMOKE_LIMITED] = 1 if q_smoke < q_request and q_smoke < q_full else 0
    state_i[P_GOVERNOR_ACTIVE] = 1 if (not braking) and drag_nm + governor_nm > torque_demand_nm else 0
    state_i[P_ENGINE_BRAKE] = 1 if braking else 0
    state_f[P_QUANTITY_MG] = quantity
    state_f[P_TORQUE_REQUEST_NM] = request
    state_f[P_TORQUE_NM] = interp2(quantity, speed_rpm, quantity_axis_mg, speed_axis_rpm, torque_map_nm)
    state_f[P_SPEED_RPM] = speed_rpm
    state_f[P_SMOKE_MG] = q_smoke
    state_f[P_FULL_LOAD_MG] = q_full
    return quantity


@njit(cache=True, nogil=True)
def pld_cylinder_event(
    cylinder: int,
    speed_rpm: float,
    quantity_mg: float,
    coolant_degc: float,
    fuel_degc: float,
    quantity_axis_mg: np.ndarray,
    speed_axis_rpm: np.ndarray,
    soi_map_deg: np.ndarray,
    pressure_map_bar: np.ndarray,
    calibration: np.ndarray,
    out_quantity_mg: np.ndarray,
    out_soi_deg: np.ndarray,
    out_pressure_bar: np.ndarray,
    out_pulse_width_ms: np.ndarray,
) -> None:
    """At cylinder `cylinder`'s (0-based) crank event: its start of injection (deg before firing TDC,
    advanced when the coolant is cold) and pulse width (quantity at the mapped pump pressure, fuel
    density corrected for fuel temperature)."""
    flow_area, delay_ms, density_15c, density_per_k, cold_advance, warm_degc = calibration
    soi = interp2(quantity_mg, speed_rpm, quantity_axis_mg, speed_axis_rpm, soi_map_deg)
    soi += cold_advance * max(warm_degc - coolant_degc, 0.0)
    pressure = interp2(quantity_mg, speed_rpm, quantity_axis_mg, speed_axis_rpm, pressure_map_bar)
    density = density_15c * (1.0 - density_per_k * (fuel_degc - 15.0))
    out_quantity_mg[cylinder] = quantity_mg
    out_soi_deg[cylinder] = soi
    out_pressure_bar[cylinder] = pressure
    out_pulse_width_ms[cylinder] = pulse_width_for_quantity_ms(
        quantity_mg, pressure, flow_area, delay_ms, density
    )


@dataclass(frozen=True)
class PldSensors:
    """The PLD's inputs at a task: speed from tooth periods and the analog values after diagnosis."""

    engine_speed_rpm: float
    charge_air_pressure_bar: float
    charge_air_temperature_degc: float
    fuel_temperature_degc: float
    coolant_temperature_degc: float

    def __post_init__(self) -> None:
        # plain floats, so the kernels see one argument type whatever the caller passes
        for name in self.__dataclass_fields__:
            object.__setattr__(self, name, float(getattr(self, name)))


class Pld:
    """Injection unit: 10 ms task on the FMR's latest frames and its sensors, and the crank events."""

    def __init__(self, params: PldParams, codec: TruckCan, step_s: float) -> None:
        self.params = params
        self.codec = codec
        self.step_s = step_s
        self.task_steps = task_steps(params.task_s, step_s, "PldParams.task_s")
        self.timing = {name: t for name, t in codec.timing(step_s).items() if t.sender == "PLD"}
        self._sends = tuple((name, t.frame_id, t.period_steps) for name, t in self.timing.items())
        self._counter_period_steps = self.timing["PLD_EngineState"].period_steps
        self.mailbox = CanMailbox(codec, listen_to=("FMR",))
        self.scalars = np.array(
            [
                params.idle_speed_rpm,
                params.governor_kp_nm_per_rpm,
                params.governor_ki_nm_per_rpm_s,
                params.governor_max_torque_nm,
                params.task_s,
                params.cylinder_displacement_m3,
                params.volumetric_efficiency,
                params.min_air_fuel_ratio,
                params.limp_home_torque_nm,
            ]
        )
        self.calibration = params.calibration()
        n = params.cylinders
        self.state_f = np.zeros(PLD_FLOATS)
        self.state_i = np.zeros(PLD_INTS, dtype=np.int64)
        self.quantity_mg = np.zeros(n)
        self.soi_deg = np.zeros(n)
        self.pressure_bar = np.zeros(n)
        self.pulse_width_ms = np.zeros(n)
        self.sensors = PldSensors(0.0, 1.0, 25.0, 25.0, 80.0)
        self.diagnostics_frame = {
            "active_dtc_count": 0.0,
            "latest_dtc_code": 0.0,
            "limp_home": 0.0,
            "injector_fault_mask": 0.0,
        }

    def task(self, step: int, sensors: PldSensors, limp_home: bool = False) -> float:
        """Every 10 ms: governor, torque -> quantity with full-load and smoke limits; returns mg/cylinder."""
        request = self.mailbox.values.get("FMR_EngineRequest")
        age = self.mailbox.age_steps("FMR_EngineRequest", step)
        timed_out = request is None or age * self.step_s > self.params.fmr_timeout_s
        self.state_i[P_FMR_TIMEOUT] = 1 if timed_out else 0
        demand_nm, reference_rpm, brake = (
            (-1e9, 0.0, 0.0)
            if timed_out
            else (
                request["torque_demand_nm"],
                request["engine_speed_reference_rpm"],
                request["engine_brake_request"],
            )
        )
        self.sensors = sensors
        p = self.params
        return pld_quantity_task(
            demand_nm,
            reference_rpm,
            brake,
            limp_home,
            sensors.engine_speed_rpm,
            sensors.charge_air_pressure_bar,
            sensors.charge_air_temperature_degc,
            p.quantity_axis_mg,
            p.speed_axis_rpm,
            p.torque_map_nm,
            p.full_load_speed_rpm,
            p.full_load_torque_nm,
            self.scalars,
            self.state_f,
            self.state_i,
        )

    def crank_event(self, cylinder: int) -> None:
        """At cylinder `cylinder`'s (0-based) crank event: fix its quantity, start and pulse width."""
        p = self.params
        if not 0 <= cylinder < p.cylinders:
            raise UserInputError(f"cylinder index must be within [0, {p.cylinders - 1}], got {cylinder}")
        pld_cylinder_event(
            cylinder,
            self.sensors.engine_speed_rpm,
            self.state_f[P_QUANTITY_MG],
            self.sensors.coolant_temperature_degc,
            self.sensors.fuel_temperature_degc,
            p.quantity_axis_mg,
            p.speed_axis_rpm,
            p.soi_map_deg,
            p.pressure_map_bar,
            self.calibration,
            self.quantity_mg,
            self.soi_deg,
            self.pressure_bar,
            self.pulse_width_ms,
        )

    def set_diagnostics(
        self, active_dtc_count: int, latest_dtc_number: int, limp_home: bool, injector_fault_mask: int
    ) -> None:
        """What the PLD_Diagnostics frame reports (from `server.sim.faults.Diagnostics`)."""
        self.diagnostics_frame = {
            "active_dtc_count": float(min(active_dtc_count, 255)),
            "latest_dtc_code": float(latest_dtc_number),
            "limp_home": float(limp_home),
            "injector_fault_mask": float(injector_fault_mask),
        }

    def transmit(self, step: int, bus: CanBus) -> None:
        """Send the PLD's messages that are due at `step` (each frame built only when due)."""
        for name, frame_id, period_steps in self._sends:
            if step % period_steps == 0:
                bus.send(step, frame_id, self.codec.encode(name, self._frame(name)))
        if step % self._counter_period_steps == 0:
            self.state_i[P_COUNTER] += 1

    def _frame(self, name: str) -> dict[str, float]:
        s, i = self.state_f, self.state_i
        if name == "PLD_EngineState":
            return {
                "engine_speed_rpm": min(max(self.sensors.engine_speed_rpm, 0.0), 8191.0),
                "engine_torque_nm": s[P_TORQUE_NM],
                "injection_quantity_mg": s[P_QUANTITY_MG],
                "smoke_limited": i[P_SMOKE_LIMITED],
                "full_load_limited": i[P_FULL_LOAD_LIMITED],
                "idle_governor_active": i[P_GOVERNOR_ACTIVE],
                "engine_brake_active": i[P_ENGINE_BRAKE],
                "state_counter": i[P_COUNTER] % 16,
            }
        if name == "PLD_EngineSensors":
            active = self.quantity_mg > 0
            return {
                "charge_air_pressure_bar": min(max(self.sensors.charge_air_pressure_bar, 0.0), 65.0),
                "fuel_temperature_degc": _byte_temperature(self.sensors.fuel_temperature_degc),
                "coolant_temperature_degc": _byte_temperature(self.sensors.coolant_temperature_degc),
                "charge_air_temperature_degc": _byte_temperature(self.sensors.charge_air_temperature_degc),
                "pulse_width_ms": float(self.pulse_width_ms[active].mean()) if active.any() else 0.0,
            }
        return self.diagnostics_frame

    def _state_arrays(self) -> tuple[np.ndarray, ...]:
        return (
            self.state_f,
            self.state_i,
            self.quantity_mg,
            self.soi_deg,
            self.pressure_bar,
            self.pulse_width_ms,
        )

    def snapshot(self) -> tuple:
        """A copy of everything the PLD changes; `restore` puts it back."""
        arrays = tuple(a.copy() for a in self._state_arrays())
        return arrays, self.mailbox.snapshot(), self.sensors, dict(self.diagnostics_frame)

    def restore(self, snapshot: tuple) -> None:
        arrays, mailbox, self.sensors, diagnostics = snapshot
        for target, source in zip(self._state_arrays(), arrays, strict=True):
            target[...] = source
        self.mailbox.restore(mailbox)
        self.diagnostics_frame = dict(diagnostics)


def task_steps(task_s: float, step_s: float, name: str) -> int:
    """A task period in whole base steps (so nothing drifts), or a UserInputError naming the field."""
    steps = round(task_s / step_s)
    if steps < 1 or abs(steps * step_s - task_s) > 1e-9 * task_s:
        raise UserInputError(f"{name}={task_s:g} s must be a whole number of base steps of {step_s:g} s")
    return steps


def _byte_temperature(value_degc: float) -> float:
    return min(max(value_degc, -40.0), 215.0)


# FMR ------------------------------------------------------------------------------------------------

CRUISE_OFF, CRUISE_ACTIVE, CRUISE_SUSPENDED = 0, 1, 2
BUTTON_SET, BUTTON_RESUME, BUTTON_PLUS, BUTTON_MINUS, BUTTON_OFF = 1, 2, 4, 8, 16


@dataclass(frozen=True)
class FmrParams:
    """Vehicle unit calibration. pedal_map_nm[pedal node, speed node]: torque demand (drag at pedal 0)."""

    pedal_axis: np.ndarray
    speed_axis_rpm: np.ndarray
    pedal_map_nm: np.ndarray
    speed_limit_kmh: float = 85.0
    limiter_band_kmh: float = 2.0
    cruise_min_kmh: float = 30.0
    cruise_step_kmh: float = 1.0
    cruise_kp_nm_per_kmh: float = 800.0
    cruise_ki_nm_per_kmh_s: float = 200.0
    cruise_brake_offset_kmh: float = 1.5
    cruise_brake_per_kmh: float = 1.0
    brake_pedal_threshold: float = 0.05
    engine_brake_min_rpm: float = 900.0
    engine_brake_stages: int = 3
    pedal_released: float = 0.02
    pto_min_rpm: float = 700.0
    pto_max_rpm: float = 1800.0
    pto_max_vehicle_kmh: float = 2.0
    limp_home_torque_nm: float = 800.0
    task_s: float = 0.01

    def __post_init__(self) -> None:
        for name in ("pedal_axis", "speed_axis_rpm", "pedal_map_nm"):
            object.__setattr__(self, name, _floats(getattr(self, name)))
        _check_axis("FmrParams", "pedal_axis", self.pedal_axis)
        _check_axis("FmrParams", "speed_axis_rpm", self.speed_axis_rpm)
        if self.pedal_axis[0] != 0.0 or self.pedal_axis[-1] != 1.0:
            raise UserInputError("FmrParams.pedal_axis must run from 0 to 1")
        _check_table(
            "FmrParams", "pedal_map_nm", self.pedal_map_nm, (self.pedal_axis.size, self.speed_axis_rpm.size)
        )
        if not np.all(np.diff(self.pedal_map_nm, axis=0) >= 0):
            raise UserInputError("FmrParams.pedal_map_nm must not fall with pedal at any speed")
        checks = {
            "speed_limit_kmh": (30, 130),
            "limiter_band_kmh": (0.5, 10),
            "cruise_min_kmh": (5, 80),
            "cruise_step_kmh": (0.1, 10),
            "task_s": (1e-3, 0.1),
        }
        for name, (lo, hi) in checks.items():
            value = getattr(self, name)
            if not (math.isfinite(value) and lo <= value <= hi):
                raise UserInputError(f"FmrParams.{name} must be within [{lo:g}, {hi:g}], got {value}")

    @classmethod
    def from_engine_curves(
        cls,
        speed_rpm,
        full_load_torque_nm,
        drag_torque_nm,
        progression: float = 1.0,
        pedal_nodes: int = 11,
        **settings,
    ) -> FmrParams:
        """A pedal map from the engine's curves: drag + pedal**progression * (full load - drag)."""
        if not 0.5 <= progression <= 3.0:
            raise UserInputError(f"pedal progression must be within [0.5, 3], got {progression}")
        pedal = np.linspace(0.0, 1.0, pedal_nodes)
        full, drag = _floats(full_load_torque_nm), _floats(drag_torque_nm)
        table = drag[None, :] + (pedal[:, None] ** progression) * (full - drag)[None, :]
        return cls(pedal, _floats(speed_rpm), table, **settings)

    @property
    def max_torque_nm(self) -> float:
        return float(self.pedal_map_nm[-1].max())


def fmr_params_for_engine(engine: Engine, **settings) -> FmrParams:
    """The FMR's pedal map from a truck's engine curves (drag at pedal 0, full load at pedal 1)."""
    curves = engine.curves
    return FmrParams.from_engine_curves(
        curves.speed_rpm, curves.full_load_torque_nm, curves.drag_torque_nm, **settings
    )


@dataclass(frozen=True)
class FmrInputs:
    """What the vehicle unit reads at a task: driver controls, vehicle speed, engine data from CAN."""

    pedal: float
    brake: float
    vehicle_speed_kmh: float
    engine_speed_rpm: float
    engine_torque_nm: float = 0.0
    cruise_buttons: int = 0  # BUTTON_* bits pressed since the last task
    engine_brake_stage: int = 0  # driver's engine brake lever, 0..engine_brake_stages
    anti_slip_reduction: float = 0.0  # fraction of the driving torque the anti-slip control takes away
    pto_active: bool = False
    pto_speed_rpm: float = 0.0
    limp_home: bool = False  # an FMR input (pedal, vehicle speed) has a confirmed DTC


@dataclass(frozen=True)
class FmrOutputs:
    """What the vehicle unit decided (and sends over CAN)."""

    torque_demand_nm: float
    engine_speed_reference_rpm: float
    engine_brake_request: float
    retarder_request: float
    torque_reduction_request: float
    speed_limit_kmh: float
    cruise_set_kmh: float
    cruise_state: int
    speed_limited: bool
    limp_home: bool


# FMR state slots
F_CRUISE_SET_KMH, F_CRUISE_I_NM = range(2)
FMR_FLOATS = 2
F_CRUISE_MODE, F_COUNTER = range(2)
FMR_INTS = 2


class Fmr:
    """Vehicle unit: `task` every 10 ms, `transmit` its due frames, `receive` the PLD's."""

    def __init__(self, params: FmrParams, codec: TruckCan, step_s: float) -> None:
        self.params = params
        self.codec = codec
        self.step_s = step_s
        self.task_steps = task_steps(params.task_s, step_s, "FmrParams.task_s")
        self.timing = {name: t for name, t in codec.timing(step_s).items() if t.sender == "FMR"}
        self._sends = tuple((name, t.frame_id, t.period_steps) for name, t in self.timing.items())
        self._counter_period_steps = self.timing["FMR_EngineRequest"].period_steps
        self.mailbox = CanMailbox(codec, listen_to=("PLD",))
        self.state_f = np.zeros(FMR_FLOATS)
        self.state_i = np.zeros(FMR_INTS, dtype=np.int64)
        self.outputs: FmrOutputs | None = None
        self.vehicle_speed_kmh = 0.0
        self.diagnostics_frame = {"active_dtc_count": 0.0, "latest_dtc_code": 0.0, "limp_home": 0.0}

    def pedal_torque_nm(self, pedal: float, engine_speed_rpm: float) -> float:
        """The accelerator pedal map."""
        p = self.params
        return interp2(
            min(max(pedal, 0.0), 1.0), engine_speed_rpm, p.pedal_axis, p.speed_axis_rpm, p.pedal_map_nm
        )

    def task(self, inputs: FmrInputs) -> FmrOutputs:
        """One 10 ms task: pedal, cruise control, limiter, engine brake, anti-slip and PTO."""
        p = self.params
        _check_inputs(inputs, p)
        # signal conditioning: sensor noise can read a little past the pedal's stops or below standstill
        in_range = 0.0 <= inputs.pedal <= 1.0 and 0.0 <= inputs.brake <= 1.0
        if not (in_range and inputs.vehicle_speed_kmh >= 0.0):
            inputs = replace(
                inputs,
                pedal=min(max(inputs.pedal, 0.0), 1.0),
                brake=min(max(inputs.brake, 0.0), 1.0),
                vehicle_speed_kmh=max(inputs.vehicle_speed_kmh, 0.0),
            )
        v = inputs.vehicle_speed_kmh
        self.vehicle_speed_kmh = v
        speed_rpm = inputs.engine_speed_rpm
        axis, speeds, table = p.pedal_axis, p.speed_axis_rpm, p.pedal_map_nm
        drag_nm = interp2(0.0, speed_rpm, axis, speeds, table)
        full_nm = interp2(1.0, speed_rpm, axis, speeds, table)
        driver_nm = interp2(inputs.pedal, speed_rpm, axis, speeds, table)  # the pedal is within [0, 1] here
        cruise_nm, brake_demand = self._cruise(inputs, drag_nm, full_nm)
        torque = driver_nm if cruise_nm is None else max(driver_nm, cruise_nm)
        ceiling = drag_nm + (full_nm - drag_nm) * min(
            max((p.speed_limit_kmh - v) / p.limiter_band_kmh, 0.0), 1.0
        )
        speed_limited = torque > ceiling
        torque = min(torque, ceiling)
        reduction = min(max(inputs.anti_slip_reduction, 0.0), 1.0)
        if torque > 0.0:
            torque *= 1.0 - reduction
        if inputs.limp_home:
            torque = min(torque, p.limp_home_torque_nm)
        lever = inputs.engine_brake_stage / p.engine_brake_stages
        engine_brake = max(lever, min(brake_demand, 1.0))
        if inputs.pedal > p.pedal_released or inputs.engine_speed_rpm < p.engine_brake_min_rpm:
            engine_brake = 0.0
        retarder = min(max(brake_demand - 1.0, 0.0), 1.0)
        if engine_brake > 0.0:
            torque = drag_nm
        reference = 0.0
        if inputs.pto_active and v <= p.pto_max_vehicle_kmh:
            reference = min(max(inputs.pto_speed_rpm, p.pto_min_rpm), p.pto_max_rpm)
        self.outputs = FmrOutputs(
            torque_demand_nm=torque,
            engine_speed_reference_rpm=reference,
            engine_brake_request=engine_brake,
            retarder_request=retarder,
            torque_reduction_request=reduction,
            speed_limit_kmh=p.speed_limit_kmh,
            cruise_set_kmh=float(self.state_f[F_CRUISE_SET_KMH]),
            cruise_state=int(self.state_i[F_CRUISE_MODE]),
            speed_limited=speed_limited,
            limp_home=inputs.limp_home,
        )
        return self.outputs

    def _cruise(self, inputs: FmrInputs, drag_nm: float, full_nm: float) -> tuple[float | None, float]:
        """Cruise control: mode logic on the buttons and brake, then PI on speed and the brake request."""
        p, s, i = self.params, self.state_f, self.state_i
        v = inputs.vehicle_speed_kmh
        buttons = inputs.cruise_buttons
        mode = i[F_CRUISE_MODE]
        if inputs.limp_home or buttons & BUTTON_OFF:
            mode, s[F_CRUISE_SET_KMH] = CRUISE_OFF, 0.0
        elif inputs.brake > p.brake_pedal_threshold:
            mode = CRUISE_SUSPENDED if mode == CRUISE_ACTIVE else mode
        elif buttons & BUTTON_SET and v >= p.cruise_min_kmh:
            mode, s[F_CRUISE_SET_KMH] = CRUISE_ACTIVE, min(v, p.speed_limit_kmh)
            s[F_CRUISE_I_NM] = inputs.engine_torque_nm
        elif buttons & BUTTON_RESUME and mode == CRUISE_SUSPENDED and s[F_CRUISE_SET_KMH] > 0.0:
            mode = CRUISE_ACTIVE
            s[F_CRUISE_I_NM] = inputs.engine_torque_nm
        elif mode == CRUISE_ACTIVE and buttons & (BUTTON_PLUS | BUTTON_MINUS):
            step = p.cruise_step_kmh if buttons & BUTTON_PLUS else -p.cruise_step_kmh
            s[F_CRUISE_SET_KMH] = min(max(s[F_CRUISE_SET_KMH] + step, p.cruise_min_kmh), p.speed_limit_kmh)
        i[F_CRUISE_MODE] = mode
        if mode != CRUISE_ACTIVE:
            return None, 0.0
        error = s[F_CRUISE_SET_KMH] - v
        proportional = p.cruise_kp_nm_per_kmh * error
        candidate = s[F_CRUISE_I_NM] + p.cruise_ki_nm_per_kmh_s * error * p.task_s
        unsaturated = proportional + candidate
        if not ((unsaturated > full_nm and error > 0) or (unsaturated < drag_nm and error < 0)):
            s[F_CRUISE_I_NM] = min(max(candidate, drag_nm), full_nm)
        torque = min(max(proportional + s[F_CRUISE_I_NM], drag_nm), full_nm)
        overspeed = v - s[F_CRUISE_SET_KMH] - p.cruise_brake_offset_kmh
        brake_demand = min(max(p.cruise_brake_per_kmh * overspeed, 0.0), 2.0)
        return torque, brake_demand

    def set_diagnostics(self, active_dtc_count: int, latest_dtc_number: int, limp_home: bool) -> None:
        self.diagnostics_frame = {
            "active_dtc_count": float(min(active_dtc_count, 255)),
            "latest_dtc_code": float(latest_dtc_number),
            "limp_home": float(limp_home),
        }

    def transmit(self, step: int, bus: CanBus) -> None:
        """Send the FMR's messages due at `step` (after at least one task; each frame built only when due)."""
        if self.outputs is None:
            return
        for name, frame_id, period_steps in self._sends:
            if step % period_steps == 0:
                bus.send(step, frame_id, self.codec.encode(name, self._frame(name)))
        if step % self._counter_period_steps == 0:
            self.state_i[F_COUNTER] += 1

    def _frame(self, name: str) -> dict[str, float]:
        o = self.outputs
        if name == "FMR_EngineRequest":
            return {
                "torque_demand_nm": min(max(o.torque_demand_nm, -2000.0), 14000.0),
                "engine_speed_reference_rpm": o.engine_speed_reference_rpm,
                "engine_brake_request": o.engine_brake_request,
                "retarder_request": o.retarder_request,
                "torque_reduction_request": o.torque_reduction_request,
                "request_counter": self.state_i[F_COUNTER] % 16,
            }
        if name == "FMR_VehicleState":
            return {
                "vehicle_speed_kmh": min(max(self.vehicle_speed_kmh, 0.0), 255.0),
                "speed_limit_kmh": o.speed_limit_kmh,
                "cruise_set_kmh": o.cruise_set_kmh,
                "cruise_state": o.cruise_state,
                "pto_active": float(o.engine_speed_reference_rpm > 0),
                "limp_home": float(o.limp_home),
            }
        return self.diagnostics_frame

    def snapshot(self) -> tuple:
        """A copy of everything the FMR changes; `restore` puts it back."""
        return (
            self.state_f.copy(),
            self.state_i.copy(),
            self.outputs,
            self.mailbox.snapshot(),
            self.vehicle_speed_kmh,
            dict(self.diagnostics_frame),
        )

    def restore(self, snapshot: tuple) -> None:
        state_f, state_i, self.outputs, mailbox, self.vehicle_speed_kmh, diagnostics = snapshot
        self.state_f[...] = state_f
        self.state_i[...] = state_i
        self.mailbox.restore(mailbox)
        self.diagnostics_frame = dict(diagnostics)


FMR_INPUT_RANGES = {
    "pedal": (-0.1, 1.1),
    "brake": (-0.1, 1.1),
    "vehicle_speed_kmh": (-5.0, 250.0),
    "engine_speed_rpm": (0.0, 4000.0),
    "anti_slip_reduction": (0.0, 1.0),
    "pto_speed_rpm": (0.0, 4000.0),
}


def _check_inputs(inputs: FmrInputs, params: FmrParams) -> None:
    """Refuse what no sensor could read; pedal, brake and speed may pass their ends by sensor noise."""
    for name, (lo, hi) in FMR_INPUT_RANGES.items():
        value = getattr(inputs, name)
        if not (math.isfinite(value) and lo <= value <= hi):
            raise UserInputError(f"FMR input {name} must be within [{lo:g}, {hi:g}], got {value}")
    if not 0 <= inputs.engine_brake_stage <= params.engine_brake_stages:
        raise UserInputError(
            f"FMR input engine_brake_stage must be within [0, {params.engine_brake_stages}], "
            f"got {inputs.engine_brake_stage}"
        )
    if not 0 <= inputs.cruise_buttons < 32:
        raise UserInputError(
            f"FMR input cruise_buttons must be a bit mask within [0, 31], got {inputs.cruise_buttons}"
        )
