"""`hilbench demo reset-integrator|latch`: the source's figures as JSON and tables, Rerun files, bad input."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from rerun.chunk import RrdReader

from server.cli import main

CONVENTIONAL = ("forward_euler", "backward_euler", "trapezoidal", "runge_kutta")


def run_json(capsys, *args: str) -> dict:
    assert main(["demo", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def failure_line(capsys, *args: str) -> str:
    """Run a bad command; it must exit 2 with exactly one line on stderr, which is returned."""
    try:
        status = main(["demo", *args])
    except SystemExit as exc:
        status = exc.code
    assert status == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert captured.out == ""
    return lines[0]


def test_reset_integrator_json_reproduces_the_source_example(capsys):
    result = run_json(capsys, "reset-integrator")
    assert result["theoretical"]["reset_times"] == pytest.approx(0.505 * np.arange(1, 20), abs=1e-12)
    assert set(result["methods"]) == {"compensated", *CONVENTIONAL}
    compensated = result["methods"]["compensated"]
    assert compensated["max_abs_error"] < 1e-9
    assert compensated["max_abs_error_first_period"] < 1e-9
    assert compensated["max_abs_error_last_period"] < 1e-9
    assert compensated["reset_times"] == pytest.approx(result["theoretical"]["reset_times"], abs=1e-9)
    assert abs(compensated["reset_time_error_last"]) < 1e-9
    # By hand: every conventional method integrates the constant exactly, reaches 0.505 at step 51
    # (0.51 s), resets to 0 on the grid and starts over: resets at 0.51 i, 5 ms late per cycle; the
    # 19th (last in 10 s) at 9.69 s against 9.595 s.
    for name in CONVENTIONAL:
        method = result["methods"][name]
        assert method["reset_times"] == pytest.approx(0.51 * np.arange(1, 20), abs=1e-9)
        assert method["reset_time_error_last"] == pytest.approx(0.095, abs=1e-9)
        assert method["reset_drift_per_cycle_s"] == pytest.approx(0.005, abs=1e-9)
        assert method["max_abs_error_first_period"] < 1e-9
        assert method["max_abs_error_last_period"] > 0.1
        assert method["max_abs_error"] > method["max_abs_error_first_period"]


def test_reset_integrator_walk_for_other_options_matches_the_hand_derivation(capsys):
    # input 2, threshold 0.3, step 0.007: 0.014 per step, ceil(0.3 / 0.014) = 22 steps = 0.154 s
    # against a period of 0.15 s: 4 ms per cycle; 64 resets in 10 s (64 * 0.154 = 9.856).
    result = run_json(capsys, "reset-integrator", "--input", "2", "--threshold", "0.3", "--step", "0.007")
    for name in CONVENTIONAL:
        method = result["methods"][name]
        assert method["reset_count"] == 64
        assert method["reset_drift_per_cycle_s"] == pytest.approx(0.004, abs=1e-9)
        assert method["reset_time_error_last"] == pytest.approx(64 * 0.004, abs=1e-9)
    assert result["methods"]["compensated"]["max_abs_error"] < 1e-9


def test_reset_integrator_with_threshold_on_the_grid_does_not_walk(capsys):
    result = run_json(capsys, "reset-integrator", "--threshold", "0.5", "--duration", "5")
    for method in result["methods"].values():
        assert method["max_abs_error"] < 1e-9
        assert method["reset_times"] == pytest.approx(0.5 * np.arange(1, 11), abs=1e-9)


def test_reset_integrator_table_lists_every_method(capsys):
    assert main(["demo", "reset-integrator"]) == 0
    out = capsys.readouterr().out
    assert "threshold 0.505" in out and "reset every 0.505 s" in out
    rows = {line.split()[0]: line.split() for line in out.splitlines() if line.split()}
    for name in ("compensated", *CONVENTIONAL):
        assert rows[name][1] == "19"
    assert rows["forward_euler"][2] == "9.690000"
    assert rows["compensated"][2] == "9.595000"


def test_latch_json_reproduces_the_source_example(capsys):
    result = run_json(capsys, "latch")
    assert result["theoretical"] == {"latch_time": 1.675, "value": 1.675}
    compensated = result["methods"]["compensated"]
    assert abs(compensated["latch_time"] - 1.675) < 1e-9
    assert abs(compensated["value"] - 1.675) < 1e-9
    conventional = result["methods"]["conventional"]
    assert conventional["latch_time"] == pytest.approx(1.68, abs=1e-12)
    assert conventional["value"] == pytest.approx(1.68, abs=1e-12)


def test_latch_with_other_slope_and_step(capsys):
    # Ramp 2.5 t reaches 1.0 at 0.4 s; step 0.03: next step 0.42 s, where the ramp is 1.05.
    result = run_json(capsys, "latch", "--slope", "2.5", "--level", "1", "--step", "0.03")
    assert abs(result["methods"]["compensated"]["value"] - 1.0) < 1e-9
    assert abs(result["methods"]["compensated"]["latch_time"] - 0.4) < 1e-9
    assert result["methods"]["conventional"]["latch_time"] == pytest.approx(0.42, abs=1e-12)
    assert result["methods"]["conventional"]["value"] == pytest.approx(1.05, abs=1e-12)


def test_latch_table(capsys):
    assert main(["demo", "latch"]) == 0
    out = capsys.readouterr().out
    rows = {line.split()[0]: line.split() for line in out.splitlines() if line.split()}
    assert rows["theoretical"][1:3] == ["1.675", "1.675"]
    assert [float(x) for x in rows["conventional"][1:3]] == pytest.approx([1.68, 1.68], abs=1e-9)


def test_reset_integrator_rrd_has_one_entity_per_method(tmp_path, capsys):
    path = tmp_path / "walk.rrd"
    run_json(capsys, "reset-integrator", "--duration", "2", "--rrd", str(path))
    entities = {chunk.entity_path for chunk in RrdReader(path).stream() if not chunk.is_static}
    expected = {f"/demo/reset_integrator/{name}" for name in ("theoretical", "compensated", *CONVENTIONAL)}
    assert expected <= entities
    rows = {}
    for chunk in RrdReader(path).stream():
        if not chunk.is_static and chunk.entity_path == "/demo/reset_integrator/forward_euler":
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    assert rows["/demo/reset_integrator/forward_euler"] == 201
    reader = RrdReader(path)
    names = []
    for chunk in reader.stream(store=reader.blueprints()[0]):
        batch = chunk.to_record_batch()
        if "ViewBlueprint:display_name" in batch.schema.names:
            names += [row[0] for row in batch.column("ViewBlueprint:display_name").to_pylist()]
    assert sorted(names) == ["demo/reset_integrator (beginning)", "demo/reset_integrator (end)"]


def test_latch_rrd(tmp_path, capsys):
    path = tmp_path / "latch.rrd"
    run_json(capsys, "latch", "--rrd", str(path))
    entities = {chunk.entity_path for chunk in RrdReader(path).stream() if not chunk.is_static}
    assert {"/demo/latch/ramp", "/demo/latch/compensated", "/demo/latch/conventional"} <= entities


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (("reset-integrator", "--step", "-1"), ["--step", "> 0", "-1"]),
        (("reset-integrator", "--threshold", "0"), ["--threshold", "> 0"]),
        (("reset-integrator", "--threshold", "nan"), ["--threshold", "finite"]),
        (("reset-integrator", "--input", "inf"), ["--input", "finite"]),
        (("reset-integrator", "--step", "20"), ["--step", "at most --duration (10 s)", "20"]),
        (("reset-integrator", "--step", "0.6"), ["--step", "reset period", "0.505"]),
        (("reset-integrator", "--step", "1e-9"), ["--duration/--step", "at most 2000000 steps"]),
        (("reset-integrator", "--frobnicate"), ["unrecognized arguments: --frobnicate"]),
        (("reset-integrator", "--rrd", "MISSING/x.rrd"), ["--rrd", "does not exist"]),
        (("latch", "--step", "1e-10", "--rrd", "x.rrd"), ["--step", ">= 1e-09 s with --rrd"]),
        (("latch", "--level", "0"), ["--level", "> 0"]),
        (("latch", "--slope", "-2"), ["--slope", "> 0"]),
        (("latch", "--step", "abc"), ["--step", "must be a number"]),
        (("latch", "--step", "1e-9"), ["--step", "at most 2000000 steps"]),
        (("walk",), ["invalid choice: 'walk'"]),
    ],
)
def test_bad_input_is_one_line_naming_the_option(capsys, tmp_path, args, expected):
    missing = str(tmp_path / "missing")  # a folder nobody made, even for root (unlike /nonexistent)
    line = failure_line(capsys, *(a.replace("MISSING", missing) for a in args))
    for fragment in expected:
        assert fragment in line


def test_bad_input_from_the_console_has_no_traceback():
    result = subprocess.run(
        [sys.executable, "-m", "server", "demo", "reset-integrator", "--threshold", "nan"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_demo_functions_are_deterministic():
    from server.demos.reset_integrator import run_reset_integrator_demo

    first = run_reset_integrator_demo(1.3, 0.4321, 0.0037, 3.0)
    second = run_reset_integrator_demo(1.3, 0.4321, 0.0037, 3.0)
    for name, run in first.methods.items():
        assert np.array_equal(run.output, second.methods[name].output)
    assert not math.isnan(first.summary()["methods"]["compensated"]["max_abs_error"])
