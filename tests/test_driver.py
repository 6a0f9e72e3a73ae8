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
    start = driver.start_gear(0.0)
    assert driver.state.phase == ENGAGING and (c.gear, c.clutch_pedal, c.pedal) == (start, 1.0, 0.0)
    c = driver.update(observe(time_s=2.05, shifting=True))  # the gearbox engages the start gear
    assert driver.state.phase == ENGAGING
    clutch, t = [], 2.1
    for engine_rpm in (560.0, 900.0, 950.0, 1000.0, 950.0):
        c = driver.update(observe(time_s=t, gear=start, engine_speed_rpm=engine_rpm, clutch_locked=False))
        assert driver.state.phase == RELEASING
        assert c.brake == 0.0  # on the flat nothing has to hold the truck back
        clutch.append(c.clutch_pedal)
        t += PERIOD_S
    # released progressively: pedal travel per task = period / clutch_release_s (pressed back at 560 rpm)
    step = PERIOD_S / DriverParams().clutch_release_s
    assert clutch == pytest.approx([1.0, 1.0 - step, 1.0 - 2 * step, 1.0 - 3 * step, 1.0 - 4 * step])
    c = driver.update(observe(time_s=t, gear=start, engine_speed_rpm=800.0, clutch_locked=False))
    assert c.clutch_pedal == clutch[-1]  # the clutch takes more than the engine gives yet: it holds there
    c = driver.update(observe(time_s=t + 0.05, gear=start, engine_speed_rpm=600.0, clutch_locked=False))
    assert c.clutch_pedal > clutch[-1]  # the engine nears idle: the clutch goes back down
    c = driver.update(observe(time_s=t + 0.1, gear=start, engine_speed_rpm=900.0, vehicle_speed_kmh=3.9,
                              clutch_locked=True))
    assert driver.state.phase == DRIVING and c.clutch_pedal == 0.0 and c.gear == start


def test_the_start_gear_keeps_the_start_torque_reserve_on_the_grade():
    driver = Driver(DriverParams(), TRUCK, None)
    gears = [driver.start_gear(grade) for grade in (0.0, 5.0, 10.0, 15.0, 25.0)]
    assert gears == sorted(gears, reverse=True) and gears[0] > gears[-1] >= 1  # steeper: a lower gear
    gearbox = TRUCK.gearbox
    for grade, gear in zip((0.0, 5.0, 10.0, 15.0, 25.0), gears, strict=True):
        # the engine slipping the clutch at 900 rpm accelerates the truck at StartAcc up the grade with
        # StartTqReserve to spare, and the gearbox turns at 900 rpm by StartSpeed
        v_kmh = gearbox.start_speed_m_s * 3.6
        force = driver.equivalent_mass_kg[gear] * gearbox.start_acceleration_m_s2 + driver.resistance_n(v_kmh,
                                                                                                     grade)
        torque = force * TRUCK.vehicle.dynamic_radius_m / driver.ratios[gear] / 0.95
        assert torque <= (1.0 - gearbox.start_torque_reserve) * driver.full_load_nm(900.0)
        assert driver.gearbox_speed_rpm(v_kmh, gear) >= 900.0
        if gear < len(gearbox.gears):  # the next gear up would not do
            up = gear + 1
            force_up = driver.equivalent_mass_kg[up] * gearbox.start_acceleration_m_s2 + driver.resistance_n(
                v_kmh, grade)
            torque_up = force_up * TRUCK.vehicle.dynamic_radius_m / driver.ratios[up] / 0.95
            assert (torque_up > (1.0 - gearbox.start_torque_reserve) * driver.full_load_nm(900.0)
                    or driver.gearbox_speed_rpm(v_kmh, up) < 900.0)
    assert Driver(DriverParams(start_gear=2), TRUCK, None).start_gear(15.0) == 2  # a set start gear holds


def shift(driver: Driver, gear: int, force_n: float | None = None, **values) -> int:
    """The shift strategy's choice from `gear` for one observation (down first, then up), the wheel force
    asked for (default: the resistances at the observed speed and grade) and the torque it asks of the
    engine in that gear."""
    import numpy as np

    from server.sim.driver import kernels as dk
    from server.sim.driver.model import observation_array

    obs = observation_array(observe(gear=gear, **values), np.zeros(dk.OBS_SIZE))
    speed, grade = obs[dk.B_VEHICLE_SPEED_KMH], obs[dk.B_ROAD_GRADIENT_PCT]
    force = driver.resistance_n(speed, grade) if force_n is None else force_n
    torque = min(dk.engine_torque_for_force_nm(force, gear, driver.tables),
                 driver.full_load_nm(obs[dk.B_ENGINE_SPEED_RPM]))
    down = dk.downshift_choice(gear, obs, driver.state_f[dk.F_ACCELERATION_M_S2],
                               obs[dk.B_TIME_S] - driver.state_f[dk.F_LAST_UPSHIFT_S], force, torque,
                               driver.tables)
    return down if down != gear else dk.upshift_choice(gear, obs, force, torque, driver.tables)


def test_an_upshift_needs_a_gear_the_truck_can_pull_after_the_shift_and_skips_keep_the_reserve():
    driver = Driver(DriverParams(), TRUCK, None)
    # accelerating hard on the flat above the upshift line: the next gear, no skip (no reserve to spare)
    hard = driver.equivalent_mass_kg[6] * 1.0 + driver.resistance_n(20.0, 0.0)
    rpm = driver.gearbox_speed_rpm(20.0, 6)
    assert rpm > driver.shift_lines_rpm(driver.full_load_nm(rpm))[1]
    assert shift(driver, 6, force_n=hard, vehicle_speed_kmh=20.0, engine_speed_rpm=rpm) == 7
    # cruising on the flat: an early upshift inside the polygon, skipping while the reserve holds
    rpm = driver.gearbox_speed_rpm(60.0, 12)
    assert shift(driver, 12, vehicle_speed_kmh=60.0, engine_speed_rpm=rpm) == 14
    # climbing 10 % at full load, speeding up: the speed lost in the 1 s shift leaves the next gear
    # unable to pull
    full = 10.0 * hard
    driver.restore(dataclasses.replace(driver.snapshot(), acceleration_m_s2=0.3))
    rpm = driver.gearbox_speed_rpm(12.0, 6)
    after = driver.speed_after_shift_kmh(12.0, 10.0)
    assert after < 12.0 - 3.0 and not driver.can_pull(7, after, 10.0)
    assert shift(driver, 6, force_n=full, vehicle_speed_kmh=12.0, engine_speed_rpm=rpm,
                 road_gradient_pct=10.0) == 6
    # ... higher up the gear's speed range it can, the engine landing on its full-load plateau: up then
    rpm = driver.gearbox_speed_rpm(20.0, 6)
    after = driver.speed_after_shift_kmh(20.0, 10.0)
    assert driver.can_pull(7, after, 10.0) and driver.gearbox_speed_rpm(after, 7) > 1080.0
    assert shift(driver, 6, force_n=full, vehicle_speed_kmh=20.0, engine_speed_rpm=rpm,
                 road_gradient_pct=10.0) == 7


def test_a_downshift_at_full_load_takes_the_gear_with_the_most_pull_and_waits_while_the_truck_speeds_up():
    driver = Driver(DriverParams(), TRUCK, None)
    climbing = 10.0 * driver.equivalent_mass_kg[10]  # more than any gear gives: full pedal
    # slowing in gear 10 on 8 %: gear 9 gives clearly more pull at this speed (gear 8 would over-rev)
    rpm = driver.gearbox_speed_rpm(35.0, 10)
    forces = {g: driver.full_load_force(35.0, g) for g in (9, 10)}
    assert forces[9] > 1.03 * forces[10] and driver.gearbox_speed_rpm(35.0, 8) > driver.high_speed_rpm
    assert shift(driver, 10, force_n=climbing, vehicle_speed_kmh=35.0, engine_speed_rpm=rpm,
                 road_gradient_pct=8.0) == 9
    # the same truck speeding up: no downshift
    driver.restore(dataclasses.replace(driver.snapshot(), acceleration_m_s2=0.2))
    assert shift(driver, 10, force_n=climbing, vehicle_speed_kmh=35.0, engine_speed_rpm=rpm,
                 road_gradient_pct=8.0) == 10
    # at a speed where the lower gear would run the engine past its high speed: none
    driver.restore(dataclasses.replace(driver.snapshot(), acceleration_m_s2=0.0))
    rpm = driver.gearbox_speed_rpm(45.0, 10)
    assert driver.gearbox_speed_rpm(45.0, 9) > driver.high_speed_rpm
    assert shift(driver, 10, force_n=climbing, vehicle_speed_kmh=45.0, engine_speed_rpm=rpm,
                 road_gradient_pct=8.0) == 10


def test_at_part_load_a_downshift_follows_the_polygons_down_line():
    driver = Driver(DriverParams(), TRUCK, None)
    # preset polygon: torque (-400, 800, 1500, 2700) Nm, down (560, 600, 800, 1100) rpm
    assert driver.shift_lines_rpm(2000.0) == pytest.approx((800.0 + 300.0 * 500 / 1200,
                                                            1450.0 + 450.0 * 500 / 1200))
    light = 1500.0 * driver.ratios[8] * 0.95 / TRUCK.vehicle.dynamic_radius_m  # 1500 Nm in gear 8
    assert shift(driver, 8, force_n=light, vehicle_speed_kmh=12.0, engine_speed_rpm=850.0) == 8
    down = shift(driver, 8, force_n=light, vehicle_speed_kmh=10.0, engine_speed_rpm=750.0)
    assert 6 <= down < 8  # below the down line (800 rpm), at most the gear step down
    gearbox = dataclasses.replace(TRUCK.gearbox, shift_polygon=None)  # without a polygon: the thresholds
    bare = Driver(DriverParams(upshift_speed_rpm=1500.0, downshift_speed_rpm=1000.0),
                  dataclasses.replace(TRUCK, gearbox=gearbox), None)
    assert bare.shift_lines_rpm(2500.0) == (1000.0, 1500.0)
    assert shift(bare, 5, force_n=light, vehicle_speed_kmh=10.0, engine_speed_rpm=950.0) < 5


def test_upshift_releases_the_pedal_presses_the_clutch_and_waits_for_the_gearbox():
    cycle = cycle_from_table([[0, 80], [600, 80]], "test")
    driver = driving_driver(cycle, gear=5, speed_kmh=15.0, engine_rpm=1200.0)
    t = 100.0 + TRUCK.gearbox.min_shift_interval_s  # the gearbox's least time between shifts
    c = driver.update(observe(time_s=t, distance_m=101.0, vehicle_speed_kmh=15.0, gear=5,
                              engine_speed_rpm=1700.0))
    assert driver.state.phase == SHIFTING and c.gear > 5 and (c.pedal, c.clutch_pedal) == (0.0, 1.0)
    new_gear = c.gear
    for k in range(1, 20):  # the gearbox interrupts the torque for its shift time (1 s)
        c = driver.update(observe(time_s=t + 0.05 * k, vehicle_speed_kmh=14.8, gear=0, shifting=True,
                                  engine_speed_rpm=900.0, clutch_locked=False))
        assert (c.gear, c.pedal, c.clutch_pedal) == (new_gear, 0.0, 1.0)
    c = driver.update(observe(time_s=t + 1.1, vehicle_speed_kmh=14.5, gear=new_gear, engine_speed_rpm=1000.0,
                              clutch_locked=False))
    assert driver.state.phase == RELEASING and c.clutch_pedal < 1.0 and c.pedal > 0.0
    c = driver.update(observe(time_s=t + 1.15, vehicle_speed_kmh=14.5, gear=new_gear, engine_speed_rpm=1300.0,
                              clutch_locked=True))
    assert driver.state.phase == DRIVING and c.clutch_pedal == 0.0


def test_braking_toward_a_stop_starts_at_the_planned_braking_distance(stop_cycle):
    top = len(TRUCK.gearbox.gears)  # in the top gear: no upshift comes in between
    driver = driving_driver(stop_cycle, gear=top, speed_kmh=60.0, engine_rpm=1000.0, served_stop_m=0.0)
    decel = 0.5  # planned, and Truck.vacc's limit at 60 km/h
    planned_m = (60.0 / 3.6) ** 2 / (2.0 * decel)  # 277.8 m
    first_brake_gap = None
    for k in range(1, 151):
        gap = 350.0 - k
        # the truck as the planned braking curve would have it: 60 km/h, then sqrt(2 a gap)
        speed = min(60.0, math.sqrt(2.0 * decel * gap) * 3.6)
        engine_rpm = 1000.0 * speed / 60.0
        c = driver.update(observe(time_s=100.0 + 0.05 * k, distance_m=1000.0 - gap, vehicle_speed_kmh=speed,
                                  gear=top, engine_speed_rpm=engine_rpm))
        if gap > planned_m + 1.0:
            assert c.brake == 0.0 and c.pedal > 0.0
        elif first_brake_gap is None and c.brake > 0.0:
            first_brake_gap = gap
    assert first_brake_gap == pytest.approx(planned_m, abs=1.5)
    # on the curve the brake asks for the planned deceleration: brake + engine drag = m_eq a - resistances
    assert c.pedal == 0.0
    drag_force_n = -driver.drag_nm(engine_rpm) * driver.ratios[top] * 0.95 / TRUCK.vehicle.dynamic_radius_m
    expected = driver.equivalent_mass_kg[top] * decel - driver.resistance_n(speed, 0.0) - drag_force_n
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
    assert driver.state.phase == ENGAGING and c.gear == driver.start_gear(0.0)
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
    top = len(TRUCK.gearbox.gears)
    driver = driving_driver(stop_cycle, gear=top, speed_kmh=60.0, engine_rpm=1000.0)
    assert not driver.cycle_ended
    c = driver.update(observe(time_s=300.0, distance_m=2000.0, vehicle_speed_kmh=60.0, gear=top,
                              engine_speed_rpm=1000.0))
    assert c.pedal == 0.0 and c.brake > 0.0 and driver.cycle_ended  # a run to the cycle's end ends here
    driver.update(observe(time_s=330.0, distance_m=2200.0, vehicle_speed_kmh=4.0, gear=top,
                          engine_speed_rpm=600.0))
    driver.update(observe(time_s=331.0, distance_m=2201.0, vehicle_speed_kmh=0.0, gear=top))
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
        ({"start_gear": -1}, r"driver.start_gear must be an integer within \[0, 24\]"),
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
    with pytest.raises(UserInputError, match=r"driver.start_gear must be within \[0, 16\] for truck"):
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


def test_a_hill_start_holds_the_brake_until_the_clutch_holds_the_truck():
    from server.sim.driver import kernels as dk

    cycle = cycle_from_table([[0, 0, 15], [1, 0, 15], [5, 20, 15], [60, 20, 15]], "hill")
    driver = Driver(DriverParams(), TRUCK, cycle)
    standing = driver.update(observe(time_s=0.0, road_gradient_pct=15.0))
    weight = TRUCK.vehicle.total_mass_kg * 9.81 / math.sqrt(1.0 + 0.15**2)
    hold_n = weight * 0.15 - driver.tables.params[dk.P_ROLLING_COEFFICIENT] * weight  # grade less rolling
    assert standing.brake * TRUCK.vehicle.service_brake_max_force_n >= 1.3 * hold_n  # more than hold_brake
    t, c = 0.0, standing
    while driver.state.phase != ENGAGING:
        t = round(t + PERIOD_S, 9)
        c = driver.update(observe(time_s=t, road_gradient_pct=15.0))
    gear = c.gear
    assert gear == driver.start_gear(15.0) < driver.start_gear(0.0)
    released = []
    for k in range(60):  # the clutch closes; the engine holds its start-off speed
        t = round(t + PERIOD_S, 9)
        c = driver.update(observe(time_s=t, gear=gear, engine_speed_rpm=900.0, clutch_locked=False,
                                  road_gradient_pct=15.0))
        clutch_n = TRUCK.clutch.max_torque_nm * (1.0 - c.clutch_pedal) * driver.ratios[gear] * 0.95 \
            / TRUCK.vehicle.dynamic_radius_m
        assert (c.brake == 0.0) == (clutch_n >= 1.3 * hold_n), k  # the brake lets go once the clutch holds
        released.append(c.brake == 0.0)
    assert not released[0] and released[-1]


def test_a_truck_rolling_against_its_gear_is_braked_and_started_again():
    cycle = cycle_from_table([[0, 30, 12], [600, 30, 12]], "hill")
    driver = driving_driver(cycle, gear=4, speed_kmh=5.0, engine_rpm=900.0)
    c = driver.update(observe(time_s=100.05, distance_m=100.0, vehicle_speed_kmh=-0.8, gear=4,
                              engine_speed_rpm=700.0, road_gradient_pct=12.0))
    assert (c.brake, c.clutch_pedal, c.pedal) == (1.0, 1.0, 0.0) and driver.state.phase == STOPPING
    c = driver.update(observe(time_s=100.1, distance_m=99.9, vehicle_speed_kmh=-0.5, gear=4,
                              road_gradient_pct=12.0))
    assert driver.state.phase == STANDING and c.brake == 1.0 and c.gear == 0
    c = driver.update(observe(time_s=100.15, distance_m=99.9, road_gradient_pct=12.0))
    assert driver.state.phase == ENGAGING and c.gear == driver.start_gear(12.0)  # a new start from rest


def test_the_physics_guard_names_the_instant_the_phase_and_the_cause():
    import numpy as np

    from server.sim.driver import kernels as dk
    from server.sim.driver.model import observation_array

    cycle = cycle_from_table([[0, 30], [600, 30]], "flat")
    backward = Driver.manual(TRUCK)
    assert backward.guard_message() is None
    rolling = Driver(DriverParams(), TRUCK, cycle)
    obs, controls = np.zeros(dk.OBS_SIZE), np.zeros(dk.CONTROLS_SIZE)
    results = []
    for k in range(200):  # rolling backward at 4 km/h: the guard trips after 5 s
        observation_array(observe(time_s=0.05 * k, distance_m=-0.05 * k, vehicle_speed_kmh=-4.0), obs)
        results.append(dk.driver_update(obs, rolling.state_f, rolling.state_i, rolling.tables, controls))
    first = results.index(dk.TASK_GUARD)
    assert 5.0 < 0.05 * first <= 5.1 and all(r == dk.TASK_OK for r in results[:first])
    message = rolling.guard_message()
    assert message.startswith(f"physics guard: t = {0.05 * first:.2f} s, ")
    assert "-4.0 km/h" in message and "moved backward faster than 3 km/h for more than 5 s" in message
    stalled = driving_driver(cycle, gear=6, speed_kmh=30.0, engine_rpm=1500.0)
    for k in range(50):  # the engine at 200 rpm in gear, the clutch pedal released: stalled after 2 s
        stalled.update(observe(time_s=100.05 + 0.05 * k, distance_m=100.0 + 0.4 * k, vehicle_speed_kmh=30.0,
                               gear=6, engine_speed_rpm=200.0, clutch_locked=False))
    assert stalled.state.clutch_pedal == 0.0 and "the engine has stalled" in stalled.guard_message()


def test_the_physics_guard_judges_a_persons_driving_on_the_stalled_engine_alone():
    by_hand = Driver.manual(TRUCK)
    by_hand.set_controls(DriverControls(gear=6))  # the clutch pedal as given: released
    for k in range(60):  # rolling back at 4 km/h for 3 s, the engine at 380 rpm in gear 6
        by_hand.update(observe(time_s=0.05 * k, distance_m=-0.05 * k, vehicle_speed_kmh=-4.0, gear=6,
                               engine_speed_rpm=380.0))
        if k == 40:  # 2.0 s: not yet (below 3/4 of idle, 420 rpm, for more than 2 s)
            assert by_hand.guard_message() is None
    message = by_hand.guard_message()
    assert message.startswith("physics guard: t = 2.05 s, ") and "in gear 6, phase manual" in message
    assert "the engine has stalled (held below 420 rpm, 75% of its 560 rpm idle" in message
    pressed = Driver.manual(TRUCK)
    pressed.set_controls(DriverControls(gear=6, clutch_pedal=1.0))  # the clutch pressed: no stall
    for k in range(60):
        pressed.update(observe(time_s=0.05 * k, vehicle_speed_kmh=4.0, gear=6, engine_speed_rpm=380.0))
    assert pressed.guard_message() is None
