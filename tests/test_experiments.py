"""The source's three experiments (Figs. 15-17) as closed-loop profiles; effects measured on the recording."""

import numpy as np
import pytest

from server.sim.scenarios.profiles import load_drive_profile, run_drive_profile


def run(name: str):
    outcome = run_drive_profile(load_drive_profile(name))
    failed = [e for e in outcome.expectations if not e["passed"]]
    assert outcome.result.success and not failed, failed
    return outcome.result


def window(result, name: str, a: float, b: float) -> np.ndarray:
    t = result.column("time_s")
    return result.column(name)[(t >= a) & (t < b)]


def dominant_frequency_hz(signal: np.ndarray, sample_s: float, trend_degree: int = 1) -> float:
    """The strongest frequency of a signal less its polynomial trend (zero-padded FFT, 0.5..20 Hz)."""
    k = np.arange(signal.size)
    x = signal - np.polyval(np.polyfit(k, signal, trend_degree), k)
    spectrum = np.abs(np.fft.rfft(x * np.hanning(x.size), n=8192))
    freq = np.fft.rfftfreq(8192, sample_s)
    band = (freq >= 0.5) & (freq <= 20.0)
    return float(freq[band][np.argmax(spectrum[band])])


def amplitude_at(signal: np.ndarray, frequency_hz: float, sample_s: float) -> float:
    """Amplitude of one frequency's component (lock-in: projection on the complex exponential)."""
    t = np.arange(signal.size) * sample_s
    return float(2.0 * abs(np.mean((signal - signal.mean()) * np.exp(-2j * np.pi * frequency_hz * t))))


def test_idle_injector_cutoff_drops_once_per_cycle_and_the_governor_raises_the_others_by_8_7():
    r = run("idle_injector_cutoff")
    before = window(r, "injection_quantity_mg", 2.0, 3.0).mean()
    after = window(r, "injection_quantity_mg", 7.0, 10.0).mean()
    assert after / before == pytest.approx(8 / 7, rel=0.02)
    speed = window(r, "engine_speed_rpm", 7.0, 10.0)
    assert speed.mean() == pytest.approx(window(r, "engine_speed_rpm", 2.0, 3.0).mean(), abs=1.0)
    # the dip repeats once per 720 deg: the speed's strongest ripple is at the cycle frequency
    cycle_hz = speed.mean() / 120.0
    assert dominant_frequency_hz(speed, 0.01) == pytest.approx(cycle_hz, rel=0.05)
    # with all eight firing there is (almost) no ripple at the cycle frequency
    healthy = window(r, "engine_speed_rpm", 0.5, 3.0)
    assert amplitude_at(healthy, cycle_hz, 0.01) < 0.2 * amplitude_at(speed, cycle_hz, 0.01)
    (dtc,) = r.dtcs
    assert dtc.code == "P0204" and 3.0 < dtc.set_time_s < 3.2
    assert [(e.target, e.kind, e.time_s) for e in r.fault_events] == [("cyl4", "injector_off", 3.0)]


@pytest.mark.slow
def test_full_power_acceleration_shifts_oscillates_smoke_limits_and_the_limiter_holds():
    r = run("full_power_acceleration_40t")
    t, gear, clutch = r.column("time_s"), r.column("gear"), r.column("clutch")
    engaged = [k for k in np.nonzero((gear[1:] > 0) & (gear[:-1] == 0))[0] + 1]
    upshifts = [k for k in engaged if k > 0 and gear[k] > gear[:k][gear[:k] > 0].max(initial=0)]
    assert len(upshifts) >= 2
    frequencies = []
    for k in upshifts[1:4]:
        closed = k + int(np.argmax(clutch[k:] >= 1.0))
        torque = window(r, "driveshaft_torque_nm", t[closed], t[closed] + 1.5)
        # the oscillation rides on the torque's rise along the engine's PT1 build-up: a curved trend
        frequencies.append(dominant_frequency_hz(torque, 0.01, trend_degree=2))
    assert any(1.5 <= f <= 6.0 for f in frequencies), frequencies
    smoke = window(r, "smoke_limited", 0.0, 30.0)
    assert smoke.max() == 1.0
    boost = r.column("charge_air_pressure_bar")
    first_smoke = t[np.argmax(r.column("smoke_limited") > 0)]
    assert boost[t == first_smoke][0] < boost.max() - 0.5  # smoke limits while the boost is still building
    assert window(r, "vehicle_speed_kmh", 70.0, 100.0).mean() == pytest.approx(85.0, abs=1.5)
    assert r.column("vehicle_speed_kmh").max() < 87.0


@pytest.mark.slow
def test_cruise_control_on_gradients_orders_the_torque_and_holds_the_speed():
    r = run("cruise_control_gradient")
    flat = window(r, "engine_torque_nm", 30.0, 60.0).mean()
    downhill = window(r, "engine_torque_nm", 80.0, 110.0).mean()
    uphill = window(r, "engine_torque_nm", 140.0, 180.0).mean()
    assert downhill < flat < uphill
    for a, b in ((30, 60), (80, 110), (140, 180)):
        assert window(r, "vehicle_speed_kmh", a, b).mean() == pytest.approx(60.0, abs=3.0)
    assert window(r, "engine_brake_request", 80.0, 110.0).mean() > 0.3  # downhill the FMR brakes


# cycle -> lowest speed it must reach, km/h. On the grades the 40 t truck's 324 kW limit it: its steady
# top speed is about P * eta / (m g (grade + c_r)) = 50 km/h on 5 % and 26 km/h on 10 %, and within the
# cycle's 1 km it gets most of the way there.
VECTO_CYCLES = {
    "Cycle_Accelerate_0_85_level": 82.0,
    "Cycle_Accelerate_0_85_uphill_5": 40.0,
    "Cycle_Accelerate_0_85_uphill_10": 18.0,
    "Cycle_Drive_stop_85_stop_85_level": 82.0,
}


@pytest.mark.slow
@pytest.mark.parametrize("cycle_name", VECTO_CYCLES)
def test_the_vecto_truck_follows_vectos_cycles_to_the_end_without_stalling(cycle_name):
    from server.paths import vecto_dir
    from server.sim.scenarios.profiles import cycle_profile

    job = vecto_dir() / "truck_40t_engineering" / "40t_Long_Haul_Truck.vecto"
    cycle_path = vecto_dir() / "cycles_driver_strategy" / f"{cycle_name}.vdri"
    if not (job.exists() and cycle_path.exists()):
        pytest.skip(f"VECTO data not found at {vecto_dir()}")
    profile = cycle_profile(str(cycle_path))
    outcome = run_drive_profile(profile, truck=str(job))
    r = outcome.result
    t, speed = r.column("time_s"), r.column("vehicle_speed_kmh")
    assert r.success and outcome.result.dtcs == ()
    assert r.column("distance_m")[-1] >= profile.cycle.end  # to the end of the cycle
    assert r.column("engine_speed_rpm")[t > 1.0].min() > 400.0  # never stalled (VECTO idle: 560 rpm)
    reached = speed.max()
    print(f"{cycle_name}: reached {reached:.1f} km/h of {profile.cycle.max_speed_kmh:g} "
          f"at {t[np.argmax(speed)]:.1f} s, end at {t[-1]:.1f} s")
    assert VECTO_CYCLES[cycle_name] <= reached <= profile.cycle.max_speed_kmh + 1.0


@pytest.mark.slow
def test_full_power_with_the_identified_lolimot_turbo_builds_boost_like_the_physical_one(tmp_path):
    from server.sim.identify.turbo import identify_turbo, physical_training_data, physical_validation_data
    from server.sim.plant.turbo import TurboParams

    params = TurboParams()
    identified = identify_turbo(physical_training_data(params, 0.2), physical_validation_data(params, 0.2))
    identified.model.save(tmp_path / "turbo.npz")
    profile = tmp_path / "full_power_lolimot.yaml"
    text = (load_drive_profile("full_power_acceleration_40t").path.read_text()
            .replace("truck: v8_420kw_40t", "truck: v8_420kw_40t\nturbo: lolimot:turbo.npz"))
    profile.write_text(text)
    surrogate = run_drive_profile(load_drive_profile(str(profile)), duration_s=40.0).result
    physical = run_drive_profile(load_drive_profile("full_power_acceleration_40t"), duration_s=40.0).result
    t = physical.column("time_s")
    # in gear in both runs: while a shift cuts the fuel at full speed the physical boost falls faster than
    # the identified model's, whose training excitation never cuts the fuel (a fifth of this run shifts)
    later = (t > 15.0) & (physical.column("gear") > 0) & (surrogate.column("gear") > 0)
    gap = np.abs(surrogate.column("charge_air_pressure_bar") - physical.column("charge_air_pressure_bar"))
    assert np.median(gap[later]) < 0.1  # the source's 0.1 bar
    assert surrogate.column("smoke_limited")[t < 30.0].max() == 1.0
    final_kmh = physical.column("vehicle_speed_kmh")[-1]
    assert surrogate.column("vehicle_speed_kmh")[-1] == pytest.approx(final_kmh, abs=3.0)
