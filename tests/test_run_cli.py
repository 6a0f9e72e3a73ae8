"""`hilbench run`: CSV and JSON outputs, options, and profile errors that name the file and key."""

import csv
import json
import subprocess
import sys

import pytest


def run_cli(*args: str, cwd=None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "server", "run", *args], capture_output=True, text=True,
                          timeout=300, cwd=cwd)


def test_json_summary_reports_times_steps_and_final_values():
    result = run_cli("open_loop_full_load", "--duration", "2", "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["steps"] == 4000
    assert summary["simulated_time_s"] == pytest.approx(2.0)
    assert summary["wall_time_s"] > 0.0
    assert summary["real_time_factor"] == pytest.approx(2.0 / summary["wall_time_s"])
    final = summary["final"]
    assert final["time_s"] == pytest.approx(2.0)
    assert final["vehicle_speed_kmh"] > 20.0  # it accelerated
    assert summary["compensation"] is True


def test_csv_has_time_first_and_the_design_signal_names(tmp_path):
    out = tmp_path / "run.csv"
    result = run_cli("open_loop_idle_cylinder_cut", "--duration", "0.5", "--decimate", "10",
                     "--out", str(out))
    assert result.returncode == 0, result.stderr
    with out.open() as handle:
        rows = list(csv.reader(handle))
    header = rows[0]
    assert header[0] == "time_s"
    for name in ("engine_speed_rpm", "engine_torque_nm", "crank_angle_deg", "vehicle_speed_kmh", "distance_m",
                 "road_gradient_pct", "gear", "clutch", "driveshaft_torque_nm", "fuel_rate_gph",
                 "cyl1_torque_nm", "cyl8_torque_nm"):
        assert name in header
    assert len(rows) == 1 + 1 + 100  # header, the start, one row per 10 steps of 0.5 s
    assert float(rows[-1][0]) == pytest.approx(0.5)


def test_no_compensation_changes_the_result():
    compensated = json.loads(run_cli("open_loop_full_load", "--duration", "3", "--json",
                                     "--step", "0.002").stdout)
    conventional = json.loads(run_cli("open_loop_full_load", "--duration", "3", "--json", "--step", "0.002",
                                      "--no-compensation").stdout)
    assert conventional["compensation"] is False
    assert compensated["final"]["distance_m"] != conventional["final"]["distance_m"]


def _one_line_error(result, *needles):
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    for needle in needles:
        assert needle in lines[0]


def test_step_out_of_range_is_one_line_naming_the_option():
    _one_line_error(run_cli("open_loop_full_load", "--step", "0.01"), "--step", "[5e-05, 0.002]")


def test_unknown_profile_lists_the_available_ones():
    _one_line_error(run_cli("no_such_profile"), "no_such_profile", "open_loop_full_load")


def test_profile_unknown_key_names_file_and_key(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("duration_s: 1\nspeed_limit: 80\n")
    _one_line_error(run_cli(str(bad)), "bad.yaml", "'speed_limit'")


def test_profile_bad_value_names_file_entry_key_and_range(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("duration_s: 1\nschedule:\n  - {time_s: 0, clutch: 3}\n")
    _one_line_error(run_cli(str(bad)), "bad.yaml", "schedule[0].clutch", "[0, 1]", "got 3")


def test_profile_gear_beyond_the_gearbox_is_refused(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("duration_s: 1\nschedule:\n  - {time_s: 0.5, gear: 17}\n")
    _one_line_error(run_cli(str(bad)), "schedule[0].gear", "[0, 16]")


def test_profile_without_duration_says_what_is_missing(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("schedule: []\n")
    _one_line_error(run_cli(str(bad)), "bad.yaml", "duration_s is missing")


def test_out_must_be_a_csv_or_mf4_path(tmp_path):
    _one_line_error(run_cli("open_loop_full_load", "--out", str(tmp_path / "x.txt")), "--out", ".csv or .mf4")


@pytest.mark.parametrize(
    "name",
    ["open_loop_full_load", "open_loop_idle_cylinder_cut", "open_loop_coast_to_stop",
     "open_loop_cruise_hills"],
)
def test_every_open_loop_profile_loads_and_runs(name):
    from server.sim.plant.stepper import Plant, run_schedule
    from server.sim.scenarios import profiles
    from server.sim.trucks.presets import load_truck

    profile = profiles.load_profile(name)
    plant = Plant(load_truck(profile.truck), road=list(profile.road))
    profiles.check_schedule(profile, plant)
    profiles.apply_initial(profile, plant)
    result = run_schedule(plant, list(profile.schedule), min(profile.duration_s, 1.0), decimation=100)
    assert result.success
    assert result.steps == round(min(profile.duration_s, 1.0) / plant.step_s)
