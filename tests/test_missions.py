"""`hilbench run` with VECTO's trucks: the mission and loading from the segment table, a cycle's start at
speed, the trip summary in --json and --vsum, bad names refused, and a run that leaves physics failing."""

import csv
import json
import subprocess
import sys

import pytest
from test_run_closed import one_line_error

from server.sim.scenarios.profiles import cycle_profile, run_drive_profile
from server.sim.trucks.presets import load_truck

JOB = "40t_Long_Haul_Truck.vecto"


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "server", *args], capture_output=True, text=True,
                          timeout=300)


@pytest.mark.parametrize(("verb", "option", "allowed"), [
    ("run", "--mission", "'LongHaul', 'RegionalDelivery', 'UrbanDelivery'"),
    ("run", "--loading", "'empty', 'reference', 'full'"),
    ("truck", "--loading", "'empty', 'reference', 'full'"),  # truck show --mission: VECTO's spellings too
])
def test_an_unknown_mission_or_loading_is_one_line_naming_the_allowed_values(vecto, verb, option, allowed):
    job = str(vecto / "truck_40t_declaration" / JOB)
    command = ["run", "--truck", job, "--cycle", "x.vdri"] if verb == "run" else ["truck", "show", job]
    one_line_error(run_cli(*command, option, "Heavy"), option, "invalid choice: 'Heavy'", allowed)


def test_the_mission_comes_from_the_cycle_s_name_with_its_payload_and_the_trip_is_summed(vecto, tmp_path):
    job = str(vecto / "truck_40t_declaration" / JOB)
    cycle = str(vecto / "cycles_mission" / "RegionalDelivery.vdri")
    vsum = tmp_path / "runs.vsum"
    result = run_cli("run", "--truck", job, "--cycle", cycle, "--duration", "5", "--json",
                     "--vsum", str(vsum))
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    mission = summary["mission"]
    assert (mission["name"], mission["loading"], mission["chosen_by"]) == ("Regional delivery", "reference",
                                                                           "the cycle's name")
    assert mission["payload_kg"] == 12900.0  # not the Long haul payload the job's first mission has
    trip = summary["trip"]
    assert trip["time_s"] == pytest.approx(5.0) and trip["fuel_g"] > 0.0 and trip["loading_kg"] == 12900.0
    assert set(trip["energy_kwh"]) >= {"air", "rolling", "grade", "acceleration", "brakes", "transmission",
                                       "retarder", "auxiliaries", "engine_positive", "residual"}
    rows = list(csv.reader(vsum.open(encoding="utf-8")))
    assert len(rows) == 2 and rows[1][rows[0].index("Loading [kg]")] == "12900"
    full = run_cli("run", "--truck", job, "--cycle", cycle, "--duration", "0.1", "--json", "--mission",
                   "LongHaul", "--loading", "full", "--vsum", str(vsum))
    assert full.returncode == 0, full.stderr
    given = json.loads(full.stdout)["mission"]
    assert (given["name"], given["chosen_by"], given["total_mass_kg"]) == ("Long haul", "given", 40000.0)
    assert len(list(csv.reader(vsum.open(encoding="utf-8")))) == 3  # appended below the same header


def test_an_engineering_job_takes_no_mission(vecto):
    job = str(vecto / "truck_40t_engineering" / JOB)
    cycle = str(vecto / "cycles_mission" / "LongHaul.vdri")
    one_line_error(run_cli("run", "--truck", job, "--cycle", cycle, "--loading", "empty"),
                   "--mission and --loading apply to a declaration-mode VECTO job")


def test_a_cycle_starting_at_speed_starts_rolling_in_a_suitable_gear_or_at_rest_with_from_rest(vecto):
    truck = load_truck(vecto / "truck_40t_engineering" / JOB)
    profile = cycle_profile(str(vecto / "cycles_driver_strategy" / "Cycle_Drive_80_level.vdri"))
    rolling = run_drive_profile(profile, truck=truck, duration_s=3.0)
    assert rolling.start["vehicle_speed_kmh"] == 80.0 and rolling.start["gear"] == len(truck.gearbox.gears)
    speed = rolling.result.column("vehicle_speed_kmh")
    assert speed.min() > 78.0 and rolling.result.column("gear")[-1] == len(truck.gearbox.gears)
    at_rest = run_drive_profile(profile, truck=truck, duration_s=3.0, from_rest=True)
    assert at_rest.start == {"vehicle_speed_kmh": 0.0, "gear": 0}


def test_a_truck_its_brake_cannot_hold_rolls_back_and_the_run_fails_with_exit_1(tmp_path):
    # 100 %: the service brake's 0.6 g holds no truck on a 45 degree slope
    cycle = tmp_path / "cliff.vdri"
    cycle.write_text("<s>,<v>,<grad>,<stop>\n0,0,100,2\n1,20,100,0\n300,20,100,0\n")
    result = run_cli("run", "--truck", "v8_420kw_40t", "--cycle", str(cycle))
    assert result.returncode == 1, result.stdout + result.stderr
    fail = [line for line in result.stdout.splitlines() if line.startswith("FAIL physics guard: t = ")]
    assert len(fail) == 1 and "moved backward faster than 3 km/h for more than 5 s" in fail[0], result.stdout
    simulated_s = float(result.stdout.split(" s simulated")[0])
    assert 5.0 < simulated_s < 10.0  # the guard ends the run, not the cycle's end
