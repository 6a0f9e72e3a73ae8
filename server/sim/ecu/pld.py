"""The injection unit PLD (seeds/001, 3.5), every 10 ms from the FMR's frames and its sensors.

Idle (or PTO) speed governor, PI with conditional integration (anti-windup); total torque -> quantity per
cylinder through the inverse torque map; full-load limit; smoke limit from charge-air pressure (boost ->
air mass per stroke -> a minimum air/fuel ratio calibrated over engine speed); transient full-load limit
(the torque rises toward full load no faster than a first-order lag with the engine's PT1 time constant at
that speed, VECTO's transient full load, PT1.md). At each cylinder's crank event (located inside the step
by the caller): start of injection and pulse width from maps (pulse width from quantity, pump pressure
and fuel density).

Parameters are frozen dataclasses compiled to arrays; state lives in float and int arrays, so a snapshot
is a copy. The map and controller arithmetic are numba kernels with plain-Python twins.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from server.errors import UserInputError
from server.sim.ecu.can_bus import CanBus, CanMailbox, TruckCan
from server.sim.ecu.frames import FMR_FRAMES, PLD_FRAMES, frame_sends, task_steps
from server.sim.ecu.maps import axis_position, check_axis, check_table, float_array, interp1, interp2
from server.sim.ecu.sensors import pulse_width_for_quantity_ms
from server.sim.trucks.params import Engine

AIR_GAS_CONSTANT_J_KG_K = 287.05
KELVIN = 273.15
GOVERNOR_DROOP = 0.05  # above the full-load curve's last speed the full load falls to zero fuel over 5 %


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


@dataclass(frozen=True)
class PldParams:
    """Injection unit calibration. Maps are indexed [quantity node, speed node].

    torque_map_nm: mean crankshaft torque of the engine when every cylinder gets that quantity per stroke
    (indicated torque less friction), strictly rising with quantity; soi_map_deg: start of injection
    before firing TDC; pressure_map_bar: pump (line) pressure at the nozzle. smoke_air_fuel_ratio and
    full_load_pt1_s are curves over full_load_speed_rpm (a number holds at every speed): the smoke limit's
    minimum air/fuel ratio, and the time constant of the transient full-load limit (0: none).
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
    smoke_air_fuel_ratio: np.ndarray | float = 20.0
    full_load_pt1_s: np.ndarray | float = 0.0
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
            object.__setattr__(self, name, float_array(getattr(self, name)))
        check_axis("PldParams", "speed_axis_rpm", self.speed_axis_rpm)
        check_axis("PldParams", "quantity_axis_mg", self.quantity_axis_mg)
        check_axis("PldParams", "full_load_speed_rpm", self.full_load_speed_rpm)
        if self.quantity_axis_mg[0] != 0.0:
            raise UserInputError("PldParams.quantity_axis_mg must start at 0 mg (fuel cut-off)")
        shape = (self.quantity_axis_mg.size, self.speed_axis_rpm.size)
        for name in ("torque_map_nm", "soi_map_deg", "pressure_map_bar"):
            check_table("PldParams", name, getattr(self, name), shape)
        check_table(
            "PldParams", "full_load_torque_nm", self.full_load_torque_nm, self.full_load_speed_rpm.shape
        )
        for name, (lo, hi) in (("smoke_air_fuel_ratio", (10.0, 40.0)), ("full_load_pt1_s", (0.0, 10.0))):
            curve = np.broadcast_to(float_array(getattr(self, name)), self.full_load_speed_rpm.shape).copy()
            if not np.all(np.isfinite(curve) & (curve >= lo) & (curve <= hi)):
                raise UserInputError(f"PldParams.{name} must be within [{lo:g}, {hi:g}] at every full-load "
                                     f"speed, got {curve.tolist()}")
            object.__setattr__(self, name, curve)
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
    q_kg = float_array(quantity_axis_mg)[:, None] * 1e-6
    eta = np.broadcast_to(float_array(indicated_efficiency), (len(quantity_axis_mg), len(speed_axis_rpm)))
    indicated = cylinders * eta * q_kg * lower_heating_value_j_kg / (4.0 * math.pi)
    return indicated + float_array(drag_torque_nm)[None, :]


def firing_tdc_deg(engine: Engine) -> np.ndarray:
    """Each cylinder's firing TDC in the 720 deg cycle, in the plant's convention (server.sim.plant.engine):
    the cylinder in firing slot k has its gas-exchange TDC at k * interval and fires 360 deg later."""
    tdc = np.zeros(engine.cylinders)
    for slot, cylinder in enumerate(engine.firing_order):
        tdc[cylinder - 1] = (slot * engine.firing_interval_deg + 360.0) % 720.0
    return tdc


def pld_params_for_engine(engine: Engine, quantity_step_mg: float = 10.0, **settings) -> PldParams:
    """The PLD calibrated to a truck's engine: torque map from its indicated efficiency and drag curve (the
    plant's own mean-torque relation), its full-load curve and its PT1 build-up times, firing TDCs, idle
    speed and displacement; start of injection 4..12 deg before TDC rising with speed and load, pump
    pressure 300..1500 bar. The smoke limit's air/fuel ratio curve is the closed loop's calibration
    against the turbocharger (`identify.smoke_map`); without `smoke_air_fuel_ratio` it is 20 throughout."""
    curves = engine.curves
    speed = float_array(curves.speed_rpm)
    drag = float_array(curves.drag_torque_nm)
    full = float_array(curves.full_load_torque_nm)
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
        "full_load_pt1_s": float_array(curves.full_load_pt1_s),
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
(P_SMOKE_LIMITED, P_FULL_LOAD_LIMITED, P_GOVERNOR_ACTIVE, P_ENGINE_BRAKE, P_FMR_TIMEOUT, P_COUNTER,
 P_TRANSIENT_LIMITED) = range(7)
PLD_INTS = 7


@njit(cache=True, nogil=True)
def transient_full_load_nm(full_load_nm: float, previous_nm: float, pt1_s: float, dt_s: float) -> float:
    """The torque a task may ask for on the way to full load: from the torque the last task gave, the step
    a first-order lag of time constant `pt1_s` takes toward full load in `dt_s` (VECTO's transient full
    load as a continuous PT1); full load itself without a time constant."""
    if pt1_s <= 0.0:
        return full_load_nm
    return previous_nm + (full_load_nm - previous_nm) * (1.0 - math.exp(-dt_s / pt1_s))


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
    smoke_air_fuel_ratio: np.ndarray,
    full_load_pt1_s: np.ndarray,
    scalars: np.ndarray,
    state_f: np.ndarray,
    state_i: np.ndarray,
) -> float:
    """The PLD's 10 ms torque path; returns the quantity per cylinder (also in state_f[P_QUANTITY_MG]).

    The quantity is the least of the request's, the full load's (falling to zero fuel within
    GOVERNOR_DROOP above the curve's last speed), the smoke limit's (the trapped air over
    the minimum air/fuel ratio at this speed) and the transient full load's (from the torque the last
    task gave, state_f[P_TORQUE_NM]). scalars = (idle_rpm, kp, ki, governor_max_nm, dt_s,
    cylinder_displacement_m3, volumetric_efficiency, limp_home_torque_nm).
    """
    idle_rpm, kp, ki, governor_max, dt_s, cylinder_m3, vol_eff, limp_nm = scalars
    setpoint = max(idle_rpm, speed_reference_rpm)
    full_load_nm = interp1(speed_rpm, full_load_speed_rpm, full_load_torque_nm)
    top_rpm = full_load_speed_rpm[full_load_speed_rpm.shape[0] - 1]
    if speed_rpm > top_rpm:  # the governor breaks away: no fuel from GOVERNOR_DROOP above the curve's end
        zero_fuel_nm = interp2(0.0, speed_rpm, quantity_axis_mg, speed_axis_rpm, torque_map_nm)
        share = max(1.0 - (speed_rpm - top_rpm) / (GOVERNOR_DROOP * top_rpm), 0.0)
        full_load_nm = zero_fuel_nm + (full_load_nm - zero_fuel_nm) * share
    q_full = inverse_torque_map(full_load_nm, speed_rpm, quantity_axis_mg, speed_axis_rpm, torque_map_nm)
    q_smoke = smoke_limit_quantity_mg(
        charge_air_pressure_bar, charge_air_temperature_degc, cylinder_m3, vol_eff,
        interp1(speed_rpm, full_load_speed_rpm, smoke_air_fuel_ratio),
    )
    transient_nm = transient_full_load_nm(full_load_nm, state_f[P_TORQUE_NM],
                                          interp1(speed_rpm, full_load_speed_rpm, full_load_pt1_s), dt_s)
    q_transient = inverse_torque_map(transient_nm, speed_rpm, quantity_axis_mg, speed_axis_rpm, torque_map_nm)
    q_cap = min(q_full, q_smoke, q_transient)
    governor_view = state_f[P_GOVERNOR_I : P_GOVERNOR_I + 1]
    # the governor asks for torque above the drag (q = 0) torque; the limits cap what it can get
    drag_nm = interp2(0.0, speed_rpm, quantity_axis_mg, speed_axis_rpm, torque_map_nm)
    cap_nm = interp2(q_cap, speed_rpm, quantity_axis_mg, speed_axis_rpm, torque_map_nm)
    governor_nm = governor_step(
        setpoint, speed_rpm, governor_view, kp, ki, governor_max, dt_s, cap_nm - drag_nm
    )
    braking = engine_brake_request > 0.0
    request = -1e9 if braking else max(torque_demand_nm, drag_nm + governor_nm)
    if limp_home:
        request = min(request, limp_nm)
    q_request = inverse_torque_map(request, speed_rpm, quantity_axis_mg, speed_axis_rpm, torque_map_nm)
    quantity = min(q_request, q_cap)
    state_i[P_FULL_LOAD_LIMITED] = 1 if q_full < q_request and q_full <= q_smoke and q_full <= q_transient \
        else 0
    state_i[P_SMOKE_LIMITED] = 1 if q_smoke < q_request and q_smoke < q_full and q_smoke <= q_transient else 0
    state_i[P_TRANSIENT_LIMITED] = 1 if q_transient < q_request and q_transient < q_full and \
        q_transient < q_smoke else 0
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
    smoke_air_fuel_ratio: np.ndarray,
    full_load_pt1_s: np.ndarray,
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
        full_load_torque_nm, smoke_air_fuel_ratio, full_load_pt1_s, scalars, state_f, state_i,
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
        active = np.int64(0)  # not 0, which numba types as a literal and compiles numpy_sum once more for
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
            p.full_load_speed_rpm, p.full_load_torque_nm, p.smoke_air_fuel_ratio, p.full_load_pt1_s,
            self.scalars, self.state_f, self.state_i,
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
        """What the PLD_Diagnostics frame reports (from `server.sim.ecu.faults.Diagnostics`)."""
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
