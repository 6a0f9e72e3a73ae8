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
HOLD_MARGIN = 1.3  # the brake (or the clutch) holds the truck on a grade with this much to spare
FULL_PEDAL_SHARE = 0.98  # a torque request at this share of full load or above asks for all the engine has
ACCELERATION_FILTER_S = 1.0  # the acceleration the shift strategy judges: first-order filtered over this
DECELERATING_M_S2 = -0.1  # right after an upshift a downshift waits unless the truck slows this fast
DOWNSHIFT_FORCE_GAIN = 1.03  # at full load a lower gear is taken once it gives this much more wheel force
PULL_SURPLUS = 1.5  # a full-load upshift landing below the plateau needs this much more pull than it uses
# the physics guard: a run that leaves physics ends (driver_update returns TASK_GUARD)
GUARD_BACKWARD_KMH, GUARD_BACKWARD_S = 3.0, 5.0  # moving backward faster than this for longer than that
GUARD_STUCK_S = 30.0  # not doing what the cycle asks (standing or starting off while it asks to drive)
GUARD_STALL_SHARE, GUARD_STALL_S = 0.75, 2.0  # engine held below this share of idle with a gear and the
# clutch in for longer than that: stalled, or dragged so far below idle that a real engine would stall
GUARD_NONE, GUARD_ROLLED_BACK, GUARD_STUCK, GUARD_STALLED = range(4)

# state_f: the driver's memory, floats
(F_PEDAL, F_BRAKE, F_CLUTCH_PEDAL, F_SPEED_INTEGRAL_M_S2, F_START_INTEGRAL, F_LAST_TIME_S, F_LAST_SHIFT_S,
 F_SERVED_STOP_M, F_STOP_UNTIL_S, F_CRUISE_PRESSED_S, F_LAST_UPSHIFT_S, F_LAST_DOWNSHIFT_S,
 F_BACKWARD_SINCE_S, F_STALLED_SINCE_S, F_CONTENT_S, F_GUARD_TIME_S, F_GUARD_DISTANCE_M,
 F_GUARD_SPEED_KMH, F_ACCELERATION_M_S2) = range(19)
STATE_FLOATS = 19
# state_i: the driver's memory, integers
I_PHASE, I_GEAR, I_START_OFF, I_CRUISE_BUTTONS, I_GUARD, I_GUARD_PHASE, I_GUARD_GEAR, I_CYCLE_ENDED = range(8)
STATE_INTS = 8
# obs: what the driver sees at a task instant (controls.Observation's fields; booleans as 0/1)
(B_TIME_S, B_DISTANCE_M, B_VEHICLE_SPEED_KMH, B_VEHICLE_ACCELERATION_M_S2, B_ENGINE_SPEED_RPM, B_GEAR,
 B_SHIFTING, B_CLUTCH_LOCKED, B_ROAD_GRADIENT_PCT, B_CRUISE_SET_KMH) = range(10)
OBS_SIZE = 10
# DriverTables.params: the settings (DriverParams), the truck and the cycle as scalars
(P_PERIOD_S, P_SPEED_TIME_CONSTANT_S, P_SPEED_KI_PER_S2, P_INTEGRAL_LIMIT_M_S2, P_FOLLOW_LIMITS,
 P_DRIVETRAIN_EFFICIENCY, P_START_GEAR, P_START_ENGINE_SPEED_RPM, P_START_PEDAL_PER_RPM,
 P_START_PEDAL_KI_PER_RPM_S, P_START_MAX_PEDAL, P_CLUTCH_RELEASE_S, P_SHIFT_CLUTCH_RELEASE_S,
 P_ANTI_STALL_MARGIN_RPM, P_ANTI_STALL_PRESS_S, P_UPSHIFT_SPEED_RPM, P_DOWNSHIFT_SPEED_RPM,
 P_SHIFT_MARGIN_RPM, P_MAX_GEAR_STEP, P_UPSHIFT_MIN_ACCEL_M_S2, P_SHIFT_DELAY_S, P_STOPPING_SPEED_KMH,
 P_STOP_CAPTURE_M, P_HOLD_BRAKE, P_START_THRESHOLD_KMH, P_CRUISE_KMH,
 P_IDLE_SPEED_RPM, P_DYNAMIC_RADIUS_M, P_SERVICE_BRAKE_MAX_FORCE_N, P_TOTAL_MASS_KG, P_GRAVITY_M_S2,
 P_ROLLING_COEFFICIENT, P_DRAG_FACTOR_KG_M, P_PLANNED_DECEL_M_S2, P_GEAR_COUNT,
 P_DISTANCE_BASED, P_LOOKAHEAD_HORIZON, P_TORQUE_RESERVE, P_START_TORQUE_RESERVE, P_START_SPEED_KMH,
 P_START_ACCEL_M_S2, P_MIN_SHIFT_INTERVAL_S, P_SKIP_GEARS, P_EARLY_UPSHIFT, P_TRACTION_INTERRUPTION_S,
 P_CLUTCH_MAX_TORQUE_NM, P_PLATEAU_LOW_RPM, P_HIGH_SPEED_RPM, P_ENGINE_BRAKE_SPEED_RPM) = range(49)
PARAMS_SIZE = 49
SETTING_NAMES = (  # the DriverParams field of each P_* from P_PERIOD_S to P_CRUISE_KMH
    "period_s", "speed_time_constant_s", "speed_ki_per_s2", "integral_limit_m_s2",
    "follow_acceleration_limits",
    "drivetrain_efficiency", "start_gear", "start_engine_speed_rpm", "start_pedal_per_rpm",
    "start_pedal_ki_per_rpm_s", "start_max_pedal", "clutch_release_s", "shift_clutch_release_s",
    "anti_stall_margin_rpm", "anti_stall_press_s", "upshift_speed_rpm", "downshift_speed_rpm",
    "shift_margin_rpm", "max_gear_step", "upshift_min_accel_m_s2", "shift_delay_s", "stopping_speed_kmh",
    "stop_capture_m", "hold_brake", "start_threshold_kmh", "cruise_kmh",
)
# the controls a task gives (controls.DriverControls' fields), in a closed loop's `controls` array
K_PEDAL, K_BRAKE, K_CLUTCH_PEDAL, K_GEAR, K_CRUISE_BUTTONS, K_ENGINE_BRAKE_STAGE, K_RETARDER = range(7)
CONTROLS_SIZE = 7
# driver_update's result
TASK_OK, TASK_NOT_FINITE, TASK_GUARD = 0, 1, 2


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
def gearbox_speed_rpm(speed_kmh: float, gear: int, t: DriverTables) -> float:
    """Gearbox input speed at a vehicle speed in a gear (0 in neutral), rpm."""
    if gear <= 0:
        return 0.0
    return speed_kmh / 3.6 / t.params[P_DYNAMIC_RADIUS_M] * 30.0 / math.pi * t.ratios[gear]


@njit(cache=True, nogil=True, _nrt=False)
def engine_torque_for_force_nm(force_n: float, gear: int, t: DriverTables) -> float:
    """Engine torque that gives a wheel force in a gear (losses by the driver's efficiency estimate)."""
    eta = t.params[P_DRIVETRAIN_EFFICIENCY]
    return force_n * t.params[P_DYNAMIC_RADIUS_M] / t.ratios[gear] / (eta if force_n > 0.0 else 1.0 / eta)


@njit(cache=True, nogil=True, _nrt=False)
def full_load_force_n(speed_kmh: float, gear: int, t: DriverTables) -> float:
    """Wheel force at full load in a gear at a vehicle speed (full load at that engine speed)."""
    n = gearbox_speed_rpm(speed_kmh, gear, t)
    p = t.params
    return full_load_nm(n, t) * t.ratios[gear] * p[P_DRIVETRAIN_EFFICIENCY] / p[P_DYNAMIC_RADIUS_M]


@njit(cache=True, nogil=True, _nrt=False)
def holding_force_n(gradient_pct: float, t: DriverTables) -> float:
    """Force that keeps the truck from rolling back on a grade (the downhill pull less the rolling
    resistance, which also opposes rolling back); 0 on the flat and downhill."""
    p = t.params
    g = gradient_pct / 100.0
    root = math.sqrt(1.0 + g * g)
    weight = p[P_TOTAL_MASS_KG] * p[P_GRAVITY_M_S2]
    return max(weight * g / root - p[P_ROLLING_COEFFICIENT] * weight / root, 0.0)


@njit(cache=True, nogil=True, _nrt=False)
def holding_brake(gradient_pct: float, t: DriverTables) -> float:
    """Brake pedal that holds the truck on a grade with the holding margin, at least the hold brake."""
    p = t.params
    needed = HOLD_MARGIN * holding_force_n(gradient_pct, t) / p[P_SERVICE_BRAKE_MAX_FORCE_N]
    return min(max(p[P_HOLD_BRAKE], needed), 1.0)


@njit(cache=True, nogil=True, _nrt=False)
def speed_after_shift_kmh(speed_kmh: float, gradient_pct: float, t: DriverTables) -> float:
    """The speed when the new gear pulls again: the driving resistances alone act while the gearbox
    interrupts the torque."""
    p = t.params
    decel = resistance_n(speed_kmh, gradient_pct, t) / t.equivalent_mass_kg[0]
    return max(speed_kmh - decel * p[P_TRACTION_INTERRUPTION_S] * 3.6, 0.0)


@njit(cache=True, nogil=True, _nrt=False)
def can_pull(gear: int, speed_kmh: float, gradient_pct: float, t: DriverTables) -> bool:
    """At full load in `gear` at `speed_kmh` the truck still accelerates on this grade (at least the
    upshift minimum), with the engine fast enough for the clutch to close (idle + twice the anti-stall
    margin): a gear it can pull."""
    p = t.params
    if gearbox_speed_rpm(speed_kmh, gear, t) < p[P_IDLE_SPEED_RPM] + 2.0 * p[P_ANTI_STALL_MARGIN_RPM]:
        return False
    return full_load_force_n(speed_kmh, gear, t) >= _pull_needed_n(gear, speed_kmh, gradient_pct, t)


@njit(cache=True, nogil=True, _nrt=False)
def _pull_needed_n(gear: int, speed_kmh: float, gradient_pct: float, t: DriverTables) -> float:
    """Wheel force that holds the speed on the grade and accelerates at the upshift minimum, N."""
    accelerating_n = t.equivalent_mass_kg[gear] * t.params[P_UPSHIFT_MIN_ACCEL_M_S2]
    return resistance_n(speed_kmh, gradient_pct, t) + accelerating_n


@njit(cache=True, nogil=True, _nrt=False)
def pulls_after_full_load_shift(gear: int, speed_kmh: float, gradient_pct: float, t: DriverTables) -> bool:
    """After a shift at full load the engine restarts from drag and its boost has fallen: it pulls up the
    grade when it lands on its full-load plateau, or below it with PULL_SURPLUS times the force needed."""
    if gearbox_speed_rpm(speed_kmh, gear, t) >= t.params[P_PLATEAU_LOW_RPM]:
        return True
    needed = _pull_needed_n(gear, speed_kmh, gradient_pct, t)
    return full_load_force_n(speed_kmh, gear, t) >= PULL_SURPLUS * needed


@njit(cache=True, nogil=True, _nrt=False)
def keeps_reserve(gear: int, speed_kmh: float, force_n: float, reserve: float, t: DriverTables) -> bool:
    """In `gear` at `speed_kmh` the wheel force asked for leaves `reserve` of the full-load torque spare,
    and the engine runs the shift margin above the downshift line at that torque (VECTO's torque
    reserve, for early upshifts, skips and the start gear)."""
    n = gearbox_speed_rpm(speed_kmh, gear, t)
    torque = engine_torque_for_force_nm(force_n, gear, t)
    if torque > (1.0 - reserve) * full_load_nm(n, t):
        return False
    return n >= shift_lines_rpm(torque, t)[0] + t.params[P_SHIFT_MARGIN_RPM]


@njit(cache=True, nogil=True, _nrt=False)
def upshift_choice(gear: int, obs: np.ndarray, force_n: float, engine_torque_nm: float,
                   t: DriverTables) -> int:
    """The gear to shift up to (itself when none). Above the upshift line the next gear needs only to be
    one the truck can pull at the speed it will have when that gear pulls (`speed_after_shift_kmh`,
    `can_pull`; at full load `pulls_after_full_load_shift` too); every further gear skipped, and any early
    upshift below the line (with the gearbox's early upshift), also needs the torque reserve for the wheel
    force asked for (`keeps_reserve`)."""
    p = t.params
    gear_count = int(p[P_GEAR_COUNT])
    if gear >= gear_count:
        return gear
    n = obs[B_ENGINE_SPEED_RPM]
    speed = obs[B_VEHICLE_SPEED_KMH]
    grade = obs[B_ROAD_GRADIENT_PCT]
    above_line = n > shift_lines_rpm(engine_torque_nm, t)[1]
    if not above_line and (p[P_EARLY_UPSHIFT] == 0.0 or force_n <= 0.0):
        return gear  # no early upshift while the truck coasts or brakes: the engine brakes better faster
    full_pedal = engine_torque_nm >= FULL_PEDAL_SHARE * full_load_nm(n, t)
    after = speed_after_shift_kmh(speed, grade, t)
    step = int(p[P_MAX_GEAR_STEP]) if p[P_SKIP_GEARS] != 0.0 else 1
    choice = gear
    for candidate in range(gear + 1, min(gear + step, gear_count) + 1):
        if not can_pull(candidate, after, grade, t):
            break
        if full_pedal and not pulls_after_full_load_shift(candidate, after, grade, t):
            break
        if not (above_line and candidate == gear + 1) and not (
                keeps_reserve(candidate, speed, force_n, p[P_TORQUE_RESERVE], t)
                and keeps_reserve(candidate, after, force_n, 0.0, t)):
            break
        choice = candidate
    return choice


@njit(cache=True, nogil=True, _nrt=False)
def downshift_choice(gear: int, obs: np.ndarray, accel_m_s2: float, since_upshift_s: float, force_n: float,
                     engine_torque_nm: float, t: DriverTables) -> int:
    """The gear to shift down to (itself when none is due), while the truck is not speeding up
    (`accel_m_s2`, the filtered acceleration; for the shift delay after an upshift, `since_upshift_s`,
    unless it clearly slows) and will still
    roll at the start speed when the lower gear pulls (slower, it brakes to rest and starts off again).
    At full load: the gear within the gear step with the most full-load wheel force at the present
    speed, once it gives clearly more than the present gear (on a climb this keeps the engine at its
    power as the truck slows; at the speed it holds in a gear, the lower gears would run the engine past
    its high speed). Otherwise below the downshift line: the highest gear that puts the engine the shift
    margin above the downshift line. Never past the engine's high speed."""
    p = t.params
    if gear <= 1:
        return gear
    n = obs[B_ENGINE_SPEED_RPM]
    speed = obs[B_VEHICLE_SPEED_KMH]
    just_up = since_upshift_s < p[P_SHIFT_DELAY_S]
    if accel_m_s2 > 0.0 or (just_up and accel_m_s2 > DECELERATING_M_S2):
        return gear  # the engine speed is rising again (or the new gear has not had its chance yet)
    after = speed_after_shift_kmh(speed, obs[B_ROAD_GRADIENT_PCT], t)
    if after < p[P_START_SPEED_KMH]:
        return gear
    step = int(p[P_MAX_GEAR_STEP]) if p[P_SKIP_GEARS] != 0.0 else 1
    lowest = max(gear - step, 1)
    if engine_torque_nm >= FULL_PEDAL_SHARE * full_load_nm(n, t):
        choice, strongest = gear, DOWNSHIFT_FORCE_GAIN * full_load_force_n(speed, gear, t)
        for candidate in range(gear - 1, lowest - 1, -1):
            if gearbox_speed_rpm(speed, candidate, t) > p[P_HIGH_SPEED_RPM]:
                break
            force = full_load_force_n(speed, candidate, t)
            if force > strongest:
                choice, strongest = candidate, force
        return choice
    if n >= shift_lines_rpm(engine_torque_nm, t)[0]:
        return gear
    choice = gear
    for candidate in range(gear - 1, lowest - 1, -1):
        candidate_rpm = gearbox_speed_rpm(after, candidate, t)
        if candidate_rpm > p[P_HIGH_SPEED_RPM]:
            break
        choice = candidate
        torque = min(engine_torque_for_force_nm(force_n, candidate, t), full_load_nm(candidate_rpm, t))
        if candidate_rpm >= shift_lines_rpm(torque, t)[0] + p[P_SHIFT_MARGIN_RPM]:
            break
    return choice


@njit(cache=True, nogil=True, _nrt=False)
def gear_choice(gear: int, obs: np.ndarray, accel_m_s2: float, since_upshift_s: float,
                engine_torque_nm: float, t: DriverTables) -> int:
    """The shift strategy's gear for an engine torque someone else sets (the automated gearbox in D):
    down when due (`downshift_choice`), else up when due (`upshift_choice`), for the wheel force that
    torque gives in the present gear."""
    p = t.params
    force_n = engine_torque_nm * t.ratios[gear] * p[P_DRIVETRAIN_EFFICIENCY] / p[P_DYNAMIC_RADIUS_M]
    target = downshift_choice(gear, obs, accel_m_s2, since_upshift_s, force_n, engine_torque_nm, t)
    if target == gear:
        target = upshift_choice(gear, obs, force_n, engine_torque_nm, t)
    return target


@njit(cache=True, nogil=True, _nrt=False)
def braking_downshift(gear: int, obs: np.ndarray, t: DriverTables) -> int:
    """Running over its target speed downhill, the truck shifts down one gear while the engine turns
    slower than its engine brake's working speed (`P_ENGINE_BRAKE_SPEED_RPM`, 0 without an engine brake)
    and the lower gear stays below the engine's high speed: the engine brake then holds it back."""
    p = t.params
    if gear <= 1 or obs[B_ENGINE_SPEED_RPM] >= p[P_ENGINE_BRAKE_SPEED_RPM]:
        return gear
    if gearbox_speed_rpm(obs[B_VEHICLE_SPEED_KMH], gear - 1, t) > p[P_HIGH_SPEED_RPM]:
        return gear
    return gear - 1


@njit(cache=True, nogil=True, _nrt=False)
def gear_for_speed(speed_kmh: float, gradient_pct: float, force_n: float, t: DriverTables) -> int:
    """The gear to drive in at a speed (engaging after coasting with the clutch down, or starting a
    cycle at speed): the highest gear that gives the wheel force asked for with the torque reserve;
    where none does, the one with the most full-load force below the engine's high speed; at least 1."""
    p = t.params
    gear_count = int(p[P_GEAR_COUNT])
    floor = p[P_IDLE_SPEED_RPM] + 2.0 * p[P_ANTI_STALL_MARGIN_RPM]
    for gear in range(gear_count, 0, -1):
        n = gearbox_speed_rpm(speed_kmh, gear, t)
        if floor <= n <= p[P_HIGH_SPEED_RPM] and \
                keeps_reserve(gear, speed_kmh, force_n, p[P_TORQUE_RESERVE], t):
            return gear
    best, strongest = 1, -math.inf
    for gear in range(1, gear_count + 1):
        n = gearbox_speed_rpm(speed_kmh, gear, t)
        if n <= p[P_HIGH_SPEED_RPM] and (n >= floor or gear == 1):
            force = full_load_force_n(speed_kmh, gear, t)
            if force > strongest:
                best, strongest = gear, force
    return best


@njit(cache=True, nogil=True, _nrt=False)
def start_gear(gradient_pct: float, t: DriverTables) -> int:
    """The gear to start off in (the setting's, unless it is 0): VECTO's rule, the highest gear in which
    the engine, slipping the clutch at the start-off speed, accelerates the truck at the start
    acceleration up the present grade with the start torque reserve, and whose gearbox turns at that
    engine speed by the start speed (so the clutch closes about there); gear 1 when none does."""
    p = t.params
    if p[P_START_GEAR] > 0.0:
        return int(p[P_START_GEAR])
    v = p[P_START_SPEED_KMH]
    available = (1.0 - p[P_START_TORQUE_RESERVE]) * full_load_nm(p[P_START_ENGINE_SPEED_RPM], t)
    for gear in range(int(p[P_GEAR_COUNT]), 0, -1):
        if gearbox_speed_rpm(v, gear, t) < p[P_START_ENGINE_SPEED_RPM]:
            continue
        force = t.equivalent_mass_kg[gear] * p[P_START_ACCEL_M_S2] + resistance_n(v, gradient_pct, t)
        if engine_torque_for_force_nm(force, gear, t) <= available:
            return gear
    return 1


@njit(cache=True, nogil=True, _nrt=False)
def can_start(gear: int, gradient_pct: float, t: DriverTables) -> bool:
    """The engine at full load at the start-off speed holds the truck on this grade in `gear`."""
    p = t.params
    force = full_load_nm(p[P_START_ENGINE_SPEED_RPM], t) * t.ratios[gear] * p[P_DRIVETRAIN_EFFICIENCY] / \
        p[P_DYNAMIC_RADIUS_M]
    return force > holding_force_n(gradient_pct, t)


@njit(cache=True, nogil=True, _nrt=False)
def start_pedal_limit(gear: int, gradient_pct: float, t: DriverTables) -> float:
    """The most pedal the start-off gives while the clutch slips: the setting's on the flat, more where
    the grade and the start acceleration through the start gear ask for more torque (with the holding
    margin), at most all of it."""
    p = t.params
    n = p[P_START_ENGINE_SPEED_RPM]
    v = p[P_START_SPEED_KMH]
    force = t.equivalent_mass_kg[gear] * p[P_START_ACCEL_M_S2] + resistance_n(v, gradient_pct, t)
    torque = HOLD_MARGIN * engine_torque_for_force_nm(force, gear, t)
    drag, full = drag_nm(n, t), full_load_nm(n, t)
    needed = (torque - drag) / (full - drag) if full > drag else 1.0
    return min(max(p[P_START_MAX_PEDAL], needed), 1.0)


@njit(cache=True, nogil=True, _nrt=False)
def stall_risk(obs: np.ndarray, gear: int, t: DriverTables) -> bool:
    """The engine near idle while the gearbox turns near idle or slower: a closing clutch would drag
    the engine down (an idling engine behind a faster gearbox is pulled up, not down)."""
    floor = t.params[P_IDLE_SPEED_RPM] + t.params[P_ANTI_STALL_MARGIN_RPM]
    return obs[B_ENGINE_SPEED_RPM] < floor and gearbox_speed_rpm(obs[B_VEHICLE_SPEED_KMH], gear, t) < floor


@njit(cache=True, nogil=True, _nrt=False)
def estimated_engine_torque_nm(obs: np.ndarray, t: DriverTables) -> float:
    """Engine torque from the truck's motion (mass times acceleration plus resistances through the
    gear engaged): what the driver judges when the cruise control, not the pedal, sets the torque."""
    gear = max(int(obs[B_GEAR]), 0)
    if gear == 0:
        return 0.0
    force_n = (t.equivalent_mass_kg[gear] * obs[B_VEHICLE_ACCELERATION_M_S2]
               + resistance_n(obs[B_VEHICLE_SPEED_KMH], obs[B_ROAD_GRADIENT_PCT], t))
    return engine_torque_for_force_nm(force_n, gear, t)


@njit(cache=True, nogil=True, _nrt=False)
def _position(obs: np.ndarray, t: DriverTables) -> float:
    return obs[B_DISTANCE_M] if t.params[P_DISTANCE_BASED] != 0.0 else obs[B_TIME_S]


@njit(cache=True, nogil=True, _nrt=False)
def _finished(f: np.ndarray, position: float, t: DriverTables) -> bool:
    """The truck has reached the cycle's end: its last row's position, or the stop there, served."""
    last = t.cycle_position.shape[0] - 1
    return position >= t.cycle_position[last] or (t.cycle_is_stop[last] and
                                                   f[F_SERVED_STOP_M] >= t.cycle_position[last])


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
    if _finished(f, position, t):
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
    if gear > i[I_GEAR]:
        f[F_LAST_UPSHIFT_S] = obs[B_TIME_S]
    else:
        f[F_LAST_DOWNSHIFT_S] = obs[B_TIME_S]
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
def _rolling_back(obs: np.ndarray) -> bool:
    return obs[B_VEHICLE_SPEED_KMH] < -AT_REST_KMH


@njit(cache=True, nogil=True, _nrt=False)
def _standing(f: np.ndarray, i: np.ndarray, obs: np.ndarray, t: DriverTables) -> bool:
    """At rest in neutral, the brake holding the truck on the grade (all of it while it rolls back);
    waits out a stop, then starts off in the start gear when the engine can hold the truck in it.
    Returns True while standing is what the cycle asks for (at a stop, at its end, a target at rest)."""
    p = t.params
    grade = obs[B_ROAD_GRADIENT_PCT]
    i[I_GEAR] = 0
    f[F_PEDAL] = 0.0
    f[F_CLUTCH_PEDAL] = 0.0
    f[F_BRAKE] = 1.0 if _rolling_back(obs) else holding_brake(grade, t)
    f[F_SPEED_INTEGRAL_M_S2] = 0.0
    f[F_START_INTEGRAL] = 0.0
    stop = _stop_here(f, obs, t)
    if stop >= 0:
        if math.isnan(f[F_STOP_UNTIL_S]):
            f[F_STOP_UNTIL_S] = obs[B_TIME_S] + t.cycle_stop_time_s[stop]
        if obs[B_TIME_S] + 1e-9 < f[F_STOP_UNTIL_S]:
            return True
        f[F_SERVED_STOP_M] = t.cycle_position[stop]
        f[F_STOP_UNTIL_S] = math.nan
    if _finished(f, _position(obs, t), t):
        i[I_PHASE] = FINISHED
        return True
    target, _ = reference_kmh(f, obs, t)
    if target <= p[P_START_THRESHOLD_KMH]:
        return True
    gear = start_gear(grade, t)
    if obs[B_VEHICLE_SPEED_KMH] > -AT_REST_KMH and can_start(gear, grade, t):
        i[I_PHASE] = ENGAGING
        i[I_GEAR] = gear
        f[F_CLUTCH_PEDAL] = 1.0
    return False


@njit(cache=True, nogil=True, _nrt=False)
def _engaging(f: np.ndarray, i: np.ndarray, obs: np.ndarray, dt: float, t: DriverTables) -> None:
    f[F_CLUTCH_PEDAL] = 1.0
    f[F_PEDAL] = 0.0
    f[F_BRAKE] = 1.0 if _rolling_back(obs) else holding_brake(obs[B_ROAD_GRADIENT_PCT], t)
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
    if i[I_START_OFF] and obs[B_ENGINE_SPEED_RPM] < p[P_START_ENGINE_SPEED_RPM] - p[P_ANTI_STALL_MARGIN_RPM]:
        return f[F_CLUTCH_PEDAL]  # the clutch takes more than the engine gives yet: hold it there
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
    if _rolling_back(obs):
        # the clutch did not hold the truck: all brake, clutch down, and a new start from rest
        f[F_BRAKE] = 1.0
        _to_stopping(f, i)
        return
    clutch = _release_rate(f, i, obs, dt, t)
    if i[I_START_OFF]:
        grade = obs[B_ROAD_GRADIENT_PCT]
        gear = i[I_GEAR]
        top = start_pedal_limit(gear, grade, t)
        error = p[P_START_ENGINE_SPEED_RPM] - obs[B_ENGINE_SPEED_RPM]
        integral = f[F_START_INTEGRAL] + p[P_START_PEDAL_KI_PER_RPM_S] * error * dt
        integral = min(max(integral, 0.0), top)
        pedal = min(max(p[P_START_PEDAL_PER_RPM] * error + integral, 0.0), top)
        f[F_CLUTCH_PEDAL] = clutch
        f[F_PEDAL] = pedal
        f[F_START_INTEGRAL] = integral
        # hill start: the brake holds the truck until the clutch can, with the holding margin
        clutch_force = p[P_CLUTCH_MAX_TORQUE_NM] * (1.0 - clutch) * t.ratios[gear] * \
            p[P_DRIVETRAIN_EFFICIENCY] / p[P_DYNAMIC_RADIUS_M]
        held = clutch_force >= HOLD_MARGIN * holding_force_n(grade, t)
        f[F_BRAKE] = 0.0 if held else holding_brake(grade, t)
    else:
        f[F_CLUTCH_PEDAL] = clutch
        _speed_control(f, i, obs, dt, t)
        if p[P_CRUISE_KMH] > 0.0:  # the cruise control holds the speed after a shift too
            _cruise(f, i, obs, reference_kmh(f, obs, t)[1], t)
    if (obs[B_CLUTCH_LOCKED] != 0.0 and int(obs[B_GEAR]) == i[I_GEAR]) or clutch <= 0.0:
        i[I_PHASE] = DRIVING
        f[F_CLUTCH_PEDAL] = 0.0
        f[F_LAST_SHIFT_S] = obs[B_TIME_S]


@njit(cache=True, nogil=True, _nrt=False)
def _speed_control(f: np.ndarray, i: np.ndarray, obs: np.ndarray, dt: float, t: DriverTables) -> float:
    """Pedal and brake from the PI on speed plus feed-forward, for the gear engaged; returns the wheel
    force asked for, N."""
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
    if gear > 0 and f[F_CLUTCH_PEDAL] < 1.0:  # engaged
        torque = engine_torque_for_force_nm(force_n, gear, t)
        drag = drag_nm(obs[B_ENGINE_SPEED_RPM], t)
        full = full_load_nm(obs[B_ENGINE_SPEED_RPM], t)
        pedal = min(max((torque - drag) / (full - drag), 0.0), 1.0) if full > drag else 0.0
        coast_force_n = drag * t.ratios[gear] * p[P_DRIVETRAIN_EFFICIENCY] / p[P_DYNAMIC_RADIUS_M]
    else:
        pedal, coast_force_n = 0.0, 0.0
    brake = max(coast_force_n - force_n, 0.0) / p[P_SERVICE_BRAKE_MAX_FORCE_N]
    f[F_PEDAL] = pedal
    f[F_BRAKE] = min(brake, 1.0)
    f[F_SPEED_INTEGRAL_M_S2] = integral
    return force_n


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
    if _rolling_back(obs):  # the truck rolls against its gear: clutch down, all brake, start again
        f[F_BRAKE] = 1.0
        _to_stopping(f, i)
        return
    force_n = _speed_control(f, i, obs, dt, t)
    reference, accel_ff = reference_kmh(f, obs, t)
    if _braking_to_rest(reference, accel_ff, obs, t):
        _to_stopping(f, i)
        return
    n = obs[B_ENGINE_SPEED_RPM]
    torque_nm = pedal_torque_nm(f[F_PEDAL], n, t)
    if p[P_CRUISE_KMH] > 0.0:
        _cruise(f, i, obs, accel_ff, t)
        if obs[B_CRUISE_SET_KMH] > 0.0:
            torque_nm = estimated_engine_torque_nm(obs, t)
            force_n = resistance_n(obs[B_VEHICLE_SPEED_KMH], obs[B_ROAD_GRADIENT_PCT], t)
    gear = i[I_GEAR]
    if stall_risk(obs, gear, t):
        # the engine is dragged toward idle: braking onto a stop or a lower speed ahead with the clutch
        # pressed; else a lower gear while the truck still rolls when it pulls; else the clutch slipping
        # again as at a start-off where the gear can start the truck on this grade; else to rest, to
        # start again in the start gear
        speed, grade = obs[B_VEHICLE_SPEED_KMH], obs[B_ROAD_GRADIENT_PCT]
        if accel_ff < 0.0:
            _to_stopping(f, i)
        elif gear > 1 and speed_after_shift_kmh(speed, grade, t) >= p[P_START_SPEED_KMH]:
            _shift(f, i, obs, min(gear - 1, gear_for_speed(speed, grade, force_n, t)))
        elif can_start(gear, grade, t):
            i[I_PHASE] = RELEASING
            i[I_START_OFF] = 1
            f[F_CLUTCH_PEDAL] = max(f[F_CLUTCH_PEDAL], 0.5)
            f[F_START_INTEGRAL] = f[F_PEDAL]
        else:
            _to_stopping(f, i)
        return
    if obs[B_SHIFTING] != 0.0 or obs[B_CLUTCH_LOCKED] == 0.0:
        return
    # the least time between shifts holds while the engine runs within its range (VECTO's ShiftTime)
    too_low = n < p[P_IDLE_SPEED_RPM] + 2.0 * p[P_ANTI_STALL_MARGIN_RPM]
    too_high = n > p[P_HIGH_SPEED_RPM]
    if obs[B_TIME_S] - f[F_LAST_SHIFT_S] < p[P_MIN_SHIFT_INTERVAL_S] and not (too_low or too_high):
        return
    target = downshift_choice(gear, obs, f[F_ACCELERATION_M_S2], obs[B_TIME_S] - f[F_LAST_UPSHIFT_S], force_n,
                              torque_nm, t)
    # running over its target while it needs braking, the truck keeps its gear or shifts down for the
    # engine brake; otherwise up when due (not within the shift delay after a downshift, unless too high)
    braking = force_n < 0.0 and obs[B_VEHICLE_SPEED_KMH] > reference + p[P_START_THRESHOLD_KMH]
    if target == gear and braking and not too_high:
        target = braking_downshift(gear, obs, t)
    elif target == gear and (too_high or obs[B_TIME_S] - f[F_LAST_DOWNSHIFT_S] >= p[P_SHIFT_DELAY_S]):
        target = upshift_choice(gear, obs, force_n, torque_nm, t)
    if target != gear:
        _shift(f, i, obs, target)


@njit(cache=True, nogil=True, _nrt=False)
def _shifting(f: np.ndarray, i: np.ndarray, obs: np.ndarray, dt: float, t: DriverTables) -> None:
    """Pedal up and clutch down (the brake as it was) until the gearbox has the gear; a truck that slows
    to a stop meanwhile is stopped instead."""
    f[F_PEDAL] = 0.0
    f[F_CLUTCH_PEDAL] = 1.0
    reference, accel_ff = reference_kmh(f, obs, t)
    if _braking_to_rest(reference, accel_ff, obs, t):
        _to_stopping(f, i)
        return
    if int(obs[B_GEAR]) == i[I_GEAR] and obs[B_SHIFTING] == 0.0:
        i[I_PHASE] = RELEASING
        i[I_START_OFF] = 0
        _releasing(f, i, obs, dt, t)


@njit(cache=True, nogil=True, _nrt=False)
def _stopping(f: np.ndarray, i: np.ndarray, obs: np.ndarray, dt: float, t: DriverTables) -> None:
    p = t.params
    f[F_CLUTCH_PEDAL] = 1.0
    force_n = _speed_control(f, i, obs, dt, t)
    f[F_PEDAL] = 0.0
    f[F_CLUTCH_PEDAL] = 1.0
    v = obs[B_VEHICLE_SPEED_KMH]
    if v < AT_REST_KMH:  # at rest, or rolling back: the standing brake holds it (all of it rolling back)
        i[I_PHASE] = STANDING
        i[I_GEAR] = 0
        f[F_CLUTCH_PEDAL] = 0.0
        f[F_BRAKE] = 1.0 if _rolling_back(obs) else holding_brake(obs[B_ROAD_GRADIENT_PCT], t)
        return
    reference, accel_ff = reference_kmh(f, obs, t)
    speeding_up = reference > v + p[P_START_THRESHOLD_KMH]
    braking_curve_over = accel_ff >= 0.0 and min(v, reference) > p[P_STOPPING_SPEED_KMH]
    if speeding_up or braking_curve_over:  # back into the gear that suits the speed
        i[I_PHASE] = SHIFTING
        i[I_GEAR] = gear_for_speed(v, obs[B_ROAD_GRADIENT_PCT], force_n, t)
        f[F_LAST_SHIFT_S] = obs[B_TIME_S]


@njit(cache=True, nogil=True, _nrt=False)
def _fraction(value: float) -> float:
    return min(max(value, 0.0), 1.0)


@njit(cache=True, nogil=True, _nrt=False)
def _lasted(f: np.ndarray, since: int, holds: bool, time_s: float, limit_s: float) -> bool:
    """A condition has held for more than limit_s (f[since]: since when it holds; NaN while it does not)."""
    if not holds:
        f[since] = math.nan
        return False
    if math.isnan(f[since]):
        f[since] = time_s
    return time_s - f[since] > limit_s


@njit(cache=True, nogil=True, _nrt=False)
def _stalled(f: np.ndarray, obs: np.ndarray, t: DriverTables) -> bool:
    """The engine has run below GUARD_STALL_SHARE of idle for GUARD_STALL_S with a gear in and the clutch
    engaged (the clutch pedal in f[F_CLUTCH_PEDAL] below half)."""
    held = obs[B_ENGINE_SPEED_RPM] < GUARD_STALL_SHARE * t.params[P_IDLE_SPEED_RPM] and obs[B_GEAR] > 0 \
        and f[F_CLUTCH_PEDAL] < 0.5
    return _lasted(f, F_STALLED_SINCE_S, held, obs[B_TIME_S], GUARD_STALL_S)


@njit(cache=True, nogil=True, _nrt=False)
def _trip(f: np.ndarray, i: np.ndarray, obs: np.ndarray, verdict: int, phase: int) -> None:
    """Keep the guard's first trip with its instant, place, speed, gear and the phase the task began in."""
    if verdict != GUARD_NONE and i[I_GUARD] == GUARD_NONE:
        i[I_GUARD] = verdict
        i[I_GUARD_PHASE] = phase
        i[I_GUARD_GEAR] = int(obs[B_GEAR])
        f[F_GUARD_TIME_S] = obs[B_TIME_S]
        f[F_GUARD_DISTANCE_M] = obs[B_DISTANCE_M]
        f[F_GUARD_SPEED_KMH] = obs[B_VEHICLE_SPEED_KMH]


@njit(cache=True, nogil=True, _nrt=False)
def _guard(f: np.ndarray, i: np.ndarray, obs: np.ndarray, content: bool, phase: int, t: DriverTables) -> int:
    """The physics guard after a task: GUARD_ROLLED_BACK when the truck has moved backward faster than
    GUARD_BACKWARD_KMH for GUARD_BACKWARD_S, GUARD_STALLED when the engine has stalled in gear
    (`_stalled`), GUARD_STUCK when the driver has not done what the cycle asks for GUARD_STUCK_S
    (`content`: it has); the first trip is kept (`_trip`)."""
    time = obs[B_TIME_S]
    verdict = GUARD_NONE
    if _lasted(f, F_BACKWARD_SINCE_S, obs[B_VEHICLE_SPEED_KMH] < -GUARD_BACKWARD_KMH, time, GUARD_BACKWARD_S):
        verdict = GUARD_ROLLED_BACK
    if _stalled(f, obs, t):
        verdict = GUARD_STALLED
    if content or math.isnan(f[F_CONTENT_S]):
        f[F_CONTENT_S] = time
    elif time - f[F_CONTENT_S] > GUARD_STUCK_S and verdict == GUARD_NONE:
        verdict = GUARD_STUCK
    _trip(f, i, obs, verdict, phase)
    return verdict


@njit(cache=True, nogil=True, _nrt=False)
def manual_guard(obs: np.ndarray, f: np.ndarray, i: np.ndarray, t: DriverTables, clutch_pedal: float) -> int:
    """The physics guard after a task of a person's driving (by hand, or the automated gearbox on their
    pedal), with the clutch pedal the task gave: GUARD_STALLED when the engine has stalled in gear
    (`_stalled`), else GUARD_NONE. A person may stand or roll back as they like; an engine held far below
    idle with the clutch in leaves the engine's physics, whoever drives."""
    f[F_CLUTCH_PEDAL] = clutch_pedal
    verdict = GUARD_STALLED if _stalled(f, obs, t) else GUARD_NONE
    _trip(f, i, obs, verdict, MANUAL)
    return verdict


@njit(cache=True, nogil=True, _nrt=False)
def driver_update(obs: np.ndarray, f: np.ndarray, i: np.ndarray, t: DriverTables,
                  controls: np.ndarray) -> int:
    """One task of the cycle-following driver: from what it sees (obs) and remembers (f, i) to its new
    memory and the controls to apply until the next task (controls[K_PEDAL .. K_CRUISE_BUTTONS]);
    TASK_NOT_FINITE, and nothing changed, when a value it reads is not finite; TASK_GUARD when the
    physics guard trips at this task (`_guard`; the controls are given as usual)."""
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
    f[F_ACCELERATION_M_S2] += (obs[B_VEHICLE_ACCELERATION_M_S2] - f[F_ACCELERATION_M_S2]) * min(
        dt / ACCELERATION_FILTER_S, 1.0)
    i[I_CRUISE_BUTTONS] = 0
    phase = i[I_PHASE]
    content = True
    if phase == STANDING:
        content = _standing(f, i, obs, t)
    elif phase == ENGAGING:
        content = False
        _engaging(f, i, obs, dt, t)
    elif phase == RELEASING:
        content = i[I_START_OFF] == 0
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
        f[F_BRAKE] = 1.0 if _rolling_back(obs) else holding_brake(obs[B_ROAD_GRADIENT_PCT], t)
    if _finished(f, _position(obs, t), t):
        i[I_CYCLE_ENDED] = 1
    controls[K_PEDAL] = _fraction(f[F_PEDAL])
    controls[K_BRAKE] = _fraction(f[F_BRAKE])
    controls[K_CLUTCH_PEDAL] = _fraction(f[F_CLUTCH_PEDAL])
    controls[K_GEAR] = i[I_GEAR]
    controls[K_CRUISE_BUTTONS] = i[I_CRUISE_BUTTONS]
    controls[K_ENGINE_BRAKE_STAGE] = 0.0
    controls[K_RETARDER] = 0.0
    if _guard(f, i, obs, content, phase, t) != GUARD_NONE:
        return TASK_GUARD
    return TASK_OK
