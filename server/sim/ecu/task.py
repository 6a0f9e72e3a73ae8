"""The closed loop's 10 ms ECU task as one compiled call over the units' own arrays.

`ecu_task` does, in the order the two units run, what `Fmr`, `Pld`, `CanMailbox`, `InProcessBus`,
`AnalogSensors` and `Diagnostics` do method by method: the frames delivered by this step are taken into
both mailboxes, the analog inputs are sampled through the fault relays and diagnosed, the FMR runs on the
values to use, the PLD's engine frame and the transmission's gear and shift override (what the others read
in ETC2 and TSC1, `restbus`), then the PLD on the tooth-period speed and the diagnosed
sensors, and each unit packs its due frames by the DBC layout onto the in-process bus. It calls the same
kernels the classes call, on the same arrays, so the classes keep working on the state it leaves (a
python-can bus goes through the classes instead; the results are the same bit for bit, tested).

`EcuTaskArrays.build` collects the arrays once; the call passes them as a flat tuple (arrays and
scalars only, as numba's dispatcher checks them fastest).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from server.errors import UserInputError
from server.sim.ecu import can_bus as cb
from server.sim.ecu import faults as ft
from server.sim.ecu import fmr, pld, restbus
from server.sim.ecu import sensors as sn

# _nrt=False: these kernels allocate nothing (every array comes in), so they run without numba's
# reference counting on each array view, as the plant kernel does (about a fifth of the period's time).
# the analog inputs in the order the task reads them (used[0..6])
TASK_SENSORS = ("charge_air_pressure_bar", "charge_air_temperature_degc", "fuel_temperature_degc",
                "coolant_temperature_degc", "pedal", "pedal_redundant", "vehicle_speed_kmh")
# error[0] after a task: what stopped it (the caller raises the UserInputError that names it)
E_NONE, E_FMR_INPUT, E_FRAME_RANGE, E_BUS_FULL = range(4)
ERROR_SIZE = 4  # (kind, layout row, signal, unused)


@njit(cache=True, nogil=True, _nrt=False)
def fmr_inputs_in_range(pedal: float, brake: float, vehicle_speed_kmh: float, engine_speed_rpm: float,
                        engine_brake_stage: int, cruise_buttons: int, engine_brake_stages: float) -> bool:
    """The FMR's input check (`fmr.FMR_INPUT_RANGES`) for the inputs the closed loop gives it."""
    return (
        -0.1 <= pedal <= 1.1
        and -0.1 <= brake <= 1.1
        and -5.0 <= vehicle_speed_kmh <= 250.0
        and 0.0 <= engine_speed_rpm <= 4000.0
        and 0 <= engine_brake_stage <= engine_brake_stages
        and 0 <= cruise_buttons < 32
    )


@njit(cache=True, nogil=True, _nrt=False)
def pack_and_queue(
    step: int, sends: np.ndarray, frame: int, values: np.ndarray, layout_i: np.ndarray, layout_f: np.ndarray,
    signal_count: np.ndarray, frame_ids: np.ndarray, lengths: np.ndarray, queue_i: np.ndarray,
    queue_w: np.ndarray, queue_n: np.ndarray, error: np.ndarray,
) -> bool:
    """Pack frame `frame` (a row of `sends`: layout row, period, latency) from its physical `values` and
    queue it for delivery after its latency. False (with `error` set) when a value is outside its DBC
    range or the queue is full."""
    message, latency_steps = sends[frame, 0], sends[frame, 2]
    word, bad = cb.pack_signals(values, message, layout_i, layout_f, signal_count)
    if bad >= 0:
        error[0], error[1], error[2] = E_FRAME_RANGE, message, bad
        return False
    if not cb.queue_push(queue_i, queue_w, queue_n, step, step + latency_steps, frame_ids[message],
                         lengths[message], word):
        error[0], error[1] = E_BUS_FULL, message
        return False
    return True


@njit(cache=True, nogil=True, _nrt=False)
def ecu_task(
    step: int, brake: float, cruise_buttons: int, engine_brake_stage: int, measured_speed_rpm: float,
    low_load: bool, gear: int, shifting: bool, physical: np.ndarray,
    # bus and layout
    queue_i: np.ndarray, queue_w: np.ndarray, queue_n: np.ndarray, arrived_i: np.ndarray,
    arrived_w: np.ndarray, layout_i: np.ndarray, layout_f: np.ndarray, signal_count: np.ndarray,
    frame_ids: np.ndarray, lengths: np.ndarray,
    # mailboxes
    fmr_accepted: np.ndarray, fmr_values: np.ndarray, fmr_arrived: np.ndarray, pld_accepted: np.ndarray,
    pld_values: np.ndarray, pld_arrived: np.ndarray,
    # analog sensors and relays
    analog_params: np.ndarray, fault_kind: np.ndarray, fault_value: np.ndarray, stuck_v: np.ndarray,
    rng_state: np.ndarray, voltage_v: np.ndarray, adc_code: np.ndarray, reading: np.ndarray,
    # diagnosis
    cross_index: np.ndarray, ambient_pressure_bar: float, reference: np.ndarray, limits: np.ndarray,
    task_s: float, last_code: np.ndarray, same_count: np.ndarray, last_value: np.ndarray,
    detected: np.ndarray, counter: np.ndarray, confirmed: np.ndarray, before: np.ndarray,
    debounce_count: int, injector_commanded: np.ndarray, injector_current_seen: np.ndarray,
    last_good: np.ndarray, substitutes: np.ndarray, used: np.ndarray, set_order: np.ndarray,
    limp_home_rows: np.ndarray, dtc_numbers: np.ndarray, summary: np.ndarray,
    # FMR
    pedal_axis: np.ndarray, pedal_speed_axis_rpm: np.ndarray, pedal_map_nm: np.ndarray,
    fmr_scalars: np.ndarray, fmr_state_f: np.ndarray, fmr_state_i: np.ndarray, fmr_out: np.ndarray,
    fmr_diagnostics: np.ndarray, fmr_sends: np.ndarray, fmr_counter_period: int, engine_state_row: int,
    etc2_period: int,
    # PLD
    step_s: float, fmr_timeout_s: float, request_row: int, quantity_axis_mg: np.ndarray,
    speed_axis_rpm: np.ndarray, torque_map_nm: np.ndarray, full_load_speed_rpm: np.ndarray,
    full_load_torque_nm: np.ndarray, smoke_air_fuel_ratio: np.ndarray, full_load_pt1_s: np.ndarray,
    pld_scalars: np.ndarray, pld_state_f: np.ndarray,
    pld_state_i: np.ndarray, pld_sensors: np.ndarray, pld_quantity_mg: np.ndarray,
    pld_pulse_width_ms: np.ndarray, pld_diagnostics: np.ndarray, pld_sends: np.ndarray,
    pld_counter_period: int, pld_scratch: np.ndarray,
    # scratch and the report
    values: np.ndarray, error: np.ndarray,
) -> bool:
    """One ECU task at `step`; returns True if a DTC confirmation changed (`before` holds the earlier
    ones). On error[0] != E_NONE it stopped where the unit-by-unit path raises."""
    error[0] = E_NONE
    count = cb.queue_pop_due(queue_i, queue_w, queue_n, step, arrived_i, arrived_w)
    cb.mailbox_take(arrived_i, arrived_w, count, frame_ids, layout_i, layout_f, signal_count, fmr_accepted,
                    fmr_values, fmr_arrived)
    cb.mailbox_take(arrived_i, arrived_w, count, frame_ids, layout_i, layout_f, signal_count, pld_accepted,
                    pld_values, pld_arrived)
    sn.sample_analog_sensors(physical, analog_params, fault_kind, fault_value, stuck_v, rng_state,
                             sn.ADC_BITS, sn.ADC_REFERENCE_V, sn.SUPPLY_V, voltage_v, adc_code, reading)
    reference[:] = math.nan
    pedal_i, redundant_i, charge_air_i = cross_index[0], cross_index[1], cross_index[2]
    if pedal_i >= 0:
        reference[pedal_i] = reading[redundant_i]
    if low_load and charge_air_i >= 0:
        reference[charge_air_i] = ambient_pressure_bar
    changed = ft.diagnose(voltage_v, adc_code, reading, reference, limits, task_s, last_code, same_count,
                          last_value, detected, counter, confirmed, before, debounce_count,
                          injector_commanded, injector_current_seen, last_good, substitutes, used, set_order,
                          limp_home_rows, dtc_numbers, summary)
    limp_home = summary[ft.D_LIMP_HOME] != 0
    # FMR on the pedal and vehicle speed to use and the PLD's engine frame
    engine_rpm, engine_nm = 0.0, 0.0
    if fmr_arrived[engine_state_row] >= 0:
        engine_rpm, engine_nm = fmr_values[engine_state_row, 0], fmr_values[engine_state_row, 1]
    pedal, vehicle_kmh = used[4], used[6]
    if not fmr_inputs_in_range(pedal, brake, vehicle_kmh, engine_rpm, engine_brake_stage, cruise_buttons,
                               fmr_scalars[fmr.FS_ENGINE_BRAKE_STAGES]):
        error[0] = E_FMR_INPUT
        return changed
    if step % etc2_period == 0:  # ETC2's instants: the gear as the FMR receives it (`Fmr.receive_gear`)
        fmr_state_i[fmr.F_GEAR] = gear
    override_mode, override_pct = fmr.TSC1_NO_OVERRIDE, 0.0  # `restbus.shift_override`
    if shifting:
        override_mode, override_pct = restbus.SHIFT_OVERRIDE_MODE, restbus.SHIFT_TORQUE_LIMIT_PCT
    fmr.fmr_task_kernel(pedal, brake, vehicle_kmh, engine_rpm, engine_nm, cruise_buttons, engine_brake_stage,
                        0.0, False, 0.0, limp_home, fmr_state_i[fmr.F_GEAR], override_mode, override_pct,
                        pedal_axis, pedal_speed_axis_rpm, pedal_map_nm, fmr_scalars, fmr_state_f, fmr_state_i,
                        fmr_out)
    fmr_diagnostics[0], fmr_diagnostics[1] = 0.0, 0.0
    fmr_diagnostics[2] = 1.0 if limp_home else 0.0
    for frame in range(fmr_sends.shape[0]):
        if step % fmr_sends[frame, 1] != 0:
            continue
        fmr.fmr_frame_values(frame, fmr_out, fmr_state_i, fmr_diagnostics, values)
        if not pack_and_queue(step, fmr_sends, frame, values, layout_i, layout_f, signal_count, frame_ids,
                              lengths, queue_i, queue_w, queue_n, error):
            return changed
    if step % fmr_counter_period == 0:
        fmr_state_i[fmr.F_COUNTER] += 1
    # PLD on the tooth-period speed and the diagnosed sensors
    pld_sensors[pld.S_SPEED_RPM] = measured_speed_rpm
    pld_sensors[pld.S_CHARGE_AIR_BAR] = used[0]
    pld_sensors[pld.S_CHARGE_AIR_DEGC] = used[1]
    pld_sensors[pld.S_FUEL_DEGC] = used[2]
    pld_sensors[pld.S_COOLANT_DEGC] = used[3]
    pld.pld_task_kernel(step, step_s, fmr_timeout_s, pld_values[request_row], pld_arrived[request_row],
                        limp_home, pld_sensors, quantity_axis_mg, speed_axis_rpm, torque_map_nm,
                        full_load_speed_rpm, full_load_torque_nm, smoke_air_fuel_ratio, full_load_pt1_s,
                        pld_scalars, pld_state_f, pld_state_i)
    pld_diagnostics[0] = summary[ft.D_ACTIVE_COUNT]
    pld_diagnostics[1] = summary[ft.D_LATEST_DTC]
    pld_diagnostics[2] = 1.0 if limp_home else 0.0
    pld_diagnostics[3] = summary[ft.D_INJECTOR_MASK]
    for frame in range(pld_sends.shape[0]):
        if step % pld_sends[frame, 1] != 0:
            continue
        pld.pld_frame_values(frame, pld_state_f, pld_state_i, pld_sensors, pld_quantity_mg,
                             pld_pulse_width_ms, pld_diagnostics, pld_scratch, values)
        if not pack_and_queue(step, pld_sends, frame, values, layout_i, layout_f, signal_count, frame_ids,
                              lengths, queue_i, queue_w, queue_n, error):
            return changed
    if step % pld_counter_period == 0:
        pld_state_i[pld.P_COUNTER] += 1
    return changed


def ecu_task_arguments(
    bus: cb.InProcessBus, fmr: fmr.Fmr, pld: pld.Pld, analog: sn.AnalogSensors, relays: ft.FaultRelays,
    diagnostics: ft.Diagnostics, cross_checks: ft.EcuCrossChecks, ambient_pressure_bar: float,
    injector_commanded: np.ndarray, injector_current_seen: np.ndarray, physical: np.ndarray,
    error: np.ndarray,
) -> tuple:
    """The arguments of `ecu_task` after its eight per-task scalars, from the units' own arrays (so the
    units see what the task did). Build it again after anything replaces one of those arrays."""
    if analog.names != TASK_SENSORS:
        raise UserInputError(f"the compiled ECU task reads the analog inputs {list(TASK_SENSORS)}, "
                             f"got {list(analog.names)}")
    codec = fmr.codec
    queue = bus.queue
    fp, pp = fmr.params, pld.params
    return (
        physical,
        queue.queue_i, queue.queue_w, queue.queue_n,
        np.zeros_like(queue.queue_i), np.zeros_like(queue.queue_w),
        codec.layout_i, codec.layout_f, codec.signal_count, codec.frame_ids, codec.lengths,
        fmr.mailbox.accepted, fmr.mailbox.value_array, fmr.mailbox.arrived,
        pld.mailbox.accepted, pld.mailbox.value_array, pld.mailbox.arrived,
        analog.params, relays.kind, relays.value, relays.stuck_v, analog.rng_state, analog.voltage_v,
        analog.code, analog.value,
        cross_checks.indices, float(ambient_pressure_bar), np.zeros(len(analog.names)), diagnostics.limits,
        float(diagnostics.task_s), diagnostics.last_code, diagnostics.same_count, diagnostics.last_value,
        diagnostics.detected, diagnostics.counter, diagnostics.confirmed, diagnostics.before,
        int(diagnostics.debounce_count), injector_commanded, injector_current_seen, diagnostics.last_good,
        diagnostics.substitutes, diagnostics.used, diagnostics.set_order, diagnostics.limp_home_rows,
        diagnostics.dtc_numbers, diagnostics.summary,
        fp.pedal_axis, fp.speed_axis_rpm, fp.pedal_map_nm, fmr.scalars, fmr.state_f, fmr.state_i, fmr.out,
        fmr.diagnostics, fmr.sends, int(fmr.counter_period_steps), int(codec.index["PLD_EngineState"]),
        int(fmr.etc2_period_steps),
        float(pld.step_s), float(pp.fmr_timeout_s), int(pld.request_message), pp.quantity_axis_mg,
        pp.speed_axis_rpm, pp.torque_map_nm, pp.full_load_speed_rpm, pp.full_load_torque_nm,
        pp.smoke_air_fuel_ratio, pp.full_load_pt1_s, pld.scalars,
        pld.state_f, pld.state_i, pld.sensor_values, pld.quantity_mg, pld.pulse_width_ms, pld.diagnostics,
        pld.sends, int(pld.counter_period_steps), np.zeros(pld.params.cylinders),
        np.zeros(codec.layout_i.shape[1]), error,
    )


def raise_task_error(error: np.ndarray, codec: cb.TruckCan, values: np.ndarray, fmr_inputs: fmr.FmrInputs,
                     fmr_params: fmr.FmrParams) -> None:
    """The UserInputError the unit-by-unit path raises for what stopped the compiled task."""
    kind = int(error[0])
    if kind == E_FMR_INPUT:
        fmr.check_fmr_inputs(fmr_inputs, fmr_params)
    if kind == E_FRAME_RANGE:
        codec.raise_out_of_range(int(error[1]), int(error[2]), float(values[int(error[2])]))
    if kind == E_BUS_FULL:
        name = codec.database.messages[int(error[1])].name
        raise UserInputError(f"CAN message {name}: the in-process bus holds no more frames in flight")
