"""The variable-step reference: exact events, energy balance, its own accuracy, the fixed step's
convergence to it, compiled twins, bad input and `hilbench reference`."""

import csv
import json
import math

import numpy as np
import pytest

from server.cli import main
from server.errors import UserInputError
from server.sim import error_metrics
from server.sim.plant import kernel as md
from server.sim.plant.engine import mean_crank_torque_nm
from server.sim.plant.stepper import Plant, ScheduleEntry, run_schedule
from server.sim.reference import compare
from server.sim.reference import integrator as rf
from server.sim.scenarios import profiles
from server.sim.trucks.presets import DEFAULT_TRUCK, load_truck

FOUR_PI = 4.0 * math.pi


@pytest.fixture(scope="module")
def truck():
    return load_truck(DEFAULT_TRUCK)


def _plant(truck, name, step_s=500e-6):
    profile = profiles.load_profile(name)
    plant = Plant(truck, step_s=step_s, road=list(profile.road))
    profiles.apply_initial(profile, plant)
    return profile, plant


def _reference(truck, name, duration_s, rtol=rf.DEFAULT_RTOL, step_s=500e-6):
    profile, plant = _plant(truck, name, step_s)
    return rf.run_reference(plant, list(profile.schedule), duration_s, 1, rtol), plant


def _fixed(truck, name, step_s, duration_s, compensate=True):
    profile = profiles.load_profile(name)
    plant = compare.fixed_step_plant(truck, step_s, compensate, list(profile.road))
    profiles.apply_initial(profile, plant)
    return compare.run_fixed_step(plant, list(profile.schedule), duration_s)


def test_at_a_held_speed_firing_tdcs_and_cycle_starts_are_where_the_crank_angle_says(truck):
    rpm = 1234.5
    omega = rpm * math.pi / 30.0
    plant = Plant(truck, step_s=1e-3)
    plant.reset(engine_speed_rpm=rpm, inputs={"engine_speed_hold_rpm": rpm, "injection_quantity_mg": 40.0})
    result = rf.run_reference(plant, [], 0.5)
    firing_angle = (plant.tables.cylinder_offset_rad + 2.0 * math.pi) % FOUR_PI
    for time_s, cylinder in result.events.firing_tdc:
        angle = omega * time_s
        offset = (angle - firing_angle[int(cylinder) - 1] + 2.0 * math.pi) % FOUR_PI - 2.0 * math.pi
        assert offset == pytest.approx(0.0, abs=1e-7)
    period_s = FOUR_PI / omega
    assert result.events.firing_tdc.shape[0] == int(0.5 / (period_s / 8))
    cycles = np.arange(1, result.cycle_start_s.size + 1)
    assert result.cycle_start_s == pytest.approx(period_s * cycles, abs=1e-9)
    angle = result.run.column("crank_angle_deg")
    expected = np.degrees((omega * result.run.column("time_s")) % FOUR_PI)
    assert error_metrics.phase_error_deg(angle, expected) == pytest.approx(0.0, abs=1e-6)
    # a cycle's mean torque at a held speed: the map value (indicated torque of 40 mg less friction)
    means = np.diff(result.cycle_torque_integral_nm_s) / np.diff(result.cycle_start_s)
    assert means == pytest.approx(mean_crank_torque_nm(truck.engine, np.full(8, 40.0), rpm), rel=1e-3)


def test_rows_have_the_names_and_grid_of_the_fixed_step_run(truck):
    result, _ = _reference(truck, "open_loop_idle_cylinder_cut", 0.25)
    fixed = _fixed(truck, "open_loop_idle_cylinder_cut", 500e-6, 0.25)
    assert result.run.names == fixed.run.names
    assert result.run.data.shape == fixed.run.data.shape
    assert result.run.column("time_s").tobytes() == fixed.run.column("time_s").tobytes()
    assert result.run.success and result.run.message == "ok"
    assert result.run.steps == 500


def test_full_load_start_clutch_breaks_away_on_the_pulses_and_locks_and_energy_balances(truck):
    result, plant = _reference(truck, "open_loop_full_load", 0.4)
    before = _plant(truck, "open_loop_full_load")[1].energy_balance_j()
    after = plant.energy_balance_j()
    delta = {k: after[k] - before[k] for k in after}
    sinks = sum(v for k, v in delta.items() if k != "engine_work_j")
    assert abs(delta["engine_work_j"] - sinks) < 1e-6 * delta["engine_work_j"]
    assert delta["clutch_loss_j"] > 0.0
    assert delta["event_j"] == pytest.approx(0.0, abs=1e-6)  # the lock is located at zero slip: no jump
    locked = result.run.column("clutch_locked")
    assert locked[0] == 1.0 and locked.min() == 0.0 and locked[-1] == 1.0
    assert result.events.clutch_lock_s.size == 1
    lock_s = result.events.clutch_lock_s[0]
    rows = result.run.column("time_s")
    slip = result.run.column("engine_speed_rpm") - result.run.column("gearbox_input_speed_rpm")
    assert np.all(slip[rows > lock_s] == 0.0) and slip[rows < lock_s][-1] > 0.0


def test_twins_of_the_compiled_reference_functions(truck):
    profile, plant = _plant(truck, "open_loop_full_load")
    t = plant.tables
    y = np.zeros(rf.Y_SIZE)
    y[:md.X_SIZE] = plant.x
    y[md.X_CRANK_ANGLE_RAD] = 7.0  # in an expansion stroke of some cylinder
    scratch = (np.zeros(md.H_SIZE), np.zeros(8), np.zeros(md.A_SIZE + rf.Y_SIZE))
    args = (plant.modes, plant.z, plant.u, t, *scratch)
    compiled = rf.reference_derivatives(y, *args)
    twin = rf.reference_derivatives.py_func(y, *args)
    assert compiled.tobytes() == twin.tobytes()
    assert rf.breakaway_g(y, *args) == rf.breakaway_g.py_func(y, *args)
    ys = np.stack([y, y + 0.01]).T.copy()
    outs = []
    for kernel in (rf.record_rows, rf.record_rows.py_func):
        out = np.zeros((3, len(plant.signal_names)))
        kernel(ys, 4, 2, plant.modes.copy(), plant.z, plant.u, t, 5e-4, *args[4:], out, 1)
        outs.append(out)
    assert outs[0].tobytes() == outs[1].tobytes()
    assert outs[0][2, 0] == 6 * 5e-4


def test_bad_input_names_the_field(truck):
    _, plant = _plant(truck, "open_loop_idle_cylinder_cut")
    with pytest.raises(UserInputError, match=r"rtol must be within \[1e-13, 1e-06\], got 0.001"):
        rf.run_reference(plant, [], 1.0, rtol=1e-3)
    with pytest.raises(UserInputError, match=r"duration must be within \(0, 36000\] s, got -1"):
        rf.run_reference(plant, [], -1.0)
    with pytest.raises(UserInputError, match="decimation must be >= 1, got 0"):
        rf.run_reference(plant, [], 1.0, decimation=0)
    run_schedule(plant, [], 0.01)
    with pytest.raises(UserInputError, match="starts at step 0, the plant is at step 20"):
        rf.run_reference(plant, [], 1.0)
    _, plant = _plant(truck, "open_loop_idle_cylinder_cut")
    with pytest.raises(UserInputError, match="gear must be an integer"):
        rf.run_reference(plant, [ScheduleEntry(0.1, {"gear": 99})], 1.0)


def test_inputs_change_at_their_exact_time_not_the_grid(truck):
    """A cylinder cut at 0.10025 s, between two 500 us grid points: the integration stops there, the
    rows before it follow the run without the cut (to the solver's tolerance), the next firing TDC of
    that cylinder latches zero and the speed falls behind."""
    _, plant = _plant(truck, "open_loop_idle_cylinder_cut")
    cut = rf.run_reference(plant, [ScheduleEntry(0.10025, {}, (3,))], 0.4)
    _, plain_plant = _plant(truck, "open_loop_idle_cylinder_cut")
    plain = rf.run_reference(plain_plant, [], 0.4)
    assert cut.segments == plain.segments + 1
    rows = cut.run.column("time_s") <= 0.1
    speed = cut.run.column("engine_speed_rpm")
    plain_speed = plain.run.column("engine_speed_rpm")
    assert speed[rows] == pytest.approx(plain_speed[rows], rel=1e-8)
    assert plant.z[md.Z_INDICATED_TORQUE_BASE + 2] == 0.0
    assert plain_speed[-1] - speed[-1] > 1.0


def _errors(reference, fixed_runs):
    return [compare.errors_against_reference(reference, fixed) for fixed in fixed_runs]


REPORTED = ("engine_speed_rpm", "vehicle_speed_kmh", "crank_angle_deg", "engine_torque_nm", "firing_tdc_s")


@pytest.mark.slow
def test_tightening_the_tolerance_tenfold_changes_no_reported_error_by_more_than_ten_percent(truck):
    name, duration = "open_loop_full_load", 1.0
    fixed = [_fixed(truck, name, 500e-6, duration, compensate) for compensate in (True, False)]
    loose = _errors(_reference(truck, name, duration, rf.DEFAULT_RTOL)[0], fixed)
    tight = _errors(_reference(truck, name, duration, rf.DEFAULT_RTOL / 10.0)[0], fixed)
    for a, b in zip(loose, tight, strict=True):
        for key in REPORTED:
            for stat in ("rms", "max"):
                assert abs(a[key][stat] - b[key][stat]) <= 0.1 * b[key][stat], (key, stat)


@pytest.mark.slow
def test_a_compensated_step_fifty_times_finer_than_500_us_agrees_with_the_reference(truck):
    name, duration = "open_loop_full_load", 1.0
    reference = _reference(truck, name, duration, rf.DEFAULT_RTOL / 10.0)[0]
    coarse, fine = _errors(reference, [_fixed(truck, name, step, duration) for step in (500e-6, 10e-6)])
    assert fine["engine_speed_rpm"]["max"] < 0.01
    assert fine["vehicle_speed_kmh"]["max"] < 1e-4
    assert fine["crank_angle_deg"]["max"] < 0.02
    assert fine["firing_tdc_s"]["max"] < 1e-6
    for key in REPORTED:
        assert fine[key]["rms"] < coarse[key]["rms"] / 20.0, key


def _fitted_order(steps, errors):
    return float(np.polyfit(np.log(steps), np.log(errors), 1)[0])


@pytest.mark.slow
def test_the_fixed_step_converges_to_the_reference_with_second_order(truck):
    """Predicted order 2: the compensated step applies the exact work of the crank torque over the angle
    the crank turns in the step (omega h + a h^2 / 2 with the step's own acceleration a, friction and
    oscillating masses at the mid-step speed) and the held terms at the step's middle, a local error
    O(h^3); the uncompensated step samples the torque at the grid angle (Euler in the forcing) and puts
    every event on the grid, O(h) with a constant hundreds of times larger. The reference at rtol 1e-12:
    at the default 1e-9 its own error shows below 250 us."""
    name, duration = "open_loop_full_load", 1.0
    reference = _reference(truck, name, duration, rtol=1e-12, step_s=2e-3)[0]
    steps = np.array([1e-3, 500e-6, 250e-6, 125e-6, 62.5e-6])
    good = _errors(reference, [_fixed(truck, name, s, duration) for s in steps])
    bad = _errors(reference, [_fixed(truck, name, s, duration, False) for s in steps])
    for key in ("engine_speed_rpm", "vehicle_speed_kmh", "crank_angle_deg", "firing_tdc_s"):
        order = _fitted_order(steps, [e[key]["rms"] for e in good])
        assert 1.8 <= order <= 4.0, (key, order)
    assert 0.8 <= _fitted_order(steps, [e["vehicle_speed_kmh"]["rms"] for e in bad]) <= 1.5
    for g, b in zip(good, bad, strict=True):
        assert g["engine_speed_rpm"]["rms"] * 20.0 < b["engine_speed_rpm"]["rms"]


@pytest.mark.slow
def test_shift_ends_exactly_one_shift_time_after_it_starts(truck):
    result, _ = _reference(truck, "open_loop_full_load", 3.2)
    shift_s = truck.gearbox.shift_time_s
    assert result.events.shift_start_s.tolist() == [2.0]
    assert result.events.shift_end_s == pytest.approx([2.0 + shift_s], abs=1e-12)
    gear = result.run.column("gear")
    time_s = result.run.column("time_s")
    assert set(gear[(time_s > 2.0) & (time_s < 2.0 + shift_s)]) == {0.0}
    # the row at the shift end shows the gear engaged, as the fixed-step row of the step it ends in does
    assert set(gear[time_s >= 2.0 + shift_s - 1e-9]) == {10.0}
    assert gear.tobytes() == _fixed(truck, "open_loop_full_load", 500e-6, 3.2).run.column("gear").tobytes()
    # after the synchronizer the clutch slips (engine faster) until it locks
    after = time_s > 2.0 + shift_s
    assert set(result.run.column("clutch_locked")[after][:100]) == {0.0}
    slip = result.run.column("engine_speed_rpm") - result.run.column("gearbox_input_speed_rpm")
    assert np.all(slip[after][:100] > 0.0)


@pytest.mark.slow
def test_coast_to_stop_comes_to_rest_and_stays(truck):
    result, plant = _reference(truck, "open_loop_coast_to_stop", 40.0)
    speed = result.run.column("vehicle_speed_kmh")
    stopped = np.flatnonzero(speed == 0.0)
    assert stopped.size and np.all(speed[stopped[0]:] == 0.0)
    assert plant.modes[md.M_MOTION] == 0


def test_cli_reference_json_and_csv(tmp_path, capsys):
    out = tmp_path / "ref.csv"
    assert main(["reference", "open_loop_idle_cylinder_cut", "--duration", "0.2", "--out", str(out),
                 "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["method"] == "DOP853" and summary["rtol"] == 1e-9
    assert summary["simulated_time_s"] == pytest.approx(0.2)
    assert summary["events"]["firing_tdc"] > 5 and summary["success"]
    with out.open() as handle:
        rows = list(csv.reader(handle))
    assert rows[0][:3] == ["time_s", "engine_speed_rpm", "engine_torque_nm"]
    assert len(rows) == 1 + 401
    assert float(rows[-1][0]) == pytest.approx(0.2)


def test_cli_reference_text(capsys):
    assert main(["reference", "open_loop_idle_cylinder_cut", "--duration", "0.1", "--rtol", "1e-8"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("reference (DOP853, rtol 1e-08): 0.1 s simulated")


@pytest.mark.parametrize(("argv", "message"), [
    (["--out", "x.txt"], "--out must name a .csv or .mf4 file, got 'x.txt'"),
    (["--rtol", "0"], "--rtol: must be a finite number within [1e-13, 1e-06], got 0"),
    (["--step", "5"], "--step: must be a finite number within [5e-05, 0.002], got 5"),
])
def test_cli_reference_bad_input_is_one_line_and_status_2(capsys, argv, message):
    try:
        status = main(["reference", "open_loop_idle_cylinder_cut", *argv])
    except SystemExit as stop:
        status = stop.code
    assert status == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err
