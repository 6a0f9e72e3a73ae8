"""Conventional integrators of a signal: exactness on polynomials, order of accuracy, twins, bad input."""

import math

import numpy as np
import pytest

from server.errors import UserInputError
from server.sim.events import integrators as ig

SAMPLED = ("forward_euler", "backward_euler", "trapezoidal")


def integral_error(method: str, step_s: float, u_of_t, exact: float, duration_s: float = 2.0) -> float:
    n = int(round(duration_s / step_s))
    return abs(ig.integrate(ig.function_increments(u_of_t, step_s, n, method))[-1] - exact)


def test_increment_primitives_equal_their_python_twins():
    rng = np.random.default_rng(3)
    for u_prev, u_now, step_s in rng.normal(size=(50, 3)):
        step = abs(step_s)
        assert ig.forward_euler_increment(u_prev, step) == ig.forward_euler_increment.py_func(u_prev, step)
        assert ig.backward_euler_increment(u_now, step) == ig.backward_euler_increment.py_func(u_now, step)
        assert ig.trapezoidal_increment(u_prev, u_now, step) == ig.trapezoidal_increment.py_func(
            u_prev, u_now, step
        )
        for method in (ig.FORWARD_EULER, ig.BACKWARD_EULER, ig.TRAPEZOIDAL):
            assert ig.sampled_increment(method, u_prev, u_now, step) == ig.sampled_increment.py_func(
                method, u_prev, u_now, step
            )
        stages = rng.normal(size=7)
        assert ig.runge_kutta_increment(stages, step) == ig.runge_kutta_increment.py_func(stages, step)


def test_primitives_match_the_whole_signal_forms():
    step_s = 0.05
    t = np.arange(41) * step_s
    u = np.cos(3.0 * t) + t**2
    for name in SAMPLED:
        whole = ig.sampled_increments(u, step_s, name)
        code = ig.METHODS_BY_NAME[name]
        per_step = [ig.sampled_increment(code, u[k - 1], u[k], step_s) for k in range(1, t.size)]
        np.testing.assert_allclose(whole, per_step, rtol=0, atol=1e-15)
        np.testing.assert_allclose(
            ig.function_increments(lambda x: np.cos(3.0 * x) + x**2, step_s, 40, name), whole, atol=1e-15
        )
    per_step_rk = [
        ig.runge_kutta_increment(np.cos(3.0 * (tk + ig.RK_STAGE_FRACTIONS * step_s)), step_s) for tk in t[:-1]
    ]
    np.testing.assert_allclose(
        ig.function_increments(lambda x: np.cos(3.0 * x), step_s, 40, "runge_kutta"), per_step_rk, atol=1e-15
    )


def test_dormand_prince_weights_are_consistent():
    assert ig.RK_WEIGHTS.sum() == pytest.approx(1.0, abs=1e-15)
    for power in range(1, 5):  # fifth order: b . c^p = 1 / (p + 1) for p <= 4
        assert ig.RK_WEIGHTS @ ig.RK_STAGE_FRACTIONS**power == pytest.approx(1.0 / (power + 1), abs=1e-14)


@pytest.mark.parametrize("method", ["forward_euler", "backward_euler", "trapezoidal", "runge_kutta"])
def test_every_method_integrates_a_constant_exactly(method):
    assert integral_error(method, 0.01, lambda t: np.full_like(t, 1.0), 2.0) < 1e-12


def test_trapezoidal_is_exact_for_a_linear_input_and_runge_kutta_for_a_quartic():
    assert integral_error("trapezoidal", 0.1, lambda t: 3.0 * t - 1.0, 4.0) < 1e-12
    assert integral_error("runge_kutta", 0.5, lambda t: t**4 - 2.0 * t**3, 32.0 / 5.0 - 8.0) < 1e-12
    assert integral_error("forward_euler", 0.1, lambda t: 3.0 * t, 6.0) == pytest.approx(0.3, abs=1e-12)
    assert integral_error("backward_euler", 0.1, lambda t: 3.0 * t, 6.0) == pytest.approx(0.3, abs=1e-12)


@pytest.mark.parametrize(
    ("method", "order", "coarse_s"),
    [
        ("forward_euler", 1, 0.02),
        ("backward_euler", 1, 0.02),
        ("trapezoidal", 2, 0.02),
        ("runge_kutta", 5, 0.1),
    ],
)
def test_halving_the_step_divides_the_error_as_the_order_predicts(method, order, coarse_s):
    def u_of_t(t):
        return np.exp(np.sin(2.0 * t))

    from scipy.integrate import quad

    exact, _ = quad(lambda t: math.exp(math.sin(2.0 * t)), 0.0, 2.0, epsabs=1e-14, epsrel=1e-14)
    errors = [integral_error(method, coarse_s / 2**i, u_of_t, exact) for i in range(3)]
    for coarse, fine in zip(errors, errors[1:], strict=False):
        assert 2**order * 0.8 < coarse / fine < 2**order * 1.25


def test_integrate_starts_from_y0():
    y = ig.integrate(np.array([0.5, 0.25, 0.25]), y0=2.0)
    assert y.tolist() == [2.0, 2.5, 2.75, 3.0]


def test_bad_input_names_the_field():
    with pytest.raises(UserInputError, match="step_s must be a finite number > 0, got -1"):
        ig.sampled_increments(np.ones(3), -1.0, "trapezoidal")
    with pytest.raises(UserInputError, match="step_s"):
        ig.function_increments(np.sin, math.nan, 3, "runge_kutta")
    with pytest.raises(UserInputError, match="method must be one of forward_euler, backward_euler"):
        ig.sampled_increments(np.ones(3), 0.1, "runge_kutta")
    with pytest.raises(UserInputError, match="method must be one of"):
        ig.function_increments(np.sin, 0.1, 3, "midpoint")
    with pytest.raises(UserInputError, match="n_steps"):
        ig.function_increments(np.sin, 0.1, 0, "forward_euler")
    with pytest.raises(UserInputError, match="u must be finite"):
        ig.sampled_increments(np.array([1.0, math.inf]), 0.1, "forward_euler")
