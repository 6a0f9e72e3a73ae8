"""Truck presets, their validation, and the VECTO truck seen through the engine model."""

import dataclasses
import math

import numpy as np
import pytest

from server.errors import UserInputError
from server.paths import vecto_dir
from server.sim.plant import engine as en
from server.sim.trucks.params import EngineCurves, Vehicle, shaft_from_natural_frequency
from server.sim.trucks.presets import DEFAULT_TRUCK, load_truck


@pytest.fixture(scope="module")
def preset():
    return load_truck(DEFAULT_TRUCK)


def test_default_preset_matches_the_om502_class_v8_and_40_t(preset):
    engine = preset.engine
    assert engine.cylinders == 8 and engine.firing_interval_deg == 90.0
    assert engine.displacement_l == pytest.approx(15.93, abs=0.01)
    assert 560.0 <= engine.idle_speed_rpm <= 600.0
    curves = engine.curves
    speed = np.array(curves.speed_rpm)
    torque = np.array(curves.full_load_torque_nm)
    plateau = (speed >= 1080.0) & (speed <= 1300.0)
    assert np.all(torque[plateau] == 2700.0)
    fine = np.linspace(speed[0], speed[-1], 2000)
    power_kw = np.interp(fine, speed, torque) * fine * math.pi / 30.0 / 1000.0
    assert power_kw.max() == pytest.approx(420.0, rel=0.01)
    assert len(preset.gearbox.gears) == 16
    assert preset.vehicle.total_mass_kg == 40000.0


def test_full_load_quantity_gives_the_full_load_torque_at_every_curve_point(preset):
    engine = preset.engine
    for n, full in zip(engine.curves.speed_rpm, engine.curves.full_load_torque_nm, strict=True):
        q = en.full_load_quantity_mg(engine, n)
        assert en.mean_crank_torque_nm(engine, np.full(8, q), n) == pytest.approx(full, abs=1e-9)


def test_negative_mass_is_refused_naming_the_field(preset):
    with pytest.raises(UserInputError, match=r"vehicle.payload_kg must be a finite number >= 0, got -1"):
        dataclasses.replace(preset.vehicle, payload_kg=-1.0)


def test_non_monotonic_curve_is_refused_naming_the_point():
    with pytest.raises(UserInputError, match=r"engine.curves.speed_rpm must increase strictly: point 2"):
        EngineCurves((600.0, 1000.0, 900.0), (1000.0, 2000.0, 2000.0), (-100.0, -120.0, -130.0), (0.6,) * 3)


def test_positive_drag_torque_is_refused():
    with pytest.raises(UserInputError, match=r"drag_torque_nm\[1\] must be <= 0"):
        EngineCurves((600.0, 1000.0), (1000.0, 2000.0), (-100.0, 5.0), (0.6, 0.6))


def test_firing_order_must_name_every_cylinder_once(preset):
    with pytest.raises(UserInputError, match=r"engine.firing_order must name each cylinder 1..8 once"):
        dataclasses.replace(preset.engine, firing_order=(1, 5, 7, 2, 6, 3, 4, 4))


def test_axle_shares_must_sum_to_one(preset):
    axles = preset.vehicle.axles[:2]
    with pytest.raises(UserInputError, match=r"weight_share must sum to 1"):
        Vehicle(7100.0, 0.0, 0.0, 6.0, 0.49, axles, 2e5)


def test_unknown_truck_lists_the_presets():
    with pytest.raises(UserInputError, match=r"truck must be a preset \(v8_420kw_40t\) or a VECTO job"):
        load_truck("v12_monster")


def test_missing_vecto_job_names_the_file(tmp_path):
    missing = tmp_path / "nothing.vecto"
    with pytest.raises(UserInputError, match=r"nothing.vecto does not exist"):
        load_truck(str(missing))


def test_natural_frequency_and_relaxation_time_give_stiffness_and_damping():
    shaft = shaft_from_natural_frequency(3.0, 0.5, 1000.0, 9000.0)
    reduced = 900.0
    assert shaft.stiffness_nm_per_rad == pytest.approx(reduced * (2 * math.pi * 3.0) ** 2)
    assert shaft.damping_nm_s_per_rad == pytest.approx(2 * reduced / 0.5)


def _vecto_job():
    job = vecto_dir() / "truck_40t_engineering" / "40t_Long_Haul_Truck.vecto"
    if not job.is_file():
        pytest.skip(f"VECTO reference data not found at {job} (set HILBENCH_VECTO_DIR)")
    return job


def _read_vfld(path):
    rows = np.genfromtxt(path, delimiter=",", skip_header=1, encoding="utf-8-sig")
    return rows[:, 0], rows[:, 1], rows[:, 2]


def test_imported_vecto_truck_full_load_and_drag_equal_the_file_at_every_point():
    job = _vecto_job()
    truck = load_truck(str(job))
    speed, full, drag = _read_vfld(job.parent / "40t_Long_Haul_Truck.vfld")
    engine = truck.engine
    cylinders = engine.cylinders
    for n, m_full, m_drag in zip(speed, full, drag, strict=True):
        q_full = en.full_load_quantity_mg(engine, n)
        at_full = en.mean_crank_torque_nm(engine, np.full(cylinders, q_full), n)
        assert at_full == pytest.approx(m_full, abs=1e-6)
        assert en.mean_crank_torque_nm(engine, np.zeros(cylinders), n) == pytest.approx(m_drag, abs=1e-9)


@pytest.mark.parametrize("rpm", [1000.0, 1800.0])
def test_imported_vecto_engine_in_the_kernel_gives_the_files_full_load_torque(rpm):
    """The 6-cylinder VECTO engine at a held speed, full-load quantity: the kernel's mean crank torque
    over whole cycles equals the .vfld value."""
    from server.sim.plant.stepper import Plant

    job = _vecto_job()
    truck = load_truck(str(job))
    speed, full, _ = _read_vfld(job.parent / "40t_Long_Haul_Truck.vfld")
    expected = float(np.interp(rpm, speed, full))
    q = en.full_load_quantity_mg(truck.engine, rpm)
    plant = Plant(truck)
    plant.reset(engine_speed_rpm=rpm, inputs={"engine_speed_hold_rpm": rpm, "injection_quantity_mg": q,
                                              "clutch": 0.0})
    steps = round(120.0 / rpm / plant.step_s)
    plant.advance(steps)
    out = np.zeros((4 * steps, len(plant.signal_names)))
    plant.advance(4 * steps, out)
    mean = out[:, plant.signal_names.index("engine_torque_nm")].mean()
    assert mean == pytest.approx(expected, rel=0.01)
