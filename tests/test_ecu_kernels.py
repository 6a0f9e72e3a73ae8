"""The compiled ECU task against the units run one by one (the python-can path) and its Python twin."""

import numpy as np
import pytest

from server.errors import UserInputError
from server.sim.ecu import task as ek
from server.sim.ecu.can_bus import InProcessBus, TruckCan
from server.sim.ecu.faults import Diagnostics, EcuCrossChecks, FaultRelays, dtc_number, switch_fault
from server.sim.ecu.fmr import Fmr, FmrInputs, fmr_params_for_engine
from server.sim.ecu.pld import Pld, PldSensors, pld_params_for_engine
from server.sim.ecu.restbus import shift_override
from server.sim.ecu.sensors import AnalogSensors, injection_valves
from server.sim.trucks.presets import load_truck

STEP_S = 500e-6
TASK_STEPS = 20
AMBIENT_BAR = 1.0


class Ecu:
    """Both units, their bus, sensors, relays and diagnosis, as the closed loop holds them."""

    def __init__(self, codec: TruckCan):
        engine = load_truck("v8_420kw_40t").engine
        self.codec = codec
        self.bus = InProcessBus(codec.latency_steps_by_id(STEP_S))
        self.fmr = Fmr(fmr_params_for_engine(engine), codec, STEP_S)
        self.pld = Pld(pld_params_for_engine(engine), codec, STEP_S)
        self.analog = AnalogSensors(seed=3)
        self.relays = FaultRelays(self.analog.names, engine.cylinders)
        self.diagnostics = Diagnostics(self.analog.names, engine.cylinders, 0.01)
        self.cross_checks = EcuCrossChecks(self.analog.names)
        self.commanded = np.zeros(engine.cylinders, dtype=np.int64)
        self.current_seen = np.zeros(engine.cylinders, dtype=np.int64)
        self.delivered = np.zeros(engine.cylinders)
        self.physical = np.zeros(len(self.analog.names))
        self.error = np.zeros(ek.ERROR_SIZE, dtype=np.int64)

    def unit_by_unit(self, step: int, brake: float, buttons: int, measured_rpm: float, low_load: bool,
                     gear: int = 3, shifting: bool = False):
        fmr, pld = self.fmr, self.pld
        frames = self.bus.receive(step)
        fmr.mailbox.take(frames)
        pld.mailbox.take(frames)
        a = self.analog
        values = a.read(self.physical, self.relays.kind, self.relays.value, self.relays.stuck_v)
        reference = self.cross_checks.references(values, AMBIENT_BAR, low_load)
        used = self.diagnostics.update(step, STEP_S, a.voltage_v, a.code, values, reference, self.commanded,
                                       self.current_seen)
        limp_home = self.diagnostics.limp_home
        state = fmr.mailbox.values.get("PLD_EngineState", {})
        mode, torque_pct = shift_override(shifting)
        fmr.task(FmrInputs(pedal=float(used[4]), brake=brake, vehicle_speed_kmh=float(used[6]),
                           engine_speed_rpm=state.get("engine_speed_rpm", 0.0),
                           engine_torque_nm=state.get("engine_torque_nm", 0.0), cruise_buttons=buttons,
                           limp_home=limp_home, gear=fmr.receive_gear(step, gear), override_mode=mode,
                           override_torque_pct=torque_pct))
        fmr.set_diagnostics(0, 0, limp_home)
        fmr.transmit(step, self.bus)
        pld.task(step, PldSensors(measured_rpm, used[0], used[1], used[2], used[3]), limp_home)
        active = self.diagnostics.active
        pld.set_diagnostics(len(active), dtc_number(active[-1].code) if active else 0, limp_home,
                            self.diagnostics.injector_fault_mask)
        pld.transmit(step, self.bus)

    def compiled(self, kernel, step: int, brake: float, buttons: int, measured_rpm: float, low_load: bool,
                 gear: int = 3, shifting: bool = False):
        args = ek.ecu_task_arguments(self.bus, self.fmr, self.pld, self.analog, self.relays, self.diagnostics,
                                     self.cross_checks, AMBIENT_BAR, self.commanded, self.current_seen,
                                     self.physical, self.error)
        if kernel(step, brake, buttons, 0, measured_rpm, low_load, gear, shifting, *args):
            self.diagnostics.record_changes(step * STEP_S)
        return args

    def crank_events(self) -> None:
        pld = self.pld
        for cylinder in range(pld.params.cylinders):
            pld.crank_event(cylinder)
        injection_valves(pld.pulse_width_ms, pld.pressure_bar, self.relays.injector_enabled, 0.25, 0.25,
                         830.0, self.delivered, self.current_seen)
        self.commanded[:] = pld.pulse_width_ms > 0.0

    def state(self) -> list:
        arrays = [*self.fmr.snapshot()[0], *self.fmr.mailbox.snapshot(), *self.pld.snapshot()[0],
                  *self.pld.mailbox.snapshot(), *self.bus.snapshot(), self.analog.rng_state,
                  self.analog.value, *self.diagnostics.snapshot()[0], self.relays.stuck_v]
        records = [(r.code, r.check, r.set_time_s, r.clear_time_s) for r in self.diagnostics.records]
        return [repr(a.tolist()) for a in arrays] + [records]  # repr: NaN equals NaN


def drive(ecu: Ecu, run_task, tasks: int) -> list:
    """A scripted drive: pedal up and down, boost, speed, a shift (the transmission's torque limit), a
    coolant short and an injector switched off."""
    states = []
    for k in range(tasks):
        step = k * TASK_STEPS
        if k == 40:
            switch_fault(ecu.relays, step * STEP_S, "cyl3", "injector_off")
        if k == 60:
            switch_fault(ecu.relays, step * STEP_S, "coolant_temperature_degc", "short_to_ground")
        if k == 130:
            switch_fault(ecu.relays, step * STEP_S, "coolant_temperature_degc", "short_to_ground",
                         active=False)
        pedal = min(k / 50.0, 1.0) if k < 150 else 0.0
        ecu.physical[:] = (1.0 + 1.5 * pedal, 47.0, 40.0, 85.0, pedal, pedal, 0.2 * k)
        shifting = 80 <= k < 95
        gear = 0 if shifting else 3 if k < 80 else 4
        run_task(ecu, step, 0.3 if 150 <= k < 160 else 0.0, 1 if k == 100 else 0, 600.0 + 8.0 * k, k > 170,
                 gear, shifting)
        ecu.crank_events()
        states.append(ecu.state())
    return states


@pytest.fixture(scope="module")
def codec():
    return TruckCan()


def test_compiled_task_equals_the_units_one_by_one_and_its_python_twin(codec):
    reference = drive(Ecu(codec), Ecu.unit_by_unit, 200)
    compiled = drive(Ecu(codec), lambda e, *a: e.compiled(ek.ecu_task, *a), 200)
    twin = drive(Ecu(codec), lambda e, *a: e.compiled(ek.ecu_task.py_func, *a), 60)
    assert compiled == reference
    assert twin == compiled[:60]
    codes = [(code, clear_time_s is None) for code, _, _, clear_time_s in reference[-1][-1]]
    assert ("P0203", True) in codes and ("P0117", False) in codes  # the valve off, the short healed


def test_a_bad_fmr_input_and_a_frame_out_of_range_raise_what_the_units_raise(codec):
    ecu = Ecu(codec)
    args = ecu.compiled(ek.ecu_task, 0, 0.0, 0, 600.0, False)
    assert ecu.error[0] == ek.E_NONE
    bad_brake = 2.0
    ek.ecu_task(20, bad_brake, 0, 0, 600.0, False, 3, False, *args)
    assert ecu.error[0] == ek.E_FMR_INPUT
    with pytest.raises(UserInputError, match="FMR input brake must be within"):
        ek.raise_task_error(ecu.error, codec, args[-2], FmrInputs(0.0, bad_brake, 0.0, 600.0), ecu.fmr.params)
    values = np.zeros(8)
    values[1] = 1e6
    ecu.error[:] = (ek.E_FRAME_RANGE, codec.index["PLD_EngineState"], 1, 0)
    with pytest.raises(UserInputError, match="PLD_EngineState: signal engine_torque_nm must be within"):
        ek.raise_task_error(ecu.error, codec, values, FmrInputs(0.0, 0.0, 0.0, 600.0), ecu.fmr.params)


def test_the_task_s_inner_kernels_equal_their_python_twins(codec):
    from server.sim.ecu.can_bus import mailbox_take, queue_push
    from server.sim.ecu.faults import diagnose
    from server.sim.ecu.fmr import fmr_frame_values

    ecu = Ecu(codec)
    q = ecu.bus.queue
    for k, name in enumerate(("PLD_EngineState", "FMR_EngineRequest", "PLD_EngineSensors")):
        m = codec.index[name]
        word = np.uint64(77 << (8 * k))
        queue_push(q.queue_i, q.queue_w, q.queue_n, 0, 3 + k, int(codec.frame_ids[m]), 8, word)
    mailboxes = []
    for kernel in (mailbox_take, mailbox_take.py_func):
        values, arrived = np.zeros_like(ecu.fmr.mailbox.value_array), np.full(codec.signal_count.size, -1)
        kernel(q.queue_i, q.queue_w, 3, codec.frame_ids, codec.layout_i, codec.layout_f, codec.signal_count,
               ecu.fmr.mailbox.accepted, values, arrived)
        mailboxes.append((values.tolist(), arrived.tolist()))
    assert mailboxes[0] == mailboxes[1] and sorted(mailboxes[0][1])[-2:] == [3, 5]  # the two PLD frames

    d = ecu.diagnostics
    n = len(ecu.analog.names)
    summaries = []
    for kernel in (diagnose, diagnose.py_func):
        state = [a.copy() for a in (d.last_code, d.same_count, d.last_value, d.detected, d.counter,
                                    d.confirmed, d.before, d.last_good, d.used, d.set_order, d.summary)]
        last_code, same, last_value, detected, counter, confirmed, before, good, used, order, summary = state
        for k in range(12):
            volts = np.full(n, 2.0 if k < 6 else 0.0)  # every input shorted to ground from sample 6
            kernel(volts, np.full(n, 1638 + k), volts, np.full(n, np.nan), d.limits, 0.01, last_code, same,
                   last_value, detected, counter, confirmed, before, 5, np.ones(8, dtype=np.int64),
                   np.ones(8, dtype=np.int64), good, d.substitutes, used, order, d.limp_home_rows,
                   d.dtc_numbers, summary)
        summaries.append([a.tolist() for a in state])
    assert summaries[0] == summaries[1]
    assert summaries[0][-1][:3] == [1, 0, n]  # limp-home, no valve fault, one range DTC per input

    frames = []
    for kernel in (fmr_frame_values, fmr_frame_values.py_func):
        out = np.arange(12.0) * 3.0
        rows = []
        for which in range(3):
            values = np.zeros(8)
            kernel(which, out, np.array([0, 21]), np.array([3.0, 0x237, 1.0]), values)
            rows.append(values.tolist())
        frames.append(rows)
    assert frames[0] == frames[1] and frames[0][0][5] == 5  # the request counter modulo 16
    for args in ((0.5, 0.0, 50.0, 1200.0, 1, 0, 3.0), (1.2, 0.0, 50.0, 1200.0, 1, 0, 3.0),
                 (0.5, 0.0, 50.0, 5000.0, 1, 0, 3.0), (0.5, 0.0, 50.0, 1200.0, 4, 0, 3.0)):
        assert ek.fmr_inputs_in_range(*args) == ek.fmr_inputs_in_range.py_func(*args)
    assert [ek.fmr_inputs_in_range(*a) for a in ((0.5, 0.0, 50.0, 1200.0, 1, 0, 3.0),
                                               (0.5, 0.0, 50.0, 1200.0, 4, 0, 3.0))] == [True, False]
