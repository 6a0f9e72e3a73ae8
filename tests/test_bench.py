"""`hilbench bench`: the JSON contract on a short run, the source's Table 1 read from its text, bad input."""

import contextlib
import io
import json

import pytest

from server.cli import main
from server.commands.bench import format_tables
from server.errors import UserInputError
from server.sim.reference import bench


@pytest.fixture(scope="module")
def short_bench():
    """`hilbench bench --json` on 0.3 s of the scenario, sweep 50, 500 and 1000 us: every configuration in
    its own process (about 30 s with the kernels in numba's cache)."""
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        assert main(["bench", "--json", "--duration", "0.3", "--steps-us", "1000,50,500"]) == 0
    return json.loads(stdout.getvalue())


@pytest.mark.slow
def test_bench_json_has_the_issues_shape(short_bench):
    summary = short_bench
    assert summary["scenario"] == "full_power_acceleration_40t"
    assert summary["step_us"] == 500
    assert summary["sim_time_s"] == pytest.approx(0.3)
    assert summary["compile_time_s"] > 0.0
    rows = summary["rows"]
    assert [r["configuration"] for r in rows] == [
        "reference_variable_step", "fixed_step_uncompensated", "fixed_step_compensated"]
    for row in rows:
        assert {"wall_time_s", "speed_gain", "realtime_factor", "peak_memory_mb", "errors"} <= set(row)
        assert row["success"] and row["wall_time_s"] > 0.0
        assert row["realtime_factor"] == pytest.approx(0.3 / row["wall_time_s"])
        assert row["speed_gain"] == pytest.approx(rows[0]["wall_time_s"] / row["wall_time_s"])
        assert 50.0 < row["peak_memory_mb"] < 2000.0
    for row in rows[1:]:
        assert set(row["errors"]) >= {"engine_speed_rpm", "vehicle_speed_kmh", "engine_torque_nm",
                                      "charge_air_pressure_bar", "crank_angle_deg", "firing_tdc_s"}
        assert all({"rms", "max"} <= set(e) for e in row["errors"].values())
    good, bad = rows[2]["errors"], rows[1]["errors"]
    assert good["engine_speed_rpm"]["rms"] * 5.0 < bad["engine_speed_rpm"]["rms"]
    assert [entry["step_us"] for entry in summary["step_sweep"]] == [50, 500, 1000]
    for entry in summary["step_sweep"]:
        for method in ("compensated", "uncompensated"):
            assert entry[method]["wall_time_s"] > 0.0
            assert {"rms", "max"} <= set(entry[method]["engine_speed_rpm"])
    # the 500 us entry of the sweep is the measured 500 us rows
    assert summary["step_sweep"][1]["compensated"]["engine_speed_rpm"] == good["engine_speed_rpm"]
    # without compensation a coarser step is less accurate; with it both stay at the reference's own floor
    # over the idle start (the reference at 500 us and at 50 us rows differ by some 1e-4 rpm)
    fine, coarse = summary["step_sweep"][1:]
    speed = "engine_speed_rpm"
    assert coarse["uncompensated"][speed]["rms"] > fine["uncompensated"][speed]["rms"]
    for entry in (fine, coarse):
        assert entry["compensated"][speed]["rms"] < 1e-3


@pytest.mark.slow
def test_the_readable_table_puts_the_sources_table_1_beside_ours(short_bench):
    source = bench.source_table_1()
    if source is None:
        pytest.skip(f"the first source's text is not in {bench.seeds_dir()}")
    text = format_tables(short_bench, source)
    for label in ("reference_variable_step", "fixed_step_compensated", "Reference Offline: Simulink",
                  "Fixed-Step RT-Events: RT-LAB 1 CPU (Pentium III)", "22.47", "step sweep"):
        assert label in text


def test_the_sources_table_1_is_read_from_its_text():
    source = bench.source_table_1()
    if source is None:
        pytest.skip(f"the first source's text is not in {bench.seeds_dir()}")
    assert source[0][0] == "Model and Configuration"
    by_name = {row[0]: row[1:] for row in source[1:]}
    assert by_name["Reference Offline: Simulink"][1] == "2000"
    assert by_name["Fixed-Step RT-Events: RT-LAB 1 CPU (Pentium III)"] == ["445", "89", "22.47"]
    assert len(source) == 6


def test_without_the_source_the_table_says_where_it_looked(tmp_path, monkeypatch):
    monkeypatch.setenv("HILBENCH_SEEDS_DIR", str(tmp_path))
    assert bench.source_table_1() is None


def test_bad_arguments_of_the_bench_functions():
    with pytest.raises(UserInputError, match=r"duration must be within \(0, 3600\] s, got 0"):
        bench.run_bench(0.0)
    with pytest.raises(UserInputError, match=r"--steps-us entries must be integers within \[5, 2000\] that "
                                             r"divide the 10000 us ECU period, got 300"):
        bench.check_steps_us([500, 300])
    with pytest.raises(UserInputError, match="--steps-us needs at least one step"):
        bench.check_steps_us([])
    with pytest.raises(UserInputError, match="profile 'no_such_profile' not found"):
        bench.run_bench(1.0, (500,), profile_name="no_such_profile")


@pytest.mark.parametrize(("argv", "message"), [
    (["--steps-us", "50,abc"], "--steps-us: must be whole microseconds, comma-separated, got '50,abc'"),
    (["--steps-us", "3000"], "--steps-us entries must be integers within [5, 2000]"),
    (["--steps-us", "7"], "that divide the 10000 us ECU period, got 7"),
    (["--duration", "0"], "--duration: must be a finite number within (0, 3600], got 0"),
    (["--duration", "5000"], "--duration: must be a finite number within (0, 3600], got 5000"),
])
def test_cli_bench_bad_input_is_one_line_and_status_2(capsys, argv, message):
    try:
        status = main(["bench", "--json", *argv])
    except SystemExit as stop:
        status = stop.code
    assert status == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert message in err and "\n" not in err
    assert captured.out == ""
