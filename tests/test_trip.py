"""The trip summary: VECTO's .vsum figures of a run, its energy accounts closing against the engine's work,
the same from rows in chunks as from all of them, and the .vsum row it writes."""

import csv

import numpy as np
import pytest

from server.errors import UserInputError
from server.sim.scenarios.profiles import cycle_profile, run_drive_profile
from server.sim.scenarios.trip import (
    CO2_PER_FUEL,
    FUEL_DENSITY_KG_L,
    VSUM_COLUMNS,
    TripMeter,
    trip_summary,
    write_vsum,
)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """The preset truck from rest to 40 km/h, cruising up a 2 % grade, then braking to a stop."""
    cycle = tmp_path_factory.mktemp("trip") / "short.vdri"
    cycle.write_text("<s>,<v>,<grad>,<stop>\n0,0,0,2\n1,40,0,0\n150,40,2,0\n330,0,2,0\n")
    return run_drive_profile(cycle_profile(str(cycle)))


def test_the_energy_accounts_close_against_the_engine_work(run):
    trip = run.trip
    assert run.result.success, run.result.message
    energy = trip["energy_kwh"]
    assert energy["engine_positive"] > 0.5  # about 1 kWh: 40 t to 40 km/h and up 5 m
    assert abs(trip["energy_residual_share"]) < 0.005
    assert energy["air"] < 0 and energy["rolling"] < 0 and energy["grade"] < 0 and energy["brakes"] < 0
    grade, distance = run.result.column("road_gradient_pct"), run.result.column("distance_m")
    assert trip["altitude_change_m"] == pytest.approx(np.trapezoid(grade / 100.0, distance), rel=0.01)
    # standing at the start and the end, accelerating, cruising and braking between: every row once
    shares = [trip[f"{name}_share"] for name in ("accelerating", "decelerating", "cruising", "standing")]
    assert sum(shares) == pytest.approx(1.0) and min(shares) > 0.0
    assert trip["mean_acceleration_m_s2"] > 0.125 > -0.125 > trip["mean_deceleration_m_s2"]


def test_per_km_figures_follow_vecto_s_fuel(run):
    trip = run.trip
    assert trip["fuel_g"] == pytest.approx(run.result.accounts["fuel_g"])
    assert trip["fuel_g_per_km"] == pytest.approx(trip["fuel_g"] / trip["distance_km"])
    assert trip["fuel_l_per_100km"] == pytest.approx(trip["fuel_g_per_km"] / (10.0 * FUEL_DENSITY_KG_L))
    assert trip["co2_g_per_km"] == pytest.approx(trip["fuel_g_per_km"] * CO2_PER_FUEL)
    payload_t = run.truck.vehicle.payload_kg / 1000.0
    assert trip["fuel_g_per_tkm"] == pytest.approx(trip["fuel_g_per_km"] / payload_t)
    assert trip["average_speed_kmh"] == pytest.approx(trip["distance_km"] / trip["time_s"] * 3600.0)


def test_rows_in_chunks_give_the_summary_of_all_rows(run):
    whole = trip_summary(run.result, run.truck)
    assert whole == run.trip
    meter = TripMeter(run.result.names, run.truck)
    for first in range(0, run.result.data.shape[0], 777):
        meter.update(run.result.data[first:first + 777])
    chunked = meter.summary(run.result.accounts)
    for key, value in whole.items():
        if isinstance(value, dict):
            assert chunked[key] == pytest.approx(value), key
        else:
            assert chunked[key] == pytest.approx(value, rel=1e-12, abs=1e-12), key


def test_vsum_rows_append_below_one_header_and_a_foreign_file_is_refused(run, tmp_path):
    path = tmp_path / "runs.vsum"
    for status in ("Success", "Aborted: physics guard"):
        write_vsum(path, run.trip, job="v8", input_file="v8_420kw_40t", cycle="short.vdri", status=status)
    rows = list(csv.reader(path.open(encoding="utf-8")))
    assert rows[0] == [name for name, _ in VSUM_COLUMNS] and len(rows) == 3
    row = dict(zip(rows[0], rows[1], strict=True))
    assert float(row["FC-Map [g/km]"]) == pytest.approx(run.trip["fuel_g_per_km"], rel=1e-5)
    assert float(row["pStop [%]"]) == pytest.approx(100.0 * run.trip["standing_share"], rel=1e-5)
    assert rows[2][3] == "Aborted: physics guard"
    foreign = tmp_path / "vecto.vsum"
    foreign.write_text("Job [-],Cycle [-]\n1,LongHaul\n", encoding="utf-8")
    with pytest.raises(UserInputError, match="exists with other columns"):
        write_vsum(foreign, run.trip, job="v8", input_file="v8", cycle="c", status="Success")
    assert foreign.read_text(encoding="utf-8") == "Job [-],Cycle [-]\n1,LongHaul\n"


def test_a_run_without_distance_has_no_per_km_figures(tmp_path):
    cycle = tmp_path / "stand.vdri"
    cycle.write_text("<s>,<v>,<grad>,<stop>\n0,0,0,3\n1,0,0,0\n")
    run = run_drive_profile(cycle_profile(str(cycle)), duration_s=2.0)
    trip = run.trip
    assert trip["distance_km"] == 0.0 and trip["standing_share"] == 1.0
    assert np.isfinite(trip["fuel_g"]) and trip["fuel_g"] > 0.0  # idling burns fuel
    assert trip["fuel_g_per_h"] > 0.0 and trip["average_speed_kmh"] == 0.0
    for key in ("fuel_g_per_km", "fuel_l_per_100km", "fuel_g_per_tkm", "co2_g_per_km", "co2_g_per_tkm"):
        assert trip[key] is None, key  # JSON null, an empty .vsum cell
