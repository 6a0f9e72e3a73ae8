"""The physical turbocharger inside the compiled plant kernel: same equations as turbo.py's own
integrator, load-step time constants as the source reports, profile setting, reference agreement."""

from __future__ import annotations

import numpy as np
import pytest

from server.errors import UserInputError
from server.sim.plant import kernel as md
from server.sim.plant import turbo as tb
from server.sim.plant.stepper import Plant, run_schedule
from server.sim.reference.integrator import run_reference
from server.sim.scenarios.profiles import apply_initial, load_profile
from server.sim.trucks.presets import load_truck

TRUCK = load_truck("v8_420kw_40t")
HOLD_RPM = 1500.0


def _held_plant(quantity_mg: float, step_s: float = 500e-6) -> Plant:
    """Engine on the dynamometer at HOLD_RPM, neutral, physical turbo settled at quantity_mg."""
    plant = Plant(TRUCK, step_s=step_s)
    plant.set_turbo_model(physical=True)
    plant.reset(engine_speed_rpm=HOLD_RPM, inputs={"engine_speed_hold_rpm": HOLD_RPM,
                                                   "injection_quantity_mg": quantity_mg})
    return plant


def test_plant_kernel_integrates_the_same_turbo_equations_as_the_turbo_model():
    plant = _held_plant(60.0)
    start = plant.x[md.X_TURBO_START:md.X_TURBO_END].copy()
    np.testing.assert_allclose(start, tb.steady_state(tb.turbo_params_for(TRUCK.engine), 60.0, HOLD_RPM))
    plant.set_input("injection_quantity_mg", 180.0)
    steps = 4000  # 2 s
    out = np.zeros((steps + 1, len(plant.signal_names)))
    plant.advance(steps, out, 0, 1)
    pressure = out[:steps, plant.signal_names.index("charge_air_pressure_bar")]
    alone = tb.simulate_turbo(tb.turbo_params_for(TRUCK.engine), np.full(steps, 180.0),
                              np.full(steps, HOLD_RPM), plant.step_s, initial_state=start)
    np.testing.assert_allclose(pressure, alone.charge_air_pressure_bar, atol=1e-9)
    assert pressure[-1] > pressure[0] + 0.3  # the boost builds


@pytest.mark.parametrize(("from_mg", "to_mg"), [(60.0, 180.0), (180.0, 60.0)])
def test_load_step_time_constant_in_the_plant_is_that_of_a_truck_turbocharger(from_mg, to_mg):
    plant = _held_plant(from_mg)
    p0 = plant.x[md.X_CHARGE_AIR_PRESSURE_PA] / 1e5
    plant.set_input("injection_quantity_mg", to_mg)
    steps = 16000  # 8 s
    out = np.zeros((steps, len(plant.signal_names)))
    plant.advance(steps, out, 0, 1)
    pressure = out[:, plant.signal_names.index("charge_air_pressure_bar")]
    p_end = tb.steady_state(tb.turbo_params_for(TRUCK.engine), to_mg, HOLD_RPM)[tb.P2] / 1e5
    assert abs(pressure[-1] - p_end) < 0.01 * abs(p_end - p0)
    crossed = np.flatnonzero(np.abs(pressure - p0) >= 0.632 * abs(p_end - p0))[0]
    assert 0.4 <= (crossed + 1) * plant.step_s <= 1.5  # the source: about 0.6 to 1.2 s


def test_input_driven_pressure_follows_its_input():
    plant = _held_plant(120.0)
    plant.set_turbo_model(physical=False)
    plant.set_input("charge_air_pressure_bar", 2.2)
    out = np.zeros((10, len(plant.signal_names)))
    plant.advance(10, out, 0, 1)
    assert np.all(out[:, plant.signal_names.index("charge_air_pressure_bar")] == 2.2)


def _physical_profile(tmp_path, schedule: str) -> str:
    path = tmp_path / "turbo_step.yaml"
    path.write_text(
        "duration_s: 3\nturbo: physical\ninitial: {engine_speed_rpm: 1500}\nschedule:\n"
        "  - {time_s: 0, injection_quantity_mg: 60, engine_speed_hold_rpm: 1500, clutch: 0}\n" + schedule,
        encoding="utf-8",
    )
    return str(path)


def test_open_loop_profile_with_the_physical_turbo_builds_boost_and_matches_the_reference(tmp_path):
    profile = load_profile(_physical_profile(tmp_path, "  - {time_s: 0.5, injection_quantity_mg: 200}\n"))
    runs = []
    for integrate in ("fixed", "reference"):
        plant = Plant(TRUCK, step_s=500e-6)
        apply_initial(profile, plant)
        if integrate == "fixed":
            runs.append(run_schedule(plant, list(profile.schedule), profile.duration_s, decimation=20))
        else:
            runs.append(run_reference(plant, list(profile.schedule), profile.duration_s, decimation=20).run)
    fixed, reference = (r.column("charge_air_pressure_bar") for r in runs)
    assert fixed[-1] > fixed[0] + 0.5
    assert np.max(np.abs(fixed - reference)) < 1e-4


def test_profile_cannot_schedule_the_pressure_of_a_physical_turbo(tmp_path):
    path = _physical_profile(tmp_path, "  - {time_s: 1, charge_air_pressure_bar: 2.0}\n")
    with pytest.raises(UserInputError, match=r"schedule\[1\]\.charge_air_pressure_bar"):
        load_profile(path)
    bad = tmp_path / "bad.yaml"
    bad.write_text("duration_s: 1\nturbo: neural\n", encoding="utf-8")
    with pytest.raises(UserInputError, match="turbo: expected one of input, physical"):
        load_profile(str(bad))
