"""Drive chain: losses, clutch lock inside the step, shifts that interrupt torque, two-mass oscillation."""

import dataclasses
import math

import numpy as np
import pytest

from server.paths import vecto_dir
from server.sim.plant import drivetrain as dt
from server.sim.plant import vehicle as vh
from server.sim.plant.stepper import Plant, ScheduleEntry, run_schedule
from server.sim.trucks.presets import DEFAULT_TRUCK, load_truck


@pytest.fixture(scope="module")
def truck():
    return load_truck(DEFAULT_TRUCK)


def test_efficiency_gear_loses_exactly_one_minus_eta_of_the_torque(truck):
    grids, axes = dt.loss_tables(truck)
    eta = truck.gearbox.gears[2].efficiency
    for torque in (-3000.0, -10.0, 0.0, 250.0, 2700.0):
        loss = dt.loss_torque_nm(3, 150.0, torque, grids, axes)
        assert loss == pytest.approx((1 - eta) * abs(torque), abs=1e-9)
    # seen from the output, the input torque is T_out / eta (to second order in 1 - eta)
    loss = dt.input_loss_torque_nm(3, 150.0, 2000.0, grids, axes)
    assert 2000.0 + loss == pytest.approx(2000.0 / eta, rel=1e-3)


def test_vecto_loss_map_is_reproduced_at_the_files_points():
    job = vecto_dir() / "truck_40t_engineering" / "40t_Long_Haul_Truck.vecto"
    if not job.is_file():
        pytest.skip(f"VECTO reference data not found at {job} (set HILBENCH_VECTO_DIR)")
    truck = load_truck(str(job))
    loss_map = truck.gearbox.gears[0].loss_map
    grids, axes = dt.loss_tables(truck)
    speed = np.array(loss_map.input_speed_rpm) * math.pi / 30.0
    looked_up = np.array([dt.loss_torque_nm(1, s, t, grids, axes)
                          for s, t in zip(speed, loss_map.input_torque_nm, strict=True)])
    assert np.abs(looked_up - np.array(loss_map.torque_loss_nm)).max() < 0.01 * max(loss_map.torque_loss_nm)


def test_retarder_torque_rises_with_the_square_of_speed_up_to_its_maximum(truck):
    dp = dt.drivetrain_params(truck)
    full = truck.retarder.full_torque_speed_rpm * math.pi / 30.0
    top = truck.retarder.max_torque_nm
    assert dt.retarder_torque_nm(1.0, 0.5 * full, dp) == pytest.approx(0.25 * top)
    assert dt.retarder_torque_nm(1.0, 2.0 * full, dp) == pytest.approx(top)
    assert dt.retarder_torque_nm(0.4, 2.0 * full, dp) == pytest.approx(0.4 * top)


def _launch(truck, step_s, compensate):
    """Clutch engaged on a slipping drive train: engine at 800 rpm, gear 3 at 10 km/h (1625 rpm)."""
    plant = Plant(truck, step_s=step_s, compensate=compensate)
    plant.reset(engine_speed_rpm=800.0, vehicle_speed_kmh=10.0, gear=3,
                inputs={"injection_quantity_mg": 60.0, "clutch": 1.0})
    before = plant.energy_balance_j()["clutch_loss_j"]
    result = run_schedule(plant, [], 1.0, decimation=round(0.01 / step_s))
    return result, plant.energy_balance_j()["clutch_loss_j"] - before


def test_clutch_slips_then_locks_and_its_lock_is_located_inside_the_step(truck):
    result, _ = _launch(truck, 500e-6, True)
    locked = result.column("clutch_locked")
    assert locked[0] == 0.0 and locked[-1] == 1.0
    late = result.column("time_s") > 0.5
    assert np.all(locked[late] == 1.0)
    engine = result.column("engine_speed_rpm")
    gearbox = result.column("gearbox_input_speed_rpm")
    assert np.array_equal(engine[late], gearbox[late])
    assert np.all(engine[locked == 0.0] != gearbox[locked == 0.0])
    _, fine = _launch(truck, 50e-6, True)
    _, compensated = _launch(truck, 2e-3, True)
    _, conventional = _launch(truck, 2e-3, False)
    assert abs(compensated - fine) < 0.2 * abs(conventional - fine)


def test_shift_interrupts_the_torque_for_the_shift_time(truck):
    plant = Plant(truck)
    plant.reset(vehicle_speed_kmh=30.0, gear=8, inputs={"injection_quantity_mg": 150.0})
    schedule = [ScheduleEntry(1.0, {"gear": 9, "injection_quantity_mg": 20.0})]
    result = run_schedule(plant, schedule, 3.0)
    time = result.column("time_s")
    gear = result.column("gear")
    shaft = result.column("driveshaft_torque_nm")
    shifting = (time > 1.0) & (time < 1.0 + truck.gearbox.shift_time_s)
    assert np.all(gear[shifting] == 0.0) and np.all(shaft[shifting] == 0.0)
    assert gear[time < 1.0].min() == 8.0
    assert np.all(gear[time >= 1.0 + truck.gearbox.shift_time_s] == 9.0)
    assert shaft[(time > 0.5) & (time < 1.0)].min() > 1000.0


def test_shift_end_between_grid_points_is_located_inside_the_step(truck):
    odd = dataclasses.replace(truck, gearbox=dataclasses.replace(truck.gearbox, shift_time_s=0.3337))

    def end_state(step_s, compensate):
        plant = Plant(odd, step_s=step_s, compensate=compensate)
        plant.reset(vehicle_speed_kmh=30.0, gear=8, inputs={"injection_quantity_mg": 120.0})
        run_schedule(plant, [ScheduleEntry(0.5, {"gear": 9})], 1.5, decimation=100)
        return plant.x.copy()

    fine = end_state(50e-6, True)
    compensated = end_state(2e-3, True)
    conventional = end_state(2e-3, False)
    speed = 4  # vehicle speed state index
    assert abs(compensated[speed] - fine[speed]) < 0.3 * abs(conventional[speed] - fine[speed])


def test_two_mass_oscillator_rings_at_its_natural_frequency(truck):
    gear = 8
    plant = Plant(truck, step_s=500e-6)
    plant.reset(vehicle_speed_kmh=40.0, gear=gear, inputs={"injection_quantity_mg": 120.0})
    result = run_schedule(plant, [], 4.0, decimation=4)
    shaft = result.column("driveshaft_torque_nm")
    time = result.column("time_s")
    ratio = truck.gearbox.gears[gear - 1].ratio * truck.axle.ratio
    engine_side = (truck.engine.inertia_kg_m2 + truck.gearbox.input_inertia_kg_m2) * ratio**2
    vehicle_side = vh.vehicle_params(truck)[vh.VP_EQUIVALENT_MASS_KG] * truck.vehicle.dynamic_radius_m**2
    reduced = engine_side * vehicle_side / (engine_side + vehicle_side)
    k, c = truck.shaft.stiffness_nm_per_rad, truck.shaft.damping_nm_s_per_rad
    omega_n = math.sqrt(k / reduced)
    zeta = c / (2.0 * math.sqrt(k * reduced))
    expected_hz = omega_n * math.sqrt(1 - zeta**2) / (2 * math.pi)
    detrended = shaft - np.polyval(np.polyfit(time, shaft, 2), time)
    spectrum = np.abs(np.fft.rfft(detrended * np.hanning(detrended.size), n=16 * detrended.size))
    freqs = np.fft.rfftfreq(16 * detrended.size, d=time[1] - time[0])
    band = (freqs > 1.0) & (freqs < 20.0)
    peak_hz = freqs[band][np.argmax(spectrum[band])]
    assert peak_hz == pytest.approx(expected_hz, rel=0.03)
