"""The cycle-following driver's task as compiled kernels (seeds/001 §3.5; the phases are described in
`driver`).

The driver's state is two arrays (`state_f`, `state_i`, indices F_* and I_*), what it sees one array
(`obs`, B_*), its settings and the truck as it knows it one `DriverTables`. One task is
`driver_update`; the closed loop's compiled periods call it at each driver instant, so a run needs no
return to Python between ECU tasks, and `driver.Driver.update` calls the same kernel for every other
caller (the variable-step reference's loop, tests, the service). Every quantity is computed in the order
the driver's equations are written, so a task gives the same numbers wherever it runs.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from server.sim.driver import cycles
from server.sim.ecu.fmr import BUTTON_SET
from server.sim.plant.tables import interp_held

STANDING, ENGAGING, RELEASING, DRIVING, SHIFTING, STOPPING, FINISHED, MANUAL = range(8)
AT_REST_KMH = 0.3  # below this the truck counts as standing still

# state_f: the driver's memory, floats
(F_PEDAL, F_BRAKE, F_CLUTCH_PEDAL, F_SPEED_INTEGRAL_M_S2, F_START_INTEGRAL, F_LAST_TIME_S, F_LAST_SHIFT_S,
 F_SERVED_STOP_M, F_STOP_UNTIL_S, F_CRUISE_PRESSED_S) = range(10)
STATE_FLOATS = 10
# state_i: the driver's memory, integers
I_PHASE, I_GEAR, I_START_OFF, I_CRUISE_BUTTONS = range(4)
STATE_INTS = 4
# obs: what the driver sees at a task instant (controls.Observation's fields; booleans as 0/1)
(B_TIME_S, B_DISTANCE_M, B_VEHICLE_SPEED_KMH, B_VEHICLE_ACCELERATION_M_S2, B_ENGINE_SPEED_RPM, B_GEAR,
 B_SHIFTING, B_CLUTCH_LOCKED, B_ROAD_GRADIENT_PCT, B_CRUISE_SET_KMH) = range(10)
OBS_SIZE = 10
# DriverTables.params: the settings (DriverParams), the truck and the cycle as scalars
(P_PERIOD_S, P_SPEED_TIME_CONSTANT_S, P_SPEED_KI_PER_S2, P_INTEGRAL_LIMIT_M_S2, P_FOLLOW_LIMITS,
 P_DRIVETRAIN_EFFICIENCY, P_START_GEAR, P_START_ENGINE_SPEED_RPM, P_START_PEDAL_PER_RPM,
 P_START_PEDAL_KI_PER_RPM_S, P_START_MAX_PEDAL, P_CLUTCH_RELEASE_S, P_SHIFT_CLUTCH_RELEASE_S,
 P_ANTI_STALL_MARGIN_RPM, P_ANTI_STALL_PRESS_S, P_BRAKE_RELEASE_CLUTCH, P_UPSHIFT_SPEED_RPM,
 P_DOWNSHIFT_SPEED_RPM, P_SHIFT_MARGIN_RPM, P_MAX_GEAR_STEP, P_SHIFT_HOLD_S, P_STOPPING_SPEED_KMH,
 P_STOP_CAPTURE_M, P_HOLD_BRAKE, P_START_THRESHOLD_KMH, P_CRUISE_KMH,
 P_IDLE_SPEED_RPM, P_DYNAMIC_RADIUS_M, P_SERVICE_BRAKE_MAX_FORCE_N, P_TOTAL_MASS_KG, P_GRAVITY_M_S2,
 P_ROLLING_COEFFICIENT, P_DRAG_FACTOR_KG_M, P_PLANNED_DECEL_M_S2, P_GEAR_COUNT,
 P_DISTANCE_BASED, P_LOOKAHEAD_HORIZON) = range(37)
PARAMS_SIZE = 37
SETTING_NAMES = (  # the DriverParams field of each P_* from P_PERIOD_S to P_CRUISE_KMH
    "period_s", "speed_time_constant_s", "speed_ki_per_s2", "integral_limit_m_s2",
    "follow_acceleration_limits",
    "drivetrain_efficiency", "start_gear", "start_engine_speed_rpm", "start_pedal_per_rpm",
    "start_pedal_ki_per_rpm_s", "start_max_pedal", "clutch_release_s", "shift_clutch_release_s",
    "anti_stall_margin_rpm", "anti_stall_press_s", "brake_release_clutch", "upshift_speed_rpm",
    "downshift_speed_rpm", "shift_margin_rpm", "max_gear_step", "shift_hold_s", "stopping_speed_kmh",
    "stop_capture_m", "hold_brake", "start_threshold_kmh", "cruise_kmh",
)
# the controls a task gives (controls.DriverControls' fields), in a closed loop's `controls` array
K_PEDAL, K_BRAKE, K_CLUTCH_PEDAL, K_GEAR, K_CRUISE_BUTTONS, K_ENGINE_BRAKE_STAGE, K_RETARDER = range(7)
CONTROLS_SIZE = 7
# driver_update's result
TASK_OK, TASK_NOT_FINITE = 0, 1


class DriverTables(NamedTuple):
    """The driver's settings and its knowledge of the truck and cycle, as arrays for the kernels
    (`driver.Driver` builds it; an empty cycle for a manual driver)."""

    params: np.ndarray  # P_*
    ratios: np.ndarray  # total ratio per gear, [0] neutral (1)
    equivalent_mass_kg: np.ndarray  # per gear: the truck's mass plus its rotating inertias
    curve_speed_rpm: np.ndarray
    full_load_nm: np.ndarray
    drag_nm: np.ndarray
    limit_speed_kmh: np.ndarray  # VECTO's acceleration limits (vacc)
    max_accel_m_s2: np.ndarray
    max_decel_m_s2: np.ndarray
    polygon_torque_nm: np.ndarray  # the shift polygon; empty: the thresholds in params
    polygon_down_rpm: np.ndarray
    polygon_up_rpm: np.ndarray
    cycle_position: np.ndarray  # cycles.SpeedCycle's rows
    cycle_drive_speed_kmh: np.ndarray
    cycle_target_speed_kmh: np.ndarray
    cycle_is_stop: np.ndarray
    cycle_stop_time_s: np.ndarray


@njit(cache=True, nogil=True, _nrt=False)
def full_load_nm(engine_speed_rpm: float, t: DriverTables) -> float:
    return interp_held(engine_speed_rpm, t.curve_speed_rpm, t.full_load_nm)


@njit(cache=True, nogil=True, _nrt=False)
def drag_nm(engine_speed_rpm: float, t: DriverTables) -> float:
    return interp_held(engine_speed_rpm, t.curve_speed_rpm, t.drag_nm)


@njit(cache=True, nogil=True, _nrt=False)
def pedal_torque_nm(pedal: float, engine_speed_rpm: float, t: DriverTables) -> float:
    """Engine torque a pedal position asks for (the FMR's map: drag + pedal (full load - drag))."""
    drag = drag_nm(engine_speed_rpm, t)
    return drag + pedal * (full_load_nm(engine_speed_rpm, t) - drag)


@njit(cache=True, nogil=True, _nrt=False)
def acceleration_limits(speed_kmh: float, t: DriverTables) -> tuple[float, float]:
    """(strongest deceleration < 0, highest acceleration > 0) at a speed, m/s^2."""
    return (interp_held(speed_kmh, t.limit_speed_kmh, t.max_decel_m_s2),
            interp_held(speed_kmh, t.limit_speed_kmh, t.max_accel_m_s2))


@njit(cache=True, nogil=True, _nrt=False)
def resistance_n(speed_kmh: float, gradient_pct: float, t: DriverTables) -> float:
    """Rolling, climbing and air resistance at a speed and gradient, N."""
    p = t.params
    g = gradient_pct / 100.0
    root = math.sqrt(1.0 + g * g)
    weight = p[P_TOTAL_MASS_KG] * p[P_GRAVITY_M_S2]
    v = speed_kmh / 3.6
    rolling = p[P_ROLLING_COEFFICIENT] * weight / root if v > 0.0 else 0.0
    return weight * g / root + rolling + p[P_DRAG_FACTOR_KG_M] * v * v


@njit(cache=True, nogil=True, _nrt=False)
def shift_lines_rpm(engine_torque_nm: float, t: DriverTables) -> tuple[float, float]:
    """(downshift, upshift) engine speeds at an engine torque: the polygon, else the thresholds."""
    if t.polygon_torque_nm.shape[0] == 0:
        return t.params[P_DOWNSHIFT_SPEED_RPM], t.params[P_UPSHIFT_SPEED_RPM]
    return (interp_held(engine_torque_nm, t.polygon_torque_nm, t.polygon_down_rpm),
            interp_held(engine_torque_nm, t.polygon_torque_nm, t.polygon_up_rpm))


@njit(cache=True, nogil=True, _nrt=False)
def gear_choice(gear: int, engine_speed_rpm: float, engine_torque_nm: float, t: DriverTables) -> int:
    """The gear to shift to from `gear` (itself when no shift is due): up when the engine speed is
    above the upshift line, to the highest gear within the maximum gear step whose engine speed stays the
    shift margin above the downshift line; down when below the downshift line, as far as the engine
    speed stays below the upshift line."""
    p = t.params
    ratios = t.ratios
    down, up = shift_lines_rpm(engine_torque_nm, t)
    step = int(p[P_MAX_GEAR_STEP])
    gear_count = int(p[P_GEAR_COUNT])
    if engine_speed_rpm > up and gear < gear_count:
        for candidate in range(min(gear + step, gear_count), gear, -1):
            speed = engine_speed_rpm * ratios[candidate] / ratios[gear]
            torque = min(engine_torque_nm * ratios[gear] / ratios[candidate], full_load_nm(speed, t))
            if speed >= shift_lines_rpm(torque, t)[0] + p[P_SHIFT_MARGIN_RPM]:
                return candidate
        return gear
    if engine_speed_rpm < down and gear > 1:
        choice = gear - 1
        for candidate in range(gear - 1, max(gear - step, 1) - 1, -1):
            speed = engine_speed_rpm * ratios[candidate] / ratios[gear]
            if speed >= up - p[P_SHIFT_MARGIN_RPM]:
                break
            choice = candidate
            if speed >= down:
                break
        return choice
    return gear


@njit(cache=True, nogil=True, _nrt=False)
def gearbox_speed_rpm(speed_kmh: float, gear: int, t: DriverTables) -> float:
    """Gearbox input speed at a vehicle speed in a gear (0 in neutral), rpm."""
    if gear <= 0:
        return 0.0
    return speed_kmh / 3.6 / t.params[P_DYNAMIC_RADIUS_M] * 30.0 / math.pi * t.ratios[gear]


@njit(cache=True, nogil=True, _nrt=False)
def stall_risk(obs: np.ndarray, gear: int, t: DriverTables) -> bool:
    """The engine near idle while the gearbox turns near idle or slower: a closing clutch would drag
    the engine down (an idling engine behind a faster gearbox is pulled up, not down)."""
    floor = t.params[P_IDLE_SPEED_RPM] + t.params[P_ANTI_STALL_MARGIN_RPM]
    return obs[B_ENGINE_SPEED_RPM] < floor and gearbox_speed_rpm(obs[B_VEHICLE_SPEED_KMH], gear, t) < floor


@njit(cache=True, nogil=True, _nrt=False)
def gear_for_speed(speed_kmh: float, t: DriverTables) -> int:
    """The highest gear whose engine speed at this vehicle speed lies above the downshift line at
    drag torque plus the margin (where to engage after coasting with the clutch down); at least 1."""
    p = t.params
    wheel_rpm = speed_kmh / 3.6 / p[P_DYNAMIC_RADIUS_M] * 30.0 / math.pi
    floor = max(shift_lines_rpm(0.0, t)[0], p[P_IDLE_SPEED_RPM]) + p[P_SHIFT_MARGIN_RPM]
    for gear in range(int(p[P_GEAR_COUNT]), 0, -1):
        if wheel_rpm * t.ratios[gear] >= floor:
            return gear
    return 1


@njit(cache=True, nogil=True, _nrt=False)
def estimated_engine_torque_nm(obs: np.ndarray, t: DriverTables) -> float:
    """Engine torque from the truck's motion (mass times acceleration plus resistances through the
    gear engaged): what the driver judges when the cruise control, not the pedal, sets the torque."""
    gear = max(int(obs[B_GEAR]), 0)
    if gear == 0:
        return 0.0
    force_n = (t.equivalent_mass_kg[gear] * obs[B_VEHICLE_ACCELERATION_M_S2]
               + resistance_n(obs[B_VEHICLE_SPEED_KMH], obs[B_ROAD_GRADIENT_PCT], t))
    eta = t.params[P_DRIVETRAIN_EFFICIENCY]
    return force_n * t.params[P_DYNAMIC_RADIUS_M] / t.ratios[gear] / (eta if force_n > 0.0 else 1.0 / eta)


@njit(cache=True, nogil=True, _nrt=False)
def _position(obs: np.ndarray, t: DriverTables) -> float:
    return obs[B_DISTANCE_M] if t.params[P_DISTANCE_BASED] != 0.0 else obs[B_TIME_S]


@njit(cache=True, nogil=True, _nrt=False)
def _finished(position: float, t: DriverTables) -> bool:
    return position >= t.cycle_position[t.cycle_position.shape[0] - 1]


@njit(cache=True, nogil=True, _nrt=False)
def _target_kmh(position: float, t: DriverTables) -> float:
    return cycles.target_at_kmh(position, t.params[P_DISTANCE_BASED] != 0.0, t.cycle_position,
                                t.cycle_drive_speed_kmh, t.cycle_target_speed_kmh)


@njit(cache=True, nogil=True, _nrt=False)
def reference_kmh(f: np.ndarray, obs: np.ndarray, t: DriverTables) -> tuple[float, float]:
    """(target speed km/h, its feed-forward acceleration m/s^2) at the truck's place in the cycle: the
    look-ahead speed while it is below the cycle's (braking onto a stop or a lower speed ahead)."""
    p = t.params
    position = _position(obs, t)
    if _finished(position, t):
        return 0.0, -p[P_PLANNED_DECEL_M_S2]
    distance_based = p[P_DISTANCE_BASED] != 0.0
    target = _target_kmh(position, t)
    ahead = cycles.lookahead_kmh(position, p[P_PLANNED_DECEL_M_S2], f[F_SERVED_STOP_M], target,
                                 p[P_LOOKAHEAD_HORIZON], distance_based, t.cycle_position,
                                 t.cycle_drive_speed_kmh, t.cycle_target_speed_kmh, t.cycle_is_stop)
    if ahead < target - 1e-6:
        return ahead, -p[P_PLANNED_DECEL_M_S2]
    if distance_based:
        return target, 0.0
    slope = (_target_kmh(position + 1.0, t) - target) / 3.6
    return target, slope


@njit(cache=True, nogil=True, _nrt=False)
def _stop_here(f: np.ndarray, obs: np.ndarray, t: DriverTables) -> int:
    """The cycle row of the stop the truck stands at (not yet served), or -1."""
    if t.params[P_DISTANCE_BASED] == 0.0:
        return -1
    row = cycles.next_stop_row(f[F_SERVED_STOP_M], t.cycle_position, t.cycle_is_stop)
    if row >= 0 and obs[B_DISTANCE_M] >= t.cycle_position[row] - t.params[P_STOP_CAPTURE_M]:
        return row
    return -1


@njit(cache=True, nogil=True, _nrt=False)
def _shift(f: np.ndarray, i: np.ndarray, obs: np.ndarray, gear: int) -> None:
    i[I_PHASE] = SHIFTING
    i[I_GEAR] = gear
    f[F_PEDAL] = 0.0
    f[F_CLUTCH_PEDAL] = 1.0
    f[F_LAST_SHIFT_S] = obs[B_TIME_S]


@njit(cache=True, nogil=True, _nrt=False)
def _to_stopping(f: np.ndarray, i: np.ndarray) -> None:
    i[I_PHASE] = STOPPING
    f[F_CLUTCH_PEDAL] = 1.0
    f[F_PEDAL] = 0.0


@njit(cache=True, nogil=True, _nrt=False)
def _standing(f: np.ndarray, i: np.ndarray, obs: np.ndarray, t: DriverTables) -> None:
    p = t.params
    i[I_GEAR] = 0
    f[F_PEDAL] = 0.0
    f[F_CLUTCH_PEDAL] = 0.0
    f[F_BRAKE] = p[P_HOLD_BRAKE]
    f[F_SPEED_INTEGRAL_M_S2] = 0.0
    f[F_START_INTEGRAL] = 0.0
    stop = _stop_here(f, obs, t)
    if stop >= 0:
        if math.isnan(f[F_STOP_UNTIL_S]):
            f[F_STOP_UNTIL_S] = obs[B_TIME_S] + t.cycle_stop_time_s[stop]
        if obs[B_TIME_S] + 1e-9 < f[F_STOP_UNTIL_S]:
            return
        f[F_SERVED_STOP_M] = t.cycle_position[stop]
        f[F_STOP_UNTIL_S] = math.nan
    if _finished(_position(obs, t), t):
        i[I_PHASE] = FINISHED
        return
    target, _ = reference_kmh(f, obs, t)
    if target > p[P_START_THRESHOLD_KMH]:
        i[I_PHASE] = ENGAGING
        i[I_GEAR] = int(p[P_START_GEAR])
        f[F_CLUTCH_PEDAL] = 1.0


@njit(cache=True, nogil=True, _nrt=False)
def _engaging(f: np.ndarray, i: np.ndarray, obs: np.ndarray, dt: float, t: DriverTables) -> None:
    f[F_CLUTCH_PEDAL] = 1.0
    f[F_PEDAL] = 0.0
    f[F_BRAKE] = t.params[P_HOLD_BRAKE]
    if int(obs[B_GEAR]) == i[I_GEAR] and obs[B_SHIFTING] == 0.0:
        i[I_PHASE] = RELEASING
        i[I_START_OFF] = 1
        f[F_START_INTEGRAL] = 0.0
        f[F_LAST_SHIFT_S] = obs[B_TIME_S]
        _releasing(f, i, obs, dt, t)


@njit(cache=True, nogil=True, _nrt=False)
def _release_rate(f: np.ndarray, i: np.ndarray, obs: np.ndarray, dt: float, t: DriverTables) -> float:
    """New clutch pedal: released at the phase's rate, pressed back when the engine nears idle."""
    p = t.params
    duration = p[P_CLUTCH_RELEASE_S] if i[I_START_OFF] else p[P_SHIFT_CLUTCH_RELEASE_S]
    if stall_risk(obs, i[I_GEAR], t):
        return min(f[F_CLUTCH_PEDAL] + dt / p[P_ANTI_STALL_PRESS_S], 1.0)
    return max(f[F_CLUTCH_PEDAL] - dt / duration, 0.0)


@njit(cache=True, nogil=True, _nrt=False)
def _braking_to_rest(reference: float, accel_ff: float, obs: np.ndarray, t: DriverTables) -> bool:
    """Slow, and the target is slow too and falling (a stop or the end ahead) or below the speed."""
    limit = t.params[P_STOPPING_SPEED_KMH]
    v = obs[B_VEHICLE_SPEED_KMH]
    return reference < limit and v < limit and (reference <= v or accel_ff < 0.0)


@njit(cache=True, nogil=True, _nrt=False)
def _releasing(f: np.ndarray, i: np.ndarray, obs: np.ndarray, dt: float, t: DriverTables) -> None:
    p = t.params
    if not i[I_START_OFF]:
        reference, accel_ff = reference_kmh(f, obs, t)
        if _braking_to_rest(reference, accel_ff, obs, t):
            _to_stopping(f, i)
            return
    clutch = _release_rate(f, i, obs, dt, t)
    if i[I_START_OFF]:
        error = p[P_START_ENGINE_SPEED_RPM] - obs[B_ENGINE_SPEED_RPM]
        integral = f[F_START_INTEGRAL] + p[P_START_PEDAL_KI_PER_RPM_S] * error * dt
        integral = min(max(integral, 0.0), p[P_START_MAX_PEDAL])
        pedal = min(max(p[P_START_PEDAL_PER_RPM] * error + integral, 0.0), p[P_START_MAX_PEDAL])
        brake_share = (clutch - p[P_BRAKE_RELEASE_CLUTCH]) / (1.0 - p[P_BRAKE_RELEASE_CLUTCH])
        brake_share = min(max(brake_share, 0.0), 1.0)
        f[F_CLUTCH_PEDAL] = clutch
        f[F_PEDAL] = pedal
        f[F_START_INTEGRAL] = integral
        f[F_BRAKE] = p[P_HOLD_BRAKE] * brake_share
    else:
        f[F_CLUTCH_PEDAL] = clutch
        _speed_control(f, i, obs, dt, t)
    if (obs[B_CLUTCH_LOCKED] != 0.0 and int(obs[B_GEAR]) == i[I_GEAR]) or clutch <= 0.0:
        i[I_PHASE] = DRIVING
        f[F_CLUTCH_PEDAL] = 0.0
        f[F_LAST_SHIFT_S] = obs[B_TIME_S]


@njit(cache=True, nogil=True, _nrt=False)
def _speed_control(f: np.ndarray, i: np.ndarray, obs: np.ndarray, dt: float, t: DriverTables) -> None:
    """Pedal and brake from the PI on speed plus feed-forward, for the gear engaged."""
    p = t.params
    reference, accel_ff = reference_kmh(f, obs, t)
    v = obs[B_VEHICLE_SPEED_KMH]
    error_m_s = (reference - v) / 3.6
    integral = f[F_SPEED_INTEGRAL_M_S2]
    wanted = accel_ff + error_m_s / p[P_SPEED_TIME_CONSTANT_S] + integral
    accel = wanted
    if p[P_FOLLOW_LIMITS] != 0.0:
        decel_limit, accel_limit = acceleration_limits(v, t)
        accel = min(max(wanted, decel_limit), accel_limit)
    # anti-windup: integrate only while neither the limits nor the pedal/brake stops hold the output
    held = accel != wanted or (error_m_s > 0.0 and f[F_PEDAL] >= 1.0) or (
        error_m_s < 0.0 and f[F_BRAKE] >= 1.0)
    if not held:
        limit = p[P_INTEGRAL_LIMIT_M_S2]
        integral = min(max(integral + p[P_SPEED_KI_PER_S2] * error_m_s * dt, -limit), limit)
    gear = int(obs[B_GEAR]) if obs[B_GEAR] > 0 else 0
    force_n = t.equivalent_mass_kg[gear] * accel + resistance_n(v, obs[B_ROAD_GRADIENT_PCT], t)
    radius = p[P_DYNAMIC_RADIUS_M]
    if gear > 0 and f[F_CLUTCH_PEDAL] < 1.0:  # engaged
        ratio = t.ratios[gear]
        eta = p[P_DRIVETRAIN_EFFICIENCY]
        torque = force_n * radius / ratio / (eta if force_n > 0.0 else 1.0 / eta)
        drag = drag_nm(obs[B_ENGINE_SPEED_RPM], t)
        full = full_load_nm(obs[B_ENGINE_SPEED_RPM], t)
        pedal = min(max((torque - drag) / (full - drag), 0.0), 1.0) if full > drag else 0.0
        coast_force_n = drag * ratio * eta / radius
    else:
        pedal, coast_force_n = 0.0, 0.0
    brake = max(coast_force_n - force_n, 0.0) / p[P_SERVICE_BRAKE_MAX_FORCE_N]
    f[F_PEDAL] = pedal
    f[F_BRAKE] = min(brake, 1.0)
    f[F_SPEED_INTEGRAL_M_S2] = integral


@njit(cache=True, nogil=True, _nrt=False)
def _cruise(f: np.ndarray, i: np.ndarray, obs: np.ndarray, accel_ff: float, t: DriverTables) -> None:
    """With cruise control wanted: SET near the cruise speed; while it holds the speed, feet off the
    pedals, except the brake on a braking curve ahead (which switches cruise off, as in a truck)."""
    if accel_ff < 0.0:
        return
    if obs[B_CRUISE_SET_KMH] > 0.0:
        f[F_PEDAL] = 0.0
        f[F_BRAKE] = 0.0
        f[F_SPEED_INTEGRAL_M_S2] = 0.0
        return
    near = abs(obs[B_VEHICLE_SPEED_KMH] - t.params[P_CRUISE_KMH]) <= 1.0
    if near and obs[B_CLUTCH_LOCKED] != 0.0 and obs[B_SHIFTING] == 0.0 and \
            obs[B_TIME_S] - f[F_CRUISE_PRESSED_S] >= 1.0:
        i[I_CRUISE_BUTTONS] = BUTTON_SET
        f[F_CRUISE_PRESSED_S] = obs[B_TIME_S]


@njit(cache=True, nogil=True, _nrt=False)
def _driving(f: np.ndarray, i: np.ndarray, obs: np.ndarray, dt: float, t: DriverTables) -> None:
    p = t.params
    _speed_control(f, i, obs, dt, t)
    reference, accel_ff = reference_kmh(f, obs, t)
    if _braking_to_rest(reference, accel_ff, obs, t):
        _to_stopping(f, i)
        return
    torque_nm = pedal_torque_nm(f[F_PEDAL], obs[B_ENGINE_SPEED_RPM], t)
    if p[P_CRUISE_KMH] > 0.0:
        _cruise(f, i, obs, accel_ff, t)
        if obs[B_CRUISE_SET_KMH] > 0.0:
            torque_nm = estimated_engine_torque_nm(obs, t)
    gear = i[I_GEAR]
    if stall_risk(obs, gear, t):
        # the engine is dragged toward idle: braking onto a stop or a lower speed ahead with the clutch
        # pressed, else a lower gear, else (first gear) the clutch slipping again
        if accel_ff < 0.0:
            _to_stopping(f, i)
        elif gear > 1:
            _shift(f, i, obs, min(gear - 1, gear_for_speed(obs[B_VEHICLE_SPEED_KMH], t)))
        else:
            i[I_PHASE] = RELEASING
            i[I_START_OFF] = 1
            f[F_CLUTCH_PEDAL] = max(f[F_CLUTCH_PEDAL], 0.5)
            f[F_START_INTEGRAL] = f[F_PEDAL]
        return
    if obs[B_SHIFTING] != 0.0 or obs[B_CLUTCH_LOCKED] == 0.0 or \
            obs[B_TIME_S] - f[F_LAST_SHIFT_S] < p[P_SHIFT_HOLD_S]:
        return
    target = gear_choice(gear, obs[B_ENGINE_SPEED_RPM], torque_nm, t)
    if target != gear:
        _shift(f, i, obs, target)


@njit(cache=True, nogil=True, _nrt=False)
def _shifting(f: np.ndarray, i: np.ndarray, obs: np.ndarray, dt: float, t: DriverTables) -> None:
    f[F_PEDAL] = 0.0
    f[F_CLUTCH_PEDAL] = 1.0
    if int(obs[B_GEAR]) == i[I_GEAR] and obs[B_SHIFTING] == 0.0:
        i[I_PHASE] = RELEASING
        i[I_START_OFF] = 0
        _releasing(f, i, obs, dt, t)


@njit(cache=True, nogil=True, _nrt=False)
def _stopping(f: np.ndarray, i: np.ndarray, obs: np.ndarray, dt: float, t: DriverTables) -> None:
    p = t.params
    f[F_CLUTCH_PEDAL] = 1.0
    _speed_control(f, i, obs, dt, t)
    f[F_PEDAL] = 0.0
    f[F_CLUTCH_PEDAL] = 1.0
    v = obs[B_VEHICLE_SPEED_KMH]
    if v < AT_REST_KMH:
        i[I_PHASE] = STANDING
        i[I_GEAR] = 0
        f[F_CLUTCH_PEDAL] = 0.0
        f[F_BRAKE] = p[P_HOLD_BRAKE]
        return
    reference, accel_ff = reference_kmh(f, obs, t)
    speeding_up = reference > v + p[P_START_THRESHOLD_KMH]
    braking_curve_over = accel_ff >= 0.0 and min(v, reference) > p[P_STOPPING_SPEED_KMH]
    if speeding_up or braking_curve_over:  # back into the gear that suits the speed
        i[I_PHASE] = SHIFTING
        i[I_GEAR] = gear_for_speed(v, t)
        f[F_LAST_SHIFT_S] = obs[B_TIME_S]


@njit(cache=True, nogil=True, _nrt=False)
def _fraction(value: float) -> float:
    return min(max(value, 0.0), 1.0)


@njit(cache=True, nogil=True, _nrt=False)
def driver_update(obs: np.ndarray, f: np.ndarray, i: np.ndarray, t: DriverTables,
                  controls: np.ndarray) -> int:
    """One task of the cycle-following driver: from what it sees (obs) and remembers (f, i) to its new
    memory and the controls to apply until the next task (controls[K_PEDAL .. K_CRUISE_BUTTONS]);
    TASK_NOT_FINITE, and nothing changed, when a value it reads is not finite."""
    for k in (B_TIME_S, B_DISTANCE_M, B_VEHICLE_SPEED_KMH, B_ENGINE_SPEED_RPM, B_ROAD_GRADIENT_PCT):
        if not math.isfinite(obs[k]):
            return TASK_NOT_FINITE
    if math.isnan(f[F_LAST_TIME_S]):
        dt = t.params[P_PERIOD_S]
        # a truck already rolling in gear when the driver takes over is driven on, not stopped
        if obs[B_VEHICLE_SPEED_KMH] > AT_REST_KMH and obs[B_GEAR] > 0:
            i[I_PHASE] = DRIVING
            i[I_GEAR] = int(obs[B_GEAR])
            f[F_LAST_SHIFT_S] = obs[B_TIME_S]
    else:
        dt = min(max(obs[B_TIME_S] - f[F_LAST_TIME_S], 0.0), 1.0)
    f[F_LAST_TIME_S] = obs[B_TIME_S]
    i[I_CRUISE_BUTTONS] = 0
    phase = i[I_PHASE]
    if phase == STANDING:
        _standing(f, i, obs, t)
    elif phase == ENGAGING:
        _engaging(f, i, obs, dt, t)
    elif phase == RELEASING:
        _releasing(f, i, obs, dt, t)
    elif phase == DRIVING:
        _driving(f, i, obs, dt, t)
    elif phase == SHIFTING:
        _shifting(f, i, obs, dt, t)
    elif phase == STOPPING:
        _stopping(f, i, obs, dt, t)
    elif phase == FINISHED:
        i[I_GEAR] = 0
        f[F_PEDAL] = 0.0
        f[F_CLUTCH_PEDAL] = 0.0
        f[F_BRAKE] = t.params[P_HOLD_BRAKE]
    controls[K_PEDAL] = _fraction(f[F_PEDAL])
    controls[K_BRAKE] = _fraction(f[F_BRAKE])
    controls[K_CLUTCH_PEDAL] = _fraction(f[F_CLUTCH_PEDAL])
    controls[K_GEAR] = i[I_GEAR]
    controls[K_CRUISE_BUTTONS] = i[I_CRUISE_BUTTONS]
    controls[K_ENGINE_BRAKE_STAGE] = 0.0
    controls[K_RETARDER] = 0.0
    return TASK_OK
