"""The closed loop's compiled plant period: its kernels against their Python twins."""

import numpy as np
import pytest

from server.sim.ecu import sensors as sn
from server.sim.ecu.can_bus import TruckCan
from server.sim.ecu.fmr import Fmr, fmr_params_for_engine
from server.sim.ecu.pld import Pld, pld_params_for_engine
from server.sim.loop import periods as pk
from server.sim.plant import kernel as md
from server.sim.plant import turbo as tb
from server.sim.plant.stepper import CRANK_EVENT_CAPACITY, Plant
from server.sim.trucks.presets import load_truck

STEP_S = 500e-6


def period_setup():
    """A plant at idle with the PLD's quantity and a fresh meter, and the arguments of `plant_until`."""
    truck = load_truck("v8_420kw_40t")
    plant = Plant(truck, step_s=STEP_S)
    plant.reset()
    pld = Pld(pld_params_for_engine(truck.engine), TruckCan(), STEP_S)
    pld.state_f[1] = 30.0  # P_QUANTITY_MG
    pld.sensor_values[:] = (600.0, 1.0, 47.0, 40.0, 85.0)
    p = pld.params
    meter_f, meter_i = sn.new_meter_state()
    cylinders = truck.engine.cylinders
    arrays = dict(delivered=np.zeros(cylinders), current=np.zeros(cylinders, dtype=np.int64),
                  commanded=np.zeros(cylinders, dtype=np.int64), loop_f=np.zeros(pk.LOOP_FLOATS),
                  loop_i=np.zeros(pk.LOOP_INTS, dtype=np.int64), meter_f=meter_f, meter_i=meter_i)
    arrays["loop_f"][pk.L_QUANTITY_SUM_MG] = 30.0 * cylinders
    buffer = np.zeros((21, len(plant.signal_names)))
    args = (
        plant.x, plant.modes, plant.z, plant.u, plant.tables, STEP_S, True, buffer, np.zeros(21),
        np.zeros(21), np.zeros((CRANK_EVENT_CAPACITY, 3)), md.work_array(cylinders),
        *sn.table_edges(*sn.tooth_wheel_table()),
        *sn.table_edges(*sn.cam_table()), sn.ToothSpeedMeterParams().compile(), meter_f, meter_i,
        np.zeros(sn.MAX_EDGES_PER_STEP, dtype=np.int64), np.zeros(sn.MAX_EDGES_PER_STEP),
        p.crank_event_angles_deg(), pld.sensor_values, pld.state_f, p.quantity_axis_mg, p.speed_axis_rpm,
        p.soi_map_deg, p.pressure_map_bar, pld.calibration, pld.quantity_mg, pld.soi_deg, pld.pressure_bar,
        pld.pulse_width_ms, np.array([1, 1, 0, 1, 1, 1, 1, 1]), np.array([0.25, 0.25, 830.0]),
        arrays["delivered"], arrays["current"], arrays["commanded"], arrays["loop_f"], arrays["loop_i"],
    )
    return plant, pld, arrays, args


def test_plant_until_equals_its_python_twin_and_fires_every_cylinder_but_the_switched_off_one():
    results = []
    for kernel in (pk.plant_until, pk.plant_until.py_func):
        plant, pld, arrays, args = period_setup()
        for period in range(1, 41):
            kernel(20 * period, 20, True, *args)
        results.append([plant.x.tolist(), plant.modes.tolist(), plant.u.tolist(), pld.pulse_width_ms.tolist(),
                        *(a.tolist() for a in arrays.values())])
    assert results[0] == results[1]
    u = np.array(results[0][2])
    assert u[md.U_QUANTITY_BASE + 2] == 0.0 and np.all(np.delete(u[md.U_QUANTITY_BASE:][:8], 2) > 0.0)
    assert results[0][-3][pk.L_STEPS] == 800  # 40 periods of 20 steps summed for a sampled turbo
    assert results[0][-2][sn.F_SEGMENT_SPEED_RPM] > 0.0  # the meter has seen the wheel turn


def test_small_period_kernels_equal_their_python_twins():
    x = np.zeros(md.X_SIZE)
    for speed in (0.0, 30.0, 62.8, 200.0):
        x[md.X_ENGINE_SPEED_RAD_S] = speed
        x[md.X_CRANK_ANGLE_RAD] = 1.3
        angles = np.array([30.0, 120.0, 390.0, 700.0])
        assert pk.steps_to_next_crank_event(x, STEP_S, angles, 20) == \
            pk.steps_to_next_crank_event.py_func(x, STEP_S, angles, 20)
    constants = np.array([47.0, 40.0, 85.0, 40.0, 1000.0, 0.05, 0.01, 85.0])
    for kernel in (pk.low_load_task, pk.low_load_task.py_func):
        loop_i = np.zeros(pk.LOOP_INTS, dtype=np.int64)
        x[md.X_ENGINE_SPEED_RAD_S] = 62.8
        flags = [kernel(x, np.array([0.0, 30.0 if k < 8 else 80.0]), constants, loop_i) for k in range(10)]
        assert flags == [False] * 4 + [True] * 4 + [False] * 2
    truck = load_truck("v8_420kw_40t")
    fmr = Fmr(fmr_params_for_engine(truck.engine), TruckCan(), STEP_S)
    fmr.out[:] = np.arange(fmr.out.size)
    rows = []
    for kernel in (pk.ecu_row, pk.ecu_row.py_func):
        row = np.zeros(30)
        kernel(row, 5, 1, 2, 0.4, 0.1, 12000.0, 85.0, np.arange(4.0), np.array([0.0, 55.0]),
               np.array([1, 1]), np.array([1.5, 0.0, 1.2]), np.array([1, 1, 0]), fmr.out)
        rows.append(row.tolist())
    assert rows[0] == rows[1]
    assert rows[0][5:8] == [2.0, 0.4, 1.5] and rows[0][8] == 1.0  # tooth speed, pedal, mean width, valves


def test_crank_event_equals_its_python_twin():
    results = []
    for kernel in (pk.crank_event, pk.crank_event.py_func):
        plant, pld, arrays, args = period_setup()
        p = pld.params
        for cylinder in (0, 2, 5):
            kernel(cylinder, plant.u, pld.sensor_values, pld.state_f, p.quantity_axis_mg, p.speed_axis_rpm,
                   p.soi_map_deg, p.pressure_map_bar, pld.calibration, pld.quantity_mg, pld.soi_deg,
                   pld.pressure_bar, pld.pulse_width_ms, args[-7], args[-6], arrays["delivered"],
                   arrays["current"], arrays["commanded"], arrays["loop_f"])
        state = [a.tolist() for a in arrays.values()]
        results.append([plant.u.tolist(), pld.pulse_width_ms.tolist(), *state])
    assert repr(results[0]) == repr(results[1])  # repr: the meter's NaN (no edge yet) equals itself
    assert results[0][3][2] == 0 and results[0][3][0] == 1  # cylinder 3's valve is off: no current seen


def test_chunk_crank_events_runs_each_passed_event_once_and_equals_its_python_twin():
    results = []
    for kernel in (pk.chunk_crank_events, pk.chunk_crank_events.py_func):
        plant, pld, arrays, args = period_setup()
        plant.set_turbo_model(physical=True)
        p = pld.params
        events = p.crank_event_angles_deg()
        # a sub-chunk of four steps at 1000 rpm passing the first event angle half way through step 2
        start = (events[0] - 4.5) % 720.0
        angles = (start + 3.0 * np.arange(5)) % 720.0
        speeds = np.full(5, 1000.0)
        fuel_before = plant.x[md.X_TURBO_EXHAUST_FUEL_KG_S]
        kernel(angles, speeds, 4, STEP_S, True, events, np.zeros(sn.MAX_EDGES_PER_STEP, dtype=np.int64),
               np.zeros(sn.MAX_EDGES_PER_STEP), plant.x, plant.modes, plant.tables.ep, plant.u,
               pld.sensor_values, pld.state_f, p.quantity_axis_mg, p.speed_axis_rpm, p.soi_map_deg,
               p.pressure_map_bar, pld.calibration, pld.quantity_mg, pld.soi_deg, pld.pressure_bar,
               pld.pulse_width_ms, args[-7], args[-6], arrays["delivered"], arrays["current"],
               arrays["commanded"], arrays["loop_f"])
        assert arrays["commanded"].tolist() == [1] + [0] * (len(events) - 1)  # cylinder 1's event only
        assert plant.x[md.X_TURBO_EXHAUST_FUEL_KG_S] != fuel_before  # the fuel from the event's instant
        results.append([plant.x.tolist(), plant.u.tolist(), *[a.tolist() for a in arrays.values()]])
    assert repr(results[0]) == repr(results[1])


def test_event_lag_places_the_event_in_its_step_and_equals_its_python_twin():
    step_s = 500e-6
    speeds = np.full(5, 1000.0)  # 3 deg per step
    angles = np.array([718.0, 1.0, 4.0, 7.0, 10.0])  # wraps at 720 in the first step
    for kernel in (pk.event_lag_s, pk.event_lag_s.py_func):
        # an event at 5.5 deg: half way through step 3 of 4, so 1.5 steps before the chunk end
        assert kernel(angles, speeds, 4, 5.5, step_s) == pytest.approx(1.5 * step_s, rel=1e-12)
        assert kernel(angles, speeds, 4, 719.5, step_s) == pytest.approx((4 - 0.5) * step_s, rel=1e-12)
        assert kernel(angles, speeds, 4, 100.0, step_s) == 0.0  # not passed in this chunk


def test_turbo_fuel_catch_up_adds_the_missed_integral_and_only_to_a_physical_turbo():
    results = []
    for kernel in (pk.turbo_fuel_catch_up, pk.turbo_fuel_catch_up.py_func):
        plant, _, _, _ = period_setup()
        plant.set_turbo_model(physical=True)
        x = plant.x.copy()
        kernel(plant.x, plant.modes, plant.tables.ep, 8, 8 * 30.0, 7 * 30.0 + 130.0, 200e-6)
        results.append(plant.x.copy())
        changed = np.nonzero(plant.x != x)[0].tolist()
        assert changed == [md.X_TURBO_EXHAUST_FUEL_KG_S]
        params = plant.tables.ep[md.EP_TURBO_BASE:]
        speed_rpm = x[md.X_ENGINE_SPEED_RAD_S] * pk.RPM_PER_RAD_S
        delay_s = params[tb.I_DELAY] * 120.0 / max(speed_rpm, params[tb.I_N_MIN])
        missed = 200e-6 * (tb.fuel_flow(42.5, speed_rpm, params) - tb.fuel_flow(30.0, speed_rpm, params))
        assert plant.x[md.X_TURBO_EXHAUST_FUEL_KG_S] - x[md.X_TURBO_EXHAUST_FUEL_KG_S] == pytest.approx(
            missed / delay_s, rel=1e-12)
        plant.set_turbo_model(physical=False)
        x = plant.x.copy()
        kernel(plant.x, plant.modes, plant.tables.ep, 8, 8 * 30.0, 7 * 30.0 + 130.0, 200e-6)
        assert plant.x.tobytes() == x.tobytes()
    assert results[0].tobytes() == results[1].tobytes()
