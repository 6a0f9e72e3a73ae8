"""Each fault kind changes what the ECU reads as a real fault would, confirms its DTC, and heals."""

import numpy as np
import pytest

from server.errors import UserInputError
from server.sim.ecu.faults import (
    Diagnostics,
    FaultRelays,
    FaultSchedule,
    ScheduledFault,
    SensorFault,
    apply_sensor_fault_v,
    debounce_step,
    dtc_number,
    ecu_cross_checks,
    plausibility_step,
)
from server.sim.ecu.sensors import AnalogSensors

TASK_S = 0.01
CYLINDERS = 8
# charge air at ambient (engine idling), warm engine, pedal released, truck standing
HEALTHY = {
    "charge_air_pressure_bar": 1.0,
    "charge_air_temperature_degc": 35.0,
    "fuel_temperature_degc": 40.0,
    "coolant_temperature_degc": 85.0,
    "pedal": 0.2,
    "pedal_redundant": 0.2,
    "vehicle_speed_kmh": 0.0,
}


class Bench:
    """Sensors, relays and diagnosis run at the ECU task rate, with the cross-checks a real ECU has:
    charge-air pressure against the ambient pressure sensor at idle, pedal track 1 against track 2."""

    def __init__(self, seed: int = 11):
        self.sensors = AnalogSensors(seed=seed)
        self.names = self.sensors.names
        self.relays = FaultRelays(self.names, CYLINDERS)
        self.diagnostics = Diagnostics(self.names, CYLINDERS, TASK_S)
        self.physical = np.array([HEALTHY[name] for name in self.names])
        self.step = 0
        self.fuel_cut = False  # no valve commanded (overrun, a shift)
        self.seen: list[np.ndarray] = []
        self.used: list[np.ndarray] = []

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / TASK_S)):
            self.step += 1
            relays = self.relays
            values = self.sensors.read(self.physical, relays.kind, relays.value, relays.stuck_v)
            reference = ecu_cross_checks(self.names, values, ambient_pressure_bar=1.0, low_load=True)
            commanded = np.full(CYLINDERS, 0 if self.fuel_cut else 1, dtype=np.int64)
            current = relays.injector_enabled.copy()
            used = self.diagnostics.update(
                self.step,
                TASK_S,
                self.sensors.voltage_v,
                self.sensors.code,
                values,
                reference,
                commanded,
                current,
            )
            self.seen.append(values.copy())
            self.used.append(used.copy())

    def column(self, name: str, which: str = "seen", last_s: float = 0.5) -> np.ndarray:
        rows = self.seen if which == "seen" else self.used
        return np.array(rows[-round(last_s / TASK_S) :])[:, self.names.index(name)]


def run_fault(sensor: str, kind: SensorFault, value: float = 0.0) -> Bench:
    """1 s healthy, 1 s with the fault, 1 s healthy again (checks made along the way)."""
    bench = Bench()
    bench.run(1.0)
    assert bench.diagnostics.records == [], "a healthy bench sets no DTC"
    bench.relays.switch_sensor(sensor, kind, value)
    bench.run(1.0)
    return bench


def heal(bench: Bench, sensor: str) -> None:
    bench.relays.switch_sensor(sensor, SensorFault.NONE)
    bench.run(1.0)
    assert bench.diagnostics.active == []
    assert 2.0 < max(record.clear_time_s for record in bench.diagnostics.records) < 2.2


def only_record(bench: Bench):
    (record,) = bench.diagnostics.records
    assert 1.0 < record.set_time_s < 1.6
    assert record.clear_time_s is None
    return record


@pytest.mark.parametrize(
    ("sensor", "code", "check", "reads"),
    [
        ("charge_air_pressure_bar", "P0237", "range_low", 0.5 - 0.5 / (4.0 / 3.5)),  # pull-down: 0 V
        ("coolant_temperature_degc", "P0118", "range_high", -40.0 + 4.5 / (4.0 / 190)),  # NTC pull-up: 5 V
    ],
)
def test_open_circuit_reads_the_pull_level(sensor, code, check, reads):
    bench = run_fault(sensor, SensorFault.OPEN_CIRCUIT)
    assert bench.column(sensor) == pytest.approx(reads, abs=1e-9)
    record = only_record(bench)
    assert (record.code, record.source, record.check) == (code, sensor, check)
    heal(bench, sensor)


def test_short_to_ground_sets_range_low_and_uses_the_substitute_with_limp_home():
    bench = run_fault("charge_air_pressure_bar", SensorFault.SHORT_TO_GROUND)
    assert np.all(bench.sensors.code[0] == 0)
    assert (only_record(bench).code, only_record(bench).check) == ("P0237", "range_low")
    assert bench.column("charge_air_pressure_bar", "used") == pytest.approx(1.0)
    assert bench.diagnostics.limp_home
    heal(bench, "charge_air_pressure_bar")
    assert not bench.diagnostics.limp_home
    assert bench.column("charge_air_pressure_bar", "used", 0.3) == pytest.approx(1.0, abs=0.02)


def test_short_to_supply_sets_range_high():
    bench = run_fault("fuel_temperature_degc", SensorFault.SHORT_TO_SUPPLY)
    assert bench.sensors.code[bench.names.index("fuel_temperature_degc")] == 4095
    record = only_record(bench)
    assert (record.code, record.check) == ("P0183", "range_high")
    assert bench.column("fuel_temperature_degc", "used") == pytest.approx(40.0)  # substitute
    heal(bench, "fuel_temperature_degc")


def test_stuck_signal_freezes_and_is_found_frozen():
    bench = Bench()
    bench.run(1.0)
    bench.relays.switch_sensor("coolant_temperature_degc", SensorFault.STUCK)
    bench.run(0.01)
    # the engine warms up; the ECU cannot see it
    bench.physical[bench.names.index("coolant_temperature_degc")] = 95.0
    bench.run(0.99)
    seen = bench.column("coolant_temperature_degc", last_s=0.99)
    assert np.ptp(seen) == 0.0 and seen[0] == pytest.approx(85.0, abs=1.0)
    record = only_record(bench)
    assert (record.code, record.check) == ("P0116", "frozen")
    heal(bench, "coolant_temperature_degc")
    assert bench.column("coolant_temperature_degc", last_s=0.3) == pytest.approx(95.0, abs=1.0)


def test_offset_is_found_by_the_cross_check():
    bench = run_fault("charge_air_pressure_bar", SensorFault.OFFSET, 0.5)
    assert np.mean(bench.column("charge_air_pressure_bar")) == pytest.approx(1.5, abs=0.01)
    record = only_record(bench)
    assert (record.code, record.check) == ("P0236", "cross_check")
    heal(bench, "charge_air_pressure_bar")


def test_pedal_track_offset_is_found_against_the_redundant_track():
    bench = run_fault("pedal", SensorFault.OFFSET, 0.2)
    record = only_record(bench)
    assert (record.code, record.source, record.check) == ("P2138", "pedal", "cross_check")
    assert bench.column("pedal", "used") == pytest.approx(0.0)  # substitute: no torque request
    assert bench.diagnostics.limp_home
    heal(bench, "pedal")


def test_added_noise_is_found_by_the_rate_check():
    bench = run_fault("charge_air_pressure_bar", SensorFault.NOISE, 0.3)
    assert np.std(bench.column("charge_air_pressure_bar")) == pytest.approx(0.3, rel=0.3)
    first, *others = bench.diagnostics.records
    assert (first.code, first.check) == ("P0236", "rate")
    assert 1.0 < first.set_time_s < 1.3
    assert {record.code for record in others} <= {"P0236"}  # the cross-check may trip on the noise too
    heal(bench, "charge_air_pressure_bar")


def test_a_short_glitch_is_held_and_debounced_not_confirmed():
    bench = Bench()
    bench.run(1.0)
    bench.relays.switch_sensor("charge_air_pressure_bar", SensorFault.SHORT_TO_GROUND)
    bench.run(0.03)
    assert bench.column("charge_air_pressure_bar", "used", 0.03) == pytest.approx(1.0, abs=0.02)  # last good
    bench.relays.switch_sensor("charge_air_pressure_bar", SensorFault.NONE)
    bench.run(0.5)
    assert bench.diagnostics.records == []


def test_switched_off_injection_valve_sets_its_circuit_code():
    bench = Bench()
    bench.run(0.5)
    bench.relays.switch_injector(4, enabled=False)
    bench.run(0.5)
    (record,) = bench.diagnostics.records
    assert (record.code, record.source, record.check) == ("P0204", "cyl4", "circuit_open")
    assert bench.diagnostics.injector_fault_mask == 0b1000
    assert not bench.diagnostics.limp_home
    bench.relays.switch_injector(4, enabled=True)
    bench.run(0.5)
    assert bench.diagnostics.active == [] and record.clear_time_s is not None
    assert bench.diagnostics.injector_fault_mask == 0


def test_a_valve_not_commanded_is_not_tested_so_its_dtc_holds_through_a_fuel_cut_off():
    bench = Bench()
    bench.relays.switch_injector(3, enabled=False)
    bench.run(0.5)
    bench.fuel_cut = True  # a shift or overrun: no pulse, no current, yet the valve is not healed
    bench.run(0.5)
    bench.fuel_cut = False
    bench.run(0.5)
    (record,) = bench.diagnostics.records
    assert record.code == "P0203" and record.clear_time_s is None


def test_schedule_switches_relays_at_whole_steps_and_reports_each_switching():
    relays = FaultRelays(AnalogSensors().names, CYLINDERS)
    schedule = FaultSchedule(
        [ScheduledFault("cyl3", "injector_off", 2.0), ScheduledFault("pedal", "offset", 1.0, 1.5, 0.1)],
        relays,
        step_s=0.001,
    )
    assert schedule.next_step(0) == 1000
    events = schedule.apply(1000, relays)
    assert [(e.time_s, e.target, e.active) for e in events] == [(1.0, "pedal", True)]
    assert relays.kind[relays.sensor_index("pedal")] == SensorFault.OFFSET
    assert schedule.next_step(1001) == 1500
    schedule.apply(1500, relays)
    assert relays.kind[relays.sensor_index("pedal")] == SensorFault.NONE
    schedule.apply(2000, relays)
    assert list(relays.injector_enabled) == [1, 1, 0, 1, 1, 1, 1, 1]
    assert schedule.next_step(2001) is None


@pytest.mark.parametrize(
    ("fault", "message"),
    [
        (ScheduledFault("boost", "open_circuit", 1.0), "unknown sensor 'boost'"),
        (ScheduledFault("pedal", "melted", 1.0), "kind must be one of"),
        (ScheduledFault("cyl9", "injector_off", 1.0), r"within \[1, 8\]"),
        (ScheduledFault("pedal", "noise", 1.0, value=0.0), "standard deviation"),
        (ScheduledFault("pedal", "stuck", 2.0, 1.0), "start_s < end_s"),
    ],
)
def test_bad_scheduled_faults_name_what_is_wrong(fault, message):
    with pytest.raises(UserInputError, match=message):
        FaultSchedule([fault], FaultRelays(AnalogSensors().names, CYLINDERS), step_s=0.001)


def test_dtc_numbers_for_can():
    assert dtc_number("P0237") == 0x0237
    assert dtc_number("P2138") == 0x2138


def test_compiled_diagnosis_kernels_equal_their_python_twins():
    limits = np.array([[0.25, 4.75, 20.0, 0.3, 25.0]] * 3)
    states = []
    for plausibility, debounce, fault in (
        (plausibility_step, debounce_step, apply_sensor_fault_v),
        (plausibility_step.py_func, debounce_step.py_func, apply_sensor_fault_v.py_func),
    ):
        last_code = np.full(3, -1, dtype=np.int64)
        same = np.zeros(3, dtype=np.int64)
        last_value = np.full(3, np.nan)
        detected = np.zeros((3, 5), dtype=np.int64)
        counter = np.zeros((3, 5), dtype=np.int64)
        confirmed = np.zeros((3, 5), dtype=np.int64)
        stream = np.random.default_rng(5)
        for _ in range(200):
            clean = zip(stream.uniform(0, 5, 3), stream.integers(0, 7, 3), strict=True)
            volts = np.array([fault(v, k, 0.3, 2.0, 5.0, 5.0, stream.normal()) for v, k in clean])
            codes = np.round(volts * 819).astype(np.int64)
            reference = np.where(stream.uniform(size=3) < 0.5, np.nan, volts + stream.normal(0, 0.3, 3))
            plausibility(volts, codes, volts, reference, limits, 0.01, last_code, same, last_value, detected)
            debounce(detected, counter, confirmed, 5)
        states.append((last_code, same, last_value, counter, confirmed))
    for a, b in zip(*states, strict=True):
        np.testing.assert_array_equal(a, b)


def test_diagnosis_step_equals_its_python_twin():
    from server.sim.ecu.faults import diagnosis_step

    results = []
    for kernel in (diagnosis_step, diagnosis_step.py_func):
        stream = np.random.default_rng(9)
        detected = np.zeros((5, 5), dtype=np.int64)
        counter = np.zeros_like(detected)
        confirmed = np.zeros_like(detected)
        before = np.zeros_like(detected)
        last_good = np.zeros(3)
        used = np.zeros(3)
        changes = []
        for _ in range(300):
            detected[:3] = stream.uniform(size=(3, 5)) < 0.3
            commanded = stream.integers(0, 2, 2)
            seen = stream.integers(0, 2, 2)
            value = stream.normal(size=3)
            changes.append(kernel(detected, counter, confirmed, before, 4, commanded, seen, value, last_good,
                                  np.array([7.0, 8.0, 9.0]), used))
        results.append((changes, detected, counter, confirmed, before, last_good, used))
    assert results[0][0] == results[1][0] and any(results[0][0])
    for a, b in zip(results[0][1:], results[1][1:], strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("pedal", [0.0, 1.0])
def test_healthy_sensors_at_their_range_ends_set_no_dtc(pedal):
    bench = Bench(seed=23)
    bench.physical[bench.names.index("pedal")] = pedal
    bench.physical[bench.names.index("pedal_redundant")] = pedal
    bench.run(5.0)
    assert bench.diagnostics.records == []


def test_relay_and_diagnosis_snapshots_restore_the_same_future():
    bench = Bench()
    bench.run(1.0)
    bench.relays.switch_sensor("charge_air_pressure_bar", SensorFault.SHORT_TO_GROUND)
    bench.run(0.03)  # pending, not yet confirmed
    saved = (
        bench.relays.snapshot(),
        bench.diagnostics.snapshot(),
        bench.sensors.rng_state.copy(),
        bench.step,
    )
    bench.run(0.5)
    first = (
        list(bench.used[-50:]),
        [(r.code, r.set_time_s, r.clear_time_s) for r in bench.diagnostics.records],
    )
    bench.relays.restore(saved[0])
    bench.diagnostics.restore(saved[1])
    bench.sensors.rng_state[:] = saved[2]
    bench.step = saved[3]
    bench.run(0.5)
    again = (
        list(bench.used[-50:]),
        [(r.code, r.set_time_s, r.clear_time_s) for r in bench.diagnostics.records],
    )
    np.testing.assert_array_equal(np.array(first[0]), np.array(again[0]))
    assert first[1] == again[1] and len(first[1]) == 1


def test_run_time_switching_by_name_is_recorded_and_checked():
    from server.sim.ecu.faults import switch_fault

    bench = Bench()
    bench.run(0.5)
    event = switch_fault(bench.relays, 0.5, "fuel_temperature_degc", "open_circuit")
    assert (event.time_s, event.target, event.kind, event.active) == (
        0.5,
        "fuel_temperature_degc",
        "open_circuit",
        True,
    )
    bench.run(0.5)
    assert [r.code for r in bench.diagnostics.active] == ["P0183"]  # NTC input pulled up: reads high
    switch_fault(bench.relays, 1.0, "fuel_temperature_degc", "open_circuit", active=False)
    bench.run(0.5)
    assert bench.diagnostics.active == []
    with pytest.raises(UserInputError, match="fault on pedal: kind must be one of"):
        switch_fault(bench.relays, 1.5, "pedal", "unplugged")
    with pytest.raises(UserInputError, match=r"cylinder must be within \[1, 8\], got cyl0"):
        switch_fault(bench.relays, 1.5, "cyl0", "injector_off")


def test_charge_air_cross_check_only_at_low_load():
    names = AnalogSensors().names
    values = np.array([2.2, 35.0, 40.0, 85.0, 0.7, 0.69, 60.0])
    under_boost = ecu_cross_checks(names, values, 1.0, low_load=False)
    at_idle = ecu_cross_checks(names, values, 1.0, low_load=True)
    assert np.isnan(under_boost[0]) and at_idle[0] == 1.0
    assert under_boost[names.index("pedal")] == 0.69 == at_idle[names.index("pedal")]
    assert np.isnan(at_idle[names.index("coolant_temperature_degc")])
