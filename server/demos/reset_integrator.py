"""The source's first example (seeds/000, Figs. 1, 2, 4-6): the reset walk of a self-resetting integrator.

A constant input is integrated and the integrator resets to 0 whenever its state reaches the
threshold. Theory: a sawtooth with period threshold / input. Conventional fixed-step methods reset
on the grid, one step late at worst, and since each cycle restarts from that late reset, the
resets walk away from the theoretical ones by a fixed amount per cycle. The compensated
integrator carries the overshoot past the threshold into the next cycle and does not walk.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from server.errors import UserInputError
from server.sim.events import blocks as events
from server.sim.events import integrators

RESET_VALUE = 0.0
MAX_STEPS = 2_000_000
COMPENSATED_METHOD = "trapezoidal"
CONVENTIONAL_METHODS = ("forward_euler", "backward_euler", "trapezoidal", "runge_kutta")
METHOD_KEYS = ("compensated", *CONVENTIONAL_METHODS)


def reset_period_s(input_value: float, threshold: float) -> float:
    """Theoretical time between resets: the threshold over the constant input."""
    return (threshold - RESET_VALUE) / input_value


def theoretical_sawtooth(time_s: np.ndarray, input_value: float, threshold: float) -> np.ndarray:
    """The exact output at the given instants; at a reset instant it is the reset value.

    An instant within `events.RESET_SNAP_FRACTION` of a period before a reset counts as the reset,
    the same rule the integrators apply, so a reset on the grid is not split by rounding.
    """
    span = threshold - RESET_VALUE
    integral = input_value * np.asarray(time_s, dtype=np.float64)
    cycles = np.floor(integral / span + events.RESET_SNAP_FRACTION)
    return RESET_VALUE + integral - cycles * span


def theoretical_reset_times_s(input_value: float, threshold: float, count: int) -> np.ndarray:
    """The first `count` theoretical reset instants: i * period for i = 1..count."""
    return np.arange(1, count + 1) * reset_period_s(input_value, threshold)


def step_count(step_s: float, duration_s: float) -> int:
    """Steps in the duration (a duration within rounding of a whole number of steps counts as whole)."""
    return int(math.floor(duration_s / step_s + 1e-9))


@dataclass(frozen=True)
class MethodRun:
    """One method's output at every step instant and its reset instants."""

    output: np.ndarray
    reset_times_s: np.ndarray


@dataclass(frozen=True)
class ResetIntegratorDemo:
    """The theoretical sawtooth and every method's run, on the step instants t[k] = k * step_s."""

    input_value: float
    threshold: float
    step_s: float
    duration_s: float
    time_s: np.ndarray
    theoretical: np.ndarray
    theoretical_reset_times_s: np.ndarray
    methods: dict[str, MethodRun]

    def method_summary(self, name: str) -> dict[str, Any]:
        """Errors against theory: overall, in the first and the last theoretical period; reset drift."""
        run = self.methods[name]
        error = np.abs(run.output - self.theoretical)
        resets = self.theoretical_reset_times_s
        first_end = resets[0] if resets.size else math.inf
        last_start = resets[-1] if resets.size else 0.0
        summary: dict[str, Any] = {
            "max_abs_error": float(error.max()),
            "max_abs_error_first_period": float(error[self.time_s < first_end].max()),
            "max_abs_error_last_period": float(error[self.time_s >= last_start].max()),
            "reset_count": int(run.reset_times_s.size),
            "reset_times": run.reset_times_s.tolist(),
            "reset_time_error_last": None,
            "reset_drift_per_cycle_s": None,
        }
        if run.reset_times_s.size:
            count = run.reset_times_s.size
            same_index = theoretical_reset_times_s(self.input_value, self.threshold, count)[-1]
            summary["reset_time_error_last"] = float(run.reset_times_s[-1] - same_index)
            summary["reset_drift_per_cycle_s"] = summary["reset_time_error_last"] / count
        if name == "compensated":
            summary["method"] = COMPENSATED_METHOD
        return summary

    def summary(self) -> dict[str, Any]:
        """The JSON object of `hilbench demo reset-integrator --json`."""
        return {
            "input": self.input_value,
            "threshold": self.threshold,
            "step": self.step_s,
            "duration": self.duration_s,
            "theoretical": {
                "reset_period_s": reset_period_s(self.input_value, self.threshold),
                "reset_times": self.theoretical_reset_times_s.tolist(),
            },
            "methods": {name: self.method_summary(name) for name in self.methods},
        }


def check_options(input_value: float, threshold: float, step_s: float, duration_s: float) -> int:
    """Check the demo's options together; the number of steps, or a message naming the option."""
    for option, value in (("--input", input_value), ("--threshold", threshold)):
        if not math.isfinite(value) or value <= 0.0:
            raise UserInputError(f"{option} must be a finite number > 0, got {value}")
    for option, value in (("--step", step_s), ("--duration", duration_s)):
        if not math.isfinite(value) or value <= 0.0:
            raise UserInputError(f"{option} must be a finite number > 0, got {value}")
    if step_s > duration_s:
        raise UserInputError(f"--step must be at most --duration ({duration_s:g} s), got {step_s:g}")
    period = reset_period_s(input_value, threshold)
    if step_s > period * (1.0 + 1e-9):
        raise UserInputError(
            f"--step must be at most the reset period --threshold/--input = {period:g} s "
            f"(at most one reset per step), got {step_s:g}"
        )
    n_steps = step_count(step_s, duration_s)
    if n_steps > MAX_STEPS:
        raise UserInputError(
            f"--duration/--step must give at most {MAX_STEPS} steps, got {n_steps} "
            f"({duration_s:g} s / {step_s:g} s)"
        )
    return n_steps


def run_reset_integrator_demo(
    input_value: float = 1.0, threshold: float = 0.505, step_s: float = 0.01, duration_s: float = 10.0
) -> ResetIntegratorDemo:
    """Run theory, the compensated integrator and each conventional method on the same grid."""
    n_steps = check_options(input_value, threshold, step_s, duration_s)
    time_s = np.arange(n_steps + 1, dtype=np.float64) * step_s
    theory = theoretical_sawtooth(time_s, input_value, threshold)
    theory_count = int(
        math.floor(time_s[-1] / reset_period_s(input_value, threshold) + events.RESET_SNAP_FRACTION)
    )
    samples = np.full(n_steps + 1, float(input_value))
    compensated = events.self_reset_integrator(
        samples, step_s, threshold, COMPENSATED_METHOD, compensated=True, reset_value=RESET_VALUE
    )
    methods = {"compensated": MethodRun(compensated.output, compensated.resets.times_s(step_s))}
    for name in CONVENTIONAL_METHODS:
        increments = integrators.function_increments(
            lambda t: np.full_like(t, float(input_value)), step_s, n_steps, name
        )
        trace = events.grid_reset_integrator(increments, threshold, reset_value=RESET_VALUE)
        methods[name] = MethodRun(trace.output, trace.resets.times_s(step_s))
    return ResetIntegratorDemo(
        input_value=float(input_value),
        threshold=float(threshold),
        step_s=float(step_s),
        duration_s=float(duration_s),
        time_s=time_s,
        theoretical=theory,
        theoretical_reset_times_s=theoretical_reset_times_s(input_value, threshold, theory_count),
        methods=methods,
    )


def theoretical_trace(demo: ResetIntegratorDemo) -> tuple[np.ndarray, np.ndarray]:
    """Theory at the step instants and around each reset (1 ns before it, and at it), for plotting."""
    reset_ns = np.rint(demo.theoretical_reset_times_s * 1e9).astype(np.int64)
    step_ns = np.rint(demo.time_s * 1e9).astype(np.int64)
    time_ns = np.unique(np.concatenate((step_ns, reset_ns - 1, reset_ns)))
    return time_ns, theoretical_sawtooth(time_ns * 1e-9, demo.input_value, demo.threshold)


def beginning_and_end_ns(demo: ResetIntegratorDemo, periods: float = 2.0) -> dict[str, tuple[int, int]]:
    """The first and the last few reset periods of the run in ns, the two panels of the source's Fig. 6."""
    end_ns = int(round(demo.time_s[-1] * 1e9))
    span_ns = min(end_ns, int(round(periods * reset_period_s(demo.input_value, demo.threshold) * 1e9)))
    return {"beginning": (0, span_ns), "end": (end_ns - span_ns, end_ns)}


def format_table(demo: ResetIntegratorDemo) -> str:
    """The readable table of `hilbench demo reset-integrator`."""
    summary = demo.summary()
    theory = summary["theoretical"]
    lines = [
        f"reset integrator: input {demo.input_value:g}, threshold {demo.threshold:g}, "
        f"step {demo.step_s:g} s, duration {demo.duration_s:g} s",
        f"theoretical: reset every {theory['reset_period_s']:.9g} s, {len(theory['reset_times'])} resets",
        "",
        f"{'method':<16}{'resets':>7}{'last reset s':>14}{'last err s':>13}{'drift/cycle s':>15}"
        f"{'max |err|':>12}{'1st period':>12}{'last period':>13}",
    ]
    for name, method in summary["methods"].items():
        last = f"{method['reset_times'][-1]:.6f}" if method["reset_times"] else "-"
        error_last = method["reset_time_error_last"]
        drift = method["reset_drift_per_cycle_s"]
        lines.append(
            f"{name:<16}{method['reset_count']:>7}{last:>14}"
            f"{'-' if error_last is None else f'{error_last:.3e}':>13}"
            f"{'-' if drift is None else f'{drift:.3e}':>15}"
            f"{method['max_abs_error']:>12.3e}{method['max_abs_error_first_period']:>12.3e}"
            f"{method['max_abs_error_last_period']:>13.3e}"
        )
    return "\n".join(lines)
