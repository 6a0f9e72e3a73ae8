"""Conventional fixed-step integrators of a signal (the block 1/s), as the source compares them.

Forward Euler, backward Euler and trapezoidal approximate 1/s by a discrete transfer function on
the samples u[k]; Runge-Kutta (Dormand-Prince, fifth order) evaluates the input at its stage
instants inside the step. Each method is given as the increment y[k] - y[k-1] over step k, which
covers (t[k-1], t[k]]; a reset integrator adds increments and resets on top of them.

Whole-signal forms take numpy arrays (or a vectorised input function for Runge-Kutta); the
`*_increment` primitives are numba-compiled for simulation kernels.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numba import njit

from server.errors import UserInputError

FORWARD_EULER = 0
BACKWARD_EULER = 1
TRAPEZOIDAL = 2
RUNGE_KUTTA = 3

METHOD_NAMES: dict[int, str] = {
    FORWARD_EULER: "forward_euler",
    BACKWARD_EULER: "backward_euler",
    TRAPEZOIDAL: "trapezoidal",
    RUNGE_KUTTA: "runge_kutta",
}
METHODS_BY_NAME: dict[str, int] = {name: code for code, name in METHOD_NAMES.items()}

# Dormand-Prince 5(4): stage instants c_i (fractions of the step) and fifth-order weights b_i.
# For y' = u(t) the stages do not depend on y, so only c and b matter.
RK_STAGE_FRACTIONS = np.array([0.0, 1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0, 1.0, 1.0])
RK_WEIGHTS = np.array([35.0 / 384.0, 0.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0, 0.0])


@njit(cache=True, nogil=True)
def forward_euler_increment(u_prev: float, step_s: float) -> float:
    """Forward Euler, 1/s ~ Ts / (z - 1): the input at the start of the step, held over it."""
    return step_s * u_prev


@njit(cache=True, nogil=True)
def backward_euler_increment(u_now: float, step_s: float) -> float:
    """Backward Euler, 1/s ~ Ts z / (z - 1): the input at the end of the step, held over it."""
    return step_s * u_now


@njit(cache=True, nogil=True)
def trapezoidal_increment(u_prev: float, u_now: float, step_s: float) -> float:
    """Trapezoidal (Tustin), 1/s ~ Ts/2 (z + 1) / (z - 1): the input linear over the step."""
    return 0.5 * step_s * (u_prev + u_now)


@njit(cache=True, nogil=True)
def runge_kutta_increment(u_at_stages: np.ndarray, step_s: float) -> float:
    """Dormand-Prince fifth-order increment from the input at t[k-1] + RK_STAGE_FRACTIONS * Ts."""
    total = 0.0
    for i in range(RK_WEIGHTS.shape[0]):
        total += RK_WEIGHTS[i] * u_at_stages[i]
    return step_s * total


@njit(cache=True, nogil=True)
def sampled_increment(method: int, u_prev: float, u_now: float, step_s: float) -> float:
    """The increment of a sample-based method (forward Euler, backward Euler, trapezoidal)."""
    if method == FORWARD_EULER:
        return forward_euler_increment(u_prev, step_s)
    if method == BACKWARD_EULER:
        return backward_euler_increment(u_now, step_s)
    return trapezoidal_increment(u_prev, u_now, step_s)


def check_step(step_s: float, name: str = "step_s") -> float:
    """A step must be a finite number > 0; the message names the field."""
    value = float(step_s)
    if not np.isfinite(value) or value <= 0.0:
        raise UserInputError(f"{name} must be a finite number > 0, got {step_s}")
    return value


def check_method(method: int | str, allowed: tuple[int, ...] = tuple(METHOD_NAMES)) -> int:
    """Turn a method name or code into its code, or say which methods are allowed."""
    code = METHODS_BY_NAME.get(method) if isinstance(method, str) else method
    if code not in allowed:
        names = ", ".join(METHOD_NAMES[c] for c in allowed)
        raise UserInputError(f"method must be one of {names}, got {method!r}")
    return int(code)


def check_samples(u: np.ndarray, name: str = "u") -> np.ndarray:
    """Samples as a finite 1-D float64 array, or a message naming the field."""
    samples = np.asarray(u, dtype=np.float64)
    if samples.ndim != 1 or samples.shape[0] < 1:
        raise UserInputError(
            f"{name} must be a 1-D array with at least one sample, got shape {samples.shape}"
        )
    if not np.all(np.isfinite(samples)):
        raise UserInputError(f"{name} must be finite; sample {int(np.argmin(np.isfinite(samples)))} is not")
    return samples


def sampled_increments(u: np.ndarray, step_s: float, method: int | str) -> np.ndarray:
    """Increments of steps 1..N from samples u[0..N] with a sample-based method (N values)."""
    samples = check_samples(u)
    step = check_step(step_s)
    code = check_method(method, (FORWARD_EULER, BACKWARD_EULER, TRAPEZOIDAL))
    if code == FORWARD_EULER:
        return step * samples[:-1]
    if code == BACKWARD_EULER:
        return step * samples[1:]
    return 0.5 * step * (samples[:-1] + samples[1:])


def function_increments(
    u_of_t: Callable[[np.ndarray], np.ndarray], step_s: float, n_steps: int, method: int | str
) -> np.ndarray:
    """Increments of steps 1..n_steps of any method, the input given as a vectorised function of time.

    Step k covers (t[k-1], t[k]] with t[k] = k * step_s; Runge-Kutta evaluates u at its stages.
    """
    step = check_step(step_s)
    code = check_method(method)
    if n_steps < 1:
        raise UserInputError(f"n_steps must be >= 1, got {n_steps}")
    start_s = np.arange(n_steps, dtype=np.float64) * step
    if code == RUNGE_KUTTA:
        stage_s = start_s[:, None] + RK_STAGE_FRACTIONS[None, :] * step
        return step * (np.asarray(u_of_t(stage_s), dtype=np.float64) @ RK_WEIGHTS)
    samples = np.asarray(u_of_t(np.arange(n_steps + 1, dtype=np.float64) * step), dtype=np.float64)
    return sampled_increments(samples, step, code)


def integrate(increments: np.ndarray, y0: float = 0.0) -> np.ndarray:
    """The integrator output y[0..N] from y0 and the increments of steps 1..N (no reset)."""
    out = np.empty(len(increments) + 1)
    out[0] = y0
    np.cumsum(increments, out=out[1:])
    out[1:] += y0
    return out
