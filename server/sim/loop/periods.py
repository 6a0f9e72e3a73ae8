"""The closed loop's plant steps between two ECU tasks as one compiled call.

`plant_until` advances the plant to a given step in sub-chunks that end just after each cylinder's crank
event (`event_before_tdc_deg` before its firing TDC, at the present speed), exactly as the closed loop
does chunk by chunk in Python: after each sub-chunk the recorded crank angles and engine speeds drive the
crank wheel and cam into the ECU's tooth-period meter, and the crank events found in the sub-chunk's span
fix the PLD's start and pulse width for that cylinder, its injection valve and the plant's quantity
input (`chunk_crank_events`). Only arrays and scalars cross into it, and the Python path calls the same
kernels (`sensors.crank_sensor_chunk`, `chunk_crank_events`, and the plant step through its plant's
`advance_rows`, where `plant_until` takes `kernel.advance_crank_chunk`: the per-step angles and speeds and
only the rows the loop reads), so both give the same run bit for bit (tested).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from server.sim.driver import kernels as dk
from server.sim.ecu import fmr, pld, restbus
from server.sim.ecu import sensors as sn
from server.sim.ecu import task as ecu_kernels
from server.sim.identify.surrogate import turbo_lolimot_step
from server.sim.plant import kernel as md
from server.sim.plant import turbo as tb

# _nrt=False: these kernels allocate nothing (every array comes in), so they run without numba's
# reference counting on each array view, as the plant kernel does (about a fifth of the period's time).
# the closed loop's running sums, in `loop_f` and `loop_i`
L_QUANTITY_SUM_MG, L_QUANTITY_STEPS = 0, 1  # sum of the plant's quantity inputs; its step-weighted sum
L_TURBO_INPUT = 2  # a sampled turbo model's input summed over the ECU tasks of its running sample period
L_DRIVER_SPEED_KMH, L_DRIVER_TIME_S = 3, 4  # the vehicle speed and time at the driver's last observation
LOOP_FLOATS = 5
L_STEPS, L_LAST_CHUNK_STEPS, L_LOW_LOAD_TASKS = 0, 1, 2  # steps summed in L_QUANTITY_STEPS; steps of the
L_TURBO_TASKS = 3  # last sub-chunk; ECU tasks in a row at low load; ECU tasks summed in L_TURBO_INPUT
LOOP_INTS = 4
QUANTITY_MAX_MG = 500.0  # the plant's quantity input range


@njit(cache=True, nogil=True, _nrt=False)
def lolimot_task(u: np.ndarray, speed_rpm: float, pld_pulse_width_ms: np.ndarray, loop_f: np.ndarray,
                 loop_i: np.ndarray, model_arr: np.ndarray, narx_state: np.ndarray, sample_tasks: int,
                 pulse_width_input: bool, pressure_lo_bar: float, pressure_hi_bar: float) -> None:
    """One ECU task of the LOLIMOT turbo, a sampled-data model: its input over this task (the
    step-weighted mean quantity, or the mean pulse width) is summed, and at each sample instant (every
    `sample_tasks` tasks) the model is evaluated on the sample period's mean input and the task-end
    speed; its pressure, kept to the plant input's range, is the plant's charge-air pressure input until
    the next sample."""
    steps = loop_i[L_STEPS]
    first = loop_f[L_QUANTITY_STEPS] / steps if steps else 0.0
    loop_f[L_QUANTITY_STEPS] = 0.0
    loop_i[L_STEPS] = 0
    if pulse_width_input:
        n = pld_pulse_width_ms.shape[0]
        first = pld.numpy_sum(pld_pulse_width_ms, n) / n
    loop_f[L_TURBO_INPUT] += first
    loop_i[L_TURBO_TASKS] += 1
    if loop_i[L_TURBO_TASKS] >= sample_tasks:
        pressure = turbo_lolimot_step(model_arr, narx_state, loop_f[L_TURBO_INPUT] / loop_i[L_TURBO_TASKS],
                                         speed_rpm)
        u[md.U_CHARGE_AIR_PRESSURE_BAR] = min(max(pressure, pressure_lo_bar), pressure_hi_bar)
        loop_f[L_TURBO_INPUT] = 0.0
        loop_i[L_TURBO_TASKS] = 0


@njit(cache=True, nogil=True, _nrt=False)
def steps_to_next_crank_event(x: np.ndarray, step_s: float, event_angles_deg: np.ndarray,
                              idle_steps: int) -> int:
    """Steps until just after the next crank event at the present speed (at least one; `idle_steps`
    when the crankshaft stands)."""
    deg_per_step = math.degrees(abs(x[md.X_ENGINE_SPEED_RAD_S])) * step_s
    if deg_per_step <= 1e-9:
        return idle_steps
    theta = math.degrees(x[md.X_CRANK_ANGLE_RAD])
    ahead = 720.0
    for k in range(event_angles_deg.shape[0]):
        gap = (event_angles_deg[k] - theta) % 720.0
        if 1e-9 < gap < ahead:
            ahead = gap
    return int(ahead / deg_per_step) + 1


@njit(cache=True, nogil=True, _nrt=False)
def crank_event(
    cylinder: int, u: np.ndarray, pld_sensors: np.ndarray, pld_state_f: np.ndarray,
    quantity_axis_mg: np.ndarray, speed_axis_rpm: np.ndarray, soi_map_deg: np.ndarray,
    pressure_map_bar: np.ndarray, calibration: np.ndarray, pld_quantity_mg: np.ndarray,
    pld_soi_deg: np.ndarray,
    pld_pressure_bar: np.ndarray, pld_pulse_width_ms: np.ndarray, injector_enabled: np.ndarray,
    valve: np.ndarray, delivered_mg: np.ndarray, current_seen: np.ndarray, commanded: np.ndarray,
    loop_f: np.ndarray,
) -> None:
    """PLD start and pulse width for this cylinder, its valve (valve = flow area mm2, opening delay ms,
    fuel density kg/m3), and the plant's quantity input."""
    pld.pld_cylinder_event(cylinder, pld_sensors[pld.S_SPEED_RPM], pld_state_f[pld.P_QUANTITY_MG],
                           pld_sensors[pld.S_COOLANT_DEGC], pld_sensors[pld.S_FUEL_DEGC], quantity_axis_mg,
                           speed_axis_rpm, soi_map_deg, pressure_map_bar, calibration, pld_quantity_mg,
                           pld_soi_deg, pld_pressure_bar, pld_pulse_width_ms)
    c0, c1 = cylinder, cylinder + 1
    sn.injection_valves(pld_pulse_width_ms[c0:c1], pld_pressure_bar[c0:c1], injector_enabled[c0:c1],
                        valve[0], valve[1], valve[2], delivered_mg[c0:c1], current_seen[c0:c1])
    commanded[cylinder] = 1 if pld_pulse_width_ms[cylinder] > 0.0 else 0
    q = min(delivered_mg[cylinder], QUANTITY_MAX_MG)
    loop_f[L_QUANTITY_SUM_MG] += q - u[md.U_QUANTITY_BASE + cylinder]
    u[md.U_QUANTITY_BASE + cylinder] = q


@njit(cache=True, nogil=True, _nrt=False)
def event_lag_s(angles_deg: np.ndarray, speeds_rpm: np.ndarray, steps: int, event_angle_deg: float,
                step_s: float) -> float:
    """Time from a crank event to the end of the sub-chunk that passed it: angles_deg[k] and speeds_rpm[k]
    at the end of its step k ([0] at the chunk start), the event placed in its step on the angle's Hermite
    interpolant (`sensors.hermite_crossing_alpha`); 0 where the chunk did not pass it."""
    position = 0.0  # turned since the chunk start, deg
    gap = (event_angle_deg - angles_deg[0]) % 720.0
    deg_per_rpm = 6.0 * step_s  # deg per step at 1 rpm
    for k in range(1, steps + 1):
        turned = angles_deg[k] - angles_deg[k - 1]
        if turned < -360.0:
            turned += 720.0
        if turned > 0.0 and position < gap <= position + turned:
            alpha = sn.hermite_crossing_alpha(position, position + turned, speeds_rpm[k - 1] * deg_per_rpm,
                                              speeds_rpm[k] * deg_per_rpm, (gap - position) / turned)
            return (steps - k + 1.0 - alpha) * step_s
        position += turned
    return 0.0


@njit(cache=True, nogil=True, _nrt=False)
def turbo_fuel_catch_up(x: np.ndarray, modes: np.ndarray, ep: np.ndarray, n_cylinders: int,
                        quantity_sum_before_mg: float, quantity_sum_after_mg: float, lag_s: float) -> None:
    """The physical turbo's exhaust fuel as if a crank event's new quantity input had acted from the event
    on, `lag_s` before the sub-chunk end where the loop applies it: the fuel lag's missed integral, exact
    to first order in lag_s. Without it the turbo would see each quantity change on the grid."""
    if modes[md.M_TURBO_MODEL] != md.TURBO_PHYSICAL or lag_s <= 0.0:
        return
    params = ep[md.EP_TURBO_BASE:]
    speed_rpm = x[md.X_ENGINE_SPEED_RAD_S] * RPM_PER_RAD_S
    delay_s = params[tb.I_DELAY] * 120.0 / max(speed_rpm, params[tb.I_N_MIN])
    change = (tb.fuel_flow(quantity_sum_after_mg / n_cylinders, speed_rpm, params)
              - tb.fuel_flow(quantity_sum_before_mg / n_cylinders, speed_rpm, params))
    x[md.X_TURBO_EXHAUST_FUEL_KG_S] += lag_s * change / delay_s


@njit(cache=True, nogil=True, _nrt=False)
def chunk_crank_events(
    angles_deg: np.ndarray, speeds_rpm: np.ndarray, steps: int, step_s: float, compensate: bool,
    event_angles_deg: np.ndarray, scratch_index: np.ndarray, scratch_alpha: np.ndarray,
    x: np.ndarray, modes: np.ndarray, ep: np.ndarray,
    u: np.ndarray, pld_sensors: np.ndarray, pld_state_f: np.ndarray,
    quantity_axis_mg: np.ndarray, speed_axis_rpm: np.ndarray, soi_map_deg: np.ndarray,
    pressure_map_bar: np.ndarray, calibration: np.ndarray, pld_quantity_mg: np.ndarray,
    pld_soi_deg: np.ndarray, pld_pressure_bar: np.ndarray, pld_pulse_width_ms: np.ndarray,
    injector_enabled: np.ndarray, valve: np.ndarray, delivered_mg: np.ndarray, current_seen: np.ndarray,
    commanded: np.ndarray, loop_f: np.ndarray,
) -> None:
    """The crank events a sub-chunk passed (angles_deg and speeds_rpm at its step ends, [0] at its start),
    in order: each one's `crank_event` and, compensated, the turbo's fuel from the event's own instant
    (`turbo_fuel_catch_up`)."""
    n_cylinders = pld_quantity_mg.shape[0]
    # the sub-chunk turns less than 720 deg, so one pass over its span finds its crank events in order
    count = sn.angle_events_in_step(angles_deg[0], angles_deg[steps], event_angles_deg, 720.0, compensate,
                                    scratch_index, scratch_alpha)
    for e in range(count):
        cylinder = scratch_index[e]
        before_mg = loop_f[L_QUANTITY_SUM_MG]
        crank_event(cylinder, u, pld_sensors, pld_state_f, quantity_axis_mg, speed_axis_rpm, soi_map_deg,
                    pressure_map_bar, calibration, pld_quantity_mg, pld_soi_deg, pld_pressure_bar,
                    pld_pulse_width_ms, injector_enabled, valve, delivered_mg, current_seen, commanded,
                    loop_f)
        if compensate:
            lag_s = event_lag_s(angles_deg, speeds_rpm, steps, event_angles_deg[cylinder], step_s)
            turbo_fuel_catch_up(x, modes, ep, n_cylinders, before_mg, loop_f[L_QUANTITY_SUM_MG], lag_s)


@njit(cache=True, nogil=True, _nrt=False)
def plant_until(
    stop_step: int, idle_steps: int, sum_quantity: bool,
    # the plant
    x: np.ndarray, modes: np.ndarray, z: np.ndarray, u: np.ndarray, tables, step_s: float, compensate: bool,
    buffer: np.ndarray, angles: np.ndarray, speeds_rpm: np.ndarray, events: np.ndarray, work: np.ndarray,
    # crank wheel, cam and the tooth-period meter
    crank_edge_angle_deg: np.ndarray, crank_edge_level: np.ndarray, cam_edge_angle_deg: np.ndarray,
    cam_edge_level: np.ndarray, meter_params: np.ndarray, meter_f: np.ndarray, meter_i: np.ndarray,
    scratch_index: np.ndarray, scratch_alpha: np.ndarray, event_angles_deg: np.ndarray,
    # PLD crank events and the valves
    pld_sensors: np.ndarray, pld_state_f: np.ndarray, quantity_axis_mg: np.ndarray,
    speed_axis_rpm: np.ndarray, soi_map_deg: np.ndarray, pressure_map_bar: np.ndarray,
    calibration: np.ndarray, pld_quantity_mg: np.ndarray, pld_soi_deg: np.ndarray,
    pld_pressure_bar: np.ndarray, pld_pulse_width_ms: np.ndarray, injector_enabled: np.ndarray,
    valve: np.ndarray, delivered_mg: np.ndarray, current_seen: np.ndarray, commanded: np.ndarray,
    loop_f: np.ndarray, loop_i: np.ndarray,
) -> None:
    """Advance the plant to `stop_step` in sub-chunks ending just after each crank event. The last
    sub-chunk's rows of its first and last steps go to buffer[0] and buffer[steps - 1]
    (loop_i[L_LAST_CHUNK_STEPS] tells its steps), which is all of the rows `advance_rows` would give that
    the loop reads: the period's recorded row and the driver's road gradient
    (`kernel.advance_crank_chunk`). With `sum_quantity` the step-weighted quantity input is summed for a
    sampled turbo model."""
    n_cylinders = pld_quantity_mg.shape[0]
    while modes[md.M_STEP] < stop_step:
        remaining = stop_step - modes[md.M_STEP]
        steps = min(remaining, steps_to_next_crank_event(x, step_s, event_angles_deg, idle_steps))
        first_step = modes[md.M_STEP] + 1
        angles[0] = math.degrees(x[md.X_CRANK_ANGLE_RAD])
        speeds_rpm[0] = x[md.X_ENGINE_SPEED_RAD_S] * RPM_PER_RAD_S
        q_mean = loop_f[L_QUANTITY_SUM_MG] / n_cylinders
        md.advance_crank_chunk(x, modes, z, u, tables, steps, step_s, compensate, angles, speeds_rpm, buffer,
                               steps == remaining, events, work)
        sn.crank_sensor_chunk(angles[: steps + 1], speeds_rpm[: steps + 1], first_step, step_s, compensate,
                              crank_edge_angle_deg, crank_edge_level, cam_edge_angle_deg, cam_edge_level,
                              meter_params, meter_f, meter_i, scratch_index, scratch_alpha)
        if sum_quantity:
            loop_f[L_QUANTITY_STEPS] += q_mean * steps
            loop_i[L_STEPS] += steps
        loop_i[L_LAST_CHUNK_STEPS] = steps
        chunk_crank_events(angles, speeds_rpm, steps, step_s, compensate, event_angles_deg, scratch_index,
                           scratch_alpha, x, modes, tables.ep, u, pld_sensors, pld_state_f, quantity_axis_mg,
                           speed_axis_rpm, soi_map_deg, pressure_map_bar, calibration, pld_quantity_mg,
                           pld_soi_deg, pld_pressure_bar, pld_pulse_width_ms, injector_enabled, valve,
                           delivered_mg, current_seen, commanded, loop_f)


# ECU columns of a recorded row after the plant's, in closed_loop.ECU_SIGNALS order, then one pulse
# width per cylinder
RPM_PER_RAD_S = 30.0 / math.pi


@njit(cache=True, nogil=True, _nrt=False)
def ecu_row(row: np.ndarray, plant_columns: int, quantity_column: int, brake_column: int, pedal: float,
            brake: float, turbo_speed_rpm: float, speed_limit_kmh: float, meter_f: np.ndarray,
            pld_state_f: np.ndarray, pld_state_i: np.ndarray, pld_pulse_width_ms: np.ndarray,
            injector_enabled: np.ndarray, fmr_out: np.ndarray) -> None:
    """The ECU's columns of one recorded row (and the ECU's quantity and the brake pedal in the plant's
    columns); `speed_limit_kmh` is the FMR's own limit, shown until its first task."""
    valid = fmr_out[fmr.O_VALID] != 0.0
    width_sum = 0.0
    active = 0
    base = plant_columns + 12
    for c in range(pld_pulse_width_ms.shape[0]):
        width = pld_pulse_width_ms[c] * injector_enabled[c]
        row[base + c] = width
        if width > 0.0:
            width_sum += width
            active += 1
    row[quantity_column] = pld_state_f[pld.P_QUANTITY_MG]
    row[brake_column] = brake
    row[plant_columns] = meter_f[sn.F_TOOTH_SPEED_RPM]
    row[plant_columns + 1] = pedal
    row[plant_columns + 2] = width_sum / active if active > 0 else 0.0
    row[plant_columns + 3] = active
    row[plant_columns + 4] = pld_state_i[pld.P_SMOKE_LIMITED]
    row[plant_columns + 5] = fmr_out[fmr.O_SPEED_LIMIT_KMH] if valid else speed_limit_kmh
    row[plant_columns + 6] = fmr_out[fmr.O_CRUISE_SET_KMH] if valid else 0.0
    row[plant_columns + 7] = fmr_out[fmr.O_TORQUE_DEMAND_NM] if valid else 0.0
    row[plant_columns + 8] = fmr_out[fmr.O_ENGINE_BRAKE] if valid else 0.0
    row[plant_columns + 9] = fmr_out[fmr.O_RETARDER] if valid else 0.0
    row[plant_columns + 10] = turbo_speed_rpm
    row[plant_columns + 11] = fmr_out[fmr.O_LIMP_HOME]


# the closed loop's constants for `run_periods`, in `period_constants` order
(C_CHARGE_AIR_DEGC, C_FUEL_DEGC, C_COOLANT_DEGC, C_LOW_LOAD_QUANTITY_MG, C_LOW_LOAD_SPEED_RPM,
 C_LOW_LOAD_SETTLE_S, C_TASK_S, C_SPEED_LIMIT_KMH, C_STEP_S) = range(9)
# what stopped `run_periods` (bits of its second result)
R_DTC_CHANGED, R_TASK_ERROR, R_NOT_FINITE, R_CYCLE_ENDED, R_GUARD = 1, 2, 4, 8, 16
# row_columns: plant columns, quantity column, brake column, turbo shaft speed in x (-1: none), road gradient
RC_PLANT_COLUMNS, RC_QUANTITY, RC_BRAKE, RC_TURBO_SPEED, RC_ROAD_GRADIENT = range(5)


@njit(cache=True, nogil=True, _nrt=False)
def gearbox_shifting(modes: np.ndarray, x: np.ndarray) -> bool:
    """The transmission changes gear while the truck moves: when it asks the engine for TSC1's torque limit
    (a start gear engaged at standstill, the clutch open, needs none)."""
    return modes[md.M_SHIFT_TARGET] >= 0 and x[md.X_VEHICLE_SPEED_M_S] * 3.6 > restbus.MOVING_KMH


@njit(cache=True, nogil=True, _nrt=False)
def observe_driver(obs: np.ndarray, x: np.ndarray, modes: np.ndarray, step_s: float, road_gradient_pct: float,
                   fmr_out: np.ndarray, loop_f: np.ndarray) -> None:
    """What the driver sees now (`driver.kernels` B_* order): the true plant values, the acceleration
    since its last observation, and the cruise control's set speed once the FMR has run."""
    speed_kmh = x[md.X_VEHICLE_SPEED_M_S] * 3.6
    t = modes[md.M_STEP] * step_s
    dt_s = t - loop_f[L_DRIVER_TIME_S]
    accel = (speed_kmh - loop_f[L_DRIVER_SPEED_KMH]) / 3.6 / dt_s if dt_s > 0 else 0.0
    loop_f[L_DRIVER_SPEED_KMH] = speed_kmh
    loop_f[L_DRIVER_TIME_S] = t
    obs[dk.B_TIME_S] = t
    obs[dk.B_DISTANCE_M] = x[md.X_DISTANCE_M]
    obs[dk.B_VEHICLE_SPEED_KMH] = speed_kmh
    obs[dk.B_VEHICLE_ACCELERATION_M_S2] = accel
    obs[dk.B_ENGINE_SPEED_RPM] = x[md.X_ENGINE_SPEED_RAD_S] * RPM_PER_RAD_S
    obs[dk.B_GEAR] = modes[md.M_GEAR]
    obs[dk.B_SHIFTING] = 1.0 if modes[md.M_SHIFT_TARGET] >= 0 else 0.0
    obs[dk.B_CLUTCH_LOCKED] = 1.0 if modes[md.M_CLUTCH] == 0 else 0.0
    obs[dk.B_ROAD_GRADIENT_PCT] = road_gradient_pct
    obs[dk.B_CRUISE_SET_KMH] = fmr_out[fmr.O_CRUISE_SET_KMH] if fmr_out[fmr.O_VALID] != 0.0 else 0.0


@njit(cache=True, nogil=True, _nrt=False)
def driver_due(step: int, driver_steps: int, task_steps: int) -> bool:
    """The driver's task runs at the ECU task ending at `step`: every `driver_steps` steps, or at every
    ECU task when the driver's period is shorter."""
    return step % driver_steps == 0 or driver_steps < task_steps


@njit(cache=True, nogil=True, _nrt=False)
def apply_driver_controls(u: np.ndarray, controls: np.ndarray) -> None:
    """The driver's clutch pedal, brake and gear request to the plant's inputs."""
    u[md.U_CLUTCH] = 1.0 - controls[dk.K_CLUTCH_PEDAL]
    u[md.U_BRAKE] = controls[dk.K_BRAKE]
    u[md.U_GEAR] = controls[dk.K_GEAR]


@njit(cache=True, nogil=True, _nrt=False)
def low_load_task(x: np.ndarray, pld_state_f: np.ndarray, constants: np.ndarray, loop_i: np.ndarray) -> bool:
    """Count the ECU tasks in a row at low load (small quantity, low speed); True once they have lasted
    long enough for the boost to decay (the charge-air pressure's ambient cross-check applies)."""
    speed_rpm = x[md.X_ENGINE_SPEED_RAD_S] * RPM_PER_RAD_S
    if pld_state_f[pld.P_QUANTITY_MG] < constants[C_LOW_LOAD_QUANTITY_MG] and \
            speed_rpm < constants[C_LOW_LOAD_SPEED_RPM]:
        loop_i[L_LOW_LOAD_TASKS] += 1
    else:
        loop_i[L_LOW_LOAD_TASKS] = 0
    return loop_i[L_LOW_LOAD_TASKS] * constants[C_TASK_S] >= constants[C_LOW_LOAD_SETTLE_S]


@njit(cache=True, nogil=True, _nrt=False)
def run_periods(
    n_periods: int, record_last: bool, data: np.ndarray, first_row: int, task_steps: int,
    controls: np.ndarray, driver_steps: int, stop_when_cycle_ends: bool, obs: np.ndarray,
    driver_f: np.ndarray, driver_i: np.ndarray, driver_tables: dk.DriverTables, constants: np.ndarray,
    row_columns: np.ndarray, x: np.ndarray,
    modes: np.ndarray, u: np.ndarray, buffer: np.ndarray, physical: np.ndarray, meter_f: np.ndarray,
    pld_state_f: np.ndarray, pld_state_i: np.ndarray, pld_pulse_width_ms: np.ndarray,
    injector_enabled: np.ndarray, fmr_out: np.ndarray, error: np.ndarray, loop_i: np.ndarray,
    plant_args: tuple, ecu_args: tuple, lolimot_args: tuple,
) -> tuple[int, int]:
    """ECU periods: per period the plant to the period's end (`plant_until`), the ECU task
    (`task.ecu_task`) on the analog inputs with the driver's `controls` (`driver.kernels` K_*;
    a pressed cruise button is taken by one task), its requests to the plant, then, with `driver_steps`
    > 0, the driver's task at each of its instants (`kernels.driver_update`, its controls to the
    plant), and the recorded row data[first_row + k] (all but the last unless `record_last`: with
    `driver_steps` 0 the caller's driver acts before that one is recorded). Stops after a period whose
    task changed a DTC confirmation or recorded a non-finite value, in which the driver's physics guard
    tripped, or, with `stop_when_cycle_ends`, in which the truck reached the end of its cycle, or inside a
    task that stopped; returns (periods run, R_* bits of
    what stopped it). row_columns: RC_*. `lolimot_args` are `lolimot_task`'s from model_arr on (an empty
    model_arr: the physical turbo in the plant gives the pressure)."""
    sampled_turbo = lolimot_args[0].shape[0] > 0
    for k in range(n_periods):
        end = (modes[md.M_STEP] // task_steps + 1) * task_steps
        plant_until(end, task_steps, sampled_turbo, *plant_args)
        if sampled_turbo:
            lolimot_task(u, x[md.X_ENGINE_SPEED_RAD_S] * RPM_PER_RAD_S, pld_pulse_width_ms, plant_args[-2],
                         loop_i, *lolimot_args)
            physical[0] = u[md.U_CHARGE_AIR_PRESSURE_BAR]
        else:
            physical[0] = x[md.X_CHARGE_AIR_PRESSURE_PA] / 1e5
        physical[1] = constants[C_CHARGE_AIR_DEGC]
        physical[2] = constants[C_FUEL_DEGC]
        physical[3] = constants[C_COOLANT_DEGC]
        physical[4] = controls[dk.K_PEDAL]
        physical[5] = controls[dk.K_PEDAL]
        physical[6] = max(x[md.X_VEHICLE_SPEED_M_S] * 3.6, 0.0)
        low_load = low_load_task(x, pld_state_f, constants, loop_i)
        changed = ecu_kernels.ecu_task(end, controls[dk.K_BRAKE], int(controls[dk.K_CRUISE_BUTTONS]),
                                       int(controls[dk.K_ENGINE_BRAKE_STAGE]),
                                       meter_f[sn.F_SEGMENT_SPEED_RPM], low_load, modes[md.M_GEAR],
                                       gearbox_shifting(modes, x), *ecu_args)
        stopped = R_DTC_CHANGED if changed else 0
        if error[0] != ecu_kernels.E_NONE:
            return k, stopped | R_TASK_ERROR
        u[md.U_ENGINE_BRAKE] = min(max(fmr_out[fmr.O_ENGINE_BRAKE], 0.0), 1.0)
        u[md.U_RETARDER] = min(max(max(fmr_out[fmr.O_RETARDER], controls[dk.K_RETARDER]), 0.0), 1.0)
        controls[dk.K_CRUISE_BUTTONS] = 0.0
        if driver_steps > 0 and driver_due(end, driver_steps, task_steps):
            observe_driver(obs, x, modes, constants[C_STEP_S], buffer[0, row_columns[RC_ROAD_GRADIENT]],
                           fmr_out, plant_args[-2])
            result = dk.driver_update(obs, driver_f, driver_i, driver_tables, controls)
            if result != dk.TASK_NOT_FINITE:
                apply_driver_controls(u, controls)
            if result == dk.TASK_GUARD:
                stopped |= R_GUARD
            if stop_when_cycle_ends and driver_i[dk.I_CYCLE_ENDED] != 0:
                stopped |= R_CYCLE_ENDED
        if k < n_periods - 1 or record_last:
            row = data[first_row + k]
            plant_columns = row_columns[RC_PLANT_COLUMNS]
            last = loop_i[L_LAST_CHUNK_STEPS] - 1
            for column in range(plant_columns):
                row[column] = buffer[last, column]
            turbo = row_columns[RC_TURBO_SPEED]
            turbo_rpm = x[turbo] * RPM_PER_RAD_S if turbo >= 0 else 0.0
            ecu_row(row, plant_columns, row_columns[RC_QUANTITY], row_columns[RC_BRAKE], controls[dk.K_PEDAL],
                    controls[dk.K_BRAKE], turbo_rpm, constants[C_SPEED_LIMIT_KMH], meter_f, pld_state_f,
                    pld_state_i, pld_pulse_width_ms, injector_enabled, fmr_out)
            for value in row:
                if not math.isfinite(value):
                    stopped |= R_NOT_FINITE
                    break
        if stopped:
            return k + 1, stopped
    return n_periods, 0
