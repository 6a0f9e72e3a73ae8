"""The closed loop on the real plant: tooth-period speed, snapshots, faults at run time, manual controls."""

import numpy as np
import pytest

from server.errors import UserInputError
from server.sim.driver.controls import DriverControls
from server.sim.ecu.faults import ScheduledFault
from server.sim.loop.closed_loop import ClosedLoop
from server.sim.trucks.presets import load_truck


@pytest.fixture(scope="module")
def truck():
    return load_truck("v8_420kw_40t")


def relative_speed_error(result, after_s: float) -> np.ndarray:
    t = result.column("time_s")
    keep = t > after_s
    return result.column("engine_speed_measured_rpm")[keep] / result.column("engine_speed_rpm")[keep] - 1.0


def test_tooth_period_speed_agrees_within_half_a_percent_and_shows_quantisation_without_compensation(truck):
    """The meter reads the mean speed over the last tooth (6 deg, 18 deg across the gap) while the plant's
    speed is the instant's, which swings with every firing at idle: their RMS difference stays under
    0.5 %; with edges on the 500 us grid the tooth periods of ~1.8 ms are quantised to whole steps."""
    compensated = relative_speed_error(ClosedLoop(truck).run(2.0), 0.5)
    assert np.sqrt(np.mean(compensated**2)) < 0.005 and abs(compensated.mean()) < 0.001
    grid = relative_speed_error(ClosedLoop(truck, compensate=False).run(2.0), 0.5)
    assert np.sqrt(np.mean(grid**2)) > 0.05 and np.abs(grid).max() > 0.15


def test_snapshot_restore_continues_bit_for_bit_and_runs_repeat(truck):
    loop = ClosedLoop(truck, faults=(ScheduledFault("cyl2", "injector_off", 0.7),), seed=7)
    loop.run(0.5)
    snap = loop.snapshot()
    first = loop.run(1.0)
    loop.restore(snap)
    again = loop.run(1.0)
    assert np.array_equal(first.data, again.data)
    assert first.dtcs == again.dtcs and first.fault_events == again.fault_events
    other = ClosedLoop(truck, faults=(ScheduledFault("cyl2", "injector_off", 0.7),), seed=7)
    other.run(0.5)
    assert np.array_equal(other.run(1.0).data, first.data)


def test_scheduled_fault_switches_at_its_exact_step(truck):
    loop = ClosedLoop(truck, faults=(ScheduledFault("cyl3", "injector_off", 0.5025, 0.8),))
    result = loop.run(1.2)
    on, off = result.fault_events
    assert (on.active, off.active) == (True, False)
    assert (round(on.time_s / 500e-6), round(off.time_s / 500e-6)) == (1005, 1600)  # not the 10 ms grid
    t = result.column("time_s")
    active = result.column("injectors_active")
    assert active[(t > 0.55) & (t < 0.8)].max() == 7 and active[t > 0.9].min() == 8


def test_sensor_fault_at_run_time_sets_its_dtc_substitutes_and_clears(truck):
    loop = ClosedLoop(truck)
    loop.run(0.5)
    loop.switch_fault("coolant_temperature_degc", "short_to_ground")
    during = loop.run(0.5)
    (dtc,) = during.dtcs
    assert dtc.code == "P0117" and dtc.clear_time_s is None  # coolant temperature circuit low
    assert loop.pld.sensors.coolant_temperature_degc == 80.0  # the substitute value
    loop.switch_fault("coolant_temperature_degc", "short_to_ground", active=False)
    loop.run(0.5)
    assert loop.diagnostics.records[0].clear_time_s is not None
    assert loop.pld.sensors.coolant_temperature_degc == pytest.approx(85.0, abs=1.0)
    kinds = [(e.kind, e.active) for e in loop.fault_events]
    assert kinds == [("short_to_ground", True), ("short_to_ground", False)]


def test_charge_air_sensor_open_circuit_puts_the_ecu_in_limp_home(truck):
    loop = ClosedLoop(truck, faults=(ScheduledFault("charge_air_pressure_bar", "open_circuit", 0.3, 1.0),))
    loop.run(0.9)
    assert loop.diagnostics.limp_home
    assert loop.diagnostics.active[0].code in {"P0237", "P0238"}
    loop.run(0.6)
    assert not loop.diagnostics.limp_home


def test_manual_controls_from_outside_rev_the_engine_in_neutral(truck):
    loop = ClosedLoop(truck)
    loop.run(0.5)
    loop.set_controls(DriverControls(pedal=0.3))
    result = loop.run(2.0)
    assert result.column("pedal")[-1] == pytest.approx(0.3)
    assert result.column("engine_speed_rpm")[-1] > 1200.0
    with pytest.raises(UserInputError, match="pedal must be within"):
        loop.set_controls(DriverControls(pedal=1.5))


def test_unknown_fault_kind_and_bad_bus_are_user_errors(truck):
    with pytest.raises(UserInputError, match="kind must be one of"):
        ClosedLoop(truck, faults=(ScheduledFault("pedal", "melted", 1.0),))
    with pytest.raises(UserInputError, match="CAN bus must be"):
        ClosedLoop(truck, bus="carrier-pigeon")


def test_python_can_virtual_bus_carries_the_same_loop_as_the_in_process_one(truck):
    import uuid

    virtual = ClosedLoop(truck, bus=f"virtual:hilbench-{uuid.uuid4().hex}")
    try:
        over_can = virtual.run(0.5)
        with pytest.raises(UserInputError, match="in-process CAN bus"):
            virtual.snapshot()
    finally:
        virtual.bus.close()
    in_process = ClosedLoop(truck).run(0.5)
    # cantools on one side, the compiled layout on the other: the same frames, the same run
    assert np.array_equal(over_can.data, in_process.data)


def test_reset_puts_every_part_back_so_a_run_repeats_bit_for_bit(truck):
    """After a run with a scheduled fault (DTC, frames in flight, sensor noise drawn, the driver on its
    way), a reset gives the same run again, many times over."""
    from server.sim.driver.cycles import cycle_from_table

    cycle = cycle_from_table([[0, 0], [1, 0], [5, 20], [20, 20]], "start-off")
    loop = ClosedLoop(truck, cycle, faults=(ScheduledFault("cyl2", "injector_off", 0.7),), seed=7)
    first = loop.run(4.0)
    assert first.dtcs and first.column("vehicle_speed_kmh")[-1] > 1.0
    for _ in range(3):
        loop.reset()
        again = loop.run(4.0)
        assert np.array_equal(first.data, again.data)
        assert first.dtcs == again.dtcs and first.fault_events == again.fault_events
