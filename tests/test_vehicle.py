"""Driving resistances, steady speed on a grade, coming to rest and staying there, the road."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from server.errors import UserInputError
from server.sim.plant import engine as en
from server.sim.plant import vehicle as vh
from server.sim.plant.stepper import Plant, ScheduleEntry, run_schedule
from server.sim.trucks.presets import DEFAULT_TRUCK, load_truck


@pytest.fixture(scope="module")
def truck():
    return load_truck(DEFAULT_TRUCK)


def test_rolling_coefficient_follows_vectos_load_dependence(truck):
    vehicle = truck.vehicle
    weight = vehicle.total_mass_kg * 9.81
    expected = 0.0
    for axle in vehicle.axles:
        tyres = 4 if axle.twin_tyres else 2
        load = axle.weight_share * weight / tyres
        load_factor = (load / axle.reference_load_n) ** -0.1
        expected += axle.weight_share * axle.rolling_resistance_coefficient * load_factor
    assert vh.rolling_resistance_coefficient(truck) == pytest.approx(expected, rel=1e-12)
    assert 0.004 < expected < 0.008


def _speed_after(truck, seconds, **reset):
    plant = Plant(truck, road=reset.pop("road", None))
    plant.reset(**reset)
    result = run_schedule(plant, [], seconds, decimation=100)
    return result


def test_coasting_in_neutral_decelerates_by_rolling_and_air_drag(truck):
    result = _speed_after(truck, 0.2, vehicle_speed_kmh=80.0, gear=0)
    speed = result.column("vehicle_speed_kmh") / 3.6
    time = result.column("time_s")
    decel = -(speed[-1] - speed[0]) / (time[-1] - time[0])
    v = speed.mean()
    p = vh.vehicle_params(truck)
    hand = (vh.rolling_resistance_coefficient(truck) * 40000.0 * 9.81 + 0.5 * 1.188 * 6.2985 * v * v) / p[
        vh.VP_EQUIVALENT_MASS_KG]
    assert decel == pytest.approx(hand, rel=2e-3)


def _hand_full_load_speed_kmh(truck, gear, gradient_pct):
    """Where full-load power through the chain's efficiencies meets rolling, climbing and air drag."""
    engine = truck.engine
    ratio = truck.gearbox.gears[gear - 1].ratio * truck.axle.ratio
    efficiency = truck.gearbox.gears[gear - 1].efficiency * truck.axle.efficiency
    radius = truck.vehicle.dynamic_radius_m
    mass = truck.vehicle.total_mass_kg
    slope = math.atan(gradient_pct / 100.0)
    rolling = vh.rolling_resistance_coefficient(truck) * mass * 9.81 * math.cos(slope)
    climbing = mass * 9.81 * math.sin(slope)
    curves = engine.curves

    def surplus(v):
        rpm = v / radius * ratio * 30.0 / math.pi
        full_load_power_w = np.interp(rpm, curves.speed_rpm, curves.full_load_torque_nm) * v / radius * ratio
        return full_load_power_w * efficiency - (rolling + climbing + 0.5 * 1.188 * 6.2985 * v * v) * v

    v = brentq(surplus, 15.0, 35.0, xtol=1e-10)  # the stable crossing, above peak torque
    rpm = v / radius * ratio * 30.0 / math.pi
    return v * 3.6, rpm


def test_steady_speed_at_full_load_on_a_constant_grade_equals_the_hand_power_balance(truck):
    gear, grade = 14, 3.0
    v_hand, rpm = _hand_full_load_speed_kmh(truck, gear, grade)
    assert 50.0 < v_hand < 100.0 and 1300.0 < rpm < 2200.0
    quantity = en.full_load_quantity_mg(truck.engine, rpm)  # full load at the balance speed
    road = [(0.0, grade)]
    inputs = {"injection_quantity_mg": quantity, "charge_air_pressure_bar": 2.5}
    at = _speed_after(truck, 10.0, vehicle_speed_kmh=v_hand, gear=gear, inputs=inputs, road=road)
    speed = at.column("vehicle_speed_kmh")
    late = speed[at.column("time_s") > 2.0]
    assert np.abs(late - v_hand).max() < 0.03
    above = _speed_after(truck, 10.0, vehicle_speed_kmh=v_hand + 3.0, gear=gear, inputs=inputs, road=road)
    below = _speed_after(truck, 10.0, vehicle_speed_kmh=v_hand - 3.0, gear=gear, inputs=inputs, road=road)
    assert above.column("vehicle_speed_kmh")[-1] < v_hand + 3.0 - 0.05  # both head back to the balance
    assert below.column("vehicle_speed_kmh")[-1] > v_hand - 3.0 + 0.05


def _braking_run(truck, gradient_pct, brake, compensate=True, step_s=500e-6, seconds=8.0):
    plant = Plant(truck, road=[(0.0, gradient_pct)], step_s=step_s, compensate=compensate)
    plant.reset(vehicle_speed_kmh=10.0, gear=0, inputs={"brake": brake, "injection_quantity_mg": 15.0})
    return run_schedule(plant, [ScheduleEntry(0.0, {"brake": brake})], seconds, decimation=10)


@pytest.mark.parametrize("gradient_pct", [0.0, 3.0, -3.0])
def test_a_braked_truck_comes_to_rest_and_stays_there(truck, gradient_pct):
    result = _braking_run(truck, gradient_pct, 0.3)
    speed = result.column("vehicle_speed_kmh")
    distance = result.column("distance_m")
    stopped = np.flatnonzero(speed == 0.0)
    assert stopped.size > 0
    first = stopped[0]
    assert np.all(speed[first:] == 0.0)
    assert np.all(distance[first:] == distance[first])
    assert np.all(speed[:first] > 0.0)


def test_a_truck_the_brake_cannot_hold_rolls_back_on_a_steep_hill(truck):
    result = _braking_run(truck, 12.0, 0.01)
    speed = result.column("vehicle_speed_kmh")
    assert speed.min() < -1.0
    assert speed[-1] < 0.0


def test_stop_is_located_inside_the_step(truck):
    """The distance to rest at a 2 ms step matches a 100 us run closer with compensation."""
    def distance(**options):
        return _braking_run(truck, 0.0, 0.3, seconds=2.5, **options).column("distance_m")[-1]

    fine = distance(step_s=100e-6)
    compensated = distance(step_s=2e-3)
    conventional = distance(step_s=2e-3, compensate=False)
    assert abs(compensated - fine) < 1e-6
    assert abs(conventional - fine) > 10 * abs(compensated - fine)


def test_road_gradient_is_linear_between_points_and_held_beyond():
    distance, gradient = vh.road_arrays([(0.0, 0.0), (100.0, 4.0)])
    assert vh.road_gradient_pct(50.0, distance, gradient) == pytest.approx(2.0)
    assert vh.road_gradient_pct(500.0, distance, gradient) == pytest.approx(4.0)
    assert vh.road_gradient_pct(-5.0, distance, gradient) == pytest.approx(0.0)


def test_road_points_must_increase():
    with pytest.raises(UserInputError, match=r"road.distance_m must increase strictly"):
        vh.road_arrays([(0.0, 0.0), (100.0, 1.0), (100.0, 2.0)])
