"""`hilbench run` closed loop: profiles and --truck/--cycle through the ECU, recordings, JSON, exit codes."""

import json
import subprocess
import sys

import pytest

from server.sim.scenarios.profiles import RECORDED_SIGNALS
from server.sim.scenarios.recording import read_recording


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "server", "run", *args], capture_output=True, text=True,
                          timeout=300)


def one_line_error(result, *needles: str) -> None:
    assert result.returncode == 2, result.stdout + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


def test_json_summary_has_wall_time_rtf_final_values_and_each_expectation():
    result = run_cli("idle_injector_cutoff", "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["simulated_time_s"] == pytest.approx(10.0)
    assert summary["real_time_factor"] > 1.0 and summary["wall_time_s"] > 0.0
    assert summary["final"]["injectors_active"] == 7
    assert len(summary["expectations"]) == 5 and all(e["passed"] for e in summary["expectations"])
    assert summary["dtcs"][0]["code"] == "P0204"


@pytest.mark.parametrize("extension", [".csv", ".mf4"])
def test_recording_carries_every_signal_of_the_issue_and_the_fault_and_dtc(tmp_path, extension):
    out = tmp_path / f"idle{extension}"
    result = run_cli("idle_injector_cutoff", "--duration", "4", "--out", str(out))
    assert result.returncode == 1  # cut short, the recovery expectations fail
    recording = read_recording(out)
    names = set(recording.signals)
    assert set(RECORDED_SIGNALS) - {"time_s"} <= names
    assert {f"cyl{i}_torque_nm" for i in range(1, 9)} <= names
    assert {f"cyl{i}_pulse_width_ms" for i in range(1, 9)} <= names
    assert recording.time_s[-1] == pytest.approx(4.0)
    kinds = {(e.kind, e.name) for e in recording.events}
    assert any("cyl4" in name for _, name in kinds) and len(recording.events) == 2


def test_failed_expectation_exits_1_and_says_which(tmp_path):
    profile = tmp_path / "strict.yaml"
    profile.write_text("duration_s: 1\nexpectations:\n"
                       "  - {signal: engine_speed_rpm, window_s: [0.5, 1], min: 900}\n")
    result = run_cli(str(profile))
    assert result.returncode == 1
    assert "FAIL all(engine_speed_rpm, 0.5..1 s)" in result.stdout


def test_truck_and_cycle_alone_follow_the_cycle_to_its_end(tmp_path):
    cycle = tmp_path / "short.csv"
    cycle.write_text("time_s,speed_kmh\n0,0\n2,0\n12,20\n20,20\n")
    result = run_cli("--truck", "v8_420kw_40t", "--cycle", str(cycle), "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    # the cycle covers 72 m in 20 s; the run ends at its end, the truck following it at about 20 km/h
    assert summary["final"]["distance_m"] > 55.0 and summary["final"]["vehicle_speed_kmh"] > 15.0
    assert 20.0 <= summary["simulated_time_s"] < 20.1


def test_profile_errors_name_the_file_and_key(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("duration_s: 5\ncycle: [[0, 10], [10, 10]]\ndriver: {pace: 3}\n")
    one_line_error(run_cli(str(bad)), "bad.yaml", "driver", "'pace'")
    bad.write_text("duration_s: 5\ncycle: missing.vdri\n")
    one_line_error(run_cli(str(bad)), "bad.yaml", "cycle", "missing.vdri", "does not exist")
    bad.write_text("duration_s: 5\nexpectations:\n"
                   "  - {signal: engine_speed_rpm, window_s: [0, 1], min: fast}\n")
    one_line_error(run_cli(str(bad)), "bad.yaml", "expectations[0].min", "expected a number")
    bad.write_text("duration_s: 5\nfaults:\n  - {target: cyl9, kind: injector_off, start_s: 1}\n")
    one_line_error(run_cli(str(bad)), "cylinder must be within [1, 8]")


def test_run_without_profile_or_cycle_says_what_it_needs():
    one_line_error(run_cli("--truck", "v8_420kw_40t"), "PROFILE", "--cycle")
