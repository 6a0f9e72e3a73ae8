"""Compensated event blocks: comparator, latch, gates, reset integrators against theory and by hand."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from server.demos.reset_integrator import theoretical_sawtooth
from server.errors import UserInputError
from server.sim.events import blocks as ev
from server.sim.events.integrators import FORWARD_EULER, TRAPEZOIDAL


def two_step_logic(prev: bool, now: bool, alpha: float) -> ev.LogicSignal:
    """A logic signal of two samples whose level goes prev -> now at alpha inside step 1."""
    return ev.LogicSignal(level=np.array([prev, now]), alpha=np.array([1.0, alpha if prev != now else 1.0]))


# ---------------------------------------------------------------- compiled kernels against their twins


def test_scalar_primitives_equal_their_python_twins():
    rng = np.random.default_rng(7)
    values = np.concatenate((rng.normal(size=40), [0.0, -0.0, 1.0, -1.0]))
    for g_prev in values:
        for g_now in values[::3]:
            assert ev.crossing_alpha(g_prev, g_now) == ev.crossing_alpha.py_func(g_prev, g_now)
            for direction in (ev.RISING, ev.FALLING, ev.BOTH):
                assert ev.crossed(g_prev, g_now, direction) == ev.crossed.py_func(g_prev, g_now, direction)
                assert ev.comparator_step(g_prev, g_now, 0.25, direction) == ev.comparator_step.py_func(
                    g_prev, g_now, 0.25, direction
                )
    for op in (ev.AND, ev.OR, ev.NAND, ev.NOR, ev.XOR):
        for bits in range(16):
            a0, a1, b0, b1 = (bool(bits >> i & 1) for i in range(4))
            args = (op, a0, a1, 0.3, b0, b1, 0.6)
            assert ev.gate_step(*args) == ev.gate_step.py_func(*args)
            assert ev.gate_level(op, a0, b0) == ev.gate_level.py_func(op, a0, b0)
    for level, changed in [(True, True), (False, True), (True, False)]:
        assert ev.not_step(level, changed, 0.3) == ev.not_step.py_func(level, changed, 0.3)
        assert ev.not_step(level, changed, 0.3) == (not level, changed, 0.3)
    for u_prev, u_now, alpha, fired in [
        (0.2, 1.3, 0.4, True),
        (1.0, 1.0, 1.0, False),
        (-1.0, 2.0, 0.0, True),
    ]:
        for compensated in (True, False):
            assert ev.latch_step(5.0, u_prev, u_now, fired, alpha, compensated) == ev.latch_step.py_func(
                5.0, u_prev, u_now, fired, alpha, compensated
            )
            for method in (FORWARD_EULER, TRAPEZOIDAL):
                args = (0.3, u_prev, u_now, 0.01, fired, alpha, 0.0, method, compensated)
                assert ev.reset_integrator_step(*args) == ev.reset_integrator_step.py_func(*args)
                args = (0.49, u_prev, u_now, 0.05, 0.5, 0.0, method, compensated)
                assert ev.self_reset_integrator_step(*args) == ev.self_reset_integrator_step.py_func(*args)
                args = (0.49, u_prev, u_now, 0.05, 0.5, method)
                assert ev.self_reset_alpha(*args) == ev.self_reset_alpha.py_func(*args)
                args = (u_prev, u_now, 0.05, alpha, method)
                assert ev.partial_step_integral(*args) == ev.partial_step_integral.py_func(*args)
        assert ev.grid_reset_step(0.45, u_now * 0.05, 0.5, 0.0) == ev.grid_reset_step.py_func(
            0.45, u_now * 0.05, 0.5, 0.0
        )


def test_array_kernels_equal_their_python_twins():
    step_s = 0.01
    t = np.arange(400) * step_s
    u = 1.0 + 0.5 * np.sin(2 * np.pi * t / 0.8)
    resets = ev.compare(np.mod(t, 0.37), 0.2, ev.RISING)
    for method in (FORWARD_EULER, TRAPEZOIDAL):
        for compensated in (True, False):
            fast, slow = np.empty_like(u), np.empty_like(u)
            args = (u, step_s, resets.fired, resets.alpha, 0.1, 0.0, method, compensated)
            ev.reset_integrator_kernel(*args, fast)
            ev.reset_integrator_kernel.py_func(*args, slow)
            np.testing.assert_array_equal(fast, slow)
            outs = [(np.empty_like(u), np.empty(u.size, np.int64), np.empty_like(u)) for _ in range(2)]
            ev.self_reset_integrator_kernel(u, step_s, 0.505, 0.0, 0.0, method, compensated, *outs[0])
            ev.self_reset_integrator_kernel.py_func(u, step_s, 0.505, 0.0, 0.0, method, compensated, *outs[1])
            for fast_out, slow_out in zip(*outs, strict=True):
                np.testing.assert_array_equal(fast_out, slow_out)
    increments = step_s * u[1:]
    outs = [(np.empty(u.size), np.empty(u.size, np.bool_)) for _ in range(2)]
    ev.grid_reset_kernel(increments, 0.505, 0.0, 0.0, *outs[0])
    ev.grid_reset_kernel.py_func(increments, 0.505, 0.0, 0.0, *outs[1])
    np.testing.assert_array_equal(outs[0][0], outs[1][0])
    np.testing.assert_array_equal(outs[0][1], outs[1][1])


# ---------------------------------------------------------------- comparator


def test_comparator_places_the_ramp_crossing_inside_its_step():
    step_s = 0.01
    ramp = np.arange(300) * step_s
    crossing = ev.compare(ramp, 1.675, ev.RISING)
    assert np.flatnonzero(crossing.fired).tolist() == [168]
    assert crossing.alpha[168] == pytest.approx(0.5, abs=1e-9)
    assert crossing.times_s(step_s) == pytest.approx([1.675], abs=1e-12)
    assert not ev.compare(ramp, 1.675, ev.FALLING).fired.any()


def test_whole_signal_comparator_matches_the_per_step_primitive():
    u = np.sin(np.linspace(0.0, 20.0, 501)) + 0.1 * np.cos(np.linspace(0.0, 71.0, 501))
    for direction in (ev.RISING, ev.FALLING, ev.BOTH):
        signal = ev.compare(u, 0.3, direction)
        for k in range(1, u.size):
            fired, alpha = ev.comparator_step(u[k - 1], u[k], 0.3, direction)
            assert signal.fired[k] == fired
            assert signal.alpha[k] == pytest.approx(alpha, abs=1e-15)


def test_comparator_both_directions_sees_a_sine_twice_per_period():
    t = np.arange(1001) * 0.01
    crossing = ev.compare(np.sin(2 * np.pi * t), 0.0, ev.BOTH)
    times = crossing.times_s(0.01)
    assert times == pytest.approx(np.arange(1, 20) * 0.5, abs=1e-3)


def test_comparator_rejects_bad_direction_and_nan_threshold():
    with pytest.raises(UserInputError, match="direction"):
        ev.compare(np.zeros(3), 0.0, 7)
    with pytest.raises(UserInputError, match="threshold"):
        ev.compare(np.zeros(3), math.nan)
    with pytest.raises(UserInputError, match="finite"):
        ev.compare(np.array([0.0, math.nan]), 0.0)


# ---------------------------------------------------------------- latch


def test_latch_compensated_holds_the_level_conventional_the_next_step():
    step_s = 0.01
    ramp = np.arange(400) * step_s
    crossing = ev.compare(ramp, 1.675)
    compensated = ev.latch(ramp, crossing, compensated=True)
    conventional = ev.latch(ramp, crossing, compensated=False)
    assert np.all(compensated[:168] == 0.0) and np.all(conventional[:168] == 0.0)
    assert np.all(np.abs(compensated[168:] - 1.675) < 1e-9)
    assert np.all(conventional[168:] == ramp[168])
    assert ramp[168] == pytest.approx(1.68)


def test_latch_takes_each_new_event_and_matches_the_primitive():
    step_s = 0.05
    t = np.arange(200) * step_s
    u = 3.0 * np.sin(t)
    trigger = ev.compare(np.mod(t, 1.3), 0.65, ev.RISING)
    for compensated in (True, False):
        whole = ev.latch(u, trigger, compensated=compensated, initial=-9.0)
        held = -9.0
        for k in range(1, t.size):
            held = ev.latch_step(held, u[k - 1], u[k], trigger.fired[k], trigger.alpha[k], compensated)
            assert whole[k] == pytest.approx(held, abs=1e-15)
    times = trigger.times_s(step_s)
    assert times == pytest.approx(0.65 + 1.3 * np.arange(times.size), abs=1e-9)
    compensated = ev.latch(u, trigger, compensated=True)
    fired = np.flatnonzero(trigger.fired)
    # The sine sampled at the event instants by linear interpolation: error below the chord's sag.
    assert np.abs(compensated[fired] - 3.0 * np.sin(times)).max() < 3.0 * step_s**2 / 8 + 1e-12


# ---------------------------------------------------------------- logic gates


@pytest.mark.parametrize(
    ("gate", "level", "alpha"),
    [
        (ev.logic_and, True, 0.7),
        (ev.logic_or, True, 0.3),
        (ev.logic_nand, False, 0.7),
        (ev.logic_nor, False, 0.3),
    ],
)
def test_two_rises_in_one_step_merge_in_time_order(gate, level, alpha):
    for a_alpha, b_alpha in [(0.3, 0.7), (0.7, 0.3)]:
        out = gate(two_step_logic(False, True, a_alpha), two_step_logic(False, True, b_alpha))
        assert out.level[1] == level
        assert out.changed[1]
        assert out.alpha[1] == alpha


def test_xor_of_two_rises_in_one_step_cancels():
    out = ev.logic_xor(two_step_logic(False, True, 0.3), two_step_logic(False, True, 0.7))
    assert not out.level[1] and not out.changed[1]


def test_simultaneous_rises_keep_their_common_instant():
    a, b = two_step_logic(False, True, 0.45), two_step_logic(False, True, 0.45)
    for gate in (ev.logic_and, ev.logic_or, ev.logic_nand, ev.logic_nor):
        out = gate(a, b)
        assert out.changed[1] and out.alpha[1] == 0.45
    assert not ev.logic_xor(a, b).changed[1]


def test_near_simultaneous_rises_from_comparators_resolve_to_the_right_one():
    step_s = 0.01
    t = np.arange(3) * step_s
    # Both ramps cross 1.0 inside step 1, 1e-12 of a step apart.
    a = ev.logic_level(1.0 + (t - 0.005) * 100.0, 1.0)
    b = ev.logic_level(1.0 + (t - 0.005 - 1e-14) * 100.0, 1.0)
    assert a.alpha[1] < b.alpha[1]
    assert ev.logic_and(a, b).alpha[1] == b.alpha[1]
    assert ev.logic_or(a, b).alpha[1] == a.alpha[1]
    assert ev.logic_nor(a, b).alpha[1] == a.alpha[1]
    assert ev.logic_nand(a, b).alpha[1] == b.alpha[1]


def test_rise_and_fall_in_one_step_give_the_right_output_instant():
    rise, fall = two_step_logic(False, True, 0.2), two_step_logic(True, False, 0.8)
    # AND: 0 -> 0 with a pulse (0.2, 0.8) inside: no change; OR: 1 -> 1 likewise.
    assert not ev.logic_and(rise, fall).changed[1]
    assert not ev.logic_or(rise, fall).changed[1]
    # Rise after fall: OR goes 1 -> 0 at the fall (0.2) -> 1 at the rise (0.8): no change; AND stays 0.
    late_rise, early_fall = two_step_logic(False, True, 0.8), two_step_logic(True, False, 0.2)
    assert not ev.logic_or(late_rise, early_fall).changed[1]
    # XOR with a at 1 -> 0 and b at 0 -> 0: a single change keeps its instant.
    single = ev.logic_xor(early_fall, two_step_logic(False, False, 1.0))
    assert single.changed[1] and single.alpha[1] == 0.2


def test_not_inverts_and_keeps_the_instant():
    a = two_step_logic(False, True, 0.37)
    out = ev.logic_not(a)
    assert out.level.tolist() == [True, False]
    assert out.alpha[1] == 0.37
    assert ev.edges(out, ev.FALLING).times_s(0.01) == pytest.approx([0.0037])


def test_whole_signal_gates_match_the_per_step_primitive_on_random_signals():
    rng = np.random.default_rng(11)
    n = 2000
    a = ev.LogicSignal(level=rng.random(n) < 0.5, alpha=np.round(rng.random(n), 1))
    b = ev.LogicSignal(level=rng.random(n) < 0.5, alpha=np.round(rng.random(n), 1))
    a = ev.LogicSignal(level=a.level, alpha=np.where(a.changed, a.alpha, 1.0))
    b = ev.LogicSignal(level=b.level, alpha=np.where(b.changed, b.alpha, 1.0))
    gates = {ev.AND: ev.logic_and, ev.OR: ev.logic_or, ev.NAND: ev.logic_nand, ev.NOR: ev.logic_nor}
    gates[ev.XOR] = ev.logic_xor
    for op, gate in gates.items():
        out = gate(a, b)
        for k in range(1, n):
            level, changed, alpha = ev.gate_step(
                op, a.level[k - 1], a.level[k], a.alpha[k], b.level[k - 1], b.level[k], b.alpha[k]
            )
            assert (out.level[k], out.changed[k]) == (level, changed)
            if changed:
                assert out.alpha[k] == alpha


def test_and_of_two_comparators_triggers_a_latch_at_the_later_crossing():
    step_s = 0.1
    t = np.arange(40) * step_s
    ramp = 2.0 * t
    both = ev.logic_and(ev.logic_level(t, 1.23), ev.logic_level(t, 1.27))
    held = ev.latch(ramp, ev.edges(both, ev.RISING), compensated=True)
    assert held[-1] == pytest.approx(2.0 * 1.27, abs=1e-9)
    either = ev.logic_or(ev.logic_level(t, 1.23), ev.logic_level(t, 1.27))
    assert ev.latch(ramp, ev.edges(either), compensated=True)[-1] == pytest.approx(2.0 * 1.23, abs=1e-9)


# ---------------------------------------------------------------- reset integrator, external reset


@pytest.mark.parametrize("method", [FORWARD_EULER, TRAPEZOIDAL])
def test_externally_reset_integrator_integrates_from_the_event(method):
    step_s = 0.01
    t = np.arange(300) * step_s
    resets = ev.compare(np.mod(t, 0.737), 0.3, ev.RISING)  # reset at 0.3, 1.037, 1.774, ...
    event_times = resets.times_s(step_s)
    assert event_times[:2] == pytest.approx([0.3, 1.037], abs=1e-9)
    u = np.full(t.size, 2.0)
    compensated = ev.reset_integrator(u, step_s, resets, method, compensated=True)
    conventional = ev.reset_integrator(u, step_s, resets, method, compensated=False)
    last_event = np.array([event_times[event_times <= tk + 1e-12].max(initial=0.0) for tk in t])
    assert np.abs(compensated - 2.0 * (t - last_event)).max() < 1e-9
    # Conventional restarts from the step after the event: up to one step of input lost per reset.
    grid_event = np.array([t[np.flatnonzero(resets.fired & (t <= tk + 1e-12))].max(initial=0.0) for tk in t])
    assert np.abs(conventional - 2.0 * (t - grid_event)).max() < 1e-9
    # Events at 0.3 (on the grid), 1.037, 1.774, 2.511: 0, 3, 6, 9 ms before the next step, at input 2.
    assert np.abs(conventional - compensated).max() == pytest.approx(2.0 * 0.009, abs=1e-9)


def test_trapezoidal_external_reset_is_exact_for_a_linear_input():
    step_s = 0.02
    t = np.arange(100) * step_s
    resets = ev.compare(t, 0.913)
    y = ev.reset_integrator(t.copy(), step_s, resets, TRAPEZOIDAL, compensated=True)
    after = t >= 0.913
    assert np.abs(y[after] - (t[after] ** 2 - 0.913**2) / 2).max() < 1e-12


def test_reset_integrator_rejects_bad_inputs():
    events = ev.compare(np.arange(5.0), 2.5)
    with pytest.raises(UserInputError, match="step_s"):
        ev.reset_integrator(np.ones(5), 0.0, events)
    with pytest.raises(UserInputError, match="method"):
        ev.reset_integrator(np.ones(5), 0.1, events, method="backward_euler")
    with pytest.raises(UserInputError, match="one entry per sample"):
        ev.reset_integrator(np.ones(4), 0.1, events)
    with pytest.raises(UserInputError, match="threshold must be > reset_value"):
        ev.self_reset_integrator(np.ones(5), 0.1, 0.0)
    with pytest.raises(UserInputError, match="threshold"):
        ev.self_reset_integrator(np.ones(5), 0.1, math.nan)


# ---------------------------------------------------------------- self-resetting integrator, constant input


def constant_input_cases():
    """(input, threshold, step, duration): the source's case, exact multiples of the step, and a spread."""
    cases = [
        (1.0, 0.505, 0.01, 10.0),
        (1.0, 0.5, 0.01, 10.0),
        (1.0, 0.3, 0.1, 7.0),
        (2.0, 0.02, 0.01, 3.0),
        (1.0, 1.0, 0.001, 20.0),
        (0.7, 0.21, 0.03, 9.99),
        (3.0, 0.01, 0.0025, 2.0),
    ]
    rng = np.random.default_rng(20261212)
    for _ in range(60):
        input_value = float(rng.uniform(0.1, 5.0))
        threshold = float(rng.uniform(0.01, 3.0))
        step = float(rng.uniform(0.0005, 0.2)) * min(1.0, threshold / input_value)
        cases.append((input_value, threshold, step, float(rng.uniform(1.0, 30.0))))
    return cases


@pytest.mark.parametrize("method", [FORWARD_EULER, TRAPEZOIDAL])
def test_compensated_self_reset_is_exact_at_every_step_for_any_threshold_and_step(method):
    for input_value, threshold, step_s, duration_s in constant_input_cases():
        n = int(duration_s / step_s)
        t = np.arange(n + 1) * step_s
        trace = ev.self_reset_integrator(np.full(n + 1, input_value), step_s, threshold, method)
        error = np.abs(trace.output - theoretical_sawtooth(t, input_value, threshold))
        assert error.max() < 1e-9, (input_value, threshold, step_s, duration_s)
        period = threshold / input_value
        expected = period * np.arange(1, trace.resets.fired.sum() + 1)
        assert np.abs(trace.resets.times_s(step_s) - expected).max(initial=0.0) < 1e-9
        first, last = error[t < period], error[t >= t[-1] - period]
        assert last.max() < 1e-9 and first.max() < 1e-9


def test_compensated_self_reset_wraps_when_a_step_spans_several_periods():
    step_s, threshold = 0.1, 0.03  # 3.33 periods per step
    t = np.arange(51) * step_s
    trace = ev.self_reset_integrator(np.ones(51), step_s, threshold, TRAPEZOIDAL)
    assert np.abs(trace.output - theoretical_sawtooth(t, 1.0, threshold)).max() < 1e-9
    assert trace.resets_per_step[1:].tolist().count(3) + trace.resets_per_step[1:].tolist().count(4) == 50
    assert trace.resets_per_step.sum() == int(5.0 / threshold + 1e-9)


@pytest.mark.parametrize(
    ("input_value", "threshold", "step_s"),
    [(1.0, 0.505, 0.01), (2.0, 0.3, 0.007), (0.5, 0.123, 0.02)],
)
def test_conventional_self_reset_walks_by_the_by_hand_amount(input_value, threshold, step_s):
    # By hand: the state grows by input*step per step and restarts from 0 on the grid, so every
    # cycle takes m = ceil(threshold / (input*step)) steps: 0.505/0.01 -> 51 steps = 0.51 s against
    # 0.505 s, 5 ms late per cycle; 0.3/0.014 -> 22 steps = 0.154 s against 0.15 s, 4 ms;
    # 0.123/0.01 -> 13 steps = 0.26 s against 0.246 s, 14 ms.
    steps_per_cycle = math.ceil(threshold / (input_value * step_s))
    drift_s = steps_per_cycle * step_s - threshold / input_value
    n = int(10.0 / step_s)
    for method in (FORWARD_EULER, TRAPEZOIDAL):
        trace = ev.self_reset_integrator(
            np.full(n + 1, input_value), step_s, threshold, method, compensated=False
        )
        times = trace.resets.times_s(step_s)
        index = np.arange(1, times.size + 1)
        assert np.abs(times - index * steps_per_cycle * step_s).max() < 1e-9
        errors = times - index * threshold / input_value
        assert np.abs(np.diff(errors) - drift_s).max() < 1e-9
        assert errors[-1] == pytest.approx(times.size * drift_s, abs=1e-9)


def test_conventional_reset_on_an_exact_multiple_does_not_walk():
    trace = ev.self_reset_integrator(np.ones(1001), 0.01, 0.5, FORWARD_EULER, compensated=False)
    assert trace.resets.times_s(0.01) == pytest.approx(0.5 * np.arange(1, 21), abs=1e-9)


# ---------------------------------------------------------------- self-resetting integrator, sine input

SINE_PERIOD_S = 0.8
SINE_THRESHOLD = 0.505


def sine_input(t):
    return 1.0 + 0.5 * np.sin(2 * np.pi * t / SINE_PERIOD_S)


def sine_integral(t):
    return t + 0.5 * SINE_PERIOD_S / (2 * np.pi) * (1.0 - np.cos(2 * np.pi * t / SINE_PERIOD_S))


def sine_errors(method, step_s, duration_s=10.0):
    """(largest value error at the step instants, largest reset-time error) against the exact solution.

    The value error is taken around the sawtooth's wrap (distance on the circle of circumference
    threshold), so a step instant that falls between the true and the simulated reset is measured
    by how far apart the two states are, not by the jump.
    """
    n = int(round(duration_s / step_s))
    t = np.arange(n + 1) * step_s
    trace = ev.self_reset_integrator(sine_input(t), step_s, SINE_THRESHOLD, method)
    exact = np.mod(sine_integral(t), SINE_THRESHOLD)
    diff = np.mod(trace.output - exact + SINE_THRESHOLD / 2, SINE_THRESHOLD) - SINE_THRESHOLD / 2
    sim_times = trace.resets.times_s(step_s)
    true_times = np.array(
        [
            brentq(lambda x, i=i: sine_integral(x) - i * SINE_THRESHOLD, 0.0, duration_s + 1.0, xtol=1e-14)
            for i in range(1, sim_times.size + 1)
        ]
    )
    return np.abs(diff).max(), np.abs(sim_times - true_times).max()


@pytest.mark.parametrize(("method", "order"), [(FORWARD_EULER, 1), (TRAPEZOIDAL, 2)])
def test_sine_input_error_shrinks_with_the_step_as_the_order_predicts(method, order):
    steps = [0.01, 0.005, 0.0025]
    value_errors, time_errors = zip(*(sine_errors(method, h) for h in steps), strict=True)
    for coarse, fine in zip(value_errors, value_errors[1:], strict=False):
        assert 2**order * 0.8 < coarse / fine < 2**order * 1.25
    for coarse, fine in zip(time_errors, time_errors[1:], strict=False):
        assert 2**order * 0.7 < coarse / fine < 2**order * 1.4


@pytest.mark.parametrize("method", [FORWARD_EULER, TRAPEZOIDAL])
def test_sine_input_error_stays_bounded_over_time(method):
    # Sixteen times longer, the worst errors stay where they were (the phases repeat; nothing piles up).
    short_value, short_time = sine_errors(method, 0.01, duration_s=10.0)
    long_value, long_time = sine_errors(method, 0.01, duration_s=160.0)
    assert long_value < 1.05 * short_value
    assert long_time < 1.05 * short_time
