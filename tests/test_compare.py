"""Error metrics against the reference, the compare run of a profile, and `hilbench compare`."""

import json
import math

import numpy as np
import pytest

from server.cli import main
from server.errors import UserInputError
from server.sim import error_metrics
from server.sim.plant import kernel as md
from server.sim.plant.stepper import Plant, run_schedule
from server.sim.reference import compare
from server.sim.scenarios import profiles
from server.sim.trucks.presets import DEFAULT_TRUCK, load_truck


@pytest.fixture(scope="module")
def truck():
    return load_truck(DEFAULT_TRUCK)


def test_phase_error_wraps_at_the_720_degree_cycle():
    errors = error_metrics.phase_error_deg(np.array([719.0, 1.0, 100.0, 0.0]),
                                           np.array([1.0, 719.0, 90.0, 360.0]))
    assert errors.tolist() == [-2.0, 2.0, 10.0, -360.0]


def test_rms_and_max_of_the_errors():
    assert error_metrics.rms_max(np.array([3.0, -4.0])) == {"rms": math.sqrt(12.5), "max": 4.0}
    assert error_metrics.rms_max(np.zeros(0)) == {"rms": 0.0, "max": 0.0}


def test_cycle_mean_torque_from_a_torque_integral():
    time_s = np.linspace(0.0, 1.0, 11)
    integral = 100.0 * time_s + 50.0 * time_s**2  # torque 100 + 100 t
    starts = np.array([0.0, 0.5, 1.0])
    means = compare.cycle_mean_torques_nm(starts, time_s, integral)
    assert means == pytest.approx([125.0, 175.0])


def test_each_reference_event_is_paired_with_the_nearest_run_event_and_counted():
    errors = compare.event_time_errors(np.array([1.0, 2.0, 3.0]), np.array([1.1, 1.9]))
    assert errors["max"] == pytest.approx(1.1)  # the third event is missing: 1.9 is its nearest
    assert errors["rms"] == pytest.approx(math.sqrt((0.01 + 0.01 + 1.21) / 3))
    assert (errors["count"], errors["reference_count"]) == (2, 3)
    # an extra run event (one more lock of a chattering clutch) costs nothing and shifts no pairing
    chatter = compare.event_time_errors(np.array([1.0, 2.0, 3.0]), np.array([1.0, 1.004, 2.001, 3.0]))
    assert chatter["max"] == pytest.approx(0.001) and chatter["count"] == 4


def test_firing_tdcs_are_paired_per_cylinder():
    reference = np.array([[0.01, 1], [0.02, 2], [0.03, 1]])
    run = np.array([[0.02, 2], [0.011, 1], [0.031, 1]])
    errors = compare.firing_tdc_errors(reference, run)
    assert errors["max"] == pytest.approx(0.001)
    assert errors["count"] == 3


def test_grids_that_do_not_line_up_are_refused():
    with pytest.raises(UserInputError, match="multiple of the run's step"):
        compare.aligned_rows(np.array([0.0, 0.0007]), np.arange(10) * 5e-4, 5e-4)
    rows = compare.aligned_rows(np.array([0.0, 1e-3, 2e-3]), np.arange(10) * 5e-4, 5e-4)
    assert rows.tolist() == [0, 2, 4]


def test_the_logging_plant_keeps_every_firing_tdc_and_records_like_the_plain_one(truck):
    profile = profiles.load_profile("open_loop_idle_cylinder_cut")
    logging = compare.fixed_step_plant(truck, 5e-4, True, list(profile.road))
    profiles.apply_initial(profile, logging)
    plain = Plant(truck, step_s=5e-4, road=list(profile.road))
    profiles.apply_initial(profile, plain)
    fixed = compare.run_fixed_step(logging, list(profile.schedule), 3.0)
    expected = run_schedule(plain, list(profile.schedule), 3.0, 1)
    assert fixed.run.data.tobytes() == expected.data.tobytes()
    assert fixed.events.firing_tdc.shape[0] == expected.crank_events == logging.modes[md.M_CRANK_EVENTS]
    # about 600 rpm: 8 firing TDCs per 0.2 s cycle, in firing order, times strictly increasing
    assert 100 <= fixed.events.firing_tdc.shape[0] <= 125
    assert np.all(np.diff(fixed.events.firing_tdc[:, 0]) > 0.0)
    # the torque integral is what the kernel applied: its slope is each row's torque
    slopes = np.diff(fixed.torque_integral_nm_s) / 5e-4
    assert slopes == pytest.approx(fixed.run.column("engine_torque_nm")[1:])


def test_the_logging_plant_runs_below_the_bench_floor_and_refuses_below_its_own(truck):
    plant = compare.fixed_step_plant(truck, 1e-5, True)
    assert plant.step_s == 1e-5
    with pytest.raises(UserInputError, match=r"step must be within \[1e-06, 0.002\] s, got 1e-07"):
        compare.fixed_step_plant(truck, 1e-7, True)
    with pytest.raises(UserInputError, match="needs a plant from fixed_step_plant"):
        compare.run_fixed_step(Plant(truck), [], 1.0)


@pytest.fixture(scope="module")
def full_load_comparison(truck):
    """The first 2.5 s of the full-load profile at 500 us: clutch breakaway and lock, a shift start."""
    profile = profiles.load_profile("open_loop_full_load")
    return compare.compare_profile(profile, truck, 500e-6, 2.5)


def test_compare_meets_the_accuracy_targets_at_500_us(full_load_comparison):
    rows = {row["configuration"]: row for row in full_load_comparison["rows"]}
    assert list(rows) == ["reference_variable_step", "fixed_step_compensated", "fixed_step_uncompensated"]
    assert all(row["success"] for row in rows.values())
    good = rows["fixed_step_compensated"]["errors"]
    bad = rows["fixed_step_uncompensated"]["errors"]
    assert good["engine_speed_rpm"]["rms"] <= 1.0
    assert good["engine_speed_rpm"]["rms"] * 5.0 <= bad["engine_speed_rpm"]["rms"]
    assert good["vehicle_speed_kmh"]["max"] < 0.1
    # compensation also puts the crank angle, the cycle torque and the firing TDCs closer
    for key in ("crank_angle_deg", "engine_torque_nm", "firing_tdc_s"):
        assert good[key]["rms"] * 5.0 <= bad[key]["rms"], key
    assert good["firing_tdc_s"]["count"] == good["firing_tdc_s"]["reference_count"] > 200
    assert good["shift_start_s"] == {"rms": 0.0, "max": 0.0, "count": 1, "reference_count": 1}
    assert good["clutch_lock_s"]["reference_count"] == 1
    assert good["clutch_lock_s"]["max"] <= 500e-6  # read from the recording: one step resolution


def test_compare_reports_times_and_speed(full_load_comparison):
    summary = full_load_comparison
    assert summary["sim_time_s"] == pytest.approx(2.5)
    assert summary["compile_s"] >= 0.0
    ref, good, bad = summary["rows"]
    assert ref["speed_gain"] == 1.0 and ref["rhs_calls"] > 1000 and ref["segments"] > 200
    for row in summary["rows"]:
        assert row["realtime_factor"] == pytest.approx(2.5 / row["wall_time_s"])
    assert good["speed_gain"] == pytest.approx(ref["wall_time_s"] / good["wall_time_s"])
    assert good["speed_gain"] > 10.0


def test_cli_compare_json(capsys):
    assert main(["compare", "open_loop_idle_cylinder_cut", "--duration", "0.3", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["step_s"] == 500e-6
    assert [r["configuration"] for r in summary["rows"]] == [
        "reference_variable_step", "fixed_step_compensated", "fixed_step_uncompensated"]
    assert set(summary["rows"][1]["errors"]) == {
        "engine_speed_rpm", "vehicle_speed_kmh", "charge_air_pressure_bar", "crank_angle_deg",
        "engine_torque_nm", "firing_tdc_s", "shift_start_s", "shift_end_s", "clutch_lock_s"}


def test_cli_compare_table(capsys):
    assert main(["compare", "open_loop_idle_cylinder_cut", "--duration", "0.3", "--step", "1e-3"]) == 0
    out = capsys.readouterr().out
    assert "at step 1000 us" in out
    for label in ("reference (DOP853, rtol 1e-09)", "fixed_step_compensated", "fixed_step_uncompensated",
                  "engine_speed_rpm", "crank_angle_deg (phase)", "engine_torque_nm (cycle mean)",
                  "firing TDC time, s"):
        assert label in out


@pytest.mark.parametrize(("argv", "message"), [
    (["--step", "1e-5"], "--step: must be a finite number within [5e-05, 0.002], got 1e-5"),
    (["--rtol", "1e-3"], "--rtol: must be a finite number within [1e-13, 1e-06], got 1e-3"),
    (["--duration", "0"], "--duration: must be a finite number within (0, 36000], got 0"),
])
def test_cli_compare_bad_options_are_one_line_and_status_2(capsys, argv, message):
    with pytest.raises(SystemExit) as stop:
        main(["compare", "open_loop_idle_cylinder_cut", *argv])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err


def test_cli_compare_unknown_profile(capsys):
    assert main(["compare", "no_such_profile"]) == 2
    err = capsys.readouterr().err
    assert "profile 'no_such_profile' not found" in err and err.count("\n") == 1
