"""Driving by hand with the automated gearbox: launch, shifts, stop in gear, manual gear, take-over."""

import numpy as np
import pytest

from server.sim.driver.automated import AMT_STANDING, PHASES, SELECT_DRIVE, SELECT_GEAR
from server.sim.driver.controls import DriverControls
from server.sim.loop import tuning
from server.sim.loop.closed_loop import ClosedLoop
from server.sim.scenarios.profiles import build_loop, load_drive_profile
from server.sim.trucks.presets import load_truck


@pytest.fixture(scope="module")
def truck():
    return load_truck("v8_420kw_40t")


def test_in_d_the_truck_starts_off_shifts_up_and_stops_in_its_start_gear_without_stalling(truck):
    loop = ClosedLoop(truck)
    loop.run(1.0)
    loop.set_controls(DriverControls(pedal=0.6), SELECT_DRIVE)
    up = loop.run(40.0)
    speed, gear = up.column("vehicle_speed_kmh"), up.column("gear")
    assert speed[-1] > 40.0 and gear.max() >= 10
    assert up.column("engine_speed_rpm").min() > 500.0
    loop.set_controls(DriverControls(brake=0.4), SELECT_DRIVE)
    down = loop.run(15.0)
    assert down.column("vehicle_speed_kmh")[-1] < 0.5
    assert down.column("engine_speed_rpm").min() > 500.0  # the clutch opened before the engine stalled
    # standing again in the gear the start torque reserve gives on the flat (VECTO's start gear rule)
    start_gear = loop.driver.start_gear(0.0)
    assert loop.driver.transmission.phase == AMT_STANDING and loop.driver.transmission.gear == start_gear, \
        PHASES[loop.driver.transmission.phase]


def test_a_chosen_gear_is_held_and_the_clutch_works_itself(truck):
    loop = ClosedLoop(truck)
    loop.set_controls(DriverControls(pedal=0.5, gear=2), SELECT_GEAR)
    result = loop.run(15.0)
    gear = result.column("gear")
    assert set(gear[gear > 0]) == {2}
    assert result.column("vehicle_speed_kmh")[-1] > 3.0 and result.column("clutch")[-1] == 1.0


def test_pedal_and_brake_act_at_once_not_at_the_next_driver_task(truck):
    loop = ClosedLoop(truck)
    loop.run(0.02)
    loop.set_controls(DriverControls(pedal=0.4))
    assert loop.controls.pedal == 0.4
    result = loop.run(0.01)
    assert result.column("pedal")[-1] == 0.4


def test_taking_over_a_profile_run_keeps_its_gear_and_hands_pedal_to_the_person():
    loop = build_loop(load_drive_profile("cruise_control_gradient"))
    loop.run(5.0)
    gear = int(loop.plant.modes[1])
    assert not loop.driver.is_manual and gear > 0
    loop.set_controls(DriverControls(pedal=0.0), SELECT_DRIVE)
    assert loop.driver.is_manual and loop.driver.phase_name == "manual"
    result = loop.run(5.0)
    assert result.column("pedal")[-1] == 0.0 and result.column("gear")[-1] >= gear - 2


def test_a_light_pedal_pulls_away_at_idle_and_the_brake_holds_the_truck(truck):
    loop = ClosedLoop(truck)
    loop.set_controls(DriverControls(pedal=0.1, brake=0.3), SELECT_DRIVE)
    held = loop.run(5.0)
    assert held.column("vehicle_speed_kmh").max() < 0.1 and loop.driver.transmission.phase == AMT_STANDING
    loop.set_controls(DriverControls(pedal=0.1), SELECT_DRIVE)
    away = loop.run(20.0)
    assert away.column("vehicle_speed_kmh")[-1] > 1.5 and away.column("engine_speed_rpm").min() > 400.0


@pytest.fixture(scope="module")
def at_30_kmh_in_d(truck):
    """README's script: away in D at half pedal to 30 km/h, then cylinder 3's injector off and the road
    4 % up (`road_gradient_offset_pct`); the loop and its snapshot there."""
    loop = ClosedLoop(truck)
    loop.set_controls(DriverControls(pedal=0.5), SELECT_DRIVE)
    while loop.run(1.0).column("vehicle_speed_kmh")[-1] < 30.0:
        pass
    loop.switch_fault("cyl3", "injector_off")
    tuning.apply_values(loop, {"road_gradient_offset_pct": 4.0})
    loop.invalidate_cached_terms()
    return loop, loop.snapshot()


def test_pedal_released_on_a_climb_in_d_shifts_down_then_opens_the_clutch_above_idle(truck, at_30_kmh_in_d):
    loop, snap = at_30_kmh_in_d
    loop.restore(snap)
    gear_before = loop.driver.transmission.gear
    loop.set_controls(DriverControls(pedal=0.0), SELECT_DRIVE)  # README: the pedal at 0 once the lease lapsed
    result = loop.run(30.0)
    assert result.success, result.message
    engine, gear, speed = (result.column(name) for name in ("engine_speed_rpm", "gear", "vehicle_speed_kmh"))
    idle_rpm = truck.engine.idle_speed_rpm
    # in gear with the clutch in the engine stays above idle (out of gear, as a shift cuts the fuel, the idle
    # governor catches the free engine with a short dip)
    engaged = (gear > 0) & (result.column("clutch") > 0.5)
    assert engine[engaged].min() >= idle_rpm and engine.min() > 0.85 * idle_rpm, engine.min()
    rolling = gear[(gear > 0) & (speed > 1.0)]
    assert rolling.min() <= 3 < gear_before and (rolling[1:] <= rolling[:-1]).all()  # down, gear by gear
    assert speed.min() < 0.5  # the climb stopped the truck, the clutch open, the engine idling
    assert result.column("clutch")[-1] == 0.0 and abs(engine[-1] - idle_rpm) < 30.0


def test_an_engine_held_far_below_idle_in_gear_by_the_clutch_pedal_fails_the_run(truck, at_30_kmh_in_d):
    loop, snap = at_30_kmh_in_d
    loop.restore(snap)
    gear = loop.driver.transmission.gear
    loop.set_controls(DriverControls(pedal=0.0, gear=gear, clutch_pedal=0.0))  # the person's clutch pedal
    result = loop.run(60.0)
    assert not result.success
    time_s, engine = result.column("time_s"), result.column("engine_speed_rpm")
    stall_rpm = 0.75 * truck.engine.idle_speed_rpm
    # the run ends early, once the engine has been held below three quarters of idle for 2 s, and says so
    on_task = np.isclose(np.round(time_s / 0.05) * 0.05, time_s)  # the driver's instants, where it judges
    assert time_s[-1] < time_s[0] + 59.0
    assert engine[on_task & (time_s >= time_s[-1] - 2.0)].max() < stall_rpm
    assert engine[on_task & (time_s >= time_s[-1] - 2.2)].max() >= stall_rpm
    assert result.message.startswith(f"physics guard: t = {time_s[-1]:.2f} s, ")
    assert f"in gear {gear}, phase manual" in result.message
    assert (f"the engine has stalled (held below {stall_rpm:g} rpm, 75% of its "
            f"{truck.engine.idle_speed_rpm:g} rpm idle, with a gear in and the clutch engaged for more "
            f"than 2 s)") in result.message


def test_a_hand_driven_run_is_the_same_bit_for_bit_from_the_same_snapshot(at_30_kmh_in_d):
    loop, snap = at_30_kmh_in_d
    runs = []
    for _ in range(2):
        loop.restore(snap)
        loop.set_controls(DriverControls(pedal=0.0), SELECT_DRIVE)
        runs.append(loop.run(8.0).data)
    assert runs[0].tobytes() == runs[1].tobytes()
