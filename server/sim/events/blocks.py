"""Compensated event blocks (seeds/000): events located inside a fixed step instead of on the grid.

Step k covers (t[k-1], t[k]] of length Ts. A crossing of g = u - c inside the step is placed at
alpha = g[k-1] / (g[k-1] - g[k]) in [0, 1], t_e = t[k-1] + alpha * Ts.

Two kinds of signal carry events from block to block:
- an event signal: per step, whether an event fell inside it and its place alpha (`EventSignal`);
- a logic signal: per step, the level at t[k] and, where the level changed, the place of the
  change inside the step (`LogicSignal`); gates merge these places in time order.

Every block comes twice: a numba-compiled per-step primitive (`*_step`) that simulation kernels
call, and a whole-signal form on numpy arrays built from it. `compensated=False` gives the
conventional behaviour (events rounded to the next step) so the difference can be measured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from server.errors import UserInputError
from server.sim.events.integrators import (
    FORWARD_EULER,
    TRAPEZOIDAL,
    check_method,
    check_samples,
    check_step,
    sampled_increment,
)

RISING = 1
FALLING = 2
BOTH = 3
DIRECTION_NAMES: dict[int, str] = {RISING: "rising", FALLING: "falling", BOTH: "both"}

AND = 1
OR = 2
NAND = 3
NOR = 4
XOR = 5

# A self-resetting integrator that comes within this fraction of its span (threshold - reset
# value) below the threshold at a step instant counts as having reached it there: a threshold that
# is an exact multiple of the step then resets on the grid despite rounding in the running sum.
RESET_SNAP_FRACTION = 1e-10


@njit(cache=True, nogil=True, forceinline=True)
def crossing_alpha(g_prev: float, g_now: float) -> float:
    """Place in the step, in [0, 1], where the linear interpolant of g goes through zero."""
    denom = g_prev - g_now
    if denom == 0.0:
        return 1.0
    alpha = g_prev / denom
    if alpha < 0.0:
        return 0.0
    if alpha > 1.0:
        return 1.0
    return alpha


@njit(cache=True, nogil=True, forceinline=True)
def crossed(g_prev: float, g_now: float, direction: int) -> bool:
    """True when g crossed zero inside the step in the given direction (rising: g_prev < 0 <= g_now)."""
    rising = g_prev < 0.0 <= g_now
    falling = g_prev > 0.0 >= g_now
    if direction == RISING:
        return rising
    if direction == FALLING:
        return falling
    return rising or falling


@njit(cache=True, nogil=True)
def comparator_step(u_prev: float, u_now: float, threshold: float, direction: int) -> tuple[bool, float]:
    """Comparator u against threshold over one step: (fired, alpha); alpha is 1.0 when not fired."""
    g_prev = u_prev - threshold
    g_now = u_now - threshold
    if crossed(g_prev, g_now, direction):
        return True, crossing_alpha(g_prev, g_now)
    return False, 1.0


@njit(cache=True, nogil=True)
def gate_level(op: int, a: bool, b: bool) -> bool:
    """The static truth table of a two-input gate."""
    if op == AND:
        return a and b
    if op == OR:
        return a or b
    if op == NAND:
        return not (a and b)
    if op == NOR:
        return not (a or b)
    return a != b


@njit(cache=True, nogil=True)
def gate_step(
    op: int, a_prev: bool, a_now: bool, a_alpha: float, b_prev: bool, b_now: bool, b_alpha: float
) -> tuple[bool, bool, float]:
    """Two-input gate over one step, merging the inputs' changes in time order.

    Returns (level at t[k], changed, alpha of the output's change). With both inputs changing, the
    output changes at the earlier input's instant if the intermediate level already differs from
    the start, else at the later one (AND of two rises: the later; OR: the earlier). A pulse that
    starts and ends inside one step leaves the level unchanged and is not reported.
    """
    out_prev = gate_level(op, a_prev, b_prev)
    out_now = gate_level(op, a_now, b_now)
    if out_prev == out_now:
        return out_now, False, 1.0
    a_changed = a_prev != a_now
    b_changed = b_prev != b_now
    if a_changed and not b_changed:
        return out_now, True, a_alpha
    if b_changed and not a_changed:
        return out_now, True, b_alpha
    if a_alpha <= b_alpha:
        first_alpha, later_alpha = a_alpha, b_alpha
        out_between = gate_level(op, a_now, b_prev)
    else:
        first_alpha, later_alpha = b_alpha, a_alpha
        out_between = gate_level(op, a_prev, b_now)
    if out_between != out_prev:
        return out_now, True, first_alpha
    return out_now, True, later_alpha


@njit(cache=True, nogil=True)
def not_step(level_now: bool, changed: bool, alpha: float) -> tuple[bool, bool, float]:
    """NOT over one step: the inverted level, changing when and where the input changed."""
    return not level_now, changed, alpha


@njit(cache=True, nogil=True)
def latch_step(
    held: float, u_prev: float, u_now: float, fired: bool, alpha: float, compensated: bool
) -> float:
    """Aperiodic sample-and-hold: on an event take u at the event instant (compensated) or u[k]."""
    if not fired:
        return held
    if compensated:
        return u_prev + alpha * (u_now - u_prev)
    return u_now


@njit(cache=True, nogil=True)
def partial_step_integral(u_prev: float, u_now: float, step_s: float, alpha: float, method: int) -> float:
    """Integral over (t[k-1] + alpha Ts, t[k]] of the method's model of the input inside the step.

    Forward Euler holds u[k-1] over the step; trapezoidal takes u linear from u[k-1] to u[k].
    """
    rest = 1.0 - alpha
    if method == FORWARD_EULER:
        return step_s * rest * u_prev
    return step_s * (rest * u_prev + 0.5 * (u_now - u_prev) * (1.0 - alpha * alpha))


@njit(cache=True, nogil=True)
def reset_integrator_step(
    y_prev: float,
    u_prev: float,
    u_now: float,
    step_s: float,
    fired: bool,
    alpha: float,
    reset_value: float,
    method: int,
    compensated: bool,
) -> float:
    """Integrator reset by an external event at alpha: compensated, it integrates from the event."""
    if not fired:
        return y_prev + sampled_increment(method, u_prev, u_now, step_s)
    if compensated:
        return reset_value + partial_step_integral(u_prev, u_now, step_s, alpha, method)
    return reset_value


@njit(cache=True, nogil=True)
def self_reset_alpha(
    y_prev: float, u_prev: float, u_now: float, step_s: float, threshold: float, method: int
) -> float:
    """Place in the step where the method's in-step model of y reaches the threshold.

    Forward Euler: y is linear in the step. Trapezoidal: y(s) = y_prev + Ts (u_prev s +
    (u_now - u_prev) s^2 / 2), a quadratic solved for its first root in [0, 1].
    """
    c = y_prev - threshold
    b = step_s * u_prev
    a = 0.5 * step_s * (u_now - u_prev) if method == TRAPEZOIDAL else 0.0
    if c >= 0.0:
        return 0.0
    disc = max(b * b - 4.0 * a * c, 0.0)
    root = math.sqrt(disc)
    if b > 0.0:
        s = -2.0 * c / (b + root)
    elif a > 0.0:
        s = (-b + root) / (2.0 * a)
    else:
        s = 1.0
    return min(max(s, 0.0), 1.0)


@njit(cache=True, nogil=True)
def grid_reset_step(
    y_prev: float, increment: float, threshold: float, reset_value: float
) -> tuple[float, bool]:
    """Conventional self-resetting integrator over one step: reset to reset_value on the grid.

    Takes any method's increment; (y at t[k], whether it reset).
    """
    y_pred = y_prev + increment
    if y_pred >= threshold - RESET_SNAP_FRACTION * (threshold - reset_value):
        return reset_value, True
    return y_pred, False


@njit(cache=True, nogil=True)
def self_reset_integrator_step(
    y_prev: float,
    u_prev: float,
    u_now: float,
    step_s: float,
    threshold: float,
    reset_value: float,
    method: int,
    compensated: bool,
) -> tuple[float, int, float]:
    """Integrator that resets when its own state reaches threshold: (y at t[k], resets, alpha).

    Compensated, it carries what was integrated past the threshold: y = y_r + (y_pred - Y), the
    integral from the reset instant to t[k] for both forward Euler and trapezoidal; alpha is the
    first reset's place in the step. Should the overshoot exceed the span Y - y_r (a step longer
    than a reset period), it wraps once per span. Conventional: y = y_r with alpha = 1.
    """
    span = threshold - reset_value
    y_pred = y_prev + sampled_increment(method, u_prev, u_now, step_s)
    snap = RESET_SNAP_FRACTION * span
    if y_pred < threshold - snap:
        return y_pred, 0, 1.0
    if not compensated:
        return reset_value, 1, 1.0
    alpha = self_reset_alpha(y_prev, u_prev, u_now, step_s, threshold, method)
    overshoot = y_pred - threshold
    extra = 0
    if overshoot >= span - snap:
        extra = int(math.floor((overshoot + snap) / span))
        overshoot -= extra * span
    return reset_value + overshoot, 1 + extra, alpha


@dataclass(frozen=True)
class EventSignal:
    """Events per step k over (t[k-1], t[k]]: `fired[k]` and the place `alpha[k]` (1.0 where not fired)."""

    fired: np.ndarray
    alpha: np.ndarray

    def times_s(self, step_s: float) -> np.ndarray:
        """Event instants t_e = (k - 1 + alpha) * Ts of the fired steps, in order."""
        steps = np.flatnonzero(self.fired)
        return (steps - 1 + self.alpha[steps]) * step_s


@dataclass(frozen=True)
class LogicSignal:
    """A compensated logic signal: `level[k]` at t[k] and, where it differs from level[k-1], the
    place `alpha[k]` of the change inside step k (1.0 elsewhere). level[0] is the initial level."""

    level: np.ndarray
    alpha: np.ndarray

    @property
    def changed(self) -> np.ndarray:
        """True in the steps where the level changed."""
        return np.concatenate(([False], self.level[1:] != self.level[:-1]))


def _check_direction(direction: int) -> int:
    if direction not in DIRECTION_NAMES:
        raise UserInputError(f"direction must be RISING (1), FALLING (2) or BOTH (3), got {direction!r}")
    return direction


def _check_finite(value: float, name: str) -> float:
    number = float(value)
    if not math.isfinite(number):
        raise UserInputError(f"{name} must be a finite number, got {value}")
    return number


def compare(u: np.ndarray, threshold: float, direction: int = RISING) -> EventSignal:
    """Comparator on a whole signal: crossings of u through threshold and their places in the step."""
    samples = check_samples(u)
    g = samples - _check_finite(threshold, "threshold")
    g_prev, g_now = g[:-1], g[1:]
    rising = (g_prev < 0.0) & (g_now >= 0.0)
    falling = (g_prev > 0.0) & (g_now <= 0.0)
    hit = {RISING: rising, FALLING: falling, BOTH: rising | falling}[_check_direction(direction)]
    denom = g_prev - g_now
    with np.errstate(divide="ignore", invalid="ignore"):
        alpha = np.clip(np.where(denom == 0.0, 1.0, g_prev / denom), 0.0, 1.0)
    fired = np.concatenate(([False], hit))
    return EventSignal(fired=fired, alpha=np.concatenate(([1.0], np.where(hit, alpha, 1.0))))


def logic_level(u: np.ndarray, threshold: float) -> LogicSignal:
    """The logic signal u >= threshold, its changes placed where u crosses the threshold."""
    samples = check_samples(u)
    g = samples - _check_finite(threshold, "threshold")
    level = g >= 0.0
    changed = level[1:] != level[:-1]
    denom = g[:-1] - g[1:]
    with np.errstate(divide="ignore", invalid="ignore"):
        alpha = np.clip(np.where(denom == 0.0, 1.0, g[:-1] / denom), 0.0, 1.0)
    return LogicSignal(level=level, alpha=np.concatenate(([1.0], np.where(changed, alpha, 1.0))))


def edges(signal: LogicSignal, direction: int = RISING) -> EventSignal:
    """The level changes of a logic signal as events (rising: False to True), keeping their places."""
    level = signal.level
    rises = np.concatenate(([False], ~level[:-1] & level[1:]))
    falls = np.concatenate(([False], level[:-1] & ~level[1:]))
    fired = {RISING: rises, FALLING: falls, BOTH: rises | falls}[_check_direction(direction)]
    return EventSignal(fired=fired, alpha=np.where(fired, signal.alpha, 1.0))


def _gate(op: int, a: LogicSignal, b: LogicSignal) -> LogicSignal:
    """Vectorised `gate_step` over whole logic signals of equal length."""
    if a.level.shape != b.level.shape:
        raise UserInputError(f"gate inputs must have equal lengths, got {a.level.shape} and {b.level.shape}")
    truth = {
        AND: np.logical_and,
        OR: np.logical_or,
        NAND: lambda x, y: ~np.logical_and(x, y),
        NOR: lambda x, y: ~np.logical_or(x, y),
        XOR: np.logical_xor,
    }[op]
    level = truth(a.level, b.level)
    a_prev, a_now, b_prev, b_now = a.level[:-1], a.level[1:], b.level[:-1], b.level[1:]
    a_alpha, b_alpha = a.alpha[1:], b.alpha[1:]
    a_first = a_alpha <= b_alpha
    between = np.where(a_first, truth(a_now, b_prev), truth(a_prev, b_now))
    first = np.where(a_first, a_alpha, b_alpha)
    later = np.where(a_first, b_alpha, a_alpha)
    both_alpha = np.where(between != level[:-1], first, later)
    a_changed, b_changed = a_prev != a_now, b_prev != b_now
    alpha = np.where(a_changed & b_changed, both_alpha, np.where(a_changed, a_alpha, b_alpha))
    changed = level[1:] != level[:-1]
    return LogicSignal(level=level, alpha=np.concatenate(([1.0], np.where(changed, alpha, 1.0))))


def logic_and(a: LogicSignal, b: LogicSignal) -> LogicSignal:
    """AND: of two rises in one step, rises at the later."""
    return _gate(AND, a, b)


def logic_or(a: LogicSignal, b: LogicSignal) -> LogicSignal:
    """OR: of two rises in one step, rises at the earlier."""
    return _gate(OR, a, b)


def logic_nand(a: LogicSignal, b: LogicSignal) -> LogicSignal:
    """NAND: of two rises in one step, falls at the later."""
    return _gate(NAND, a, b)


def logic_nor(a: LogicSignal, b: LogicSignal) -> LogicSignal:
    """NOR: of two rises in one step, falls at the earlier."""
    return _gate(NOR, a, b)


def logic_xor(a: LogicSignal, b: LogicSignal) -> LogicSignal:
    """XOR: changes at each input change; two changes in one step cancel."""
    return _gate(XOR, a, b)


def logic_not(a: LogicSignal) -> LogicSignal:
    """NOT: inverts the level and keeps the place of every change."""
    return LogicSignal(level=~a.level, alpha=a.alpha.copy())


def latch(u: np.ndarray, events: EventSignal, compensated: bool = True, initial: float = 0.0) -> np.ndarray:
    """Sample-and-hold u on every event (at the event instant when compensated), held in between."""
    samples = check_samples(u)
    _check_events(events, samples.shape[0])
    fired = events.fired
    u_prev = np.concatenate(([samples[0]], samples[:-1]))
    sampled = u_prev + events.alpha * (samples - u_prev) if compensated else samples
    last = np.maximum.accumulate(np.where(fired, np.arange(samples.shape[0]), -1))
    return np.where(last >= 0, sampled[np.maximum(last, 0)], _check_finite(initial, "initial"))


def _check_events(events: EventSignal, n_samples: int) -> None:
    if events.fired.shape != (n_samples,) or events.alpha.shape != (n_samples,):
        raise UserInputError(f"events must have one entry per sample ({n_samples}), got {events.fired.shape}")
    if events.fired[0]:
        raise UserInputError("events.fired[0] must be False: step 0 has no previous sample")


@njit(cache=True, nogil=True)
def reset_integrator_kernel(
    u: np.ndarray,
    step_s: float,
    fired: np.ndarray,
    alpha: np.ndarray,
    y0: float,
    reset_value: float,
    method: int,
    compensated: bool,
    out: np.ndarray,
) -> None:
    """`reset_integrator_step` over a whole signal, into `out`."""
    out[0] = y0
    for k in range(1, u.shape[0]):
        out[k] = reset_integrator_step(
            out[k - 1], u[k - 1], u[k], step_s, fired[k], alpha[k], reset_value, method, compensated
        )


def reset_integrator(
    u: np.ndarray,
    step_s: float,
    events: EventSignal,
    method: int | str = TRAPEZOIDAL,
    compensated: bool = True,
    reset_value: float = 0.0,
    y0: float = 0.0,
) -> np.ndarray:
    """Integrator of u reset by external events (forward Euler or trapezoidal); y[0] = y0."""
    samples = check_samples(u)
    _check_events(events, samples.shape[0])
    code = check_method(method, (FORWARD_EULER, TRAPEZOIDAL))
    out = np.empty_like(samples)
    reset_integrator_kernel(
        samples,
        check_step(step_s),
        events.fired,
        events.alpha.astype(np.float64),
        _check_finite(y0, "y0"),
        _check_finite(reset_value, "reset_value"),
        code,
        bool(compensated),
        out,
    )
    return out


@dataclass(frozen=True)
class SelfResetTrace:
    """A self-resetting integrator's output at every step instant, its resets and their count per step."""

    output: np.ndarray
    resets: EventSignal
    resets_per_step: np.ndarray


@njit(cache=True, nogil=True)
def self_reset_integrator_kernel(
    u: np.ndarray,
    step_s: float,
    threshold: float,
    reset_value: float,
    y0: float,
    method: int,
    compensated: bool,
    out: np.ndarray,
    resets: np.ndarray,
    alpha: np.ndarray,
) -> None:
    """`self_reset_integrator_step` over a whole signal, into `out`, `resets` and `alpha`."""
    out[0] = y0
    resets[0] = 0
    alpha[0] = 1.0
    for k in range(1, u.shape[0]):
        out[k], resets[k], alpha[k] = self_reset_integrator_step(
            out[k - 1], u[k - 1], u[k], step_s, threshold, reset_value, method, compensated
        )


@njit(cache=True, nogil=True)
def grid_reset_kernel(
    increments: np.ndarray,
    threshold: float,
    reset_value: float,
    y0: float,
    out: np.ndarray,
    resets: np.ndarray,
) -> None:
    """`grid_reset_step` over the increments of steps 1..N, into `out` and `resets` (N + 1 each)."""
    out[0] = y0
    resets[0] = False
    for k in range(1, out.shape[0]):
        out[k], resets[k] = grid_reset_step(out[k - 1], increments[k - 1], threshold, reset_value)


def _check_reset_levels(threshold: float, reset_value: float, y0: float) -> tuple[float, float, float]:
    threshold = _check_finite(threshold, "threshold")
    reset_value = _check_finite(reset_value, "reset_value")
    y0 = _check_finite(y0, "y0")
    if threshold <= reset_value:
        raise UserInputError(f"threshold must be > reset_value ({reset_value:g}), got {threshold:g}")
    if y0 >= threshold:
        raise UserInputError(f"y0 must be < threshold ({threshold:g}), got {y0:g}")
    return threshold, reset_value, y0


def self_reset_integrator(
    u: np.ndarray,
    step_s: float,
    threshold: float,
    method: int | str = TRAPEZOIDAL,
    compensated: bool = True,
    reset_value: float = 0.0,
    y0: float | None = None,
) -> SelfResetTrace:
    """Integrator of u that resets to reset_value when its own state reaches threshold (Fig. 1/5).

    Forward Euler or trapezoidal; y[0] = y0 (default: reset_value).
    """
    samples = check_samples(u)
    threshold, reset_value, start = _check_reset_levels(
        threshold, reset_value, reset_value if y0 is None else y0
    )
    code = check_method(method, (FORWARD_EULER, TRAPEZOIDAL))
    out = np.empty_like(samples)
    resets = np.empty(samples.shape[0], dtype=np.int64)
    alpha = np.empty_like(samples)
    self_reset_integrator_kernel(
        samples,
        check_step(step_s),
        threshold,
        reset_value,
        start,
        code,
        bool(compensated),
        out,
        resets,
        alpha,
    )
    return SelfResetTrace(
        output=out, resets=EventSignal(fired=resets > 0, alpha=alpha), resets_per_step=resets
    )


def grid_reset_integrator(
    increments: np.ndarray, threshold: float, reset_value: float = 0.0, y0: float | None = None
) -> SelfResetTrace:
    """Conventional self-resetting integrator from any method's increments: resets on the grid."""
    steps = np.asarray(increments, dtype=np.float64)
    if steps.ndim != 1 or not np.all(np.isfinite(steps)):
        raise UserInputError("increments must be a finite 1-D array")
    threshold, reset_value, start = _check_reset_levels(
        threshold, reset_value, reset_value if y0 is None else y0
    )
    out = np.empty(steps.shape[0] + 1)
    fired = np.empty(steps.shape[0] + 1, dtype=np.bool_)
    grid_reset_kernel(steps, threshold, reset_value, start, out, fired)
    return SelfResetTrace(
        output=out,
        resets=EventSignal(fired=fired, alpha=np.ones_like(out)),
        resets_per_step=fired.astype(np.int64),
    )
