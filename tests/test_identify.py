"""Turbo identification as the source does it: targets, the plant's surrogate step, recordings, CLI."""

import json
import subprocess
import sys

import numpy as np
import pytest

from server.errors import UserInputError
from server.sim.identify import lolimot
from server.sim.identify import turbo as turbo_identify
from server.sim.identify.surrogate import load_lolimot_turbo, parse_turbo_setting, turbo_lolimot_step
from server.sim.identify.turbo import (
    TurboData,
    full_load_quantity_mg,
    identify_turbo,
    load_recording,
    physical_training_data,
    physical_validation_data,
)
from server.sim.plant import turbo
from server.sim.plant.turbo import TurboParams

PARAMS = TurboParams()


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "server", "identify", *args], capture_output=True, text=True,
                          timeout=300)


@pytest.fixture(scope="module")
def identified():
    train = physical_training_data(PARAMS, 0.2)
    validation = physical_validation_data(PARAMS, 0.2)
    return identify_turbo(train, validation), validation


@pytest.mark.slow
def test_identified_model_meets_the_accuracy_and_time_targets(identified):
    result, _ = identified
    assert result.validation_max_abs_error_bar < 0.05  # source: under 0.1 bar on urban traffic
    assert result.validation_rmse_bar < 0.015
    assert result.train_time_s < 30.0  # source: under a minute on a Pentium
    assert 10 <= result.model.local_model_count <= 40


@pytest.mark.slow
def test_local_models_have_one_slow_and_one_fast_real_pole_and_spread_gains(identified):
    result, _ = identified
    poles = result.model.local_poles()
    assert np.abs(poles.imag).max() < 1e-9
    slow, fast = poles.real[:, 0], poles.real[:, 1]
    assert slow.min() >= 0.65 and slow.max() <= 0.9  # source: 0.71-0.84 at 0.2 s
    assert fast.min() >= 0.05 and fast.max() <= 0.45  # source: 0.12-0.37
    gains = np.array(result.gains())
    assert gains.min() > 0.0
    assert gains.max() / gains.min() >= 3.0  # source: five times
    summary = result.summary()
    assert summary["poles"] == result.poles() and len(summary["poles"]) == result.model.local_model_count


@pytest.mark.slow
def test_plant_surrogate_step_reproduces_the_parallel_simulation(identified, tmp_path):
    result, validation = identified
    path = tmp_path / "turbo.npz"
    result.model.save(path)
    surrogate = parse_turbo_setting("lolimot:turbo.npz", base_dir=tmp_path)
    assert surrogate.path == path and np.array_equal(surrogate.model_arr, result.model.compile())
    assert surrogate.sample_s == 0.2 and surrogate.input_name == "injection_quantity_mg"
    measured = validation.charge_air_pressure_bar
    expected = result.model.simulate(validation.inputs(), measured[:2])
    for step in (turbo_lolimot_step, turbo_lolimot_step.py_func):
        state = surrogate.new_state()
        lolimot.prime_narx_state(surrogate.model_arr, state, validation.inputs()[:2], measured[:2])
        samples = zip(validation.input_values[2:], validation.engine_speed_rpm[2:], strict=True)
        pressures = [step(surrogate.model_arr, state, q, n) for q, n in samples]
        np.testing.assert_allclose(pressures, expected[2:], rtol=1e-12)


@pytest.mark.slow
def test_surrogate_settles_at_the_physical_steady_state(identified):
    result, _ = identified
    model_arr = result.model.compile()
    state = np.zeros(lolimot.narx_state_size(model_arr))
    for quantity_mg, speed_rpm in ((15.0, 600.0), (100.0, 1400.0), (180.0, 1800.0)):
        physical_bar = turbo.steady_state(PARAMS, quantity_mg, speed_rpm)[turbo.P2] * 1e-5
        settled = lolimot.narx_steady_output(model_arr, state, np.array([quantity_mg, speed_rpm]), 1.5, 200)
        assert settled == pytest.approx(physical_bar, abs=0.06)


def test_excitation_covers_the_input_space_and_validation_is_urban_traffic():
    train = physical_training_data(PARAMS, 0.2, duration_s=600.0)
    quantity, speed = train.input_values, train.engine_speed_rpm
    assert speed.min() == pytest.approx(600.0) and speed.max() == pytest.approx(2000.0)
    assert quantity.min() == 0.0 and quantity.max() <= 250.0
    assert np.mean(quantity > 0.9 * full_load_quantity_mg(speed)) > 0.05  # full load is visited
    validation = physical_validation_data(PARAMS, 0.2, duration_s=300.0)
    at_idle = (validation.engine_speed_rpm < 650.0) & (validation.input_values < 20.0)
    assert 0.1 < np.mean(at_idle) < 0.5  # stops at the lights
    assert np.mean(validation.input_values == 0.0) > 0.01  # fuel cut on shifts and coasting
    assert validation.charge_air_pressure_bar.max() > 2.0


def test_faster_sampling_gives_more_samples_of_the_same_run():
    fast = physical_training_data(PARAMS, 0.05, duration_s=60.0)
    slow = physical_training_data(PARAMS, 0.2, duration_s=60.0)
    assert fast.input_values.size == 4 * slow.input_values.size == 1200


def write_csv(path, header, rows):
    lines = [",".join(header), *(",".join(f"{v:.9g}" for v in row) for row in rows)]
    path.write_text("\n".join(lines) + "\n")


def physical_recording_rows(duration_s: float, sample_s: float):
    data = physical_training_data(PARAMS, sample_s, duration_s=duration_s, seed=7)
    time_s = np.arange(1, data.input_values.size + 1) * sample_s
    return np.column_stack([time_s, data.input_values, data.engine_speed_rpm, data.charge_air_pressure_bar])


def test_csv_recording_is_resampled_and_identified(tmp_path):
    path = tmp_path / "recording.csv"
    write_csv(path, ["time_s", "injection_quantity_mg", "engine_speed_rpm", "charge_air_pressure_bar"],
              physical_recording_rows(300.0, 0.1))
    data = load_recording(path, 0.2)
    assert data.input_name == "injection_quantity_mg"
    assert data.input_values.size == 1500 and data.sample_s == 0.2
    train, validation = data.split(0.7)
    result = identify_turbo(train, validation, max_models=8)
    assert result.validation_rmse_bar < 0.05


def test_mdf4_recording_with_pulse_width_is_read(tmp_path):
    from asammdf import MDF, Signal

    rows = physical_recording_rows(60.0, 0.2)
    time_s = rows[:, 0]
    pulse_width_ms = 0.01 * rows[:, 1]
    path = tmp_path / "recording.mf4"
    mdf = MDF(version="4.10")
    mdf.append([Signal(pulse_width_ms, time_s, name="pulse_width_ms", unit="ms"),
                Signal(rows[:, 2], time_s, name="engine_speed_rpm", unit="rpm"),
                Signal(rows[:, 3], time_s, name="charge_air_pressure_bar", unit="bar")])
    mdf.save(path, overwrite=True)
    mdf.close()
    data = load_recording(path, 0.2)
    assert data.input_name == "pulse_width_ms"
    np.testing.assert_allclose(data.input_values, pulse_width_ms, atol=1e-9)
    np.testing.assert_allclose(data.charge_air_pressure_bar, rows[:, 3], atol=1e-9)


def test_file_that_is_no_mdf4_recording_is_refused(tmp_path):
    path = tmp_path / "broken.mf4"
    path.write_bytes(b"not an MDF file at all")
    with pytest.raises(UserInputError, match="broken.mf4"):
        load_recording(path, 0.2)


def test_physical_data_are_reproducible_bit_for_bit():
    first = physical_validation_data(PARAMS, 0.2, duration_s=60.0)
    second = physical_validation_data(PARAMS, 0.2, duration_s=60.0)
    assert np.array_equal(first.charge_air_pressure_bar, second.charge_air_pressure_bar)
    assert np.array_equal(first.input_values, second.input_values)


def good_data(samples: int = 400) -> TurboData:
    rng = np.random.default_rng(0)
    return TurboData("injection_quantity_mg", rng.uniform(0, 200, samples), rng.uniform(600, 2000, samples),
                     rng.uniform(1.0, 2.5, samples), 0.2)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"input_values": np.full(400, 80.0)}, "`injection_quantity_mg` is constant .* excites nothing"),
        ({"engine_speed_rpm": np.full(400, 1200.0)}, "`engine_speed_rpm` is constant"),
        ({"charge_air_pressure_bar": np.r_[np.full(10, np.nan), np.ones(390)]},
         r"10 NaN or infinite samples \(first at sample 0\)"),
        ({"input_values": np.ones(50), "engine_speed_rpm": np.arange(50.0),
          "charge_air_pressure_bar": np.arange(50.0)}, "50 samples .* too few; need at least 100"),
    ],
)
def test_bad_data_is_refused_before_training_saying_which_and_why(change, message):
    fields = {**good_data().__dict__, **change}
    with pytest.raises(UserInputError, match=message):
        identify_turbo(TurboData(**fields), good_data())


@pytest.mark.slow
def test_cli_json_report_and_saved_model(tmp_path):
    out = tmp_path / "turbo.npz"
    result = run_cli("turbo", "--max-models", "4", "--json", "--out", str(out))
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    keys = ("train_time_s", "local_models", "validation_max_abs_error_bar", "validation_rmse_bar", "poles",
            "gains")
    assert all(key in report for key in keys)
    assert report["local_models"] <= 4
    assert len(report["poles"]) == len(report["gains"]) == report["local_models"]
    assert all(len(pair) == 2 for pair in report["poles"])
    assert load_lolimot_turbo(out).sample_s == 0.2


def test_cli_readable_report_on_a_csv_recording(tmp_path):
    path = tmp_path / "recording.csv"
    write_csv(path, ["time_s", "injection_quantity_mg", "engine_speed_rpm", "charge_air_pressure_bar"],
              physical_recording_rows(200.0, 0.2))
    result = run_cli("turbo", "--data", str(path), "--max-models", "3")
    assert result.returncode == 0, result.stderr
    assert "validation (parallel mode): max |error|" in result.stdout and "poles: slow" in result.stdout


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("time_s,injection_quantity_mg,engine_speed_rpm\n0,1,2\n", "missing columns ['charge_air_pressure"),
        ("time_s,engine_speed_rpm,charge_air_pressure_bar\n0,1,2\n", "injection_quantity_mg or pulse_width"),
        ("injection_quantity_mg,engine_speed_rpm,charge_air_pressure_bar\n1,2,x\n", ":2: column"),
        ("injection_quantity_mg,engine_speed_rpm,charge_air_pressure_bar\n" + "5,1000,1.2\n" * 200,
         "is constant"),
    ],
)
def test_cli_bad_recording_is_one_line_with_exit_2(tmp_path, content, message):
    path = tmp_path / "bad.csv"
    path.write_text(content)
    result = run_cli("turbo", "--data", str(path))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["turbo", "--sample", "0"], "--sample"),
        (["turbo", "--max-models", "0"], "--max-models"),
        (["turbo", "--data", "MISSING/rec.csv"], "no such file"),
        (["turbo", "--out", "MISSING/m.npz"], "does not exist"),
        (["engine"], "invalid choice"),
    ],
)
def test_cli_bad_options_are_one_line_with_exit_2(tmp_path, args, message):
    missing = str(tmp_path / "missing")  # a folder nobody made, even for root (unlike /nonexistent)
    result = run_cli(*(a.replace("MISSING", missing) for a in args))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr


def test_module_constants_describe_the_source_structure():
    structure = turbo_identify.TURBO_NARX
    assert structure.input_lags == ((0, 1), (0, 1)) and structure.output_lags == (1, 2)
