"""Driver profiles' `params:` (the tuning catalogue at time 0) and the recorded `limp_home` signal."""

import subprocess
import sys
from pathlib import Path

import pytest

from server.errors import UserInputError
from server.sim.scenarios.profiles import parse_drive_profile, run_drive_profile

FULL_POWER = {"cycle": [[0, 100], [200, 100]], "initial": {"vehicle_speed_kmh": 30, "gear": 8},
              "driver": {"follow_acceleration_limits": False, "start_max_pedal": 1.0}, "duration_s": 3}


def final(doc: dict) -> dict:
    profile = parse_drive_profile(doc, Path("test profile"))
    return run_drive_profile(profile, keep_rows=False).result.final_values()


def test_params_set_the_catalogue_at_time_zero_a_lighter_truck_gets_faster():
    light = final({**FULL_POWER, "params": {"payload_kg": 2000}})
    heavy = final(FULL_POWER)  # the preset's 25.4 t payload
    assert light["vehicle_speed_kmh"] > heavy["vehicle_speed_kmh"] + 0.5


@pytest.mark.parametrize(("params", "needle"), [
    ({"payload_kg": 1e6}, "params.payload_kg must be a number within [0, 40000] kg"),
    ({"boost_bar": 2}, "params: unknown key 'boost_bar'"),
])
def test_a_bad_parameter_names_the_file_and_key(params, needle):
    with pytest.raises(UserInputError, match="test profile") as info:
        parse_drive_profile({**FULL_POWER, "params": params}, Path("test profile"))
    assert needle in str(info.value)


def test_hilbench_run_refuses_a_bad_parameter_in_one_line(tmp_path):
    profile = tmp_path / "p.yaml"
    profile.write_text("duration_s: 1\nparams: {idle_speed_rpm: 5000}\n")
    result = subprocess.run([sys.executable, "-m", "server", "run", str(profile)], capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert str(profile) in result.stderr and "params.idle_speed_rpm" in result.stderr


def test_limp_home_is_recorded_from_the_task_that_confirms_a_pedal_dtc():
    doc = {"initial": {"gear": 0}, "duration_s": 2,
           "faults": [{"target": "pedal", "kind": "short_to_ground", "start_s": 1.0}]}
    run = run_drive_profile(parse_drive_profile(doc, Path("test profile")))
    names, data = run.result.names, run.result.data
    time_s, limp = data[:, names.index("time_s")], data[:, names.index("limp_home")]
    confirmed = run.result.dtcs[0].set_time_s
    assert run.result.dtcs[0].code == "P2122" and 1.0 < confirmed <= 1.06
    assert not limp[time_s < confirmed - 1e-9].any() and limp[time_s >= confirmed - 1e-9].all()
