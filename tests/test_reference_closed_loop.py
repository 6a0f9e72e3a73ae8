"""The closed-loop reference: ReferencePlant as a Plant (rows, events, snapshots), the closed loop around it,
the fixed step's convergence to it, its own accuracy, and `hilbench reference/compare` on a drive profile."""

import json
import math

import numpy as np
import pytest

from server.cli import main
from server.errors import UserInputError
from server.sim.plant.stepper import Plant
from server.sim.reference import compare
from server.sim.reference.plant import (
    CLOSED_LOOP_RTOL,
    ReferencePlant,
    reference_plant_factory,
    run_closed_reference,
)
from server.sim.scenarios import profiles
from server.sim.trucks.presets import DEFAULT_TRUCK, load_truck

PROFILE = "full_power_acceleration_40t"
REPORTED = ("engine_speed_rpm", "vehicle_speed_kmh", "crank_angle_deg", "engine_torque_nm", "firing_tdc_s")


@pytest.fixture(scope="module")
def truck():
    return load_truck(DEFAULT_TRUCK)


@pytest.fixture(scope="module")
def profile():
    return profiles.load_drive_profile(PROFILE)


def _held_plants(truck, factory):
    """A plant at 1400 rpm, 40 mg, in neutral: only the crank torque moves it."""
    plant = factory(truck, step_s=500e-6, compensate=True, road=None)
    plant.reset(engine_speed_rpm=1400.0, inputs={"injection_quantity_mg": 40.0})
    return plant


def test_reference_plant_rows_have_the_kernels_columns_and_grid_and_follow_it(truck):
    fixed = _held_plants(truck, Plant)
    reference = _held_plants(truck, ReferencePlant)
    rows = {}
    for name, plant in (("fixed", fixed), ("reference", reference)):
        out = np.zeros((40, len(plant.signal_names)))
        assert plant.advance_rows(40, out) == 40
        assert plant.step_count == 40
        rows[name] = out
    assert reference.signal_names == fixed.signal_names
    assert rows["reference"][:, 0].tobytes() == rows["fixed"][:, 0].tobytes()
    names = fixed.signal_names
    for signal, tolerance in (("engine_speed_rpm", 0.05), ("crank_angle_deg", 0.05), ("gear", 0.0)):
        column = names.index(signal)
        assert np.max(np.abs(rows["reference"][:, column] - rows["fixed"][:, column])) <= tolerance, signal
    # the torque columns are pointwise: the cylinders' sum, as in the kernel's rows
    torque = rows["reference"][:, names.index("engine_torque_nm")]
    cylinders = rows["reference"][:, names.index("cyl1_torque_nm"):]
    assert torque == pytest.approx(cylinders.sum(axis=1), abs=1e-9)
    assert reference.x.tobytes() != fixed.x.tobytes() and np.isfinite(reference.x).all()


def test_firing_tdcs_come_with_step_and_place_in_the_step_and_can_end_a_chunk(truck):
    plant = ReferencePlant(truck)
    plant.reset(engine_speed_rpm=1400.0,
                inputs={"injection_quantity_mg": 40.0, "engine_speed_hold_rpm": 1400.0})
    chunk = plant.advance(200, stop_on_crank_event=True)
    assert chunk.crank_events.shape == (1, 3)
    step, cylinder, alpha = chunk.crank_events[0]
    assert chunk.steps == step + 1 == plant.step_count  # stopped at the grid point after the TDC
    assert 0.0 <= alpha < 1.0
    tdc_s, number = plant.integrator.log.firing_tdc[0]
    assert number == cylinder + 1 and tdc_s == pytest.approx((step + alpha) * plant.step_s, abs=1e-15)
    firing_angle = (plant.tables.cylinder_offset_rad[int(cylinder)] + 2.0 * math.pi) % (4.0 * math.pi)
    assert 1400.0 * math.pi / 30.0 * tdc_s == pytest.approx(firing_angle, abs=1e-8)


def test_a_snapshot_takes_back_the_integrators_log_and_the_run_repeats_bit_for_bit(truck):
    plant = _held_plants(truck, ReferencePlant)
    out = np.zeros((100, len(plant.signal_names)))
    plant.advance_rows(20, out)
    snap = plant.snapshot()
    events = plant.integrator.log.sizes()
    first = out.copy()
    plant.advance_rows(100, first)
    after = plant.integrator.log.sizes()
    plant.restore(snap)
    assert plant.integrator.log.sizes() == events and plant.step_count == 20
    second = out.copy()
    plant.advance_rows(100, second)
    assert second.tobytes() == first.tobytes()
    assert plant.integrator.log.sizes() == after
    with pytest.raises(UserInputError, match="restores a ReferenceSnapshot, got Snapshot"):
        plant.restore(Plant.snapshot(plant))


def test_bad_input_names_the_field(truck):
    with pytest.raises(UserInputError, match=r"rtol must be within \[1e-13, 1e-06\], got 0.01"):
        ReferencePlant(truck, rtol=1e-2)
    with pytest.raises(UserInputError, match=r"rtol must be within"):
        reference_plant_factory(0.0)
    plant = ReferencePlant(truck)
    with pytest.raises(UserInputError, match="advance_rows needs 1 <= n_steps <= 5 rows"):
        plant.advance_rows(6, np.zeros((5, len(plant.signal_names))))
    with pytest.raises(UserInputError, match="n_steps must be >= 0, got -1"):
        plant.advance(-1)


@pytest.fixture(scope="module")
def start_comparison(profile):
    """The first 2.5 s of the full-power start at 500 us: the start gear engages, the clutch slips, the
    truck starts to move."""
    reference = run_closed_reference(profile, duration_s=2.5)
    runs = {c: compare.run_fixed_step_loop(profile, 500e-6, c, 2.5) for c in (True, False)}
    return reference, runs


def test_the_closed_loop_runs_unchanged_around_the_reference(start_comparison):
    reference, runs = start_comparison
    ref = reference.run
    assert ref.success and ref.message == "ok"
    assert ref.names == runs[True].run.names
    # one row per 10 ms ECU task, at the same instants as the fixed-step loop
    assert ref.column("time_s").tobytes() == runs[True].run.column("time_s").tobytes()
    assert ref.column("time_s")[1] == pytest.approx(0.01)
    assert reference.events.firing_tdc.shape[0] == runs[True].events.firing_tdc.shape[0] > 20
    # the PLD's quantities reached the reference's plant: the engine runs on what the ECU decided
    assert ref.column("pulse_width_ms").max() > 0.0
    assert ref.column("engine_speed_rpm").min() > 400.0
    assert reference.rhs_calls > 1000 and reference.segments >= 100


def test_the_reference_engages_each_gear_at_the_task_where_the_fixed_step_does(start_comparison):
    """A shift ends one shift time after an ECU task, on the grid: the reference must have engaged the gear
    when that task and the driver read it, as the fixed step has (else the driver acts one task later)."""
    reference, runs = start_comparison
    gear = reference.run.column("gear")
    assert gear.max() > 0.0 and gear.tobytes() == runs[True].run.column("gear").tobytes()
    assert reference.events.shift_end_s.size >= 1


def test_compensation_holds_the_closed_loop_on_the_reference(start_comparison):
    reference, runs = start_comparison
    good = compare.errors_against_reference(reference, runs[True])
    bad = compare.errors_against_reference(reference, runs[False])
    assert good["engine_speed_rpm"]["rms"] < 0.05
    assert good["vehicle_speed_kmh"]["max"] < 1e-3
    for key in REPORTED:
        assert good[key]["rms"] * 5.0 < bad[key]["rms"], key


def _fitted_order(steps, errors):
    return float(np.polyfit(np.log(steps), np.log(errors), 1)[0])


@pytest.mark.slow
def test_the_closed_loop_fixed_step_converges_to_the_reference(profile):
    """Uncompensated: the torque sampled at the grid angle and every event on the grid, first order at
    least. Compensated: the plant's second order (test_reference.py) in the cycle-mean torque; speeds and
    crank phase already within 2e-3 rpm and 5e-3 deg of the reference at 1 ms and closer at every finer
    step (what remains is the loop's, some 1e-3 rpm at 1 ms and first order), thousands of times below
    the uncompensated run at the same step."""
    duration = 2.0
    reference = run_closed_reference(profile, step_s=50e-6, duration_s=duration)
    steps = np.array([1e-3, 500e-6, 250e-6, 100e-6, 50e-6])

    def errors(step_s, compensate):
        return compare.errors_against_reference(
            reference, compare.run_fixed_step_loop(profile, step_s, compensate, duration))

    good = [errors(s, True) for s in steps]
    bad = [errors(s, False) for s in steps]
    for key in ("engine_speed_rpm", "crank_angle_deg", "firing_tdc_s"):
        assert 0.9 <= _fitted_order(steps, [e[key]["rms"] for e in bad]) <= 2.5, key
        compensated = [e[key]["rms"] for e in good]
        assert all(compensated[k + 1] < compensated[k] for k in range(len(steps) - 1)), key
    assert 1.5 <= _fitted_order(steps, [e["engine_torque_nm"]["rms"] for e in good]) <= 3.0
    assert good[0]["engine_speed_rpm"]["rms"] < 2e-3 and good[0]["crank_angle_deg"]["rms"] < 5e-3
    for g, b in zip(good, bad, strict=True):
        assert g["engine_speed_rpm"]["rms"] * 500.0 < b["engine_speed_rpm"]["rms"]


@pytest.mark.slow
def test_the_closed_loop_reference_is_accurate_itself(profile):
    """Tightening its tolerance tenfold changes no reported error by more than 10 %, and a compensated
    step 50 times finer than 500 us agrees with it."""
    duration = 2.0
    fixed = [compare.run_fixed_step_loop(profile, 500e-6, c, duration) for c in (True, False)]
    loose = run_closed_reference(profile, duration_s=duration)
    tight = run_closed_reference(profile, duration_s=duration, rtol=CLOSED_LOOP_RTOL / 10.0)
    for run in fixed:
        a = compare.errors_against_reference(loose, run)
        b = compare.errors_against_reference(tight, run)
        for key in REPORTED:
            for stat in ("rms", "max"):
                assert abs(a[key][stat] - b[key][stat]) <= 0.1 * b[key][stat], (key, stat)
    fine_run = compare.run_fixed_step_loop(profile, 10e-6, True, duration)
    fine = compare.errors_against_reference(tight, fine_run)
    assert fine["engine_speed_rpm"]["max"] < 0.01
    assert fine["vehicle_speed_kmh"]["max"] < 1e-4
    assert fine["crank_angle_deg"]["max"] < 0.02
    assert fine["firing_tdc_s"]["max"] < 1e-6


@pytest.mark.slow
def test_the_closed_loop_reference_does_not_depend_on_its_output_grid(profile):
    """The reference's rows, and the chunks the loop cuts at them, come every step_s; what the loop does at
    a chunk end (a crank event's quantity reaching the plant and its turbo, the tooth edges the meter takes)
    must act at its own instant, not the grid's, or the reference would carry the grid's error too."""
    duration = 2.0
    coarse = run_closed_reference(profile, step_s=500e-6, duration_s=duration).run
    fine = run_closed_reference(profile, step_s=50e-6, duration_s=duration).run
    np.testing.assert_allclose(coarse.column("time_s"), fine.column("time_s"), rtol=0.0, atol=1e-12)
    for signal, tolerance in (("engine_speed_rpm", 2e-3), ("engine_speed_measured_rpm", 5e-3),
                              ("charge_air_pressure_bar", 1e-6), ("vehicle_speed_kmh", 1e-5)):
        assert np.max(np.abs(coarse.column(signal) - fine.column(signal))) < tolerance, signal


def test_cli_reference_of_a_drive_profile(tmp_path, capsys):
    out = tmp_path / "ref.csv"
    assert main(["reference", PROFILE, "--duration", "0.2", "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["loop"] == "closed" and summary["method"] == "DOP853" and summary["success"]
    assert summary["simulated_time_s"] == pytest.approx(0.2)
    header = out.read_text().splitlines()[0].split(",")
    assert header[:3] == ["time_s", "engine_speed_rpm", "engine_speed_measured_rpm"]
    assert len(out.read_text().splitlines()) == 1 + 21  # the start and every 10 ms ECU task


def test_cli_reference_refuses_decimate_for_a_drive_profile(capsys):
    assert main(["reference", PROFILE, "--duration", "0.1", "--decimate", "2"]) == 2
    err = capsys.readouterr().err
    assert "--decimate applies to open-loop profiles" in err and err.count("\n") == 1


def test_cli_compare_of_a_drive_profile(capsys):
    assert main(["compare", PROFILE, "--duration", "0.3", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert [r["configuration"] for r in summary["rows"]] == [
        "reference_variable_step", "fixed_step_compensated", "fixed_step_uncompensated"]
    good = summary["rows"][1]["errors"]
    assert set(good) == {"engine_speed_rpm", "vehicle_speed_kmh", "charge_air_pressure_bar",
                         "crank_angle_deg", "engine_torque_nm", "firing_tdc_s", "shift_start_s",
                         "shift_end_s", "clutch_lock_s"}
    assert good["firing_tdc_s"]["count"] == good["firing_tdc_s"]["reference_count"] > 0
    assert summary["sim_time_s"] == pytest.approx(0.3)


def test_the_logging_plant_in_the_loop_records_like_the_plain_one(profile):
    logged = compare.run_fixed_step_loop(profile, 500e-6, True, 0.5)
    plain = profiles.run_drive_profile(profile, duration_s=0.5).result
    assert logged.run.data.tobytes() == plain.data.tobytes()
    time_s = logged.integral_time_s
    assert time_s.size == 1001 and time_s[-1] == pytest.approx(0.5)
    # four firing TDCs per revolution of the V8: as many as the engine speed says
    revolutions = np.trapezoid(plain.column("engine_speed_rpm"), plain.column("time_s")) / 60.0
    assert abs(logged.events.firing_tdc.shape[0] - 4.0 * revolutions) <= 1.5
    # the torque integral's slope: a mean engine torque between the drag and the full-load torque
    mean_nm = logged.torque_integral_nm_s[-1] / 0.5
    assert -300.0 < mean_nm < 3000.0


@pytest.mark.parametrize("verb", ["reference", "compare"])
def test_cli_unknown_profile_is_one_line_and_status_2(capsys, verb):
    assert main([verb, "no_such_profile", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert f"hilbench {verb}: error: profile 'no_such_profile' not found" in err and err.count("\n") == 1
