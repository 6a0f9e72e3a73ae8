"""Hills: the VECTO truck climbs its test cycles' grades in the gear that gives the most speed, at the
speed its full-load power balance gives; it starts on a grade without rolling back; on a grade it cannot
climb it stays on the brake and the run fails with the physics guard's message."""

import numpy as np
import pytest

from server.sim.scenarios.climb import best_gear, power_balance
from server.sim.scenarios.profiles import cycle_profile, run_drive_profile
from server.sim.trucks.presets import load_truck


@pytest.fixture(scope="module")
def truck(vecto):
    return load_truck(vecto / "truck_40t_engineering" / "40t_Long_Haul_Truck.vecto")


def drive(vecto, truck, name: str, **options):
    profile = cycle_profile(str(vecto / "cycles_driver_strategy" / f"{name}.vdri"))
    result = run_drive_profile(profile, truck=truck, **options).result
    return profile, result, {n: result.data[:, i] for i, n in enumerate(result.names)}


@pytest.mark.parametrize("name, grade, last_m", [("Cycle_Accelerate_0_85_uphill_10", 10.0, 300.0),
                                                 ("Cycle_Drive_80_uphill_15", 15.0, 150.0)])
def test_on_a_steep_grade_the_truck_settles_in_the_best_gear_at_its_power_balance(vecto, truck, name, grade,
                                                                                 last_m):
    profile, result, c = drive(vecto, truck, name)
    assert result.success, result.message
    assert c["distance_m"][-1] >= profile.cycle.end and c["distance_m"].min() > -0.3
    steady = c["distance_m"] > profile.cycle.end - last_m
    best = best_gear(power_balance(truck, grade))
    assert np.all(c["gear"][steady] == best.gear)
    assert c["vehicle_speed_kmh"][steady].mean() == pytest.approx(best.speed_kmh, rel=0.03)
    # no gear hunting: after the truck has settled it stays in its gear
    assert np.count_nonzero(np.diff(c["gear"][steady])) == 0


def test_a_hill_start_on_15_percent_does_not_roll_back(vecto, truck):
    _, result, c = drive(vecto, truck, "Cycle_Drive_80_uphill_15", from_rest=True, duration_s=40.0)
    assert result.success, result.message
    assert c["vehicle_speed_kmh"][0] == 0.0 and c["road_gradient_pct"][0] == 15.0
    assert c["distance_m"].min() > -0.3  # no backward travel beyond 0.3 m
    assert c["vehicle_speed_kmh"][-1] > 10.0 and c["gear"][-1] >= 3


def test_a_grade_no_gear_can_pull_holds_the_truck_on_the_brake_and_fails_the_run(tmp_path, truck):
    from server.sim.driver.model import Driver, DriverParams

    cycle = tmp_path / "wall.vdri"
    cycle.write_text("<s>,<v>,<grad>,<stop>\n0,0,60,2\n1,20,60,0\n300,20,60,0\n")
    # 60 %: beyond what first gear at full load gives at the start-off's engine speed
    assert not Driver(DriverParams(), truck, None).can_start(1, 60.0)
    result = run_drive_profile(cycle_profile(str(cycle)), truck=truck).result
    c = {n: result.data[:, i] for i, n in enumerate(result.names)}
    assert not result.success
    assert result.message.startswith("physics guard: t = ") and "phase standing" in result.message
    assert "while the cycle asks to drive" in result.message
    assert 30.0 < c["time_s"][-1] < 35.0  # the guard ends it after 30 s
    held = c["time_s"] > 0.1  # from the driver's first task on
    assert np.abs(c["distance_m"]).max() < 0.1 and c["brake"][held].min() > 0.9  # on the brake, no runaway
