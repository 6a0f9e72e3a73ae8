"""Driving by hand with the automated gearbox: launch, shifts, stop in gear, manual gear, take-over."""

import pytest

from server.sim.driver.automated import AMT_STANDING, PHASES, SELECT_DRIVE, SELECT_GEAR
from server.sim.driver.controls import DriverControls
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
