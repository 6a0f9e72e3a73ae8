"""Crank/cam signals, the ECU's tooth-period speed measurement, analog sensors and injection valves."""

import math

import numpy as np
import pytest

from server.errors import UserInputError
from server.sim.ecu import sensors
from server.sim.ecu.faults import SensorFault
from server.sim.ecu.sensors import (
    MAX_EDGES_PER_STEP,
    AnalogSensors,
    AnalogSensorSpec,
    InjectionValveParams,
    ToothSpeedMeterParams,
    angle_events_in_step,
    cam_table,
    crank_sensor_step,
    injected_quantity_mg,
    injection_valves,
    meter_crank_angle_deg,
    new_meter_state,
    pulse_width_for_quantity_ms,
    sample_analog_sensors,
    sorted_angle_events_in_step,
    table_edges,
    tooth_wheel_table,
)

CRANK_EDGES = table_edges(*tooth_wheel_table())
CAM_EDGES = table_edges(*cam_table())
METER_PARAMS = ToothSpeedMeterParams().compile()


def crank_angle_deg(t_s: float, speed0_rpm: float, accel_rpm_s: float, theta0_deg: float = 100.0) -> float:
    """The exact crank angle of an engine at constant acceleration (1 rpm = 6 deg/s), wrapped at 720 deg."""
    return (theta0_deg + 6.0 * (speed0_rpm * t_s + 0.5 * accel_rpm_s * t_s**2)) % 720.0


def measure(speed0_rpm, accel_rpm_s, duration_s, step_s, compensate, step_function=crank_sensor_step):
    """Run the crank sensor and meter along the trajectory; per falling edge (time, tooth, segment rpm)."""
    meter_f, meter_i = new_meter_state()
    index = np.zeros(MAX_EDGES_PER_STEP, dtype=np.int64)
    alpha = np.zeros(MAX_EDGES_PER_STEP)
    rows = []
    theta_prev = crank_angle_deg(0.0, speed0_rpm, accel_rpm_s)
    for step in range(1, round(duration_s / step_s) + 1):
        theta = crank_angle_deg(step * step_s, speed0_rpm, accel_rpm_s)
        falling = step_function(
            theta_prev,
            theta,
            speed0_rpm + accel_rpm_s * (step - 1) * step_s,
            speed0_rpm + accel_rpm_s * step * step_s,
            step,
            step_s,
            compensate,
            *CRANK_EDGES,
            *CAM_EDGES,
            METER_PARAMS,
            meter_f,
            meter_i,
            index,
            alpha,
        )
        if falling and meter_i[sensors.I_SYNCED]:
            rows.append(
                (
                    meter_f[sensors.F_LAST_EDGE_S],
                    meter_f[sensors.F_LAST_PERIOD_S],
                    meter_f[sensors.F_TOOTH_SPEED_RPM],
                    meter_f[sensors.F_SEGMENT_SPEED_RPM],
                    meter_crank_angle_deg(METER_PARAMS, meter_i),
                )
            )
        theta_prev = theta
    return np.array(rows), meter_f, meter_i


def tooth_speed_errors(rows, speed0_rpm, accel_rpm_s):
    """Relative error of each tooth speed against the true speed at the middle of its measured interval."""
    t_edge, period = rows[:, 0], rows[:, 1]
    true_rpm = speed0_rpm + accel_rpm_s * (t_edge - period / 2)
    return rows[:, 2] / true_rpm - 1.0


def test_tooth_wheel_table_is_60_minus_2():
    angle, level = tooth_wheel_table()
    edge_angle, edge_level = table_edges(angle, level)
    assert len(edge_angle) == 116
    falling = edge_angle[edge_level == 0]
    assert falling == pytest.approx(3.0 + 6.0 * np.arange(58))
    with pytest.raises(UserInputError, match="teeth"):
        tooth_wheel_table(60, 59)


def test_angle_events_wrap_at_720_and_come_in_time_order():
    index = np.zeros(8, dtype=np.int64)
    alpha = np.zeros(8)
    events = np.array([10.0, 0.0, 715.0])
    count = angle_events_in_step(712.0, 12.0, events, 720.0, True, index, alpha)
    assert count == 3
    assert list(index[:3]) == [2, 1, 0]
    assert alpha[:3] == pytest.approx([3 / 20, 8 / 20, 18 / 20])
    # an event exactly at the step start belongs to the step before
    assert angle_events_in_step(10.0, 11.0, events, 720.0, True, index, alpha) == 0
    # several periods in one step (a 3 deg pitch wheel passed by 7 deg)
    count = angle_events_in_step(0.5, 7.5, np.array([1.0]), 3.0, False, index, alpha)
    assert count == 3 and list(alpha[:3]) == [1.0, 1.0, 1.0]



@pytest.mark.parametrize(("edges", "period_deg"), [(CRANK_EDGES[0], 360.0), (CAM_EDGES[0], 720.0)])
def test_sorted_angle_events_find_the_events_of_the_full_scan_in_its_order(edges, period_deg):
    """The bisection over a table's edges: the same events, places and order as the scan over all of
    them, on edges, just beside them, at the wraps and for spans up to a whole cam period."""
    index_a, alpha_a = np.zeros(MAX_EDGES_PER_STEP, dtype=np.int64), np.zeros(MAX_EDGES_PER_STEP)
    index_b, alpha_b = np.zeros(MAX_EDGES_PER_STEP, dtype=np.int64), np.zeros(MAX_EDGES_PER_STEP)
    rng = np.random.default_rng(11)
    starts = np.concatenate([edges, edges + 1e-12, edges - 1e-12, edges - 1e-9, edges + 1e-6, edges - 1e-6,
                             edges + 360.0, [0.0, 359.9999999, 360.0, 719.9999999],
                             rng.uniform(0.0, 720.0, 300)]) % 720.0
    for start in starts:
        for span in (0.0, 1e-12, 1e-9, 1e-6, 0.3, 3.0, 7.5, 45.0, 359.0, 360.0, 400.0, 719.0):
            end = (start + span) % 720.0
            for compensate in (True, False):
                n_a = angle_events_in_step(start, end, edges, period_deg, compensate, index_a, alpha_a)
                n_b = sorted_angle_events_in_step(start, end, edges, period_deg, compensate, index_b, alpha_b)
                assert n_a == n_b, (start, span)
                assert index_a[:n_a].tolist() == index_b[:n_b].tolist(), (start, span)
                assert alpha_a[:n_a].tobytes() == alpha_b[:n_b].tobytes(), (start, span)


@pytest.mark.parametrize(("speed0_rpm", "accel_rpm_s"), [(600.0, 0.0), (1800.0, 0.0), (600.0, 1200.0)])
def test_measured_speed_within_half_percent_with_edges_located_in_the_step(speed0_rpm, accel_rpm_s):
    rows, _, meter_i = measure(speed0_rpm, accel_rpm_s, 1.0, 100e-6, compensate=True)
    assert len(rows) > 400
    assert np.max(np.abs(tooth_speed_errors(rows, speed0_rpm, accel_rpm_s))) < 0.005
    assert meter_i[sensors.I_SYNC_LOSSES] == 0


@pytest.mark.parametrize(("speed0_rpm", "accel_rpm_s"), [(600.0, 0.0), (1800.0, 0.0), (600.0, 1200.0)])
def test_edges_on_the_grid_show_the_quantisation_error(speed0_rpm, accel_rpm_s):
    step_s = 100e-6
    rows, _, _ = measure(speed0_rpm, accel_rpm_s, 1.0, step_s, compensate=False)
    errors = np.abs(tooth_speed_errors(rows, speed0_rpm, accel_rpm_s))
    tooth_period_s = 6.0 / (6.0 * (speed0_rpm + accel_rpm_s * rows[:, 0]))
    relative_step = step_s / tooth_period_s
    assert np.max(errors) > 0.005
    assert np.max(errors) > 0.4 * np.min(relative_step)
    assert np.all(errors < 1.5 * relative_step)


@pytest.mark.parametrize("step_s", [100e-6, 500e-6])
def test_compensated_edges_are_exact_at_constant_acceleration(step_s):
    """The Hermite interpolant of a quadratic angle is the angle itself: every tooth time is exact, so the
    tooth speed is the true speed at the middle of its interval to rounding."""
    rows, _, meter_i = measure(600.0, 1200.0, 1.0, step_s, compensate=True)
    assert len(rows) > 400
    assert np.max(np.abs(tooth_speed_errors(rows, 600.0, 1200.0))) < 1e-9
    assert meter_i[sensors.I_SYNC_LOSSES] == 0


def firing_ripple_edges(step_s, duration_s=0.2, mean_rpm=1800.0, ripple_rpm=10.0, ripple_hz=120.0):
    """Falling-edge times taken by the meter along a speed with a firing-like ripple, the exact times of
    those edges, and the times a linear interpolation of the grid angles would give."""
    omega = 2.0 * math.pi * ripple_hz

    def angle(t):  # unwrapped, deg
        return 100.0 + 6.0 * mean_rpm * t + 6.0 * ripple_rpm / omega * np.sin(omega * t)

    def speed_rpm(t):
        return mean_rpm + ripple_rpm * np.cos(omega * t)

    meter_f, meter_i = new_meter_state()
    index = np.zeros(MAX_EDGES_PER_STEP, dtype=np.int64)
    alpha = np.zeros(MAX_EDGES_PER_STEP)
    taken, exact, linear = [], [], []
    for step in range(1, round(duration_s / step_s) + 1):
        t0, t1 = (step - 1) * step_s, step * step_s
        edges = meter_i[sensors.I_EDGES]
        crank_sensor_step(angle(t0) % 720.0, angle(t1) % 720.0, speed_rpm(t0), speed_rpm(t1), step, step_s,
                          True, *CRANK_EDGES, *CAM_EDGES, METER_PARAMS, meter_f, meter_i, index, alpha)
        if meter_i[sensors.I_EDGES] == edges + 1:
            t = meter_f[sensors.F_LAST_EDGE_S]
            edge_deg = 3.0 + 6.0 * round((angle(t) - 3.0) / 6.0)
            t_exact = t
            for _ in range(4):
                t_exact -= (angle(t_exact) - edge_deg) / (6.0 * speed_rpm(t_exact))
            taken.append(t)
            exact.append(t_exact)
            linear.append(t0 + step_s * (edge_deg - angle(t0)) / (angle(t1) - angle(t0)))
    return np.array(taken), np.array(exact), np.array(linear)


def test_compensated_edges_follow_a_firing_ripple_to_fourth_order():
    """At 500 us a linear interpolation of the grid angles misplaces the teeth by up to 1e-7 s along a
    10 rpm, 120 Hz ripple (a tenth of an rpm in a tooth speed at 1800 rpm); the Hermite place is hundreds of
    times closer, and sixteen times closer again at half the step."""
    errors = {}
    for step_s in (500e-6, 250e-6):
        taken, exact, linear = firing_ripple_edges(step_s)
        assert taken.size > 100
        errors[step_s] = np.max(np.abs(taken - exact))
        linear_error = np.max(np.abs(linear - exact))
        assert linear_error > 1e-8
        assert errors[step_s] * 100.0 < linear_error
    assert errors[500e-6] / errors[250e-6] > 10.0


def test_segment_speed_averages_over_90_degrees():
    rows, _, _ = measure(1200.0, 0.0, 0.5, 100e-6, compensate=True)
    assert rows[:, 3] == pytest.approx(1200.0, rel=1e-6)
    rows_grid, _, _ = measure(1200.0, 0.0, 0.5, 100e-6, compensate=False)
    segment_error = np.max(np.abs(rows_grid[:, 3] / 1200.0 - 1))
    tooth_error = np.max(np.abs(rows_grid[:, 2] / 1200.0 - 1))
    assert segment_error < tooth_error / 5


def test_sync_and_cam_give_the_crank_angle_in_the_cycle():
    rows, _, _ = measure(900.0, 0.0, 0.5, 100e-6, compensate=True)
    known = rows[rows[:, 4] >= 0]
    assert len(known) > 100
    true_deg = np.array([crank_angle_deg(t, 900.0, 0.0) for t in known[:, 0]])
    difference = (known[:, 4] - true_deg + 360.0) % 720.0 - 360.0
    assert np.max(np.abs(difference)) < 1e-6


def test_meter_reads_zero_and_loses_sync_when_the_engine_stops():
    meter_f, meter_i = new_meter_state()
    index = np.zeros(MAX_EDGES_PER_STEP, dtype=np.int64)
    alpha = np.zeros(MAX_EDGES_PER_STEP)
    step_s = 1e-3
    theta = 0.0
    for step in range(1, 1001):
        nxt = theta + (3.6 if step < 500 else 0.0)
        crank_sensor_step(
            theta % 720,
            nxt % 720,
            600.0 if step < 500 else 0.0,
            600.0 if step < 499 else 0.0,
            step,
            step_s,
            True,
            *CRANK_EDGES,
            *CAM_EDGES,
            METER_PARAMS,
            meter_f,
            meter_i,
            index,
            alpha,
        )
        theta = nxt
        if step == 499:
            assert meter_f[sensors.F_SEGMENT_SPEED_RPM] == pytest.approx(600.0)
    assert meter_f[sensors.F_SEGMENT_SPEED_RPM] == 0.0
    assert meter_i[sensors.I_SYNCED] == 0


def test_compiled_crank_sensor_equals_its_python_twin():
    for compensate in (True, False):
        compiled = measure(600.0, 1200.0, 0.3, 100e-6, compensate)
        python = measure(600.0, 1200.0, 0.3, 100e-6, compensate, step_function=crank_sensor_step.py_func)
        for a, b in zip(compiled, python, strict=True):
            np.testing.assert_array_equal(a, b)


def test_meter_params_are_checked():
    with pytest.raises(UserInputError, match="gap_ratio"):
        ToothSpeedMeterParams(gap_ratio=5.0).compile()


def read_sensors(unit: AnalogSensors, physical, kinds=None, values=None):
    n = len(unit.names)
    kinds = np.zeros(n, dtype=np.int64) if kinds is None else kinds
    values = np.zeros(n) if values is None else values
    return unit.read(np.asarray(physical, dtype=float), kinds, values, np.full(n, np.nan)).copy()


def test_analog_sensor_resolution_without_noise():
    spec = AnalogSensorSpec("charge_air_pressure_bar", 0.5, 4.0, 0.0, 0.0)
    unit = AnalogSensors([spec])
    lsb_bar = 5.0 / 4095 / spec.volts_per_unit
    values = [read_sensors(unit, [p])[0] for p in np.linspace(0.6, 3.9, 200)]
    assert np.max(np.abs(np.array(values) - np.linspace(0.6, 3.9, 200))) <= lsb_bar / 2 + 1e-12
    codes = ((np.array(values) - 0.5) * spec.volts_per_unit + 0.5) / (5.0 / 4095)
    assert codes == pytest.approx(np.round(codes), abs=1e-9)
    assert len(np.unique(values)) == 200
    assert unit.voltage_v[0] == pytest.approx(0.5 + (3.9 - 0.5) * spec.volts_per_unit, abs=5.0 / 4095)


def test_analog_noise_is_seeded_and_has_the_stated_spread():
    physical = [1.8, 60.0, 40.0, 85.0, 0.3, 0.3, 50.0]
    runs = []
    for seed in (7, 7, 8):
        unit = AnalogSensors(seed=seed)
        runs.append(np.array([read_sensors(unit, physical) for _ in range(2000)]))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])
    stated = np.array([spec.noise_std for spec in sensors.DEFAULT_ANALOG_SENSORS])
    assert np.std(runs[0], axis=0) == pytest.approx(stated, rel=0.25)
    assert np.mean(runs[0], axis=0) == pytest.approx(physical, abs=0.02)


def test_a_fault_relay_changes_the_pin_voltage():
    unit = AnalogSensors()
    n = len(unit.names)
    kinds = np.full(n, int(SensorFault.SHORT_TO_SUPPLY), dtype=np.int64)
    read_sensors(unit, [1.8, 60.0, 40.0, 85.0, 0.3, 0.3, 50.0], kinds)
    assert np.all(unit.code == 4095)


def test_compiled_sampling_equals_its_python_twin():
    spec_unit = AnalogSensors(seed=3)
    physical = np.array([1.8, 60.0, 40.0, 85.0, 0.3, 0.3, 50.0])
    kinds = np.array([0, 1, 2, 3, 4, 5, 6], dtype=np.int64)
    values = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.1, 2.0])
    results = []
    for function in (sample_analog_sensors, sample_analog_sensors.py_func):
        rng = np.array([3], dtype=np.int64)
        stuck = np.full(7, np.nan)
        outs = (np.zeros(7), np.zeros(7, dtype=np.int64), np.zeros(7))
        for _ in range(50):
            function(physical, spec_unit.params, kinds, values, stuck, rng, 12, 5.0, 5.0, *outs)
        results.append((rng.copy(), stuck.copy(), *(o.copy() for o in outs)))
    for a, b in zip(*results, strict=True):
        np.testing.assert_array_equal(a, b)


def test_injection_valve_round_trip_and_switch_off():
    valve = InjectionValveParams()
    hydraulics = (valve.flow_area_mm2, valve.opening_delay_ms, valve.fuel_density_kg_m3)
    for quantity_mg, pressure_bar in [(15.0, 400.0), (120.0, 1000.0), (220.0, 1600.0)]:
        width_ms = pulse_width_for_quantity_ms(quantity_mg, pressure_bar, *hydraulics)
        assert valve.opening_delay_ms < width_ms < 3.0
        assert injected_quantity_mg(width_ms, pressure_bar, *hydraulics) == pytest.approx(quantity_mg)
    # orifice flow: the same pulse at four times the pressure delivers twice the fuel
    q1 = injected_quantity_mg(1.25, 400.0, *hydraulics)
    assert injected_quantity_mg(1.25, 1600.0, *hydraulics) == pytest.approx(2 * q1)
    assert injected_quantity_mg(0.2, 1000.0, *hydraulics) == 0.0
    widths = np.full(8, 1.0)
    enabled = np.ones(8, dtype=np.int64)
    enabled[3] = 0
    quantity = np.zeros(8)
    current = np.zeros(8, dtype=np.int64)
    injection_valves(widths, np.full(8, 800.0), enabled, *hydraulics, quantity, current)
    assert quantity[3] == 0.0 and current[3] == 0
    assert np.all(quantity[enabled == 1] == pytest.approx(injected_quantity_mg(1.0, 800.0, *hydraulics)))
    assert math.isclose(current.sum(), 7)


def test_chunk_feed_equals_step_by_step():
    step_s = 500e-6
    theta = np.array([crank_angle_deg(k * step_s, 700.0, 900.0) for k in range(2001)])
    speed_rpm = 700.0 + 900.0 * step_s * np.arange(2001)
    results = []
    for chunked in (False, True):
        meter_f, meter_i = new_meter_state()
        index = np.zeros(MAX_EDGES_PER_STEP, dtype=np.int64)
        alpha = np.zeros(MAX_EDGES_PER_STEP)
        if chunked:
            for start in range(0, 2000, 20):  # 10 ms chunks
                sensors.crank_sensor_chunk(
                    theta[start : start + 21],
                    speed_rpm[start : start + 21],
                    start + 1,
                    step_s,
                    True,
                    *CRANK_EDGES,
                    *CAM_EDGES,
                    METER_PARAMS,
                    meter_f,
                    meter_i,
                    index,
                    alpha,
                )
        else:
            for step in range(1, 2001):
                crank_sensor_step(
                    theta[step - 1],
                    theta[step],
                    speed_rpm[step - 1],
                    speed_rpm[step],
                    step,
                    step_s,
                    True,
                    *CRANK_EDGES,
                    *CAM_EDGES,
                    METER_PARAMS,
                    meter_f,
                    meter_i,
                    index,
                    alpha,
                )
        results.append((meter_f, meter_i))
    np.testing.assert_array_equal(results[0][0], results[1][0])
    np.testing.assert_array_equal(results[0][1], results[1][1])
    assert results[1][0][sensors.F_SEGMENT_SPEED_RPM] == pytest.approx(700.0 + 900.0 * 1.0, rel=0.01)


def test_every_sensor_kernel_equals_its_python_twin():
    index_a, alpha_a = np.zeros(16, dtype=np.int64), np.zeros(16)
    index_b, alpha_b = np.zeros(16, dtype=np.int64), np.zeros(16)
    events = np.array([3.0, 350.0, 700.0])
    for start, end in [(0.0, 5.0), (698.0, 6.0), (349.0, 351.5), (10.0, 10.0)]:
        for compensate in (True, False):
            n_a = angle_events_in_step(start, end, events, 720.0, compensate, index_a, alpha_a)
            n_b = angle_events_in_step.py_func(start, end, events, 720.0, compensate, index_b, alpha_b)
            assert n_a == n_b
            np.testing.assert_array_equal(index_a[:n_a], index_b[:n_b])
            np.testing.assert_array_equal(alpha_a[:n_a], alpha_b[:n_b])
            n_a = sorted_angle_events_in_step(start, end, events, 720.0, compensate, index_a, alpha_a)
            n_b = sorted_angle_events_in_step.py_func(start, end, events, 720.0, compensate, index_b, alpha_b)
            assert n_a == n_b
            np.testing.assert_array_equal(index_a[:n_a], index_b[:n_b])
            np.testing.assert_array_equal(alpha_a[:n_a], alpha_b[:n_b])
    for edge_function in (sensors.tooth_meter_falling_edge,):
        states = []
        for function in (edge_function, edge_function.py_func):
            meter_f, meter_i = new_meter_state()
            for t_s in np.cumsum(np.tile([1e-3] * 57 + [3.1e-3], 3)):
                function(METER_PARAMS, meter_f, meter_i, t_s)
            states.append((meter_f, meter_i, sensors.meter_crank_angle_deg.py_func(METER_PARAMS, meter_i)))
        np.testing.assert_array_equal(states[0][0], states[1][0])
        np.testing.assert_array_equal(states[0][1], states[1][1])
        assert states[0][2] == sensors.meter_crank_angle_deg(METER_PARAMS, states[0][1])
    theta = np.array([crank_angle_deg(k * 1e-3, 800.0, 0.0) for k in range(300)])
    chunk_states = []
    for function in (sensors.crank_sensor_chunk, sensors.crank_sensor_chunk.py_func):
        meter_f, meter_i = new_meter_state()
        function(
            theta, np.full(300, 800.0), 1, 1e-3, True, *CRANK_EDGES, *CAM_EDGES, METER_PARAMS, meter_f,
            meter_i, index_a, alpha_a,
        )
        chunk_states.append((meter_f, meter_i))
    np.testing.assert_array_equal(chunk_states[0][0], chunk_states[1][0])
    rng_a, rng_b = np.array([5], dtype=np.int64), np.array([5], dtype=np.int64)
    draws_a = [sensors.next_normal(rng_a) for _ in range(100)] + [sensors.next_uniform(rng_a)]
    draws_b = [sensors.next_normal.py_func(rng_b) for _ in range(100)] + [sensors.next_uniform.py_func(rng_b)]
    assert draws_a == draws_b
    for args in [(1.2, 900.0, 0.25, 0.25, 830.0), (0.1, 900.0, 0.25, 0.25, 830.0)]:
        assert injected_quantity_mg(*args) == injected_quantity_mg.py_func(*args)
        assert pulse_width_for_quantity_ms(*args) == pulse_width_for_quantity_ms.py_func(*args)
    outs = [(np.zeros(8), np.zeros(8, dtype=np.int64)) for _ in range(2)]
    enabled = np.array([1, 1, 0, 1, 1, 1, 1, 1], dtype=np.int64)
    for function, (quantity, current) in zip((injection_valves, injection_valves.py_func), outs, strict=True):
        function(np.linspace(0, 2, 8), np.full(8, 900.0), enabled, 0.25, 0.25, 830.0, quantity, current)
    np.testing.assert_array_equal(outs[0][0], outs[1][0])
    np.testing.assert_array_equal(outs[0][1], outs[1][1])


def test_the_quick_skip_of_far_events_finds_exactly_the_events_the_exact_placement_finds():
    """Every crank-wheel edge the exact placement puts inside a step is found, on edges, just past them
    and at the 720 deg wrap, so skipping the clearly-far ones changes nothing."""
    edge_angles = CRANK_EDGES[0]
    index, alpha = np.zeros(MAX_EDGES_PER_STEP, dtype=np.int64), np.zeros(MAX_EDGES_PER_STEP)
    rng = np.random.default_rng(7)
    starts = np.concatenate([edge_angles, edge_angles + 1e-12, edge_angles - 1e-9, [719.9, 359.99, 0.0],
                             rng.uniform(0.0, 720.0, 400)])
    for start in starts:
        for span in (1e-9, 0.5, 3.0, 7.5, 100.0):
            end = (start + span) % 720.0
            count = angle_events_in_step(start, end, edge_angles, 360.0, True, index, alpha)
            stop = end if end >= start else end + 720.0
            expected = []
            for k, edge in enumerate(edge_angles):
                angle = edge + math.ceil((start - edge) / 360.0) * 360.0
                if angle <= start:
                    angle += 360.0
                while angle <= stop:
                    expected.append((angle, k))
                    angle += 360.0
            assert [k for _, k in sorted(expected)] == index[:count].tolist()
