"""LOLIMOT: recovers known functions and systems, grows monotonically, predicts in both modes, saves."""

import numpy as np
import pytest

from server.errors import UserInputError
from server.sim.identify import lolimot
from server.sim.identify.lolimot import LolimotModel, NarxStructure, fit_lolimot

SECOND_ORDER = NarxStructure(input_lags=((1,),), output_lags=(1, 2))


def hammerstein_system(u: np.ndarray) -> np.ndarray:
    """y(k) = 1.2 y(k-1) - 0.35 y(k-2) + 0.15 atan(2 u(k-1)): poles 0.7 and 0.5, gain 1 at small u."""
    y = np.zeros(u.size)
    for k in range(2, u.size):
        y[k] = 1.2 * y[k - 1] - 0.35 * y[k - 2] + 0.15 * np.arctan(2.0 * u[k - 1])
    return y


def aprbs(seed: int, samples: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    holds = rng.integers(3, 25, samples)
    levels = rng.uniform(-2.0, 2.0, samples)
    return np.repeat(levels, holds)[:samples]


@pytest.fixture(scope="module")
def hammerstein_fit():
    u_train, u_val = aprbs(1, 4000), aprbs(2, 1500)
    y_train, y_val = hammerstein_system(u_train), hammerstein_system(u_val)
    regressors, target = SECOND_ORDER.regressors(u_train[:, None], y_train)

    def parallel_rmse(model):
        return float(np.sqrt(np.mean((model.simulate(u_val[:, None], y_val[:2]) - y_val) ** 2)))

    fit = fit_lolimot(regressors, target, premise_columns=[0], consequent_columns=[0, 1, 2], max_models=12,
                      validation=parallel_rmse, patience=4, narx=SECOND_ORDER)
    return fit, u_val, y_val


def kinked(x: np.ndarray) -> np.ndarray:
    """Piecewise linear in x0 (slope 0.5, then 3 from x0 = 0), linear in x1."""
    return np.where(x[:, 0] < 0.0, 1.0 + 0.5 * x[:, 0], 1.0 + 3.0 * x[:, 0]) + 0.8 * x[:, 1]


def test_recovers_a_piecewise_linear_function_and_splits_at_its_kink():
    rng = np.random.default_rng(0)
    x = rng.uniform(-1.0, 1.0, (3000, 2))
    fit = fit_lolimot(x, kinked(x), premise_columns=[0, 1], consequent_columns=[0, 1], max_models=8)
    first_split = fit.history[1]
    assert first_split.training_rmse < 0.25 * fit.history[0].training_rmse
    model = fit.model
    # every split is along x0, the kinked input; x1 is linear and never needs one
    assert np.all(model.lower[:, 1] == 0.0) and np.all(model.upper[:, 1] == 1.0)
    x_test = rng.uniform(-1.0, 1.0, (2000, 2))
    error = model.predict(x_test) - kinked(x_test)
    assert np.sqrt(np.mean(error**2)) < 0.02  # output range about 5
    away_from_kink = np.abs(x_test[:, 0]) > 0.2
    assert np.abs(error[away_from_kink]).max() < 0.03
    compiled = [lolimot.lolimot_evaluate(model.compile(), row) for row in x_test[:100]]
    np.testing.assert_allclose(compiled, model.predict(x_test[:100]), rtol=1e-12)


def test_narx_regressors_follow_the_source_structure():
    """p2(k) = f(u(k), u(k-1), n(k), n(k-1), p2(k-1), p2(k-2)): one row per k from the largest lag on."""
    structure = NarxStructure(input_lags=((0, 1), (0, 1)), output_lags=(1, 2))
    u = np.array([10.0, 11.0, 12.0, 13.0])
    n = np.array([100.0, 101.0, 102.0, 103.0])
    p2 = np.array([1.0, 1.1, 1.2, 1.3])
    regressors, target = structure.regressors(np.column_stack([u, n]), p2)
    np.testing.assert_array_equal(regressors, [[12.0, 11.0, 102.0, 101.0, 1.1, 1.0],
                                               [13.0, 12.0, 103.0, 102.0, 1.2, 1.1]])
    np.testing.assert_array_equal(target, [1.2, 1.3])
    with pytest.raises(UserInputError, match="more than 2 samples"):
        structure.regressors(np.column_stack([u, n])[:2], p2[:2])


def test_training_is_deterministic():
    rng = np.random.default_rng(4)
    x = rng.uniform(-1.0, 1.0, (800, 2))
    y = kinked(x)
    first, second = (fit_lolimot(x, y, premise_columns=[0, 1], consequent_columns=[0, 1], max_models=5)
                     for _ in range(2))
    assert np.array_equal(first.model.compile(), second.model.compile())


def test_recovers_a_nonlinear_second_order_system(hammerstein_fit):
    fit, u_val, y_val = hammerstein_fit
    simulated = fit.model.simulate(u_val[:, None], y_val[:2])
    assert np.sqrt(np.mean((simulated - y_val) ** 2)) < 0.01  # output range about 2.6
    poles = fit.model.local_poles()
    assert np.abs(poles.imag).max() < 1e-9
    np.testing.assert_allclose(poles.real[:, 0], 0.7, atol=0.03)
    np.testing.assert_allclose(poles.real[:, 1], 0.5, atol=0.05)
    gains = fit.model.static_gains(0)  # d/du of atan(2u) * 0.15 / 0.15: 2 at u = 0, small at |u| = 2
    assert gains.max() > 1.5 and gains.min() < 0.4


def test_more_local_models_never_raise_training_error(hammerstein_fit):
    fit, _, _ = hammerstein_fit
    rmse = [step.training_rmse for step in fit.history]
    assert len(rmse) >= 5
    assert np.all(np.diff(rmse) <= 0.0)
    assert rmse[-1] < 0.2 * rmse[0]


def test_parallel_error_accumulates_beyond_one_step_error(hammerstein_fit):
    _, u_val, y_val = hammerstein_fit
    u_train = aprbs(1, 4000)
    regressors, target = SECOND_ORDER.regressors(u_train[:, None], hammerstein_system(u_train))
    coarse = fit_lolimot(regressors, target, premise_columns=[0], consequent_columns=[0, 1, 2], max_models=2,
                         narx=SECOND_ORDER).model
    one_step = coarse.predict_one_step(u_val[:, None], y_val) - y_val
    parallel = coarse.simulate(u_val[:, None], y_val[:2]) - y_val
    assert np.sqrt(np.mean(parallel**2)) > 3.0 * np.sqrt(np.mean(one_step**2))
    # both start from the same measured history, so their first prediction is the same
    assert one_step[2] == pytest.approx(parallel[2], abs=1e-12)


def test_linear_system_poles_and_gain_are_exact():
    u = aprbs(5, 600)
    y = np.zeros(u.size)
    for k in range(2, u.size):
        y[k] = 1.1 * y[k - 1] - 0.28 * y[k - 2] + 0.3 * u[k - 1]
    regressors, target = SECOND_ORDER.regressors(u[:, None], y)
    model = fit_lolimot(regressors, target, premise_columns=[0], consequent_columns=[0, 1, 2],
                        max_models=1, narx=SECOND_ORDER).model
    np.testing.assert_allclose(np.sort(model.local_poles().real[0]), [0.4, 0.7], atol=1e-6)
    np.testing.assert_allclose(model.static_gains(0), [0.3 / 0.18], rtol=1e-6)


def test_save_and_load_give_identical_predictions(hammerstein_fit, tmp_path):
    fit, u_val, y_val = hammerstein_fit
    path = tmp_path / "model.npz"
    fit.model.save(path)
    loaded = LolimotModel.load(path)
    regressors, _ = SECOND_ORDER.regressors(u_val[:, None], y_val)
    assert np.array_equal(loaded.predict(regressors), fit.model.predict(regressors))
    inputs = u_val[:, None]
    assert np.array_equal(loaded.simulate(inputs, y_val[:2]), fit.model.simulate(inputs, y_val[:2]))
    assert np.array_equal(loaded.compile(), fit.model.compile())


def test_compiled_evaluation_matches_vectorized_prediction_and_python_twins(hammerstein_fit):
    fit, u_val, y_val = hammerstein_fit
    model_arr = fit.model.compile()
    regressors, _ = SECOND_ORDER.regressors(u_val[:, None], y_val)
    vectorized = fit.model.predict(regressors[:200])
    compiled = np.array([lolimot.lolimot_evaluate(model_arr, row) for row in regressors[:200]])
    twin = np.array([lolimot.lolimot_evaluate.py_func(model_arr, row) for row in regressors[:200]])
    np.testing.assert_allclose(compiled, vectorized, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(twin, compiled, rtol=1e-13, atol=1e-15)
    outputs = []
    for simulate in (lolimot.narx_simulate, lolimot.narx_simulate.py_func):
        state = lolimot.new_narx_state(model_arr)
        lolimot.prime_narx_state(model_arr, state, u_val[:2, None], y_val[:2])
        out = np.empty(u_val.size - 2)
        simulate(model_arr, state, np.ascontiguousarray(u_val[2:, None]), out)
        outputs.append(out)
    np.testing.assert_allclose(outputs[1], outputs[0], rtol=1e-13, atol=1e-15)
    steady = [f(model_arr, lolimot.new_narx_state(model_arr), np.array([0.0]), 0.3, 300)
              for f in (lolimot.narx_steady_output, lolimot.narx_steady_output.py_func)]
    assert steady[0] == pytest.approx(0.0, abs=5e-3) and steady[1] == pytest.approx(steady[0], abs=1e-12)


@pytest.mark.parametrize(
    ("regressors", "target", "kwargs", "message"),
    [
        (np.full((50, 2), np.nan), np.zeros(50), {}, "finite"),
        (np.random.default_rng(0).normal(size=(4, 2)), np.zeros(4), {}, "at least"),
        (np.random.default_rng(0).normal(size=(50, 2)), np.zeros(50), {"max_models": 0}, "max_models"),
        (np.random.default_rng(0).normal(size=(50, 2)), np.zeros(50), {"premise_columns": [5]}, "premise"),
        (np.column_stack([np.ones(50), np.arange(50.0)]), np.zeros(50), {"premise_columns": [0]}, "constant"),
    ],
)
def test_bad_training_input_names_what_is_wrong(regressors, target, kwargs, message):
    options = {"premise_columns": [0, 1], "consequent_columns": [0, 1], **kwargs}
    with pytest.raises(UserInputError, match=message):
        fit_lolimot(regressors, target, **options)


def test_loading_a_file_that_is_no_model_says_so(tmp_path):
    path = tmp_path / "notes.npz"
    path.write_text("not a model")
    with pytest.raises(UserInputError, match="notes.npz"):
        LolimotModel.load(path)
