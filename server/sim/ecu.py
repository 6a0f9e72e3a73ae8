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
from dataclasses import dataclass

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


# the PLD's sensor values in `Pld.sensor_values`, in PldSensors order
S_SPEED_RPM, S_CHARGE_AIR_BAR, S_CHARGE_AIR_DEGC, S_FUEL_DEGC, S_COOLANT_DEGC = range(5)
PLD_SENSORS = 5
MAX_SUM_TERMS = 128  # numpy_sum reproduces numpy's pairwise summation up to this many terms


@njit(cache=True, nogil=True)
def pld_task_kernel(
    step: int,
    step_s: float,
    fmr_timeout_s: float,
    request_values: np.ndarray,
    request_arrived_step: int,
    limp_home: bool,
    sensors: np.ndarray,
    quantity_axis_mg: np.ndarray,
    speed_axis_rpm: np.ndarray,
    torque_map_nm: np.ndarray,
    full_load_speed_rpm: np.ndarray,
    full_load_torque_nm: np.ndarray,
    scalars: np.ndarray,
    state_f: np.ndarray,
    state_i: np.ndarray,
) -> float:
    """The PLD's 10 ms task on the latest FMR_EngineRequest (values in FMR_FRAMES order, arrived at
    `request_arrived_step`, -1 if never): no request for `fmr_timeout_s` means no torque demand."""
    timed_out = request_arrived_step < 0 or (step - request_arrived_step) * step_s > fmr_timeout_s
    state_i[P_FMR_TIMEOUT] = 1 if timed_out else 0
    demand_nm, reference_rpm, brake = -1e9, 0.0, 0.0
    if not timed_out:
        demand_nm, reference_rpm, brake = request_values[0], request_values[1], request_values[2]
    return pld_quantity_task(
        demand_nm, reference_rpm, brake, limp_home, sensors[S_SPEED_RPM], sensors[S_CHARGE_AIR_BAR],
        sensors[S_CHARGE_AIR_DEGC], quantity_axis_mg, speed_axis_rpm, torque_map_nm, full_load_speed_rpm,
        full_load_torque_nm, scalars, state_f, state_i,
    )


@njit(cache=True, nogil=True)
def numpy_sum(values: np.ndarray, count: int) -> float:
    """values[:count].sum() exactly as numpy adds (pairwise: eight partial sums from eight terms on), so
    compiled and numpy code agree bit for bit; count <= MAX_SUM_TERMS."""
    if count < 8:
        total = 0.0
        for k in range(count):
            total += values[k]
        return total
    r0, r1, r2, r3 = values[0], values[1], values[2], values[3]
    r4, r5, r6, r7 = values[4], values[5], values[6], values[7]
    k = 8
    while k < count - count % 8:
        r0 += values[k]
        r1 += values[k + 1]
        r2 += values[k + 2]
        r3 += values[k + 3]
        r4 += values[k + 4]
        r5 += values[k + 5]
        r6 += values[k + 6]
        r7 += values[k + 7]
        k += 8
    total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while k < count:
        total += values[k]
        k += 1
    return total


@njit(cache=True, nogil=True)
def byte_temperature(value_degc: float) -> float:
    """A temperature kept to the one-byte CAN signal's range."""
    return min(max(value_degc, -40.0), 215.0)


# frames the PLD sends and their signal order
PLD_FRAMES = {
    "PLD_EngineState": ("engine_speed_rpm", "engine_torque_nm", "injection_quantity_mg", "smoke_limited",
                        "full_load_limited", "idle_governor_active", "engine_brake_active", "state_counter"),
    "PLD_EngineSensors": ("charge_air_pressure_bar", "fuel_temperature_degc", "coolant_temperature_degc",
                          "charge_air_temperature_degc", "pulse_width_ms"),
    "PLD_Diagnostics": ("active_dtc_count", "latest_dtc_code", "limp_home", "injector_fault_mask"),
}


@njit(cache=True, nogil=True)
def pld_frame_values(which: int, state_f: np.ndarray, state_i: np.ndarray, sensors: np.ndarray,
                     quantity_mg: np.ndarray, pulse_width_ms: np.ndarray, diagnostics: np.ndarray,
                     scratch: np.ndarray, values: np.ndarray) -> None:
    """The physical values of PLD frame `which` (0 EngineState, 1 EngineSensors, 2 Diagnostics) in
    PLD_FRAMES order; diagnostics = (active DTC count, latest DTC number, limp-home, injector mask)."""
    if which == 0:
        values[0] = min(max(sensors[S_SPEED_RPM], 0.0), 8191.0)
        values[1] = state_f[P_TORQUE_NM]
        values[2] = state_f[P_QUANTITY_MG]
        values[3] = state_i[P_SMOKE_LIMITED]
        values[4] = state_i[P_FULL_LOAD_LIMITED]
        values[5] = state_i[P_GOVERNOR_ACTIVE]
        values[6] = state_i[P_ENGINE_BRAKE]
        values[7] = state_i[P_COUNTER] % 16
    elif which == 1:
        active = 0
        for c in range(quantity_mg.shape[0]):
            if quantity_mg[c] > 0:
                scratch[active] = pulse_width_ms[c]
                active += 1
        values[0] = min(max(sensors[S_CHARGE_AIR_BAR], 0.0), 65.0)
        values[1] = byte_temperature(sensors[S_FUEL_DEGC])
        values[2] = byte_temperature(sensors[S_COOLANT_DEGC])
        values[3] = byte_temperature(sensors[S_CHARGE_AIR_DEGC])
        values[4] = numpy_sum(scratch, active) / active if active > 0 else 0.0
    else:
        values[0] = min(diagnostics[0], 255.0)
        values[1] = diagnostics[1]
        values[2] = diagnostics[2]
        values[3] = diagnostics[3]


class Pld:
    """Injection unit: 10 ms task on the FMR's latest frames and its sensors, and the crank events."""

    def __init__(self, params: PldParams, codec: TruckCan, step_s: float) -> None:
        self.params = params
        self.codec = codec
        self.step_s = step_s
        self.task_steps = task_steps(params.task_s, step_s, "PldParams.task_s")
        if params.cylinders > MAX_SUM_TERMS:
            raise UserInputError(f"PldParams.firing_tdc_deg: at most {MAX_SUM_TERMS} cylinders, "
                                 f"got {params.cylinders}")
        self.timing = {name: t for name, t in codec.timing(step_s).items() if t.sender == "PLD"}
        self.sends = frame_sends(codec, step_s, PLD_FRAMES)
        self._names = tuple(PLD_FRAMES)
        frame_sends(codec, step_s, {"FMR_EngineRequest": FMR_FRAMES["FMR_EngineRequest"]})
        self.request_message = codec.index["FMR_EngineRequest"]
        self.counter_period_steps = self.timing["PLD_EngineState"].period_steps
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
        self.sensor_values = np.array([0.0, 1.0, 25.0, 25.0, 80.0])
        self.diagnostics = np.zeros(4)  # what PLD_Diagnostics reports: count, latest DTC, limp-home, mask
        self._values = np.zeros(codec.layout_i.shape[1])
        self._scratch = np.zeros(n)

    @property
    def sensors(self) -> PldSensors:
        """The sensor values of the last task."""
        return PldSensors(*self.sensor_values.tolist())

    @sensors.setter
    def sensors(self, sensors: PldSensors) -> None:
        self.sensor_values[:] = (sensors.engine_speed_rpm, sensors.charge_air_pressure_bar,
                                 sensors.charge_air_temperature_degc, sensors.fuel_temperature_degc,
                                 sensors.coolant_temperature_degc)

    def task(self, step: int, sensors: PldSensors, limp_home: bool = False) -> float:
        """Every 10 ms: governor, torque -> quantity with full-load and smoke limits; returns mg/cylinder."""
        self.sensors = sensors
        p = self.params
        m = self.request_message
        return pld_task_kernel(
            step, self.step_s, p.fmr_timeout_s, self.mailbox.value_array[m], int(self.mailbox.arrived[m]),
            bool(limp_home), self.sensor_values, p.quantity_axis_mg, p.speed_axis_rpm, p.torque_map_nm,
            p.full_load_speed_rpm, p.full_load_torque_nm, self.scalars, self.state_f, self.state_i,
        )

    def crank_event(self, cylinder: int) -> None:
        """At cylinder `cylinder`'s (0-based) crank event: fix its quantity, start and pulse width."""
        p = self.params
        if not 0 <= cylinder < p.cylinders:
            raise UserInputError(f"cylinder index must be within [0, {p.cylinders - 1}], got {cylinder}")
        s = self.sensor_values
        pld_cylinder_event(
            cylinder,
            s[S_SPEED_RPM],
            self.state_f[P_QUANTITY_MG],
            s[S_COOLANT_DEGC],
            s[S_FUEL_DEGC],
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
        self.diagnostics[:] = (active_dtc_count, latest_dtc_number, 1.0 if limp_home else 0.0,
                               injector_fault_mask)

    def transmit(self, step: int, bus: CanBus) -> None:
        """Send the PLD's messages that are due at `step` (each frame built only when due)."""
        for which, (message, period_steps, _) in enumerate(self.sends.tolist()):
            if step % period_steps == 0:
                pld_frame_values(which, self.state_f, self.state_i, self.sensor_values, self.quantity_mg,
                                 self.pulse_width_ms, self.diagnostics, self._scratch, self._values)
                name = self._names[which]
                values = dict(zip(PLD_FRAMES[name], self._values.tolist(), strict=False))
                bus.send(step, int(self.codec.frame_ids[message]), self.codec.encode(name, values))
        if step % self.counter_period_steps == 0:
            self.state_i[P_COUNTER] += 1

    def _state_arrays(self) -> tuple[np.ndarray, ...]:
        return (
            self.state_f,
            self.state_i,
            self.quantity_mg,
            self.soi_deg,
            self.pressure_bar,
            self.pulse_width_ms,
            self.sensor_values,
            self.diagnostics,
        )

    def snapshot(self) -> tuple:
        """A copy of everything the PLD changes; `restore` puts it back."""
        return tuple(a.copy() for a in self._state_arrays()), self.mailbox.snapshot()

    def restore(self, snapshot: tuple) -> None:
        arrays, mailbox = snapshot
        for target, source in zip(self._state_arrays(), arrays, strict=True):
            target[...] = source
        self.mailbox.restore(mailbox)


def task_steps(task_s: float, step_s: float, name: str) -> int:
    """A task period in whole base steps (so nothing drifts), or a UserInputError naming the field."""
    steps = round(task_s / step_s)
    if steps < 1 or abs(steps * step_s - task_s) > 1e-9 * task_s:
        raise UserInputError(f"{name}={task_s:g} s must be a whole number of base steps of {step_s:g} s")
    return steps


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
# FMR calibration scalars, in `Fmr.scalars`
(FS_SPEED_LIMIT_KMH, FS_LIMITER_BAND_KMH, FS_CRUISE_MIN_KMH, FS_CRUISE_STEP_KMH, FS_CRUISE_KP, FS_CRUISE_KI,
 FS_BRAKE_OFFSET_KMH, FS_BRAKE_PER_KMH, FS_BRAKE_PEDAL_THRESHOLD, FS_ENGINE_BRAKE_MIN_RPM,
 FS_ENGINE_BRAKE_STAGES, FS_PEDAL_RELEASED, FS_PTO_MIN_RPM, FS_PTO_MAX_RPM, FS_PTO_MAX_VEHICLE_KMH,
 FS_LIMP_HOME_NM, FS_TASK_S) = range(17)
# FMR outputs, in `Fmr.out` (O_VALID is 0 until the first task)
(O_TORQUE_DEMAND_NM, O_SPEED_REFERENCE_RPM, O_ENGINE_BRAKE, O_RETARDER, O_TORQUE_REDUCTION, O_SPEED_LIMIT_KMH,
 O_CRUISE_SET_KMH, O_CRUISE_STATE, O_SPEED_LIMITED, O_LIMP_HOME, O_VEHICLE_SPEED_KMH, O_VALID) = range(12)
FMR_OUTPUTS = 12


def fmr_scalars(p: FmrParams) -> np.ndarray:
    """The FMR calibration scalars in FS_* order, for `fmr_task_kernel`."""
    return np.array([
        p.speed_limit_kmh, p.limiter_band_kmh, p.cruise_min_kmh, p.cruise_step_kmh, p.cruise_kp_nm_per_kmh,
        p.cruise_ki_nm_per_kmh_s, p.cruise_brake_offset_kmh, p.cruise_brake_per_kmh, p.brake_pedal_threshold,
        p.engine_brake_min_rpm, p.engine_brake_stages, p.pedal_released, p.pto_min_rpm, p.pto_max_rpm,
        p.pto_max_vehicle_kmh, p.limp_home_torque_nm, p.task_s,
    ])


@njit(cache=True, nogil=True)
def fmr_cruise(v: float, brake: float, buttons: int, engine_torque_nm: float, limp_home: bool, drag_nm: float,
               full_nm: float, scalars: np.ndarray, state_f: np.ndarray, state_i: np.ndarray
               ) -> tuple[bool, float, float]:
    """Cruise control: mode logic on the buttons and brake, then PI on speed and the brake request;
    returns (active, torque, brake demand 0..2: above 1 the retarder joins the engine brake)."""
    s, i = state_f, state_i
    mode = i[F_CRUISE_MODE]
    if limp_home or buttons & BUTTON_OFF:
        mode, s[F_CRUISE_SET_KMH] = CRUISE_OFF, 0.0
    elif brake > scalars[FS_BRAKE_PEDAL_THRESHOLD]:
        mode = CRUISE_SUSPENDED if mode == CRUISE_ACTIVE else mode
    elif buttons & BUTTON_SET and v >= scalars[FS_CRUISE_MIN_KMH]:
        mode, s[F_CRUISE_SET_KMH] = CRUISE_ACTIVE, min(v, scalars[FS_SPEED_LIMIT_KMH])
        s[F_CRUISE_I_NM] = engine_torque_nm
    elif buttons & BUTTON_RESUME and mode == CRUISE_SUSPENDED and s[F_CRUISE_SET_KMH] > 0.0:
        mode = CRUISE_ACTIVE
        s[F_CRUISE_I_NM] = engine_torque_nm
    elif mode == CRUISE_ACTIVE and buttons & (BUTTON_PLUS | BUTTON_MINUS):
        step = scalars[FS_CRUISE_STEP_KMH] if buttons & BUTTON_PLUS else -scalars[FS_CRUISE_STEP_KMH]
        s[F_CRUISE_SET_KMH] = min(max(s[F_CRUISE_SET_KMH] + step, scalars[FS_CRUISE_MIN_KMH]),
                                  scalars[FS_SPEED_LIMIT_KMH])
    i[F_CRUISE_MODE] = mode
    if mode != CRUISE_ACTIVE:
        return False, 0.0, 0.0
    error = s[F_CRUISE_SET_KMH] - v
    proportional = scalars[FS_CRUISE_KP] * error
    candidate = s[F_CRUISE_I_NM] + scalars[FS_CRUISE_KI] * error * scalars[FS_TASK_S]
    unsaturated = proportional + candidate
    if not ((unsaturated > full_nm and error > 0) or (unsaturated < drag_nm and error < 0)):
        s[F_CRUISE_I_NM] = min(max(candidate, drag_nm), full_nm)
    torque = min(max(proportional + s[F_CRUISE_I_NM], drag_nm), full_nm)
    overspeed = v - s[F_CRUISE_SET_KMH] - scalars[FS_BRAKE_OFFSET_KMH]
    brake_demand = min(max(scalars[FS_BRAKE_PER_KMH] * overspeed, 0.0), 2.0)
    return True, torque, brake_demand


@njit(cache=True, nogil=True)
def fmr_task_kernel(
    pedal: float, brake: float, vehicle_speed_kmh: float, engine_speed_rpm: float, engine_torque_nm: float,
    cruise_buttons: int, engine_brake_stage: int, anti_slip_reduction: float, pto_active: bool,
    pto_speed_rpm: float, limp_home: bool, pedal_axis: np.ndarray, speed_axis_rpm: np.ndarray,
    pedal_map_nm: np.ndarray, scalars: np.ndarray, state_f: np.ndarray, state_i: np.ndarray, out: np.ndarray,
) -> None:
    """One 10 ms FMR task (inputs already range-checked): pedal, cruise control, limiter, engine brake,
    anti-slip and PTO; the decisions go to out[O_*]."""
    # signal conditioning: sensor noise can read a little past the pedal's stops or below standstill
    if not (0.0 <= pedal <= 1.0 and 0.0 <= brake <= 1.0 and vehicle_speed_kmh >= 0.0):
        pedal = min(max(pedal, 0.0), 1.0)
        brake = min(max(brake, 0.0), 1.0)
        vehicle_speed_kmh = max(vehicle_speed_kmh, 0.0)
    v = vehicle_speed_kmh
    drag_nm = interp2(0.0, engine_speed_rpm, pedal_axis, speed_axis_rpm, pedal_map_nm)
    full_nm = interp2(1.0, engine_speed_rpm, pedal_axis, speed_axis_rpm, pedal_map_nm)
    driver_nm = interp2(pedal, engine_speed_rpm, pedal_axis, speed_axis_rpm, pedal_map_nm)
    cruising, cruise_nm, brake_demand = fmr_cruise(v, brake, cruise_buttons, engine_torque_nm, limp_home,
                                                   drag_nm, full_nm, scalars, state_f, state_i)
    torque = max(driver_nm, cruise_nm) if cruising else driver_nm
    limit_kmh = scalars[FS_SPEED_LIMIT_KMH]
    band = min(max((limit_kmh - v) / scalars[FS_LIMITER_BAND_KMH], 0.0), 1.0)
    ceiling = drag_nm + (full_nm - drag_nm) * band
    speed_limited = torque > ceiling
    torque = min(torque, ceiling)
    reduction = min(max(anti_slip_reduction, 0.0), 1.0)
    if torque > 0.0:
        torque *= 1.0 - reduction
    if limp_home:
        torque = min(torque, scalars[FS_LIMP_HOME_NM])
    lever = engine_brake_stage / scalars[FS_ENGINE_BRAKE_STAGES]
    engine_brake = max(lever, min(brake_demand, 1.0))
    if pedal > scalars[FS_PEDAL_RELEASED] or engine_speed_rpm < scalars[FS_ENGINE_BRAKE_MIN_RPM]:
        engine_brake = 0.0
    retarder = min(max(brake_demand - 1.0, 0.0), 1.0)
    if engine_brake > 0.0:
        torque = drag_nm
    reference = 0.0
    if pto_active and v <= scalars[FS_PTO_MAX_VEHICLE_KMH]:
        reference = min(max(pto_speed_rpm, scalars[FS_PTO_MIN_RPM]), scalars[FS_PTO_MAX_RPM])
    out[O_TORQUE_DEMAND_NM] = torque
    out[O_SPEED_REFERENCE_RPM] = reference
    out[O_ENGINE_BRAKE] = engine_brake
    out[O_RETARDER] = retarder
    out[O_TORQUE_REDUCTION] = reduction
    out[O_SPEED_LIMIT_KMH] = limit_kmh
    out[O_CRUISE_SET_KMH] = state_f[F_CRUISE_SET_KMH]
    out[O_CRUISE_STATE] = state_i[F_CRUISE_MODE]
    out[O_SPEED_LIMITED] = 1.0 if speed_limited else 0.0
    out[O_LIMP_HOME] = 1.0 if limp_home else 0.0
    out[O_VEHICLE_SPEED_KMH] = v
    out[O_VALID] = 1.0


# frames the FMR sends (rows of `Fmr.sends`: layout row, period steps) and their signal order
FMR_FRAMES = {
    "FMR_EngineRequest": ("torque_demand_nm", "engine_speed_reference_rpm", "engine_brake_request",
                          "retarder_request", "torque_reduction_request", "request_counter"),
    "FMR_VehicleState": ("vehicle_speed_kmh", "speed_limit_kmh", "cruise_set_kmh", "cruise_state",
                         "pto_active", "limp_home"),
    "FMR_Diagnostics": ("active_dtc_count", "latest_dtc_code", "limp_home"),
}


@njit(cache=True, nogil=True)
def fmr_frame_values(which: int, out: np.ndarray, state_i: np.ndarray, diagnostics: np.ndarray,
                     values: np.ndarray) -> None:
    """The physical values of FMR frame `which` (0 EngineRequest, 1 VehicleState, 2 Diagnostics) in
    FMR_FRAMES order; diagnostics = (active DTC count, latest DTC number, limp-home)."""
    if which == 0:
        values[0] = min(max(out[O_TORQUE_DEMAND_NM], -2000.0), 14000.0)
        values[1] = out[O_SPEED_REFERENCE_RPM]
        values[2] = out[O_ENGINE_BRAKE]
        values[3] = out[O_RETARDER]
        values[4] = out[O_TORQUE_REDUCTION]
        values[5] = state_i[F_COUNTER] % 16
    elif which == 1:
        values[0] = min(max(out[O_VEHICLE_SPEED_KMH], 0.0), 255.0)
        values[1] = out[O_SPEED_LIMIT_KMH]
        values[2] = out[O_CRUISE_SET_KMH]
        values[3] = out[O_CRUISE_STATE]
        values[4] = 1.0 if out[O_SPEED_REFERENCE_RPM] > 0 else 0.0
        values[5] = out[O_LIMP_HOME]
    else:
        values[0] = min(diagnostics[0], 255.0)
        values[1] = diagnostics[1]
        values[2] = diagnostics[2]


def frame_sends(codec: TruckCan, step_s: float, frames: dict[str, tuple[str, ...]]) -> np.ndarray:
    """Rows (layout row, period steps, latency steps) of the frames a unit sends, in `frames` order; the DBC
    must carry exactly these signals in this order (the frame kernels write them so)."""
    timing = codec.timing(step_s)
    rows = []
    for name, signals in frames.items():
        if codec.signal_names(name) != signals:
            raise UserInputError(f"CAN message {name} in the DBC must carry {list(signals)}, "
                                 f"got {list(codec.signal_names(name))}")
        rows.append((codec.index[name], timing[name].period_steps, timing[name].latency_steps))
    return np.array(rows, dtype=np.int64)


class Fmr:
    """Vehicle unit: `task` every 10 ms, `transmit` its due frames, `receive` the PLD's."""

    def __init__(self, params: FmrParams, codec: TruckCan, step_s: float) -> None:
        self.params = params
        self.codec = codec
        self.step_s = step_s
        self.task_steps = task_steps(params.task_s, step_s, "FmrParams.task_s")
        self.timing = {name: t for name, t in codec.timing(step_s).items() if t.sender == "FMR"}
        self.sends = frame_sends(codec, step_s, FMR_FRAMES)
        self._names = tuple(FMR_FRAMES)
        self.counter_period_steps = self.timing["FMR_EngineRequest"].period_steps
        self.mailbox = CanMailbox(codec, listen_to=("PLD",))
        self.scalars = fmr_scalars(params)
        self.state_f = np.zeros(FMR_FLOATS)
        self.state_i = np.zeros(FMR_INTS, dtype=np.int64)
        self.out = np.zeros(FMR_OUTPUTS)
        self.diagnostics = np.zeros(3)  # what FMR_Diagnostics reports: count, latest DTC number, limp-home
        self._values = np.zeros(codec.layout_i.shape[1])

    @property
    def outputs(self) -> FmrOutputs | None:
        """What the last task decided (None before the first task)."""
        o = self.out
        if o[O_VALID] == 0.0:
            return None
        return FmrOutputs(
            torque_demand_nm=float(o[O_TORQUE_DEMAND_NM]),
            engine_speed_reference_rpm=float(o[O_SPEED_REFERENCE_RPM]),
            engine_brake_request=float(o[O_ENGINE_BRAKE]),
            retarder_request=float(o[O_RETARDER]),
            torque_reduction_request=float(o[O_TORQUE_REDUCTION]),
            speed_limit_kmh=float(o[O_SPEED_LIMIT_KMH]),
            cruise_set_kmh=float(o[O_CRUISE_SET_KMH]),
            cruise_state=int(o[O_CRUISE_STATE]),
            speed_limited=bool(o[O_SPEED_LIMITED]),
            limp_home=bool(o[O_LIMP_HOME]),
        )

    @property
    def vehicle_speed_kmh(self) -> float:
        return float(self.out[O_VEHICLE_SPEED_KMH])

    def pedal_torque_nm(self, pedal: float, engine_speed_rpm: float) -> float:
        """The accelerator pedal map."""
        p = self.params
        return interp2(
            min(max(pedal, 0.0), 1.0), engine_speed_rpm, p.pedal_axis, p.speed_axis_rpm, p.pedal_map_nm
        )

    def task(self, inputs: FmrInputs) -> FmrOutputs:
        """One 10 ms task: pedal, cruise control, limiter, engine brake, anti-slip and PTO."""
        p = self.params
        check_fmr_inputs(inputs, p)
        fmr_task_kernel(
            float(inputs.pedal), float(inputs.brake), float(inputs.vehicle_speed_kmh),
            float(inputs.engine_speed_rpm), float(inputs.engine_torque_nm), int(inputs.cruise_buttons),
            int(inputs.engine_brake_stage), float(inputs.anti_slip_reduction), bool(inputs.pto_active),
            float(inputs.pto_speed_rpm), bool(inputs.limp_home), p.pedal_axis, p.speed_axis_rpm,
            p.pedal_map_nm, self.scalars, self.state_f, self.state_i, self.out,
        )
        return self.outputs

    def set_diagnostics(self, active_dtc_count: int, latest_dtc_number: int, limp_home: bool) -> None:
        self.diagnostics[:] = (active_dtc_count, latest_dtc_number, 1.0 if limp_home else 0.0)

    def transmit(self, step: int, bus: CanBus) -> None:
        """Send the FMR's messages due at `step` (after at least one task; each frame built only when due)."""
        if self.out[O_VALID] == 0.0:
            return
        for which, (message, period_steps, _) in enumerate(self.sends.tolist()):
            if step % period_steps == 0:
                fmr_frame_values(which, self.out, self.state_i, self.diagnostics, self._values)
                name = self._names[which]
                values = dict(zip(FMR_FRAMES[name], self._values.tolist(), strict=False))
                bus.send(step, int(self.codec.frame_ids[message]), self.codec.encode(name, values))
        if step % self.counter_period_steps == 0:
            self.state_i[F_COUNTER] += 1

    def _state_arrays(self) -> tuple[np.ndarray, ...]:
        return self.state_f, self.state_i, self.out, self.diagnostics

    def snapshot(self) -> tuple:
        """A copy of everything the FMR changes; `restore` puts it back."""
        return tuple(a.copy() for a in self._state_arrays()), self.mailbox.snapshot()

    def restore(self, snapshot: tuple) -> None:
        arrays, mailbox = snapshot
        for target, source in zip(self._state_arrays(), arrays, strict=True):
            target[...] = source
        self.mailbox.restore(mailbox)


FMR_INPUT_RANGES = {
    "pedal": (-0.1, 1.1),
    "brake": (-0.1, 1.1),
    "vehicle_speed_kmh": (-5.0, 250.0),
    "engine_speed_rpm": (0.0, 4000.0),
    "anti_slip_reduction": (0.0, 1.0),
    "pto_speed_rpm": (0.0, 4000.0),
}


def check_fmr_inputs(inputs: FmrInputs, params: FmrParams) -> None:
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
