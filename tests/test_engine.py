"""Crank-angle cylinder torque: exact work per step, zero-mean basic torque, map mean, cylinder cut."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from server.sim.plant import engine as en
from server.sim.plant import kernel as md
from server.sim.plant.stepper import Plant
from server.sim.trucks.presets import DEFAULT_TRUCK, load_truck

FOUR_PI = 4.0 * math.pi


@pytest.fixture(scope="module")
def truck():
    return load_truck(DEFAULT_TRUCK)


@pytest.fixture(scope="module")
def ep(truck):
    return en.engine_params(truck.engine)


def _quad_work(ep, start, span, omega, m_ind, pressure_pa, friction):
    def torque(phi):
        return en.cylinder_torque_nm(phi % FOUR_PI, omega, m_ind, pressure_pa, friction, ep)

    breaks = [k * math.pi for k in range(9) if start < k * math.pi < start + span]
    return quad(torque, start, start + span, points=breaks or None, limit=400, epsabs=1e-10)[0]


@pytest.mark.parametrize(
    ("start", "span"),
    [(0.1, 0.2), (3.0, 0.3), (6.1, 0.5), (9.3, 0.4), (12.4, 0.3), (2.5, 7.0), (0.0, FOUR_PI - 1e-9)],
)
def test_step_work_equals_the_integral_of_the_pointwise_torque(ep, start, span):
    exact = en.cylinder_work_j(start, span, 180.0, 320.0, 2.4e5, 22.0, ep)
    assert exact == pytest.approx(_quad_work(ep, start, span, 180.0, 320.0, 2.4e5, 22.0), abs=1e-8, rel=1e-11)


def test_basic_torque_alone_has_zero_mean_over_a_cycle(ep):
    work = en.cylinder_work_j(0.0, FOUR_PI - 1e-12, 150.0, 0.0, 2.0e5, 0.0, ep)
    assert abs(work) < 1e-6
    pointwise = _quad_work(ep, 0.0, FOUR_PI, 150.0, 0.0, 2.0e5, 0.0)
    assert abs(pointwise) < 1e-6
    peak = max(abs(en.basic_torque_nm(phi, 150.0, 2.0e5, ep)) for phi in np.linspace(0, FOUR_PI, 721))
    assert peak > 500.0  # it is not zero, only its mean


def test_effective_torque_has_the_map_mean_and_its_peak_at_phi_max(truck, ep):
    m_ind = 350.0
    mean = en.cylinder_work_j(2 * math.pi, math.pi, 0.0, m_ind, 1.0e5, 0.0, ep)
    mean -= en.cylinder_work_j(2 * math.pi, math.pi, 0.0, 0.0, 1.0e5, 0.0, ep)
    assert mean / FOUR_PI == pytest.approx(m_ind, rel=1e-3)
    phis = np.linspace(2 * math.pi, 3 * math.pi, 20001)
    values = [en.effective_torque_nm(p, m_ind, ep) for p in phis]
    peak_deg = math.degrees(phis[int(np.argmax(values))] - 2 * math.pi)
    assert peak_deg == pytest.approx(truck.engine.phi_max_deg, abs=0.01)


def _held_speed_mean_torque(truck, rpm, quantities, compensate=True, step_s=500e-6, cycles=4):
    plant = Plant(truck, step_s=step_s, compensate=compensate)
    plant.reset(engine_speed_rpm=rpm, gear=0, inputs={"engine_speed_hold_rpm": rpm, "clutch": 0.0,
                                                       "injection_quantity_mg": list(quantities),
                                                       "charge_air_pressure_bar": 2.2})
    steps_per_cycle = round(120.0 / rpm / step_s)
    assert steps_per_cycle * step_s == pytest.approx(120.0 / rpm)
    plant.advance(steps_per_cycle)  # every cylinder latches its quantity once
    out = np.zeros((steps_per_cycle * cycles, len(plant.signal_names)))
    plant.advance(steps_per_cycle * cycles, out)
    return out[:, plant.signal_names.index("engine_torque_nm")].mean()


@pytest.mark.parametrize(("rpm", "quantity_mg"), [(1200.0, 200.0), (1500.0, 120.0), (600.0, 20.0)])
def test_mean_crank_torque_at_constant_speed_equals_the_map(truck, rpm, quantity_mg):
    quantities = np.full(8, quantity_mg)
    expected = en.mean_crank_torque_nm(truck.engine, quantities, rpm)
    assert _held_speed_mean_torque(truck, rpm, quantities) == pytest.approx(expected, rel=0.01)


def test_one_cylinder_cut_removes_one_eighth_of_the_effective_torque(truck):
    rpm = 1200.0
    full = np.full(8, 180.0)
    cut = full.copy()
    cut[2] = 0.0
    friction = -en.mean_crank_torque_nm(truck.engine, np.zeros(8), rpm)
    effective_full = _held_speed_mean_torque(truck, rpm, full) + friction
    effective_cut = _held_speed_mean_torque(truck, rpm, cut) + friction
    assert (effective_full - effective_cut) / effective_full == pytest.approx(1.0 / 8.0, rel=0.01)


def test_conventional_sampling_misses_the_map_more_than_the_exact_work(truck):
    rpm = 1500.0
    quantities = np.full(8, 150.0)
    expected = en.mean_crank_torque_nm(truck.engine, quantities, rpm)
    exact = _held_speed_mean_torque(truck, rpm, quantities, compensate=True, step_s=2e-3, cycles=5)
    sampled = _held_speed_mean_torque(truck, rpm, quantities, compensate=False, step_s=2e-3, cycles=5)
    assert abs(exact - expected) / expected < 1e-3
    assert abs(sampled - expected) > 3 * abs(exact - expected)


def test_firing_order_places_each_cylinder_90_degrees_apart(truck):
    offsets = en.cylinder_offsets_rad(truck.engine)
    order = [c - 1 for c in truck.engine.firing_order]
    fired = np.degrees(offsets[order])
    assert np.allclose(np.diff(fired), 90.0)


def test_crank_events_come_in_firing_order_once_per_cylinder_and_cycle(truck):
    plant = Plant(truck)
    hold = {"engine_speed_hold_rpm": 1200.0, "injection_quantity_mg": 50.0}
    plant.reset(engine_speed_rpm=1200.0, inputs=hold)
    events = plant.advance(410).crank_events  # two cycles at 1200 rpm and a little
    cylinders = [int(c) + 1 for c in events[:, 1]]
    assert len(cylinders) == 16
    start = truck.engine.firing_order.index(cylinders[0])
    expected = [truck.engine.firing_order[(start + k) % 8] for k in range(16)]
    assert cylinders == expected
    assert np.all((events[:, 2] >= 0.0) & (events[:, 2] <= 1.0))


@pytest.mark.parametrize(
    "function",
    [en.cylinder_work_j, en.cylinder_torque_nm],
)
def test_compiled_engine_functions_equal_their_python_twins(ep, function):
    if function is en.cylinder_work_j:
        args = [(phi, 0.3, 170.0, 300.0, 2.1e5, 20.0, ep) for phi in np.linspace(0, FOUR_PI - 0.31, 37)]
    else:
        args = [(phi, 170.0, 300.0, 2.1e5, 20.0, ep) for phi in np.linspace(0, FOUR_PI - 1e-9, 37)]
    for a in args:
        assert function(*a) == pytest.approx(function.py_func(*a), rel=1e-12, abs=1e-9)


def test_state_layout_keeps_the_turbo_block_apart():
    assert md.X_TURBO_START <= md.X_CHARGE_AIR_PRESSURE_PA < md.X_TURBO_END
    mechanical = {md.X_CRANK_ANGLE_RAD, md.X_ENGINE_SPEED_RAD_S, md.X_VEHICLE_SPEED_M_S, md.X_DISTANCE_M}
    assert all(i < md.X_TURBO_START for i in mechanical)
    assert md.X_ENGINE_WORK_J >= md.X_TURBO_END


def test_a_chunk_can_stop_at_each_firing_so_an_ecu_sets_the_next_quantity(truck):
    """The PLD pattern: stop at every firing TDC, set the quantity of the cylinder that fires next; each
    cylinder burns exactly the quantity set for it."""
    plant = Plant(truck)
    hold = {"engine_speed_hold_rpm": 1200.0, "injection_quantity_mg": 50.0}
    plant.reset(engine_speed_rpm=1200.0, inputs=hold)
    order = [c - 1 for c in truck.engine.firing_order]
    chosen = {}
    for k in range(9):
        chunk = plant.advance(1000, stop_on_crank_event=True)
        assert chunk.crank_events.shape[0] == 1 and chunk.steps < 1000
        fired = int(chunk.crank_events[0, 1])
        if fired in chosen:
            expected = en.indicated_torque_from_quantity_nm(chosen[fired], en.engine_params(truck.engine))
            assert plant.z[md.Z_INDICATED_TORQUE_BASE + fired] == pytest.approx(expected, rel=1e-12)
        following = order[(order.index(fired) + 1) % 8]
        chosen[following] = 20.0 + 10.0 * k
        quantities = plant.u[md.U_QUANTITY_BASE:md.U_QUANTITY_BASE + 8].copy()
        quantities[following] = chosen[following]
        plant.set_input("injection_quantity_mg", list(quantities))
    assert len(chosen) == 8
