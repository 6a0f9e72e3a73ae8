"""The whole plant: energy balance, determinism, snapshots, convergence, reset walk, Python twin."""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from server.sim.events import blocks as events
from server.sim.plant import kernel as md
from server.sim.plant.stepper import Plant, run_schedule
from server.sim.scenarios import profiles
from server.sim.trucks.presets import DEFAULT_TRUCK, load_truck

FOUR_PI = 4.0 * math.pi


@pytest.fixture(scope="module")
def truck():
    return load_truck(DEFAULT_TRUCK)


def _profile_plant(truck, name, **options):
    profile = profiles.load_profile(name)
    plant = Plant(truck, road=list(profile.road), **options)
    profiles.apply_initial(profile, plant)
    return profile, plant


def _balance_error(before, after):
    delta = {k: after[k] - before[k] for k in after}
    sinks = sum(v for k, v in delta.items() if k != "engine_work_j")
    scale = max(abs(delta["engine_work_j"]), abs(delta["kinetic_j"]))
    return delta, abs(delta["engine_work_j"] - sinks) / scale


@pytest.mark.parametrize("compensate", [True, False])
@pytest.mark.parametrize("name", ["open_loop_full_load", "open_loop_coast_to_stop"])
def test_energy_balance_closes_within_half_a_percent(truck, name, compensate):
    profile, plant = _profile_plant(truck, name, compensate=compensate)
    before = plant.energy_balance_j()
    run_schedule(plant, list(profile.schedule), profile.duration_s, decimation=1000)
    delta, error = _balance_error(before, plant.energy_balance_j())
    assert error < 0.005
    if name == "open_loop_coast_to_stop":
        # every braking device took part
        for key in ("retarder_j", "engine_brake_j", "service_brake_j", "rolling_j", "aero_j"):
            assert delta[key] > 1e4, key
        assert delta["potential_j"] < 0.0
    else:
        assert delta["engine_work_j"] > 5e6
        assert delta["clutch_loss_j"] > 0.0 and delta["driveline_loss_j"] > 0.0


def test_two_identical_runs_are_bit_for_bit_identical(truck):
    results = []
    for _ in range(2):
        profile, plant = _profile_plant(truck, "open_loop_full_load")
        results.append(run_schedule(plant, list(profile.schedule), 12.0, decimation=7).data)
    assert results[0].tobytes() == results[1].tobytes()


def test_snapshot_continue_restore_continue_is_identical(truck):
    profile, plant = _profile_plant(truck, "open_loop_full_load")
    run_schedule(plant, list(profile.schedule), 2.5, decimation=100)  # mid-shift, clutch slipping
    snap = plant.snapshot()
    first = np.zeros((3000, len(plant.signal_names)))
    plant.advance(3000, first)
    plant.restore(snap)
    second = np.zeros_like(first)
    plant.advance(3000, second)
    assert first.tobytes() == second.tobytes()
    assert plant.x.tobytes() == plant.snapshot().x.tobytes()


def test_recording_every_step_leaves_the_run_bit_for_bit_as_without_rows(truck):
    """A recorded row computes the held terms at the next step's start state, and that step reuses them
    when nothing they depend on changed: the run must not depend on how often rows are taken, also when
    the inputs, the gear or the state change between chunks."""
    states = {0: [], 1: []}  # without and with a row every step: the state after each chunk
    for rows_per_chunk in (0, 1):
        profile, plant = _profile_plant(truck, "open_loop_cruise_hills")
        for name, value in profile.schedule[0].inputs.items():  # the inputs at time 0
            plant.set_input(name, value)
        plant.advance(1000)
        snap = plant.snapshot()
        for chunk, (name, value) in enumerate([("retarder", 0.4), ("engine_brake", 1.0), ("retarder", 0.0),
                                               ("gear", 12), ("engine_brake", 0.0), ("gear", 13)]):
            plant.set_input(name, value)
            out = np.zeros((400 * rows_per_chunk, len(plant.signal_names)))
            plant.advance(400, out)
            states[rows_per_chunk].append((plant.x.tobytes(), plant.modes.tobytes(), plant.z.tobytes()))
            if chunk == 3:
                plant.restore(snap)
    assert len(states[1]) == 6
    for chunk in range(6):
        assert states[0][chunk] == states[1][chunk], f"state differs after chunk {chunk}"


def _final_state(truck, step_s, compensate=True):
    profile, plant = _profile_plant(truck, "open_loop_full_load", step_s=step_s, compensate=compensate)
    result = run_schedule(plant, list(profile.schedule), 6.0, decimation=round(0.1 / step_s))
    final = result.final_values()
    return np.array([final["vehicle_speed_kmh"], final["distance_m"], final["engine_speed_rpm"]])


@pytest.mark.slow
def test_results_converge_as_the_step_shrinks(truck):
    steps = [2e-3, 1e-3, 500e-6, 250e-6]
    finals = [_final_state(truck, s) for s in steps]
    reference = _final_state(truck, 125e-6)
    errors = [np.abs(f - reference).max() for f in finals]
    assert errors == sorted(errors, reverse=True)
    assert errors[-1] < 0.2 * errors[0]
    assert abs(finals[2][0] - reference[0]) < 0.05  # km/h at the default step


def _engine_speed_every_ms(truck, step_s, compensate, duration_s=0.5):
    profile, plant = _profile_plant(truck, "open_loop_full_load", step_s=step_s, compensate=compensate)
    result = run_schedule(plant, list(profile.schedule), duration_s, decimation=round(1e-3 / step_s))
    return result.column("engine_speed_rpm")


@pytest.mark.parametrize("compensate, lowest, highest", [(True, 1.8, 4.0), (False, 0.8, 1.5)])
def test_compensated_step_is_second_order_in_the_engine_speed_uncompensated_first(
    truck, compensate, lowest, highest
):
    """Against a 62.5 us run, the RMS engine-speed error over 0.5 s of full load falls with the step to
    the power 2 or more when the work runs over the angle the crank turns in the step and the held terms
    are taken at the step's middle (measured 2.6), to the power 1 with the torque sampled on the grid
    (measured 1.1)."""
    steps = np.array([1e-3, 500e-6, 250e-6, 125e-6])
    fine = _engine_speed_every_ms(truck, 62.5e-6, compensate)
    errors = [np.sqrt(np.mean((_engine_speed_every_ms(truck, s, compensate) - fine) ** 2)) for s in steps]
    order = float(np.polyfit(np.log(steps), np.log(errors), 1)[0])
    assert lowest <= order <= highest, (order, errors)


def test_held_terms_are_extrapolated_to_mid_step_only_when_the_inputs_stayed_the_same(truck):
    """The step after a retarder change starts from its step-start held terms, as a plant with nothing
    stored to extrapolate from does; with the inputs unchanged the extrapolation changes the step."""
    profile, plant = _profile_plant(truck, "open_loop_coast_to_stop")
    plant.advance(200)
    start = plant.snapshot()

    def one_step(retarder, forget_stored):
        plant.restore(start)
        plant.set_input("retarder", retarder)
        if forget_stored:
            plant.modes[md.M_HELD_GEAR] = 0
        plant.advance(1)
        return plant.x.copy()

    kept = float(start.u[md.U_RETARDER])
    changed = 1.0 if kept < 0.5 else 0.0
    assert np.array_equal(one_step(changed, False), one_step(changed, True))
    assert not np.array_equal(one_step(kept, False), one_step(kept, True))


def test_uncompensated_crank_angle_walks_by_what_the_reset_integrator_predicts(truck):
    rpm = 1234.5
    step_s = 500e-6
    n_steps = 4000  # 2 s, about 20 crank cycles
    traces = {}
    for compensate in (True, False):
        plant = Plant(truck, step_s=step_s, compensate=compensate)
        hold = {"engine_speed_hold_rpm": rpm, "injection_quantity_mg": 40.0}
        plant.reset(engine_speed_rpm=rpm, inputs=hold)
        out = np.zeros((n_steps, len(plant.signal_names)))
        plant.advance(n_steps, out)
        traces[compensate] = np.radians(out[:, plant.signal_names.index("crank_angle_deg")])
    omega = rpm * math.pi / 30.0
    increments = np.full(n_steps, omega * step_s)
    predicted = events.grid_reset_integrator(increments, FOUR_PI).output[1:]
    assert np.allclose(traces[False], predicted, atol=1e-9)
    theory = (np.arange(1, n_steps + 1) * omega * step_s) % FOUR_PI
    assert np.allclose(np.unwrap(traces[True], period=FOUR_PI), np.unwrap(theory, period=FOUR_PI), atol=1e-9)
    # the walk: the conventional angle falls behind by the overshoot at every wrap, so the lag grows
    lag = np.unwrap(traces[True] - traces[False], period=FOUR_PI)
    wraps = np.count_nonzero(np.diff(traces[False]) < 0)
    assert wraps >= 19
    assert lag[-1] > lag[len(lag) // 2] > 0.0
    assert lag[-1] / wraps == pytest.approx(omega * step_s / 2.0, rel=0.5)


def test_advance_chunk_equals_its_python_twin(truck):
    profile, compiled = _profile_plant(truck, "open_loop_full_load")
    run_schedule(compiled, list(profile.schedule), 1.99, decimation=1000)  # the shift starts at 2 s
    _, twin = _profile_plant(truck, "open_loop_full_load")
    twin.restore(compiled.snapshot())
    compiled.set_input("gear", 10)
    twin.set_input("gear", 10)
    outputs = []
    for plant, kernel in ((compiled, md.advance_chunk), (twin, md.advance_chunk.py_func)):
        out = np.zeros((40, len(plant.signal_names)))
        kernel(plant.x, plant.modes, plant.z, plant.u, plant.tables, 40, plant.step_s, True, out, 0, 1,
               np.zeros((64, 3)), False, md.work_array(plant.cylinders))
        outputs.append(out)
    assert outputs[0].tobytes() == outputs[1].tobytes()



def test_advance_crank_chunk_hands_over_what_recording_every_row_gives(truck):
    """The closed loop's plant kernel: per step the crank angle and engine speed of the rows advance_chunk
    records, the whole first and last rows, and the same run bit for bit (a 1 s shift starts and ends
    inside the chunks, then the clutch slips and, 3.5 s later, locks)."""
    profile, every_row = _profile_plant(truck, "open_loop_full_load")
    run_schedule(every_row, list(profile.schedule), 1.99, decimation=1000)  # the shift starts at 2 s
    _, crank_only = _profile_plant(truck, "open_loop_full_load")
    crank_only.restore(every_row.snapshot())
    angle = every_row.signal_names.index("crank_angle_deg")
    speed = every_row.signal_names.index("engine_speed_rpm")
    for plant in (every_row, crank_only):
        plant.set_input("gear", 10)
    work_rows, work_crank = md.work_array(truck.engine.cylinders), md.work_array(truck.engine.cylinders)
    for n_steps, end_rows in ((1, True), (37, False), (2000, True), (4000, False), (1000, True)):
        rows = np.zeros((n_steps, len(every_row.signal_names)))
        md.advance_chunk(every_row.x, every_row.modes, every_row.z, every_row.u, every_row.tables, n_steps,
                         every_row.step_s, True, rows, 0, 1, np.zeros((64, 3)), False, work_rows)
        angles, speeds = np.zeros(n_steps + 1), np.zeros(n_steps + 1)
        ends = np.zeros_like(rows)
        md.advance_crank_chunk(crank_only.x, crank_only.modes, crank_only.z, crank_only.u, crank_only.tables,
                               n_steps, crank_only.step_s, True, angles, speeds, ends, end_rows,
                               np.zeros((64, 3)), work_crank)
        assert angles[1:].tobytes() == rows[:, angle].tobytes()
        assert speeds[1:].tobytes() == rows[:, speed].tobytes()
        if end_rows:
            assert ends[0].tobytes() == rows[0].tobytes() and ends[-1].tobytes() == rows[-1].tobytes()
        else:
            assert not ends.any()
        for name in ("x", "modes", "z"):
            assert getattr(every_row, name).tobytes() == getattr(crank_only, name).tobytes(), name
    assert every_row.modes[md.M_GEAR] == 10 and every_row.modes[md.M_CLUTCH] == 0


def test_the_committed_torque_pass_takes_the_trial_pass_start_terms_bit_for_bit(truck):
    """A compensated step's trial torque pass leaves the cylinders' terms at the step start for the
    committed pass: the same torques as a committed pass that computes them itself."""
    _, plant = _profile_plant(truck, "open_loop_full_load")
    plant.advance(3000)
    results = []
    for trial_first in (True, False):
        x, modes, z = plant.x.copy(), plant.modes.copy(), plant.z.copy()
        work = md.work_array(plant.cylinders)
        start_terms = work[md.W_START_TERMS:md.W_START_TERMS_VALID + 1]
        cylinder_torque = np.zeros(plant.cylinders)
        if trial_first:
            md.step_engine_torque_nm(x, modes, z, plant.u, plant.tables, plant.step_s, True, 900.0, False,
                                     cylinder_torque, start_terms, np.zeros((8, 3)), 0)
            assert start_terms[-1, 0] == 1.0
        torque, _ = md.step_engine_torque_nm(x, modes, z, plant.u, plant.tables, plant.step_s, True, 350.0,
                                             True, cylinder_torque, start_terms, np.zeros((8, 3)), 0)
        assert start_terms[-1, 0] == 0.0
        results.append((torque, cylinder_torque.tobytes()))
    assert results[0] == results[1]


TWIN_SCRIPT = """
import json, sys
import numpy as np
from server.sim.scenarios import profiles
from server.sim.plant.stepper import Plant, run_schedule
from server.sim.trucks.presets import load_truck
profile = profiles.load_profile("open_loop_full_load")
plant = Plant(load_truck("v8_420kw_40t"), step_s=1e-3, compensate=sys.argv[1] == "1", road=list(profile.road))
profiles.apply_initial(profile, plant)
schedule = [e for e in profile.schedule] + [profiles.ScheduleEntry(0.3, {"gear": 9})]
result = run_schedule(plant, schedule, 1.5, decimation=50)
print(json.dumps(result.data.tolist()))
"""


@pytest.mark.slow
@pytest.mark.parametrize("compensate", ["1", "0"])
def test_whole_plant_equals_its_pure_python_twin(compensate):
    """Every kernel interpreted (NUMBA_DISABLE_JIT=1) against every kernel compiled: a shift, a slipping
    clutch that locks, the crank latches, in both modes."""
    runs = []
    for disable in ("0", "1"):
        env = dict(os.environ, NUMBA_DISABLE_JIT=disable)
        done = subprocess.run([sys.executable, "-c", TWIN_SCRIPT, compensate], capture_output=True, text=True,
                              env=env, timeout=600, check=True)
        runs.append(np.array(json.loads(done.stdout)))
    np.testing.assert_allclose(runs[0], runs[1], rtol=1e-9, atol=1e-9)


def test_observe_reports_the_present_state_by_signal_name(truck):
    _, plant = _profile_plant(truck, "open_loop_full_load")
    plant.advance(1000)
    seen = plant.observe()
    assert seen["time_s"] == pytest.approx(0.5)
    assert seen["engine_speed_rpm"] == pytest.approx(plant.x[md.X_ENGINE_SPEED_RAD_S] * 30.0 / math.pi)
    assert seen["gear"] == 8.0
    assert set(seen) == set(plant.signal_names)


def test_clutch_released_in_neutral_after_braking_to_rest_with_it_pressed_does_not_run_away():
    """Braking to rest with the clutch pressed (it opened while the wheels dragged the engine), then
    neutral and the clutch released at idle fuel: engine and gearbox input settle together near idle."""
    plant = Plant(load_truck("v8_420kw_40t"))
    plant.reset(vehicle_speed_kmh=8.0, gear=1, inputs={"injection_quantity_mg": 0.0})
    plant.advance(400)  # the wheels drag the engine through the locked clutch
    plant.set_input("clutch", 0.0)
    plant.set_input("injection_quantity_mg", 12.0)
    plant.set_input("brake", 0.8)
    plant.advance(round(8.0 / plant.step_s))  # to rest; the engine runs free
    assert plant.observe()["vehicle_speed_kmh"] == 0.0
    plant.set_input("gear", 0)
    plant.advance(round(1.5 / plant.step_s))
    plant.set_input("clutch", 1.0)
    plant.advance(round(3.0 / plant.step_s))
    seen = plant.observe()
    assert 300.0 < seen["engine_speed_rpm"] < 1500.0
    assert seen["gearbox_input_speed_rpm"] == pytest.approx(seen["engine_speed_rpm"], abs=1.0)
