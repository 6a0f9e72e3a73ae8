"""Driver model logic against sequences of observations: start-off, shifts by the polygon, braking to a
stop, stop wait, anti-stall, end of cycle, manual pass-through, determinism, snapshots and bad settings.
Closed-loop runs on the real plant are tested with the closed loop."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import replace

import pytest

from server.errors import UserInputError
from server.sim.driver.controls import DriverControls, Observation
from server.sim.driver.cycles import cycle_from_table, load_cycle
from server.sim.driver.model import (
    DRIVING,
    ENGAGING,
    FINISHED,
    RELEASING,
    SHIFTING,
    STANDING,
    STOPPING,
    Driver,
    DriverParams,
)
from server.sim.trucks.presets import load_truck

TRUCK = load_truck("v8_420kw_40t")
PERIOD_S = DriverParams().period_s


def observe(**values) -> Observation:
    base = dict(time_s=0.0, distance_m=0.0, vehicle_speed_kmh=0.0, vehicle_acceleration_m_s2=0.0,
                engine_speed_rpm=560.0, gear=0, shifting=False, clutch_locked=True, road_gradient_pct=0.0,
                cruise_set_kmh=0.0)
    base.update(values)
    return Observation(**base)


@pytest.fixture
def stop_cycle(tmp_path):
    """Stop 2 s at 0 m, 60 km/h, stop 5 s at 1000 m, 60 km/h to 2000 m."""
    path = tmp_path / "stops.vdri"
    path.write_text("<s>,<v>,<grad>,<stop>\n0,0,0,2\n1,60,0,0\n1000,0,0,5\n1001,60,0,0\n2000,60,0,0\n")
    return load_cycle(path)


def driving_driver(cycle, gear: int, speed_kmh: float, engine_rpm: float, served_stop_m: float = -math.inf,
                   **params) -> Driver:
    """A driver taking over a truck rolling in gear (its first observation puts it in the driving phase),
    with the stops up to `served_stop_m` already served."""
    driver = Driver(DriverParams(**params), TRUCK, cycle)
    driver.restore(dataclasses.replace(driver.snapshot(), served_stop_m=served_stop_m))
    driver.update(observe(time_s=100.0, distance_m=100.0, vehicle_speed_kmh=speed_kmh, gear=gear,
                          engine_speed_rpm=engine_rpm))
    assert driver.state.phase == DRIVING
    return driver


def test_start_off_waits_the_stop_engages_and_releases_the_clutch_without_stalling(stop_cycle):
    driver = Driver(DriverParams(), TRUCK, stop_cycle)
    t = 0.0
    while t < 2.0 - 1e-9:  # the cycle's first row: stand 2 s
        c = driver.update(observe(time_s=t))
        assert (c.gear, c.pedal, c.clutch_pedal) == (0, 0.0, 0.0) and c.brake > 0.0
        t = round(t + PERIOD_S, 9)
    c = driver.update(observe(time_s=2.0))
    assert driver.state.phase == ENGAGING and (c.gear, c.clutch_pedal, c.pedal) == (1, 1.0, 0.0)
    c = driver.update(observe(time_s=2.05, shifting=True))  # the gearbox engages the start gear
    assert driver.state.phase == ENGAGING
    clutch, t = [], 2.1
    for engine_rpm in (560.0, 700.0, 750.0, 800.0, 850.0):
        c = driver.update(observe(time_s=t, gear=1, engine_speed_rpm=engine_rpm, clutch_locked=False))
        assert driver.state.phase == RELEASING and c.pedal > 0.0  # the pedal lifts the engine toward 900 rpm
        clutch.append(c.clutch_pedal)
        t += PERIOD_S
    # released progressively: pedal travel per task = period / clutch_release_s (pressed back at 560 rpm)
    step = PERIOD_S / DriverParams().clutch_release_s
    assert clutch == pytest.approx([1.0, 1.0 - step, 1.0 - 2 * step, 1.0 - 3 * step, 1.0 - 4 * step])
    c = driver.update(observe(time_s=t, gear=1, engine_speed_rpm=600.0, clutch_locked=False))
    assert c.clutch_pedal > clutch[-1]  # the engine nears idle: the clutch goes back down
    c = driver.update(observe(time_s=t + 0.05, gear=1, engine_speed_rpm=900.0, vehicle_speed_kmh=3.9,
                              clutch_locked=True))
    assert driver.state.phase == DRIVING and c.clutch_pedal == 0.0 and c.gear == 1


def test_shift_decisions_follow_the_polygon():
    driver = Driver(DriverParams(), TRUCK, None)
    # preset polygon: torque (-400, 800, 1500, 2700) Nm, down (560, 600, 800, 1100) rpm,
    # up (1300, 1300, 1450, 1900) rpm
    expected = (800.0 + 300.0 * 500 / 1200, 1450.0 + 450.0 * 500 / 1200)
    assert driver.shift_lines_rpm(2000.0) == pytest.approx(expected)
    assert driver.gear_choice(5, 1600.0, 2000.0) == 5  # below the upshift line at 2000 Nm (1637.5 rpm)
    assert driver.gear_choice(5, 1700.0, 2000.0) == 6  # gear 7 would land at 1157 rpm, too near its down line
    assert driver.gear_choice(5, 1400.0, 800.0) == 7  # light load: skip a gear (953 rpm, down line 707 rpm)
    assert driver.gear_choice(8, 850.0, 1500.0) == 8
    assert driver.gear_choice(8, 750.0, 1500.0) == 7  # below the down line (800 rpm); 894 rpm in gear 7
    assert driver.gear_choice(8, 500.0, 1500.0) == 6  # two gears down, no more than max_gear_step
    assert driver.gear_choice(16, 2100.0, 500.0) == 16 and driver.gear_choice(1, 500.0, 2000.0) == 1


def test_without_a_polygon_the_engine_speed_thresholds_decide():
    gearbox = dataclasses.replace(TRUCK.gearbox, shift_polygon=None)
    driver = Driver(DriverParams(upshift_speed_rpm=1500.0, downshift_speed_rpm=1000.0),
                    dataclasses.replace(TRUCK, gearbox=gearbox), None)
    assert driver.gear_choice(5, 1450.0, 2500.0) == 5
    assert driver.gear_choice(5, 1550.0, 2500.0) == 6  # 1303 rpm in gear 6; gear 7 would give 1055
    assert driver.gear_choice(5, 950.0, -200.0) == 4


def test_upshift_releases_the_pedal_presses_the_clutch_and_waits_for_the_gearbox():
    cycle = cycle_from_table([[0, 80], [600, 80]], "test")
    driver = driving_driver(cycle, gear=5, speed_kmh=15.0, engine_rpm=1200.0, shift_hold_s=0.0)
    c = driver.update(observe(time_s=100.05, distance_m=101.0, vehicle_speed_kmh=15.0, gear=5,
                              engine_speed_rpm=1700.0))
    assert driver.state.phase == SHIFTING and c.gear > 5 and (c.pedal, c.clutch_pedal) == (0.0, 1.0)
    new_gear = c.gear
    for k in range(1, 20):  # the gearbox interrupts the torque for its shift time (1 s)
        c = driver.update(observe(time_s=100.05 + 0.05 * k, vehicle_speed_kmh=14.8, gear=0, shifting=True,
                                  engine_speed_rpm=900.0, clutch_locked=False))
        assert (c.gear, c.pedal, c.clutch_pedal) == (new_gear, 0.0, 1.0)
    c = driver.update(observe(time_s=101.1, vehicle_speed_kmh=14.5, gear=new_gear, engine_speed_rpm=1000.0,
                              clutch_locked=False))
    assert driver.state.phase == RELEASING and c.clutch_pedal < 1.0 and c.pedal > 0.0
    c = driver.update(observe(time_s=101.15, vehicle_speed_kmh=14.5, gear=new_gear, engine_speed_rpm=1300.0,
                              clutch_locked=True))
    assert driver.state.phase == DRIVING and c.clutch_pedal == 0.0


def test_braking_toward_a_stop_starts_at_the_planned_braking_distance(stop_cycle):
    driver = driving_driver(stop_cycle, gear=14, speed_kmh=60.0, engine_rpm=1200.0, served_stop_m=0.0)
    decel = 0.5  # planned, and Truck.vacc's limit at 60 km/h
    planned_m = (60.0 / 3.6) ** 2 / (2.0 * decel)  # 277.8 m
    first_brake_gap = None
    for k in range(1, 151):
        gap = 350.0 - k
        # the truck as the planned braking curve would have it: 60 km/h, then sqrt(2 a gap)
        speed = min(60.0, math.sqrt(2.0 * decel * gap) * 3.6)
        engine_rpm = 1200.0 * speed / 60.0
        c = driver.update(observe(time_s=100.0 + 0.05 * k, distance_m=1000.0 - gap, vehicle_speed_kmh=speed,
                                  gear=14, engine_speed_rpm=engine_rpm))
        if gap > planned_m + 1.0:
            assert c.brake == 0.0 and c.pedal > 0.0
        elif first_brake_gap is None and c.brake > 0.0:
            first_brake_gap = gap
    assert first_brake_gap == pytest.approx(planned_m, abs=1.5)
    # on the curve the brake asks for the planned deceleration: brake + engine drag = m_eq a - resistances
    assert c.pedal == 0.0
    drag_force_n = -driver.drag_nm(engine_rpm) * driver.ratios[14] * 0.95 / TRUCK.vehicle.dynamic_radius_m
    expected = driver.equivalent_mass_kg[14] * decel - driver.resistance_n(speed, 0.0) - drag_force_n
    assert c.brake * TRUCK.vehicle.service_brake_max_force_n == pytest.approx(expected, rel=0.05)


def test_stops_at_the_stop_waits_its_time_and_starts_off_again(stop_cycle):
    driver = driving_driver(stop_cycle, gear=2, speed_kmh=5.0, engine_rpm=700.0, served_stop_m=0.0)
    c = driver.update(observe(time_s=200.0, distance_m=998.0, vehicle_speed_kmh=4.0, gear=2,
                              engine_speed_rpm=650.0))
    assert driver.state.phase == STOPPING and c.clutch_pedal == 1.0 and c.brake > 0.0 and c.pedal == 0.0
    c = driver.update(observe(time_s=200.5, distance_m=999.0, vehicle_speed_kmh=0.0, gear=2))
    assert driver.state.phase == STANDING and c.gear == 0
    t = 200.5
    while t < 205.5 - 1e-9:
        c = driver.update(observe(time_s=t, distance_m=999.0))
        assert driver.state.phase == STANDING and c.brake > 0.0, t
        t = round(t + PERIOD_S, 9)
    c = driver.update(observe(time_s=205.5, distance_m=999.0))
    assert driver.state.phase == ENGAGING and c.gear == 1
    assert driver.state.served_stop_m == 1000.0


def test_grade_feed_forward_more_pedal_uphill_and_brake_downhill():
    cycle = cycle_from_table([[0, 60], [600, 60]], "test")
    results = {}
    for grade in (-6.0, 0.0, 3.0):
        driver = driving_driver(cycle, gear=14, speed_kmh=60.0, engine_rpm=1200.0)
        results[grade] = driver.update(observe(time_s=100.05, distance_m=101.0, vehicle_speed_kmh=60.0,
                                               gear=14, engine_speed_rpm=1200.0, road_gradient_pct=grade))
    assert results[3.0].pedal > results[0.0].pedal > 0.0
    assert results[-6.0].pedal == 0.0 and results[-6.0].brake > 0.0  # 23 kN downhill force beats engine drag


def test_acceleration_follows_the_trucks_limits_unless_switched_off():
    cycle = cycle_from_table([[0, 85], [600, 85]], "test")
    limited = driving_driver(cycle, gear=3, speed_kmh=10.0, engine_rpm=1000.0)
    free = driving_driver(cycle, gear=3, speed_kmh=10.0, engine_rpm=1000.0, follow_acceleration_limits=False)
    o = observe(time_s=100.05, distance_m=101.0, vehicle_speed_kmh=10.0, gear=3, engine_speed_rpm=1000.0)
    pedal_limited, pedal_free = limited.update(o).pedal, free.update(o).pedal
    # 1 m/s^2 (Truck.vacc at 10 km/h) in gear 3 asks for about 620 Nm of 2550 Nm
    assert limited.state.speed_integral_m_s2 == 0.0  # held at the limit: no wind-up
    torque = limited.pedal_torque_nm(pedal_limited, 1000.0)
    expected = ((limited.equivalent_mass_kg[3] * 1.0 + limited.resistance_n(10.0, 0.0))
                * TRUCK.vehicle.dynamic_radius_m / limited.ratios[3] / 0.95)
    assert torque == pytest.approx(expected, rel=0.02)
    assert pedal_limited < 0.5 and pedal_free == 1.0


def test_engine_dragged_toward_idle_in_first_gear_gets_the_clutch_not_a_stall():
    # gear 1: 231 rpm per km/h at the gearbox input
    cycle = cycle_from_table([[0, 20], [600, 20]], "test")
    climbing = driving_driver(cycle, gear=1, speed_kmh=3.5, engine_rpm=800.0)
    c = climbing.update(observe(time_s=100.05, distance_m=101.0, vehicle_speed_kmh=2.6, gear=1,
                                engine_speed_rpm=600.0, road_gradient_pct=10.0))
    assert climbing.state.phase == RELEASING and c.clutch_pedal >= 0.5  # slips the clutch again
    c2 = climbing.update(observe(time_s=100.1, distance_m=101.1, vehicle_speed_kmh=2.5, gear=1,
                                 engine_speed_rpm=590.0, road_gradient_pct=10.0, clutch_locked=False))
    assert c2.clutch_pedal > c.clutch_pedal  # pressed further while the engine stays dragged down
    slowing = Driver(DriverParams(), TRUCK, cycle_from_table([[0, 0], [600, 0]], "test"))
    c = slowing.update(observe(time_s=100.05, distance_m=101.0, vehicle_speed_kmh=2.6, gear=1,
                               engine_speed_rpm=600.0))
    assert slowing.state.phase == STOPPING and c.clutch_pedal == 1.0


def test_engine_dragged_toward_idle_in_a_higher_gear_shifts_down():
    cycle = cycle_from_table([[0, 30], [600, 30]], "test")
    driver = driving_driver(cycle, gear=8, speed_kmh=12.0, engine_rpm=775.0)  # gear 8: 64.5 rpm per km/h
    c = driver.update(observe(time_s=100.05, distance_m=101.0, vehicle_speed_kmh=9.6, gear=8,
                              engine_speed_rpm=620.0))
    assert driver.state.phase == SHIFTING and c.gear < 8 and c.clutch_pedal == 1.0


def test_after_a_shift_an_idling_engine_behind_a_faster_gearbox_gets_the_clutch():
    cycle = cycle_from_table([[0, 40], [600, 40]], "test")
    driver = driving_driver(cycle, gear=10, speed_kmh=30.0, engine_rpm=1270.0)  # gearbox 1267 rpm
    driver.restore(dataclasses.replace(driver.snapshot(), phase=SHIFTING, clutch_pedal=1.0))
    pedals = [driver.update(observe(time_s=100.0 + 0.05 * k, distance_m=101.0, vehicle_speed_kmh=30.0,
                                    gear=10, engine_speed_rpm=560.0, clutch_locked=False)).clutch_pedal
              for k in range(1, 4)]
    assert driver.state.phase == RELEASING and pedals[0] > pedals[1] > pedals[2]


def test_at_the_end_of_the_cycle_the_truck_stops_and_stays(stop_cycle):
    driver = driving_driver(stop_cycle, gear=14, speed_kmh=60.0, engine_rpm=1200.0)
    c = driver.update(observe(time_s=300.0, distance_m=2000.0, vehicle_speed_kmh=60.0, gear=14,
                              engine_speed_rpm=1200.0))
    assert c.pedal == 0.0 and c.brake > 0.0
    driver.update(observe(time_s=330.0, distance_m=2200.0, vehicle_speed_kmh=4.0, gear=14,
                          engine_speed_rpm=600.0))
    driver.update(observe(time_s=331.0, distance_m=2201.0, vehicle_speed_kmh=0.0, gear=14))
    for k in range(5):
        c = driver.update(observe(time_s=332.0 + k, distance_m=2201.0))
    assert driver.state.phase == FINISHED and c.gear == 0 and c.brake > 0.0 and c.pedal == 0.0


def test_manual_driver_passes_controls_through_and_presses_cruise_buttons_once():
    driver = Driver.manual(TRUCK)
    assert driver.update(observe(time_s=0.0)) == DriverControls()
    controls = DriverControls(pedal=0.7, brake=0.0, clutch_pedal=0.2, gear=3, cruise_buttons=1,
                              engine_brake_stage=2, retarder=0.5)
    driver.set_controls(controls)
    assert driver.update(observe(time_s=0.0, engine_speed_rpm=1500.0, gear=3)) is controls
    for k in range(1, 3):  # a button press is one press: held, SET or + would act again every task
        assert driver.update(observe(time_s=0.05 * k, engine_speed_rpm=1500.0, gear=3)) == replace(
            controls, cruise_buttons=0)
    with pytest.raises(UserInputError, match=r"gear must be an integer within \[0, 16\], got 17"):
        driver.set_controls(DriverControls(gear=17))
    with pytest.raises(UserInputError, match="for a manual driver"):
        Driver(DriverParams(), TRUCK, cycle_from_table([[0, 0], [1, 0]], "t")).set_controls(controls)


def scripted_run(driver: Driver, start: int, count: int) -> list[DriverControls]:
    """Observations that depend only on the step index and the last controls (a deterministic script)."""
    out = []
    for k in range(start, start + count):
        last = out[-1] if out else driver.state
        speed = min(0.2 * max(k - 60, 0), 50.0)
        gear = getattr(last, "gear", 0)
        out.append(driver.update(observe(time_s=k * PERIOD_S, distance_m=0.02 * k * k,
                                         vehicle_speed_kmh=speed, gear=gear,
                                         engine_speed_rpm=600.0 + 7.0 * (k % 150), clutch_locked=k % 7 != 0)))
    return out


def test_same_observations_give_the_same_controls_and_snapshots_restore_exactly(stop_cycle):
    first, second = Driver(DriverParams(), TRUCK, stop_cycle), Driver(DriverParams(), TRUCK, stop_cycle)
    assert scripted_run(first, 0, 400) == scripted_run(second, 0, 400)
    snap = first.snapshot()
    later = scripted_run(first, 400, 200)
    after = first.snapshot()
    assert after != snap
    first.restore(snap)
    assert scripted_run(first, 400, 200) == later
    assert first.snapshot() == after


@pytest.mark.parametrize(
    "settings, message",
    [
        ({"period_s": 0.0}, r"driver.period_s must be within \[0.005, 1\], got 0.0"),
        ({"brake_decel_m_s2": math.nan}, "driver.brake_decel_m_s2 must be within"),
        ({"start_gear": 0}, r"driver.start_gear must be an integer within \[1, 24\]"),
        ({"start_gear": 2.0}, "driver.start_gear must be an integer"),
        ({"max_gear_step": 9}, r"driver.max_gear_step must be an integer within \[1, 6\]"),
        ({"downshift_speed_rpm": 1700.0},
         "driver.downshift_speed_rpm must be below driver.upshift_speed_rpm"),
        ({"follow_acceleration_limits": "yes"}, "follow_acceleration_limits must be true or false"),
        ({"hold_brake": 1.5}, r"driver.hold_brake must be within \[0, 1\]"),
    ],
)
def test_bad_settings_name_the_field_and_range(settings, message):
    with pytest.raises(UserInputError, match=message):
        DriverParams(**settings)


def test_settings_against_the_truck_and_from_a_profile_mapping():
    with pytest.raises(UserInputError, match=r"driver.start_gear must be within \[1, 16\] for truck"):
        Driver(DriverParams(start_gear=17), TRUCK, None)
    with pytest.raises(UserInputError, match="start_engine_speed_rpm must exceed idle"):
        Driver(DriverParams(start_engine_speed_rpm=600.0), TRUCK, None)
    assert DriverParams.from_mapping({"start_gear": 2}).start_gear == 2
    with pytest.raises(UserInputError, match="p.yaml: driver: unknown key 'gain'; keys are"):
        DriverParams.from_mapping({"gain": 1.0}, "p.yaml: driver")
    with pytest.raises(UserInputError, match="p.yaml: driver: driver.period_s must be within"):
        DriverParams.from_mapping({"period_s": -1}, "p.yaml: driver")


def test_bad_observation_is_refused(stop_cycle):
    driver = Driver(DriverParams(), TRUCK, stop_cycle)
    with pytest.raises(UserInputError, match="observation.vehicle_speed_kmh must be finite"):
        driver.update(observe(vehicle_speed_kmh=math.nan))


def test_coasting_with_the_clutch_down_ends_in_the_gear_for_the_speed_once_the_braking_curve_ends():
    cycle = cycle_from_table([[0, 40], [600, 40]], "test")
    driver = driving_driver(cycle, gear=12, speed_kmh=40.0, engine_rpm=1000.0)
    driver.restore(dataclasses.replace(driver.snapshot(), phase=STOPPING, clutch_pedal=1.0))
    c = driver.update(observe(time_s=100.05, distance_m=101.0, vehicle_speed_kmh=40.0, gear=12,
                              engine_speed_rpm=560.0, clutch_locked=False))
    expected = driver.gear_for_speed(40.0)
    # the highest gear that keeps the engine 100 rpm above idle and the down line at zero torque (573 rpm)
    floor = 573.33 + 100.0
    assert driver.gearbox_speed_rpm(40.0, expected) >= floor > driver.gearbox_speed_rpm(40.0, expected + 1)
    assert driver.state.phase == SHIFTING and c.gear == expected and c.clutch_pedal == 1.0


def test_cruise_driver_presses_set_near_the_speed_then_leaves_the_pedals_to_the_fmr(stop_cycle):
    from server.sim.ecu.fmr import BUTTON_SET

    cycle = cycle_from_table([[0, 60], [600, 60]], "test")
    driver = driving_driver(cycle, gear=14, speed_kmh=55.0, engine_rpm=1100.0, cruise_kmh=60.0)
    far = driver.update(observe(time_s=100.05, distance_m=101.0, vehicle_speed_kmh=55.0, gear=14,
                                engine_speed_rpm=1100.0))
    assert far.cruise_buttons == 0 and far.pedal > 0.0
    near = driver.update(observe(time_s=100.1, distance_m=102.0, vehicle_speed_kmh=59.5, gear=14,
                                 engine_speed_rpm=1190.0))
    assert near.cruise_buttons == BUTTON_SET
    again = driver.update(observe(time_s=100.15, distance_m=103.0, vehicle_speed_kmh=59.5, gear=14,
                                  engine_speed_rpm=1190.0))
    assert again.cruise_buttons == 0  # one press, not one per task
    held = driver.update(observe(time_s=100.2, distance_m=104.0, vehicle_speed_kmh=61.0, gear=14,
                                 engine_speed_rpm=1220.0, road_gradient_pct=-4.0, cruise_set_kmh=60.0))
    assert (held.pedal, held.brake, held.cruise_buttons) == (0.0, 0.0, 0)  # downhill too: the FMR brakes
    # engine torque judged from the motion: 40 t climbing 4 % at 60 km/h in gear 14 needs about 2.6 kNm
    climbing = observe(vehicle_speed_kmh=60.0, gear=14, road_gradient_pct=4.0)
    expected = (driver.resistance_n(60.0, 4.0) * TRUCK.vehicle.dynamic_radius_m / driver.ratios[14] / 0.95)
    assert driver.estimated_engine_torque_nm(climbing) == pytest.approx(expected)
    assert 2400.0 < expected < 2700.0
    # a stop ahead: the driver brakes on the braking curve (the brake switches cruise off)
    stopping = driving_driver(stop_cycle, gear=14, speed_kmh=60.0, engine_rpm=1200.0, served_stop_m=0.0,
                              cruise_kmh=60.0)
    # 150 m before the stop the braking curve allows 44 km/h
    c = stopping.update(observe(time_s=100.05, distance_m=1000.0 - 150.0, vehicle_speed_kmh=50.0, gear=14,
                                engine_speed_rpm=1000.0, cruise_set_kmh=60.0))
    assert c.brake > 0.0 and c.pedal == 0.0


def test_the_compiled_task_equals_its_python_twin_along_a_stop_and_go_sequence(stop_cycle):
    """driver_update against its plain-Python twin: the same memory and controls at every task of a
    start-off, a drive, braking onto the stop and standing there."""
    import numpy as np

    from server.sim.driver import kernels as dk
    from server.sim.driver.model import observation_array

    compiled, twin = Driver(DriverParams(), TRUCK, stop_cycle), Driver(DriverParams(), TRUCK, stop_cycle)
    controls = (np.zeros(dk.CONTROLS_SIZE), np.zeros(dk.CONTROLS_SIZE))
    obs = np.zeros(dk.OBS_SIZE)
    phases = set()
    for k in range(400):
        t = 0.05 * k
        speed = max(min((t - 3.0) * 6.0, 40.0, (16.0 - t) * 6.0), 0.0)  # up to 40 km/h, down to rest
        observation_array(observe(time_s=t, distance_m=min(70.0 * t, 998.0), vehicle_speed_kmh=speed,
                                  gear=compiled.state.gear, engine_speed_rpm=600.0 + 40.0 * speed,
                                  clutch_locked=k % 7 != 0), obs)
        results = (dk.driver_update(obs, compiled.state_f, compiled.state_i, compiled.tables, controls[0]),
                   dk.driver_update.py_func(obs, twin.state_f, twin.state_i, twin.tables, controls[1]))
        assert results[0] == results[1] == dk.TASK_OK
        assert compiled.state == twin.state and np.array_equal(*controls)
        phases.add(compiled.state.phase)
    assert phases >= {STANDING, ENGAGING, RELEASING, DRIVING, STOPPING}
