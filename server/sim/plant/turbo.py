"""Physical mean-value turbocharger with waste gate (seeds/001, section 3.3, Fig. 10).

Three continuous states: the shaft speed, the charge-air (intake manifold) pressure and the fuel flow
whose energy has reached the turbine.

- Compressor: ideal specific work from the head coefficient, psi(phi) = psi0 - psi1 * phi, times the
  squared tip speed; the flow coefficient phi follows from the pressure ratio, so the compressor flow
  is explicit in (shaft speed, charge-air pressure); power = flow * ideal work / efficiency.
- Engine: speed-density air flow eta_v * rho_2 * V_d * n / 120; fuel flow from the injection quantity.
- Exhaust: a fixed fraction of the fuel energy heats the exhaust above the charge-air temperature. It
  reaches the turbine a little over one engine cycle after injection (induction, compression,
  expansion, exhaust transport), a delay the mean-value model takes as a first-order lag of
  `exhaust_delay_cycles * 120 / n` seconds on the fuel flow.
- Turbine and waste gate: two nozzles in parallel (ellipse law, m sqrt(R T3) = A sqrt(p3^2 - p4^2));
  turbine power from the isentropic expansion through the turbine's share of the flow. The engine
  control schedules the waste gate on load: it opens in proportion to the exhaust fuel flow above a
  set point, which caps the boost at high load without a fast pressure feedback loop.
- Shaft: J * omega * d(omega)/dt = P_turbine - P_compressor - bearing friction.
- Manifold filling: dp2/dt = R T2 / V2 * (m_compressor - m_engine).

`turbo_derivatives` is the one definition of these equations; the fixed-step RK4 kernel here, the
plant kernels and a scipy variable-step reference all call it.

The identified LOLIMOT model (`server.sim.identify.surrogate`) can replace all of this in the closed loop.
"""

from __future__ import annotations

from dataclasses import astuple, dataclass, fields, replace

import numpy as np
from numba import njit
from scipy.optimize import root

from server.errors import UserInputError
from server.sim.trucks.params import Engine

# State layout.
OMEGA = 0  # turbo shaft speed [rad/s]
P2 = 1  # charge-air pressure [Pa]
EXHAUST_FUEL = 2  # fuel flow whose energy has reached the turbine [kg/s]
STATE_SIZE = 3

# Output layout of `turbo_outputs`.
OUT_CHARGE_AIR_PRESSURE_BAR = 0
OUT_AIR_MASS_FLOW_KG_S = 1
OUT_TURBO_SPEED_RPM = 2
OUTPUT_SIZE = 3
OUTPUT_NAMES = ("charge_air_pressure_bar", "air_mass_flow_kg_s", "turbo_speed_rpm")

GAS_CONSTANT_J_KG_K = 287.0


@dataclass(frozen=True)
class TurboParams:
    """Turbocharger of the default truck's 15.9 l, 420 kW V8 (values typical of that engine class)."""

    ambient_pressure_pa: float = 0.98e5  # compressor inlet, after the air filter
    ambient_temperature_k: float = 298.0
    charge_air_temperature_k: float = 320.0  # after the charge-air cooler
    exhaust_back_pressure_pa: float = 1.05e5  # turbine outlet, before the silencer
    displacement_m3: float = 15.9e-3
    cylinders: float = 8.0
    volumetric_efficiency: float = 0.9
    intake_volume_m3: float = 0.012  # compressor outlet, charge-air cooler, pipes and manifold
    compressor_radius_m: float = 0.048  # tip radius of a 96 mm compressor wheel
    head_coefficient_zero_flow: float = 1.6
    head_coefficient_slope: float = 6.0  # steep speed lines: flow varies little with pressure
    compressor_efficiency: float = 0.74
    turbine_area_m2: float = 1.05e-3  # equivalent nozzle area of the turbine
    turbine_efficiency: float = 0.70
    wastegate_area_m2: float = 0.5e-3  # equivalent nozzle area of the fully open waste gate
    wastegate_opening_fuel_kg_s: float = 0.02  # exhaust fuel flow where the waste gate starts to open
    wastegate_span_fuel_kg_s: float = 0.03  # further fuel flow to open it fully
    exhaust_energy_fraction: float = 0.34  # share of the fuel energy left in the exhaust gas
    fuel_heating_value_j_kg: float = 42.8e6
    cp_air_j_kg_k: float = 1005.0
    kappa_air: float = 1.4
    cp_exhaust_j_kg_k: float = 1150.0
    kappa_exhaust: float = 1.33
    shaft_inertia_kg_m2: float = 9.0e-4  # rotor plus the lag of the real gas paths: 0.5-1.3 s
    bearing_friction_n_m_s: float = 2.0e-7  # friction torque per shaft speed
    exhaust_delay_cycles: float = 1.2  # injection-to-turbine delay in engine cycles (720 deg)
    min_shaft_speed_rad_s: float = 500.0  # floor for divisions by speed near standstill
    min_engine_speed_rpm: float = 300.0  # floor for the exhaust delay near standstill

    def compile(self) -> np.ndarray:
        """Flat float64 array for the kernels: the fields in field order (indices I_*), then the constants
        derived from them (indices D_*, `derived_constants`), so the kernels do not recompute them."""
        values = np.array(astuple(self), dtype=np.float64)
        if not np.all(np.isfinite(values) & (values > 0.0)):
            bad = [f.name for f, v in zip(fields(self), values, strict=True) if not v > 0.0]
            raise UserInputError(f"turbo parameters must be finite and > 0, got bad values for {bad}")
        return np.concatenate([values, derived_constants(values)])


def turbo_params_for(engine: Engine) -> TurboParams:
    """The V8's turbocharger scaled to an engine's displacement by geometric similarity, so that it gives
    the same boost over the same speed range: with s = V_d / 15.9 l, the flows (turbine and waste-gate
    areas, the waste gate's fuel-flow set points) and the intake volume scale with s, the compressor
    radius with sqrt(s) (its flow with the wheel's area at the same tip speed) and the shaft inertia with
    s^2.5 (mass r^3 times r^2); pressures, temperatures, efficiencies and head coefficients stay."""
    base = TurboParams()
    displacement_m3 = engine.displacement_l * 1e-3
    s = displacement_m3 / base.displacement_m3
    return replace(
        base, displacement_m3=displacement_m3, cylinders=float(engine.cylinders),
        turbine_area_m2=base.turbine_area_m2 * s, wastegate_area_m2=base.wastegate_area_m2 * s,
        wastegate_opening_fuel_kg_s=base.wastegate_opening_fuel_kg_s * s,
        wastegate_span_fuel_kg_s=base.wastegate_span_fuel_kg_s * s,
        intake_volume_m3=base.intake_volume_m3 * s, compressor_radius_m=base.compressor_radius_m * s**0.5,
        shaft_inertia_kg_m2=base.shaft_inertia_kg_m2 * s**2.5,
    )


_FIELD_INDEX = {f.name: i for i, f in enumerate(fields(TurboParams))}
I_P1 = _FIELD_INDEX["ambient_pressure_pa"]
I_T1 = _FIELD_INDEX["ambient_temperature_k"]
I_T2 = _FIELD_INDEX["charge_air_temperature_k"]
I_P4 = _FIELD_INDEX["exhaust_back_pressure_pa"]
I_VD = _FIELD_INDEX["displacement_m3"]
I_CYL = _FIELD_INDEX["cylinders"]
I_ETA_V = _FIELD_INDEX["volumetric_efficiency"]
I_V2 = _FIELD_INDEX["intake_volume_m3"]
I_RC = _FIELD_INDEX["compressor_radius_m"]
I_PSI0 = _FIELD_INDEX["head_coefficient_zero_flow"]
I_PSI1 = _FIELD_INDEX["head_coefficient_slope"]
I_ETA_C = _FIELD_INDEX["compressor_efficiency"]
I_AT = _FIELD_INDEX["turbine_area_m2"]
I_ETA_T = _FIELD_INDEX["turbine_efficiency"]
I_AWG = _FIELD_INDEX["wastegate_area_m2"]
I_WG_FUEL = _FIELD_INDEX["wastegate_opening_fuel_kg_s"]
I_WG_SPAN = _FIELD_INDEX["wastegate_span_fuel_kg_s"]
I_EXH_FRAC = _FIELD_INDEX["exhaust_energy_fraction"]
I_HU = _FIELD_INDEX["fuel_heating_value_j_kg"]
I_CPA = _FIELD_INDEX["cp_air_j_kg_k"]
I_KA = _FIELD_INDEX["kappa_air"]
I_CPE = _FIELD_INDEX["cp_exhaust_j_kg_k"]
I_KE = _FIELD_INDEX["kappa_exhaust"]
I_J = _FIELD_INDEX["shaft_inertia_kg_m2"]
I_FRIC = _FIELD_INDEX["bearing_friction_n_m_s"]
I_OMEGA_MIN = _FIELD_INDEX["min_shaft_speed_rad_s"]
I_DELAY = _FIELD_INDEX["exhaust_delay_cycles"]
I_N_MIN = _FIELD_INDEX["min_engine_speed_rpm"]
PARAM_SIZE = len(_FIELD_INDEX)


# Constants derived from the fields, after them in the compiled array (see derived_constants).
D_AIR_EXPONENT = PARAM_SIZE  # (kappa_air - 1) / kappa_air
D_INV_P1 = PARAM_SIZE + 1  # 1 / ambient pressure, 1/Pa
D_CP_T1 = PARAM_SIZE + 2  # cp_air * T1, J/kg
D_INLET_DENSITY_AREA = PARAM_SIZE + 3  # rho1 * pi * rc^2, kg/m
D_INV_HEAD_SLOPE = PARAM_SIZE + 4  # 1 / psi1
D_INV_ETA_C = PARAM_SIZE + 5  # 1 / compressor efficiency
D_AIR_FLOW_PER_PA_RPM = PARAM_SIZE + 6  # eta_v * V_d / (R * T2 * 120), kg/s per (Pa rpm)
D_FUEL_FLOW_PER_MG_RPM = PARAM_SIZE + 7  # 1e-6 * cylinders / 120, kg/s per (mg rpm)
D_EXHAUST_HEATING_K = PARAM_SIZE + 8  # exhaust energy fraction * H_u / cp_exhaust, K
D_INV_WG_SPAN = PARAM_SIZE + 9  # 1 / waste gate span, s/kg
D_GAS_EXPONENT = PARAM_SIZE + 10  # (kappa_exhaust - 1) / kappa_exhaust
D_TURBINE_POWER_PER_FLOW_K = PARAM_SIZE + 11  # cp_exhaust * eta_t * turbine area, W m^2 s/(kg K)
D_FILLING_PA_PER_KG = PARAM_SIZE + 12  # R * T2 / V2, Pa/kg
D_INV_INERTIA = PARAM_SIZE + 13  # 1 / shaft inertia
D_FRICTION_PER_INERTIA = PARAM_SIZE + 14  # bearing friction / shaft inertia, 1/s
D_INV_DELAY_RPM_S = PARAM_SIZE + 15  # 1 / (exhaust delay cycles * 120 s/min)
COMPILED_SIZE = PARAM_SIZE + 16


def derived_constants(values: np.ndarray) -> np.ndarray:
    """The per-turbo constants of the equations (indices D_* - PARAM_SIZE), from the fields' values."""
    d = np.zeros(COMPILED_SIZE - PARAM_SIZE)
    v = values
    d[D_AIR_EXPONENT - PARAM_SIZE] = (v[I_KA] - 1.0) / v[I_KA]
    d[D_INV_P1 - PARAM_SIZE] = 1.0 / v[I_P1]
    d[D_CP_T1 - PARAM_SIZE] = v[I_CPA] * v[I_T1]
    d[D_INLET_DENSITY_AREA - PARAM_SIZE] = v[I_P1] / (GAS_CONSTANT_J_KG_K * v[I_T1]) * np.pi * v[I_RC] ** 2
    d[D_INV_HEAD_SLOPE - PARAM_SIZE] = 1.0 / v[I_PSI1]
    d[D_INV_ETA_C - PARAM_SIZE] = 1.0 / v[I_ETA_C]
    d[D_AIR_FLOW_PER_PA_RPM - PARAM_SIZE] = v[I_ETA_V] * v[I_VD] / (GAS_CONSTANT_J_KG_K * v[I_T2] * 120.0)
    d[D_FUEL_FLOW_PER_MG_RPM - PARAM_SIZE] = 1e-6 * v[I_CYL] / 120.0
    d[D_EXHAUST_HEATING_K - PARAM_SIZE] = v[I_EXH_FRAC] * v[I_HU] / v[I_CPE]
    d[D_INV_WG_SPAN - PARAM_SIZE] = 1.0 / v[I_WG_SPAN]
    d[D_GAS_EXPONENT - PARAM_SIZE] = (v[I_KE] - 1.0) / v[I_KE]
    d[D_TURBINE_POWER_PER_FLOW_K - PARAM_SIZE] = v[I_CPE] * v[I_ETA_T] * v[I_AT]
    d[D_FILLING_PA_PER_KG - PARAM_SIZE] = GAS_CONSTANT_J_KG_K * v[I_T2] / v[I_V2]
    d[D_INV_INERTIA - PARAM_SIZE] = 1.0 / v[I_J]
    d[D_FRICTION_PER_INERTIA - PARAM_SIZE] = v[I_FRIC] / v[I_J]
    d[D_INV_DELAY_RPM_S - PARAM_SIZE] = 1.0 / (v[I_DELAY] * 120.0)
    return d


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def compressor_flow_and_power(omega_rad_s: float, p2_pa: float, params: np.ndarray) -> tuple[float, float]:
    """Compressor mass flow [kg/s] and shaft power [W] at a shaft speed and outlet pressure."""
    omega = max(omega_rad_s, params[I_OMEGA_MIN])
    tip_speed = omega * params[I_RC]
    ideal_work = params[D_CP_T1] * ((p2_pa * params[D_INV_P1]) ** params[D_AIR_EXPONENT] - 1.0)
    head = ideal_work / (tip_speed * tip_speed)
    flow_coefficient = max((params[I_PSI0] - head) * params[D_INV_HEAD_SLOPE], 0.0)
    flow = flow_coefficient * params[D_INLET_DENSITY_AREA] * tip_speed
    return flow, flow * ideal_work * params[D_INV_ETA_C]


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def engine_air_flow(p2_pa: float, engine_speed_rpm: float, params: np.ndarray) -> float:
    """Air mass flow into the cylinders [kg/s], speed-density: eta_v * p2 / (R T2) * V_d * n / 120."""
    return params[D_AIR_FLOW_PER_PA_RPM] * p2_pa * max(engine_speed_rpm, 0.0)


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def fuel_flow(injection_quantity_mg: float, engine_speed_rpm: float, params: np.ndarray) -> float:
    """Fuel mass flow [kg/s] of all cylinders: quantity per cylinder and cycle times cycles per second."""
    return max(injection_quantity_mg, 0.0) * params[D_FUEL_FLOW_PER_MG_RPM] * max(engine_speed_rpm, 0.0)


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def turbine_power(air_flow_kg_s: float, exhaust_fuel_kg_s: float, params: np.ndarray) -> float:
    """Turbine shaft power [W] from the exhaust flow and energy, less what the waste gate bypasses."""
    exhaust_fuel = max(exhaust_fuel_kg_s, 0.0)
    exhaust_flow = air_flow_kg_s + exhaust_fuel
    if exhaust_flow <= 0.0:
        return 0.0
    t3 = params[I_T2] + params[D_EXHAUST_HEATING_K] * exhaust_fuel / exhaust_flow
    ramp = min(max((exhaust_fuel_kg_s - params[I_WG_FUEL]) * params[D_INV_WG_SPAN], 0.0), 1.0)
    opening = ramp * ramp * (3.0 - 2.0 * ramp)  # smoothstep: the actuator eases in and out
    flow_per_area = exhaust_flow / (params[I_AT] + opening * params[I_AWG])
    p4 = params[I_P4]
    reduced = flow_per_area * np.sqrt(GAS_CONSTANT_J_KG_K * t3)
    p3 = np.sqrt(reduced * reduced + p4 * p4)
    expansion = 1.0 - (p4 / p3) ** params[D_GAS_EXPONENT]
    # the turbine's share of the flow, exhaust_flow * A_t / area, times cp_e T3 eta_t and the expansion
    return flow_per_area * params[D_TURBINE_POWER_PER_FLOW_K] * t3 * expansion


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def turbo_derivatives(
    state: np.ndarray, injection_quantity_mg: float, engine_speed_rpm: float, params: np.ndarray,
    out: np.ndarray,
) -> None:
    """Time derivatives of [shaft speed rad/s, charge-air pressure Pa, exhaust fuel flow kg/s] into `out`;
    `params` is `TurboParams.compile()`."""
    omega = state[OMEGA]
    p2 = state[P2]
    compressor_flow, compressor_power = compressor_flow_and_power(omega, p2, params)
    air_flow = engine_air_flow(p2, engine_speed_rpm, params)
    power_t = turbine_power(air_flow, state[EXHAUST_FUEL], params)
    omega_floor = max(omega, params[I_OMEGA_MIN])
    out[OMEGA] = ((power_t - compressor_power) * params[D_INV_INERTIA] / omega_floor
                  - params[D_FRICTION_PER_INERTIA] * omega)
    out[P2] = params[D_FILLING_PA_PER_KG] * (compressor_flow - air_flow)
    # first-order lag of delay_cycles * 120 / n seconds
    fuel_now = fuel_flow(injection_quantity_mg, engine_speed_rpm, params)
    rate = max(engine_speed_rpm, params[I_N_MIN]) * params[D_INV_DELAY_RPM_S]
    out[EXHAUST_FUEL] = (fuel_now - state[EXHAUST_FUEL]) * rate


@njit(cache=True, nogil=True)
def turbo_outputs(state: np.ndarray, engine_speed_rpm: float, params: np.ndarray, out: np.ndarray) -> None:
    """[charge_air_pressure_bar, air_mass_flow_kg_s, turbo_speed_rpm] written into `out`."""
    out[OUT_CHARGE_AIR_PRESSURE_BAR] = state[P2] * 1e-5
    out[OUT_AIR_MASS_FLOW_KG_S] = engine_air_flow(state[P2], engine_speed_rpm, params)
    out[OUT_TURBO_SPEED_RPM] = state[OMEGA] * 30.0 / np.pi


@njit(cache=True, nogil=True)
def turbo_step_rk4(
    state: np.ndarray, injection_quantity_mg: float, engine_speed_rpm: float, step_s: float,
    params: np.ndarray, work: np.ndarray,
) -> None:
    """Advance `state` in place by one classical Runge-Kutta step; `work` is (5, STATE_SIZE) scratch."""
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    trial = work[4]
    turbo_derivatives(state, injection_quantity_mg, engine_speed_rpm, params, k1)
    for i in range(STATE_SIZE):
        trial[i] = state[i] + 0.5 * step_s * k1[i]
    turbo_derivatives(trial, injection_quantity_mg, engine_speed_rpm, params, k2)
    for i in range(STATE_SIZE):
        trial[i] = state[i] + 0.5 * step_s * k2[i]
    turbo_derivatives(trial, injection_quantity_mg, engine_speed_rpm, params, k3)
    for i in range(STATE_SIZE):
        trial[i] = state[i] + step_s * k3[i]
    turbo_derivatives(trial, injection_quantity_mg, engine_speed_rpm, params, k4)
    for i in range(STATE_SIZE):
        state[i] += step_s / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit(cache=True, nogil=True)
def turbo_simulate_kernel(
    state: np.ndarray, quantity_mg: np.ndarray, speed_rpm: np.ndarray, step_s: float, params: np.ndarray,
    work: np.ndarray, outputs: np.ndarray,
) -> None:
    """Step k applies quantity_mg[k], speed_rpm[k] over one step; outputs[k] holds the values at its end."""
    out = work[5, :OUTPUT_SIZE]
    for k in range(quantity_mg.shape[0]):
        turbo_step_rk4(state, quantity_mg[k], speed_rpm[k], step_s, params, work)
        turbo_outputs(state, speed_rpm[k], params, out)
        for j in range(OUTPUT_SIZE):
            outputs[k, j] = out[j]


def new_work() -> np.ndarray:
    """Scratch array for `turbo_step_rk4` (rows 0-4) and `turbo_simulate_kernel` (row 5)."""
    return np.zeros((6, max(STATE_SIZE, OUTPUT_SIZE)), dtype=np.float64)


QUANTITY_RANGE_MG = (0.0, 400.0)
SPEED_RANGE_RPM = (300.0, 2600.0)


def _check_operating_inputs(quantity_mg: np.ndarray, speed_rpm: np.ndarray) -> None:
    for name, values, (lo, hi) in (
        ("injection_quantity_mg", quantity_mg, QUANTITY_RANGE_MG),
        ("engine_speed_rpm", speed_rpm, SPEED_RANGE_RPM),
    ):
        if values.size == 0:
            raise UserInputError(f"`{name}` is empty; give at least one sample")
        if not np.all(np.isfinite(values)):
            first = int(np.flatnonzero(~np.isfinite(values))[0])
            raise UserInputError(f"`{name}` must be finite, got {values[first]} at sample {first}")
        if values.min() < lo or values.max() > hi:
            raise UserInputError(
                f"`{name}` must be within [{lo:g}, {hi:g}], got {values.min():g}..{values.max():g}"
            )


def steady_state(params: TurboParams, injection_quantity_mg: float, engine_speed_rpm: float) -> np.ndarray:
    """Equilibrium state [rad/s, Pa, kg/s] at a constant operating point: RK4 settling, Newton polish."""
    quantity = np.array([float(injection_quantity_mg)])
    speed = np.array([float(engine_speed_rpm)])
    _check_operating_inputs(quantity, speed)
    arr = params.compile()
    state = np.array([3000.0, arr[I_P1], fuel_flow(quantity[0], speed[0], arr)])
    work = new_work()
    for _ in range(3000):  # 30 s at 10 ms: many time constants
        turbo_step_rk4(state, quantity[0], speed[0], 0.01, arr, work)
    scale = np.array([1e4, 1e5, 1e-2])
    derivative = np.empty(STATE_SIZE)

    def residual(x: np.ndarray) -> np.ndarray:
        turbo_derivatives(x * scale, quantity[0], speed[0], arr, derivative)
        return derivative / scale

    solution = root(residual, state / scale, method="hybr", tol=1e-13)
    if solution.success and np.all(np.abs(solution.x * scale - state) < 0.05 * np.abs(state)):
        return solution.x * scale
    return state


@dataclass(frozen=True)
class TurboTrace:
    """A simulated run: the end time of each step and the outputs at that time."""

    time_s: np.ndarray
    charge_air_pressure_bar: np.ndarray
    air_mass_flow_kg_s: np.ndarray
    turbo_speed_rpm: np.ndarray


def simulate_turbo(
    params: TurboParams,
    quantity_mg: np.ndarray,
    speed_rpm: np.ndarray,
    step_s: float,
    initial_state: np.ndarray | None = None,
) -> TurboTrace:
    """Fixed-step RK4 run; input k acts over step k, starting from the steady state of input 0 by default."""
    quantity = np.ascontiguousarray(quantity_mg, dtype=np.float64)
    speed = np.ascontiguousarray(speed_rpm, dtype=np.float64)
    if quantity.ndim != 1 or speed.shape != quantity.shape:
        raise UserInputError(
            "`quantity_mg` and `speed_rpm` must be 1-D of equal length, "
            f"got {quantity.shape} and {speed.shape}"
        )
    _check_operating_inputs(quantity, speed)
    if not (1e-5 <= step_s <= 0.05):
        raise UserInputError(f"`step_s` must be within [1e-05, 0.05], got {step_s}")
    arr = params.compile()
    if initial_state is None:
        state = steady_state(params, quantity[0], speed[0])
    else:
        state = np.array(initial_state, dtype=np.float64)
        if state.shape != (STATE_SIZE,) or not np.all(np.isfinite(state)) or state[P2] <= 0.0:
            raise UserInputError(
                f"`initial_state` must be {STATE_SIZE} finite values [rad/s, Pa > 0, kg/s], got {state}"
            )
    outputs = np.empty((quantity.shape[0], OUTPUT_SIZE))
    turbo_simulate_kernel(state, quantity, speed, float(step_s), arr, new_work(), outputs)
    steps = np.arange(1, quantity.shape[0] + 1)
    return TurboTrace(
        time_s=steps * step_s,
        charge_air_pressure_bar=outputs[:, OUT_CHARGE_AIR_PRESSURE_BAR].copy(),
        air_mass_flow_kg_s=outputs[:, OUT_AIR_MASS_FLOW_KG_S].copy(),
        turbo_speed_rpm=outputs[:, OUT_TURBO_SPEED_RPM].copy(),
    )
