"""An engine delivers its full-load curve: settled at full pedal it gives the curve's torque, and from drag
it builds up to it as the curve's PT1 column says (VECTO's transient full load), on a dynamometer in the
closed loop; the smoke map and the PLD's transient limit that make it so."""

import math

import numpy as np
import pytest

from server.cli import main
from server.sim.ecu.pld import transient_full_load_nm
from server.sim.identify.smoke_map import SETTLED_MARGIN, smoke_map
from server.sim.scenarios.full_load import full_load_check
from server.sim.trucks.presets import load_truck


def test_the_transient_full_load_limit_is_a_first_order_lag_of_the_pt1_constant():
    torque, dt, pt1 = -150.0, 0.01, 0.6
    trace = []
    for _ in range(200):
        torque = transient_full_load_nm(2300.0, torque, pt1, dt)
        trace.append(torque)
    trace = np.array(trace)
    # after k tasks the step left is exp(-k dt / T): at T, 36.8 % of it
    expected = 2300.0 - (2300.0 + 150.0) * np.exp(-np.arange(1, 201) * dt / pt1)
    np.testing.assert_allclose(trace, expected, rtol=1e-12)
    assert transient_full_load_nm(2300.0, -150.0, 0.0, dt) == 2300.0  # no constant: no limit


def test_the_smoke_map_lies_below_the_settled_full_load_air_fuel_ratio(vecto):
    engine = load_truck(vecto / "truck_40t_engineering" / "40t_Long_Haul_Truck.vecto").engine
    calibrated = smoke_map(engine)
    # settled at full load the smoke limit allows more than the full-load quantity: full load decides
    ceiling = calibrated.settled_air_fuel_ratio * (1.0 - SETTLED_MARGIN)
    assert np.all(calibrated.air_fuel_ratio <= ceiling + 1e-9)
    assert np.all(calibrated.air_fuel_ratio >= 15.0)
    # and the simulated build-up is that of the PT1 constant, or the turbo's at the richest smoke limit
    assert np.all(calibrated.build_up_s <= calibrated.pt1_s * 1.3)


@pytest.mark.parametrize("job", ["preset", "vecto"])
def test_settled_torque_is_the_curve_and_the_build_up_follows_its_pt1_constant(job, request):
    if job == "preset":
        truck = load_truck("v8_420kw_40t")
    else:
        folder = request.getfixturevalue("vecto")
        truck = load_truck(folder / "truck_40t_engineering" / "40t_Long_Haul_Truck.vecto")
    points = full_load_check(truck)
    assert [p.speed_rpm for p in points] == list(truck.engine.curves.speed_rpm)
    for p in points:
        if p.curve_torque_nm > 0.0:
            assert p.settled_torque_nm == pytest.approx(p.curve_torque_nm, rel=0.02), p
            assert p.build_up_s == pytest.approx(p.pt1_s, rel=0.3), p
    assert all(math.isfinite(p.build_up_s) for p in points)


def test_truck_show_full_load_check_prints_each_speed_and_the_verdict(capsys):
    assert main(["truck", "show", "v8_420kw_40t", "--full-load-check"]) == 0
    out = capsys.readouterr().out
    table = out[out.index("full load on the dynamometer"):].splitlines()
    assert table[1].split() == ["speed", "rpm", "curve", "Nm", "settled", "Nm", "error", "%", "build-up", "s",
                                "PT1", "s", "verdict"]
    rows = [line.split() for line in table[2:-1]]
    assert [float(row[0]) for row in rows] == list(load_truck("v8_420kw_40t").engine.curves.speed_rpm)
    assert all(row[-1] == "ok" for row in rows)
    assert table[-1].startswith("10 of 10 speeds within 2% of the curve's torque and 30% of its PT1 constant")
