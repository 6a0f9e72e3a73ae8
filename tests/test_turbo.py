"""Physical mean-value turbocharger: steady states, time constants, one set of equations, bad input."""

import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from server.errors import UserInputError
from server.sim.identify.surrogate import parse_turbo_setting
from server.sim.plant import turbo
from server.sim.plant.turbo import TurboParams, simulate_turbo, steady_state

PARAMS = TurboParams()


def test_steady_charge_air_pressure_rises_with_load_from_ambient_at_idle():
    idle = steady_state(PARAMS, 15.0, 600.0)
    assert 0.95 <= idle[turbo.P2] * 1e-5 <= 1.1
    loads_mg = (0.0, 50.0, 100.0, 150.0, 200.0)
    pressures_bar = [steady_state(PARAMS, q, 1400.0)[turbo.P2] * 1e-5 for q in loads_mg]
    assert np.all(np.diff(pressures_bar) > 0.0)
    rated = steady_state(PARAMS, 200.0, 1800.0)
    assert 2.5 <= rated[turbo.P2] * 1e-5 <= 3.1  # a 420 kW truck engine's boost at rated power
    outputs = np.empty(turbo.OUTPUT_SIZE)
    turbo.turbo_outputs(rated, 1800.0, PARAMS.compile(), outputs)
    assert 0.5 <= outputs[turbo.OUT_AIR_MASS_FLOW_KG_S] <= 0.9  # air-fuel ratio about 25 at 24 g/s fuel
    assert 60_000.0 <= outputs[turbo.OUT_TURBO_SPEED_RPM] <= 120_000.0


def test_steady_state_is_an_equilibrium():
    state = steady_state(PARAMS, 120.0, 1500.0)
    derivative = np.empty(turbo.STATE_SIZE)
    turbo.turbo_derivatives(state, 120.0, 1500.0, PARAMS.compile(), derivative)
    assert abs(derivative[turbo.OMEGA]) < 1e-3 and abs(derivative[turbo.P2]) < 1e-2


@pytest.mark.parametrize(
    ("speed_rpm", "from_mg", "to_mg"),
    [(1200, 100, 150), (1400, 50, 75), (1600, 150, 200), (1800, 100, 150), (1300, 150, 200), (1800, 40, 80)],
)
def test_load_step_time_constant_is_that_of_a_truck_turbocharger(speed_rpm, from_mg, to_mg):
    """Source: time constants 0.6 to 1.2 s; fitted here as the time to 63 % of the pressure change."""
    step_s = 0.005
    steps = int(12.0 / step_s)
    quantity = np.full(steps, float(to_mg))
    start = steady_state(PARAMS, from_mg, speed_rpm)
    trace = simulate_turbo(PARAMS, quantity, np.full(steps, float(speed_rpm)), step_s, initial_state=start)
    p0, p_end = start[turbo.P2] * 1e-5, trace.charge_air_pressure_bar[-1]
    assert p_end - p0 > 0.1
    fraction = (trace.charge_air_pressure_bar - p0) / (p_end - p0)
    time_constant_s = trace.time_s[np.argmax(fraction >= 1.0 - np.exp(-1.0))]
    assert 0.6 <= time_constant_s <= 1.2


def test_compiled_simulation_equals_its_python_twin():
    arr = PARAMS.compile()
    rng = np.random.default_rng(3)
    quantity = np.repeat(rng.uniform(0.0, 220.0, 20), 50)
    speed = np.repeat(rng.uniform(700.0, 1900.0, 20), 50)
    results = []
    for kernel in (turbo.turbo_simulate_kernel, turbo.turbo_simulate_kernel.py_func):
        state = steady_state(PARAMS, quantity[0], speed[0])
        outputs = np.empty((quantity.size, turbo.OUTPUT_SIZE))
        kernel(state, quantity, speed, 0.005, arr, turbo.new_work(), outputs)
        results.append(outputs)
    np.testing.assert_allclose(results[0], results[1], rtol=1e-12, atol=0.0)


def test_fixed_step_matches_variable_step_reference_of_the_same_derivatives():
    arr = PARAMS.compile()
    start = steady_state(PARAMS, 40.0, 1500.0)
    step_s = 0.005
    steps = 800
    trace = simulate_turbo(PARAMS, np.full(steps, 180.0), np.full(steps, 1500.0), step_s, initial_state=start)

    def rhs(_t, x):
        out = np.empty(turbo.STATE_SIZE)
        turbo.turbo_derivatives(x, 180.0, 1500.0, arr, out)
        return out

    reference = solve_ivp(rhs, (0.0, steps * step_s), start, method="Radau", rtol=1e-10,
                          atol=[1e-6, 1e-3, 1e-12], t_eval=trace.time_s)
    assert reference.success
    np.testing.assert_allclose(trace.charge_air_pressure_bar, reference.y[turbo.P2] * 1e-5, atol=1e-5)


def test_waste_gate_caps_boost_at_full_load_and_stays_shut_at_part_load():
    no_gate = dataclasses.replace(PARAMS, wastegate_area_m2=1e-9)

    def boost_bar(params, quantity_mg, speed_rpm):
        return steady_state(params, quantity_mg, speed_rpm)[turbo.P2] * 1e-5

    assert boost_bar(no_gate, 250.0, 1800.0) - boost_bar(PARAMS, 250.0, 1800.0) > 0.4
    assert boost_bar(PARAMS, 250.0, 1800.0) < 3.1
    assert boost_bar(no_gate, 120.0, 1000.0) == boost_bar(PARAMS, 120.0, 1000.0)


@pytest.mark.parametrize(
    ("quantity", "speed", "step_s", "field"),
    [
        ([10.0, np.nan], [1000.0, 1000.0], 0.005, "injection_quantity_mg"),
        ([-5.0], [1000.0], 0.005, "injection_quantity_mg"),
        ([50.0], [9000.0], 0.005, "engine_speed_rpm"),
        ([50.0, 60.0], [1000.0], 0.005, "equal length"),
        ([50.0], [1000.0], 0.5, "step_s"),
    ],
)
def test_bad_simulation_input_names_the_field(quantity, speed, step_s, field):
    with pytest.raises(UserInputError, match=field):
        simulate_turbo(PARAMS, np.array(quantity), np.array(speed), step_s)


def test_bad_parameter_is_named():
    with pytest.raises(UserInputError, match="shaft_inertia_kg_m2"):
        dataclasses.replace(PARAMS, shaft_inertia_kg_m2=0.0).compile()


def test_turbo_setting_chooses_the_model(tmp_path):
    assert parse_turbo_setting("physical") is None
    with pytest.raises(UserInputError, match="does not exist"):
        parse_turbo_setting("lolimot:missing.npz", base_dir=tmp_path)
    with pytest.raises(UserInputError, match="physical` or `lolimot:PATH"):
        parse_turbo_setting("neural")


def _derivatives_from_the_fields(p: TurboParams, state, quantity_mg, speed_rpm):
    """The module docstring's equations written out from the dataclass fields, divisions and powers as
    they read, for checking the kernel's precomputed constants."""
    r = turbo.GAS_CONSTANT_J_KG_K
    omega, p2, exhaust_fuel = state
    tip = max(omega, p.min_shaft_speed_rad_s) * p.compressor_radius_m
    ideal = p.cp_air_j_kg_k * p.ambient_temperature_k * (
        (p2 / p.ambient_pressure_pa) ** ((p.kappa_air - 1.0) / p.kappa_air) - 1.0)
    phi = max((p.head_coefficient_zero_flow - ideal / tip**2) / p.head_coefficient_slope, 0.0)
    rho1 = p.ambient_pressure_pa / (r * p.ambient_temperature_k)
    compressor_flow = phi * rho1 * np.pi * p.compressor_radius_m**2 * tip
    compressor_power = compressor_flow * ideal / p.compressor_efficiency
    rho2 = p2 / (r * p.charge_air_temperature_k)
    air = p.volumetric_efficiency * rho2 * p.displacement_m3 * speed_rpm / 120.0
    exhaust = air + exhaust_fuel
    t3 = p.charge_air_temperature_k + p.exhaust_energy_fraction * exhaust_fuel * p.fuel_heating_value_j_kg / (
        exhaust * p.cp_exhaust_j_kg_k)
    ramp = min(max((exhaust_fuel - p.wastegate_opening_fuel_kg_s) / p.wastegate_span_fuel_kg_s, 0.0), 1.0)
    area = p.turbine_area_m2 + ramp * ramp * (3.0 - 2.0 * ramp) * p.wastegate_area_m2
    p3 = np.hypot(exhaust * np.sqrt(r * t3) / area, p.exhaust_back_pressure_pa)
    expansion = 1.0 - (p.exhaust_back_pressure_pa / p3) ** ((p.kappa_exhaust - 1.0) / p.kappa_exhaust)
    turbine = exhaust * p.turbine_area_m2 / area * p.cp_exhaust_j_kg_k * t3 * p.turbine_efficiency * expansion
    j = p.shaft_inertia_kg_m2
    d_omega = (turbine - compressor_power) / (j * max(omega, p.min_shaft_speed_rad_s)) - (
        p.bearing_friction_n_m_s * omega / j)
    d_p2 = r * p.charge_air_temperature_k / p.intake_volume_m3 * (compressor_flow - air)
    fuel = quantity_mg * 1e-6 * p.cylinders * speed_rpm / 120.0
    delay_s = p.exhaust_delay_cycles * 120.0 / max(speed_rpm, p.min_engine_speed_rpm)
    return np.array([d_omega, d_p2, (fuel - exhaust_fuel) / delay_s])


SIX_CYLINDER = TurboParams(kappa_air=1.38, cylinders=6.0, displacement_m3=12.8e-3, compressor_radius_m=0.041,
                           exhaust_delay_cycles=1.5)


@pytest.mark.parametrize("params", [PARAMS, SIX_CYLINDER])
def test_derivatives_equal_the_equations_written_from_the_fields(params):
    """The kernel works from constants derived once in `compile()`; they must give the same equations,
    to rounding, for any parameter set, in each waste gate range."""
    arr = params.compile()
    out = np.empty(turbo.STATE_SIZE)
    for state, quantity_mg, speed_rpm in (([6000.0, 1.6e5, 0.004], 80.0, 1200.0),
                                          ([9000.0, 2.7e5, 0.035], 220.0, 1800.0),
                                          ([9500.0, 2.9e5, 0.07], 250.0, 1900.0),
                                          ([300.0, 1.0e5, 0.0], 10.0, 200.0)):
        turbo.turbo_derivatives(np.array(state), quantity_mg, speed_rpm, arr, out)
        expected = _derivatives_from_the_fields(params, state, quantity_mg, speed_rpm)
        np.testing.assert_allclose(out, expected, rtol=1e-12)
