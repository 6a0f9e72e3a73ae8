"""On-line parameter tuning: the catalogue's ranges, and each parameter acting on the running loop."""

import numpy as np
import pytest

from server.errors import UserInputError
from server.sim.driver.automated import SELECT_GEAR
from server.sim.driver.controls import DriverControls
from server.sim.loop import tuning
from server.sim.loop.closed_loop import ClosedLoop
from server.sim.trucks.presets import load_truck


@pytest.fixture(scope="module")
def truck():
    return load_truck("v8_420kw_40t")


def test_catalogue_values_are_as_built_and_within_their_ranges(truck):
    values = tuning.current_values(ClosedLoop(truck))
    assert list(values) == [p.name for p in tuning.CATALOGUE] + [t.name for t in tuning.TABLES]
    for p in tuning.CATALOGUE:
        assert p.min <= values[p.name] <= p.max, p.name
    assert values["speed_limit_kmh"] == 85.0 and values["sensor_noise_factor"] == 1.0
    assert values["road_gradient_offset_pct"] == 0.0 and values["head_wind_m_s"] == 0.0


@pytest.mark.parametrize(("name", "value", "words"), [
    ("idle_speed_rpm", 2000.0, "idle_speed_rpm must be a number within [450, 900] rpm, got 2000.0"),
    ("payload_kg", -1, "within [0, 40000] kg"),
    ("head_wind_m_s", float("nan"), "head_wind_m_s must be a number"),
    ("speed_limit_kmh", True, "got True"),
    ("boost_bar", 1.0, "unknown parameter 'boost_bar'"),
])
def test_bad_values_are_refused_naming_the_range_and_change_nothing(truck, name, value, words):
    loop = ClosedLoop(truck)
    before = tuning.current_values(loop)
    with pytest.raises(UserInputError, match=words.replace("[", r"\[").replace("(", r"\(")):
        tuning.apply_values(loop, {"idle_speed_rpm": 700.0, name: value})
    assert tuning.current_values(loop) == before


def test_a_higher_idle_set_point_raises_the_idle_speed(truck):
    loop = ClosedLoop(truck)
    loop.run(1.0)
    tuning.apply_values(loop, {"idle_speed_rpm": 750.0})
    result = loop.run(4.0)
    speed = result.column("engine_speed_rpm")[result.column("time_s") > 4.0]
    assert 730.0 < speed.mean() < 770.0


def cruise(truck, **params) -> float:
    """Mean vehicle speed after 8 s at a fixed pedal in 12th gear, starting at 60 km/h."""
    loop = ClosedLoop(truck)
    loop.reset(vehicle_speed_kmh=60.0, gear=12)
    tuning.apply_values(loop, params)
    loop.set_controls(DriverControls(pedal=0.35, gear=12), SELECT_GEAR)
    result = loop.run(8.0)
    return float(np.diff(result.column("vehicle_speed_kmh")[[0, -1]])[0])


def test_uphill_offset_head_wind_and_payload_each_slow_the_truck(truck):
    base = cruise(truck)
    assert cruise(truck, road_gradient_offset_pct=2.0) < base - 3.0
    assert cruise(truck, head_wind_m_s=20.0) < base - 0.5
    assert cruise(truck, payload_kg=40000.0) < base - 0.5
    assert cruise(truck, payload_kg=0.0) > base + 0.5


def test_recorded_gradient_includes_the_offset_and_speed_limit_column_follows(truck):
    loop = ClosedLoop(truck)
    tuning.apply_values(loop, {"road_gradient_offset_pct": -3.0, "speed_limit_kmh": 70.0})
    result = loop.run(0.1)
    assert np.all(result.column("road_gradient_pct") == -3.0)
    assert np.all(result.column("speed_limit_kmh") == 70.0)


def test_sensor_noise_factor_scales_every_sensors_noise(truck):
    loop = ClosedLoop(truck)
    tuning.apply_values(loop, {"sensor_noise_factor": 3.0})
    assert np.allclose(loop.analog.params[:, tuning.NOISE_COLUMN], 3.0 * loop.analog_noise_v)
    assert tuning.current_values(loop)["sensor_noise_factor"] == pytest.approx(3.0)


def test_smoke_air_fuel_ratio_scales_the_calibrated_curve_and_nothing_else(truck):
    loop = ClosedLoop(truck)
    built = loop.pld.params.smoke_air_fuel_ratio.copy()
    scalars = loop.pld.scalars.copy()
    tuning.apply_values(loop, {"smoke_min_air_fuel_ratio": 30.0})
    assert tuning.current_values(loop)["smoke_min_air_fuel_ratio"] == pytest.approx(30.0)
    np.testing.assert_allclose(loop.pld.params.smoke_air_fuel_ratio, built * 30.0 / built.min())
    np.testing.assert_array_equal(loop.pld.scalars, scalars)  # the limp-home torque is not the smoke limit
    assert tuning.current_values(ClosedLoop(truck))["smoke_min_air_fuel_ratio"] == pytest.approx(built.min())


def test_a_table_is_set_whole_into_the_loops_array_and_a_bad_point_changes_nothing(truck):
    loop = ClosedLoop(truck)
    curve = tuning.current_values(loop)["pld_full_load_torque_nm"]
    curve[3] = 2000.0
    applied = tuning.apply_values(loop, {"pld_full_load_torque_nm": curve})
    assert loop.pld.params.full_load_torque_nm[3] == 2000.0 and applied["pld_full_load_torque_nm"] == curve
    before = tuning.current_values(loop)
    torque_map = [row[:] for row in before["pld_torque_map_nm"]]
    torque_map[5][2] = torque_map[4][2]  # no longer strictly rising with quantity
    for name, value, words in (
            ("pld_torque_map_nm", torque_map, "must rise strictly along pld_quantity_axis_mg, got"),
            ("pld_full_load_torque_nm", [*curve[:-1], 6000.0], "within [0, 5000] Nm, got 6000.0 at [9]"),
            ("pld_full_load_pt1_s", [0.5] * 3, "of shape [10], got shape [3]"),
            ("pld_soi_map_deg", [[True] * 10] * 30, "must be numbers of shape [30, 10]")):
        with pytest.raises(UserInputError, match=words.replace("[", r"\[")):
            tuning.apply_values(loop, {"idle_speed_rpm": 700.0, name: value})
    assert tuning.current_values(loop) == before
