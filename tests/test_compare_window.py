"""Compare windows: a stretch of a run rerun from its state at the window's start with its stamped commands,
as the run's own fixed step (the twin: the run itself, bit for bit) and as the variable-step reference;
through `hilbench compare RUN_ID --window A:B`, `hilbench rerun RUN_ID --reference` and the bad input of
both."""

from __future__ import annotations

import json

import numpy as np
import pytest

from server.cli import main
from server.service.registry import RunRegistry
from server.service.session import Session
from server.service.window import WindowComparison, plan_recorded_window, resolve_start
from server.sim.reference.plant import CLOSED_LOOP_RTOL, run_closed_reference
from server.sim.scenarios import profiles
from server.sim.scenarios.recording import read_recording
from server.viz import blueprint as bp
from tests.conftest import ready
from tests.test_rerun_stream import scalar_series

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def recorded(data_dir):
    """In the test session's registry: a run driven by hand (pedal at 1.0 s, an injector off at 1.5 s,
    a snapshot at 1.2 s) to 2.5 s, and the idle profile stepped to 1.5 s."""
    session = Session(data_dir)
    session.start()
    try:
        ready(session)
        manual = session.call("start", {"mode": "paused"})["run_id"]
        session.call("step", {"tasks": 100})
        session.call("controls", {"pedal": 0.35})
        session.call("step", {"tasks": 20})
        session.call("snapshot", {"label": "mid"})
        session.call("step", {"tasks": 30})
        session.call("fault_add", {"target": "cyl2", "kind": "injector_off"})
        session.call("step", {"tasks": 100})
        session.call("stop", {})
        profile = session.call("start", {"profile": "idle_injector_cutoff", "mode": "paused"})["run_id"]
        session.call("step", {"tasks": 150})
        session.call("stop", {})
    finally:
        session.shutdown()
    return {"manual": manual, "profile": profile}


def test_the_twin_of_a_window_is_the_run_bit_for_bit_with_its_commands(recorded, data_dir, tmp_path):
    registry = RunRegistry(data_dir)
    run_id = recorded["manual"]
    plan = plan_recorded_window(registry, run_id, 0.8, 2.5)
    assert [c["command"] for c in plan.commands] == ["controls", "fault_add"]
    window = WindowComparison(resolve_start(plan.start, tmp_path / "log"), tmp_path / "w", CLOSED_LOOP_RTOL,
                              plan.report_from_s)
    chunk = window.advance(plan.end_step, plan.commands)
    window.close()
    stored = read_recording(registry.get(run_id).recording)
    rows = (stored.time_s >= 0.8 - 1e-9) & (stored.time_s <= 2.5 + 1e-9)
    np.testing.assert_array_equal(chunk.twin[:, 0], stored.time_s[rows])
    for name, values in stored.signals.items():
        assert chunk.twin[:, chunk.names.index(name)].tobytes() == values[rows].tobytes(), name
    speed = chunk.names.index("engine_speed_rpm")
    assert np.max(np.abs(chunk.twin[:, speed] - chunk.reference[:, speed])) < 0.5
    width = chunk.names.index("cyl2_pulse_width_ms")
    late = chunk.reference[:, 0] > 1.55
    assert np.all(chunk.reference[late, width] == 0.0)  # the reference switched the injector off too


def test_compare_run_window_reports_the_errors_over_the_window(recorded, capsys):
    run_id = recorded["manual"]
    assert main(["compare", run_id, "--window", "1.0:2.5", "--json"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["run_id"] == run_id and figures["start_s"] == 1.0
    assert figures["end_s"] == pytest.approx(2.5)
    assert figures["from_s"] == pytest.approx(1.0) and figures["compensation"] is True
    errors = figures["errors"]
    assert {"engine_speed_rpm", "vehicle_speed_kmh", "charge_air_pressure_bar", "crank_angle_deg",
            "engine_torque_nm", "firing_tdc_s", "shift_start_s", "shift_end_s",
            "clutch_lock_s"} <= set(errors)
    assert 0.0 < errors["engine_speed_rpm"]["rms"] < errors["engine_speed_rpm"]["max"] < 0.5
    assert errors["firing_tdc_s"]["reference_count"] > 30 and errors["firing_tdc_s"]["max"] < 1e-4
    assert main(["compare", run_id]) == 0  # the last 20 s: here the whole run
    assert "error against the reference" in capsys.readouterr().out


def test_the_window_reference_from_a_runs_start_is_hilbench_reference(recorded, tmp_path):
    """With the window starting at the run's start the reference starts from the same state as `hilbench
    reference` does, so over the window they agree within the reference's own tolerance."""
    run_id = recorded["profile"]
    out = tmp_path / "window.rrd"
    assert main(["compare", run_id, "--window", "0:1.5", "--rrd", str(out)]) == 0
    series = scalar_series(out)
    full = run_closed_reference(profiles.load_drive_profile("idle_injector_cutoff"), duration_s=1.5).run
    times_ns = np.rint(full.column("time_s") * 1e9).astype(np.int64)
    for name in ("engine_speed_rpm", "charge_air_pressure_bar", "crank_angle_deg", "injection_quantity_mg"):
        t, values = series[f"/{bp.COMPARE_REFERENCE}/{name}"]
        np.testing.assert_array_equal(t, times_ns)
        np.testing.assert_allclose(values, full.column(name), rtol=10 * CLOSED_LOOP_RTOL, atol=1e-9)
    assert "/sim/engine_speed_rpm" in series and "/compare/error/engine_speed_rpm" in series


def test_rerun_writes_a_run_with_its_reference(recorded, tmp_path, capsys):
    out = tmp_path / "run.rrd"
    assert main(["rerun", recorded["manual"], "--reference", "--rrd", str(out)]) == 0
    assert "engine_speed_rpm" in capsys.readouterr().out
    series = scalar_series(out)
    sim_t, _ = series["/sim/engine_speed_rpm"]
    ref_t, _ = series["/reference/engine_speed_rpm"]
    np.testing.assert_array_equal(sim_t, ref_t)
    assert np.max(np.abs(series["/error/engine_speed_rpm"][1])) < 0.5
    only = tmp_path / "only.rrd"
    assert main(["rerun", recorded["profile"], "--rrd", str(only)]) == 0
    assert not any(e.startswith("/reference/") for e in scalar_series(only))


@pytest.mark.parametrize(("args", "expected"), [
    (["compare", "idle_injector_cutoff", "--window", "1:2"], "--window needs a run id"),
    (["compare", "r20990101-000000-abcdef"], "no run 'r20990101-000000-abcdef'"),
    (["compare", "RUN", "--window", "2:1"], "start_s must be within"),
    (["compare", "RUN", "--window", "0:99"], "end_s must be within [0, 2.5]"),
    (["compare", "RUN", "--window", "a:b"], "--window: must be A:B"),
    (["compare", "RUN", "--step", "1e-4"], "--truck, --step and --duration apply to a profile"),
    (["compare", "RUN", "--rrd", "x.txt"], "--rrd must name an .rrd file"),
    (["rerun", "nothing.mf4"], "no such file"),
    (["rerun", "nothing.mf4", "--reference"], "--reference needs a run id"),
    (["rerun", "RUN", "--rrd", "MISSING/x.rrd"], "--rrd: directory MISSING does not exist"),
])
def test_bad_input_is_one_line_naming_the_option(recorded, capsys, tmp_path, args, expected):
    missing = str(tmp_path / "missing")  # a folder nobody made, even for root (unlike /nonexistent)
    args = [recorded["manual"] if a == "RUN" else a.replace("MISSING", missing) for a in args]
    expected = expected.replace("MISSING", missing)
    try:
        status = main(args)
    except SystemExit as exc:  # argparse's own errors
        status = exc.code
    assert status == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], lines


def test_a_fixed_step_snapshot_goes_on_in_the_reference_and_the_logging_plant():
    """The plant snapshot conversions a window makes: mid-shift, the reference engages the gear at the
    kernel's shift end; the logging plant's torque integral counts from the snapshot's step."""
    from server.sim.plant.stepper import Plant
    from server.sim.reference.compare import EventLoggingPlant, logged_snapshot
    from server.sim.reference.plant import ReferencePlant, reference_snapshot
    from server.sim.trucks.presets import DEFAULT_TRUCK, load_truck

    truck = load_truck(DEFAULT_TRUCK)
    fixed = Plant(truck, step_s=5e-4)
    fixed.reset(vehicle_speed_kmh=20.0, gear=3, inputs={"injection_quantity_mg": 60.0})
    fixed.set_input("gear", 4)
    rows = np.zeros((2000, len(fixed.signal_names)))
    fixed.advance_rows(40, rows)
    snap = fixed.snapshot()
    fixed.advance_rows(2000, rows)
    gear = fixed.signal_names.index("gear")
    reference = ReferencePlant(truck, step_s=5e-4)
    reference.restore(reference_snapshot(snap, 5e-4))
    reference_rows = np.zeros_like(rows)
    reference.advance_rows(2000, reference_rows)
    engaged = np.flatnonzero(rows[:, gear] == 4)[0]
    assert engaged > 0 and np.flatnonzero(reference_rows[:, gear] == 4)[0] == engaged
    logging = EventLoggingPlant(truck, 5e-4, True, None)
    logging.restore(logged_snapshot(snap))
    logged = np.zeros_like(rows)
    logging.advance_rows(2000, logged)
    torque = logged[:, fixed.signal_names.index("engine_torque_nm")]
    assert logging.torque_integral_at(np.array([40 * 5e-4]))[0] == 0.0
    assert logging.torque_integral_at(np.array([(40 + 2000) * 5e-4]))[0] == pytest.approx(
        np.sum(torque) * 5e-4, rel=1e-12)
    np.testing.assert_array_equal(logged, rows)  # the logging plant is the fixed step itself
