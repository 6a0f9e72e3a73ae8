"""The V-6 spark-ignition engine (issue 26): its equations' own values, the manifold's time constant,
torque against air charge and spark, the oxygen-sensor limit cycle and its faults, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.errors import UserInputError
from server.sim.si_engine import ecu, kernel, loop, model, params, scenarios

HOLD_RAD_S = 2000.0 / model.RPM_PER_RAD_S


def held_engine(throttle_deg: float, spark_deg: float = 25.0):
    """A state, inputs and tables for the plant alone at 2000 rpm held by the dynamometer, stoichiometric fuel
    for the steady charge, no EGR."""
    state = loop.initial_state()
    u = state.u
    u[model.U_SPEED_HOLD_RAD_S] = HOLD_RAD_S
    u[model.U_THROTTLE_CMD_DEG] = throttle_deg
    u[model.U_SPARK_DEG] = spark_deg
    u[model.U_O2_TAU_FACTOR] = 1.0
    state.x[model.X_THROTTLE_DEG] = throttle_deg
    return state, params.parameter_array(), params.cylinder_offsets_rad(), kernel.new_work()


def steady_manifold_bar(throttle_deg: float, p) -> float:
    """Where throttle flow equals pumping flow at the held speed (bisection on the equations)."""
    lo, hi = 0.05, 0.999999
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if model.throttle_flow_g_s(throttle_deg, mid, p) > model.pumping_flow_g_s(HOLD_RAD_S, mid):
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def test_the_crossley_cook_equations_give_their_own_values():
    p = params.parameter_array()
    assert model.pressure_ratio(0.3, 1.0) == 1.0  # choked
    assert model.pressure_ratio(0.75, 1.0) == pytest.approx(2.0 * math.sqrt(0.75 - 0.75 ** 2))
    assert model.pressure_ratio(1.0, 1.0) == 0.0
    assert model.pressure_ratio(1.5, 1.0) == pytest.approx(-2.0 / 1.5 * math.sqrt(1.5 - 1.0))
    theta = 10.0
    assert model.throttle_flow_g_s(theta, 0.4, p) == pytest.approx(
        2.821 - 0.05231 * theta + 0.10299 * theta ** 2 - 0.00063 * theta ** 3)
    n, pm_bar = 200.0, 0.6
    assert model.pumping_flow_g_s(n, pm_bar) == pytest.approx(
        -0.366 + 0.08979 * n * pm_bar - 0.0337 * n * pm_bar ** 2 + 0.0001 * n ** 2 * pm_bar)
    m, afr, s = 0.2, 14.6, 20.0
    assert model.torque_regression_nm(m, afr, s, n) == pytest.approx(
        -181.3 + 379.36 * m + 21.91 * afr - 0.85 * afr ** 2 + 0.26 * s - 0.0028 * s ** 2 + 0.027 * n
        - 0.000107 * n ** 2 + 0.00048 * n * s + 2.55 * s * m - 0.05 * s ** 2 * m)


def test_manifold_pressure_follows_a_throttle_step_with_the_linearised_time_constant():
    """Throttle 4 -> 6 deg at 2000 rpm held: P_m rises to the new equilibrium with
    tau = 1 / (RT/V (dm_ao/dP - dm_ai/dP)) at the equations' own slopes."""
    state, p, offsets, work = held_engine(4.0)
    h = 100e-6
    kernel.advance(state.x, state.z, state.modes, state.u, p, offsets, 20_000, h, True, work)  # settle 2 s
    p0 = state.x[model.X_MANIFOLD_BAR]
    assert p0 == pytest.approx(steady_manifold_bar(4.0, p), rel=1e-6)
    state.u[model.U_THROTTLE_CMD_DEG] = 6.0
    state.x[model.X_THROTTLE_DEG] = 6.0
    p1 = steady_manifold_bar(6.0, p)
    trace = np.empty(15_000)  # 1.5 s, ten time constants
    for k in range(trace.size):
        kernel.advance(state.x, state.z, state.modes, state.u, p, offsets, 1, h, True, work)
        trace[k] = state.x[model.X_MANIFOLD_BAR]
    t63 = (np.argmax(trace >= p0 + (1.0 - math.exp(-1.0)) * (p1 - p0)) + 1) * h
    mid = 0.5 * (p0 + p1)
    dp = 1e-6
    slope_out = (model.pumping_flow_g_s(HOLD_RAD_S, mid + dp)
                 - model.pumping_flow_g_s(HOLD_RAD_S, mid - dp)) / (2 * dp)
    slope_in = (model.throttle_flow_g_s(6.0, mid + dp, p)
                - model.throttle_flow_g_s(6.0, mid - dp, p)) / (2 * dp)
    tau = 1.0 / (p[params.P_MANIFOLD_GAIN] * (slope_out - slope_in))
    assert 0.05 < tau < 0.3
    assert t63 == pytest.approx(tau, rel=0.1)
    assert trace[-1] == pytest.approx(p1, rel=1e-3)


def test_cylinder_torque_is_the_regression_of_its_air_charge_and_spark():
    """Steady at 2000 rpm: each cylinder's charge is m_ao over its intake stroke (pi / N), the mean torque the
    regression at that charge, the fuel's AFR and the spark; more advance towards MBT gives more torque."""
    torques = []
    for spark in (15.0, 30.0):
        state, p, offsets, work = held_engine(6.0, spark)
        pm_bar = steady_manifold_bar(6.0, p)
        charge = model.pumping_flow_g_s(HOLD_RAD_S, pm_bar) * math.pi / HOLD_RAD_S
        state.x[model.X_MANIFOLD_BAR] = pm_bar
        state.u[model.U_FUEL_G] = model.FRESH_SHARE * charge / params.STOICHIOMETRIC_AFR
        kernel.advance(state.x, state.z, state.modes, state.u, p, offsets, 4000, 500e-6, True, work)
        z = state.z
        for i in range(params.CYLINDERS):
            assert z[model.Z_AIR_CHARGE_BASE + i] == pytest.approx(charge, rel=2e-3)
            assert z[model.Z_AFR_BASE + i] == pytest.approx(params.STOICHIOMETRIC_AFR, rel=2e-3)
        expected = model.torque_regression_nm(charge, params.STOICHIOMETRIC_AFR, spark, HOLD_RAD_S)
        assert model.mean_torque_nm(z) == pytest.approx(expected, rel=5e-3)
        torques.append(model.mean_torque_nm(z))
    assert torques[1] > torques[0] + 1.0


@pytest.fixture(scope="module")
def stuck_lean_run() -> loop.V6Run:
    return loop.run_fixed_step(scenarios.load_scenario("o2_stuck_lean").inputs(), 500e-6, True, seed=3)


def test_closed_loop_fuelling_holds_the_afr_in_a_limit_cycle_around_stoichiometry(stuck_lean_run):
    t = stuck_lean_run.column("time_s")
    window = (t >= 4.0) & (t < 10.0)
    afr = stuck_lean_run.column("o2_sensor_afr")[window]
    trim = stuck_lean_run.column("fuel_trim")[window]
    assert np.all(stuck_lean_run.column("closed_loop")[window] == 1.0)
    assert abs(afr.mean() - params.STOICHIOMETRIC_AFR) < 0.1
    crossings = np.count_nonzero(np.diff(np.sign(afr - params.STOICHIOMETRIC_AFR)) != 0)
    assert crossings >= 8  # switching about once a second or faster
    assert trim.max() > 0.005 and trim.min() < -0.005
    assert afr.max() - afr.min() < 1.5


def test_oxygen_sensor_stuck_lean_sets_its_dtc_and_fuelling_goes_open_loop(stuck_lean_run):
    t = stuck_lean_run.column("time_s")
    mask = stuck_lean_run.column("dtc_mask").astype(int)
    assert not np.any(mask[t < 10.0])
    set_at = t[np.argmax(mask != 0)]
    assert 10.0 + ecu.O2_STUCK_S - 0.5 < set_at < 10.0 + ecu.O2_STUCK_S + 1.0
    assert ecu.dtc_codes(int(mask[-1])) == ["P0131"]
    after = t > set_at
    assert np.all(stuck_lean_run.column("closed_loop")[after] == 0.0)
    assert np.all(stuck_lean_run.column("fuel_trim")[after] == 0.0)
    # open loop on the MAF: the engine stays near stoichiometry
    open_loop_afr = stuck_lean_run.column("exhaust_afr")[t > set_at + 2.0]
    assert abs(open_loop_afr.mean() - params.STOICHIOMETRIC_AFR) < 0.3


def test_a_slow_oxygen_sensor_sets_p0133_from_its_switching_rate_and_fuelling_goes_open_loop():
    run = loop.run_fixed_step(scenarios.load_scenario("o2_slow").inputs(), 500e-6, True)
    t = run.column("time_s")
    mask = run.column("dtc_mask").astype(int)
    assert not np.any(mask[t < 10.0 + ecu.O2_SLOW_WINDOW_S])  # the window the fault starts in is half healthy
    assert ecu.dtc_codes(int(mask[-1])) == ["P0133"]
    assert t[np.argmax(mask != 0)] <= 10.0 + 2 * ecu.O2_SLOW_WINDOW_S + 2.0
    assert run.column("closed_loop")[-1] == 0.0


def test_an_open_maf_sets_its_dtc_and_the_speed_density_substitute_keeps_the_engine_running():
    run = loop.run_fixed_step(scenarios.load_scenario("maf_open").inputs(), 500e-6, True)
    t = run.column("time_s")
    mask = run.column("dtc_mask").astype(int)
    assert ecu.dtc_codes(int(mask[-1])) == ["P0102"]
    assert t[np.argmax(mask != 0)] <= 10.0 + 0.01 * (ecu.MAF_DEBOUNCE_TASKS + 1)
    late = t > 15.0
    assert np.all(run.column("egr_cmd")[late] == 0.0)
    assert abs(run.column("exhaust_afr")[late].mean() - params.STOICHIOMETRIC_AFR) < 0.5
    assert run.column("engine_speed_rpm")[late].min() > 1500.0


def test_a_run_is_the_same_bit_for_bit_from_its_seed():
    inputs = scenarios.load_scenario("idle_load_step").inputs(3.0)
    a = loop.run_fixed_step(inputs, 500e-6, True, seed=7)
    b = loop.run_fixed_step(inputs, 500e-6, True, seed=7)
    c = loop.run_fixed_step(inputs, 500e-6, True, seed=8)
    assert a.data.tobytes() == b.data.tobytes()
    assert not np.array_equal(a.column("o2_sensor_v"), c.column("o2_sensor_v"))


def test_a_step_that_does_not_divide_the_ecu_task_is_refused():
    with pytest.raises(UserInputError, match="dividing the 10000 us ECU task, got 300 us"):
        loop.steps_per_task(300e-6)
    with pytest.raises(UserInputError, match="V-6 scenario must be one of"):
        scenarios.load_scenario("nope")


def test_the_ecu_in_a_process_of_its_own_gives_the_in_process_run_bit_for_bit():
    from server.sim.si_engine import split

    inputs = scenarios.load_scenario("o2_stuck_lean").inputs(3.0)
    alone = split.run_split(inputs, 500e-6, True, seed=5)
    together = loop.run_fixed_step(inputs, 500e-6, True, seed=5)
    assert alone.data.tobytes() == together.data.tobytes()


def test_oxygen_sensor_stuck_rich_sets_p0132_and_the_vehicle_drives_off_under_the_pedal():
    stuck_rich = scenarios.Scenario("stuck_rich", "test", 12.0, (
        scenarios.Segment(0.0, vehicle=True), scenarios.Segment(2.0, 0.4, vehicle=True),
        scenarios.Segment(5.0, 0.4, vehicle=True, faults=("o2_stuck_rich",))))
    run = loop.run_fixed_step(stuck_rich.inputs(), 500e-6, True)
    t = run.column("time_s")
    assert ecu.dtc_codes(int(run.column("dtc_mask")[-1])) == ["P0132"]
    assert run.column("closed_loop")[-1] == 0.0
    speed = run.column("vehicle_speed_kmh")
    assert speed[t < 2.0].max() < 12.0  # idle in gear, clutch locked: about 10 km/h
    assert speed[-1] > 2.0 * speed[t < 2.0].max()


@pytest.mark.parametrize("compensate", [True, False])
def test_the_compiled_step_is_its_plain_python_twin(compensate):
    """numba's plant_step against its own Python source (py_func) over 0.4 s of a throttle tip-in."""
    runs = []
    for step in (kernel.plant_step, kernel.plant_step.py_func):
        state, p, offsets, work = held_engine(4.0)
        state.u[model.U_SPEED_HOLD_RAD_S] = 0.0
        state.u[model.U_THROTTLE_CMD_DEG] = 10.0
        state.u[model.U_FUEL_G] = 0.012
        for _ in range(800):
            step(state.x, state.z, state.modes, state.u, p, offsets, 500e-6, compensate, work)
        runs.append(state)
    compiled, python = runs
    np.testing.assert_allclose(compiled.x, python.x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(compiled.z, python.z, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(compiled.modes, python.modes)
    assert compiled.modes[model.M_CRANK_EVENTS] > 50
