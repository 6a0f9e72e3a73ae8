"""The automated gearbox and clutch of a truck driven by hand (an AMT, as trucks have).

A person at the cockpit works pedal and brake; the gear selector says `D` (the gearbox chooses the gear
with the driver model's own shift strategy, `kernels.gear_choice`, and its start gear) or a gear (the
person chooses; the gearbox still works the clutch). The clutch is automatic in both: pressed while
standing in gear and during a shift (with the pedal cut, the torque interruption of an AMT), released
progressively at a start-off as the person presses the pedal with the brake released (the idle governor
pulls the truck away at a light pedal), and pressed when the truck slows to a stop in gear. Before the
engine falls below idle in gear (the pedal released or the brake pressed as the engine nears idle, or any
pedal once the engine is dragged below idle) the gearbox shifts down while the truck rolls fast enough for
a lower gear (in D), else it opens the clutch; the clutch stays open while closing it would drag the
released engine down, and closes again once the engine can take it, so the engine never stalls in gear.
The third way to drive, the clutch pedal itself, bypasses all of this (`Driver.set_controls` with
`automated=None`).

It runs at the driver's task period on the same observation array as the driver model and keeps its
state in a frozen `TransmissionState`, so a snapshot is a value and a run stays reproducible.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from server.sim.driver import kernels as dk
from server.sim.driver.controls import DriverControls

SELECT_GEAR, SELECT_DRIVE = 0, 1  # the selector: a gear the person chose (0 neutral), or D
AMT_NEUTRAL, AMT_STANDING, AMT_LAUNCHING, AMT_ENGAGED, AMT_SHIFTING, AMT_CLOSING = range(6)
PHASES = ("neutral", "standing", "launching", "engaged", "shifting", "closing")
STANDSTILL_KMH = 0.5  # below this the truck counts as standing
LAUNCH_PEDAL = 0.02  # pedal beyond this at a standstill (brake released) starts the launch
LAUNCH_BRAKE = 0.05  # with the brake pressed beyond this the truck stays standing
BELOW_IDLE_RPM = 40.0  # dragged this far below idle, the clutch opens (the idle governor pulls up to idle)
PRESSED, RELEASED = 1.0, 0.0  # clutch pedal positions


@dataclass(frozen=True)
class TransmissionState:
    """What the automated gearbox remembers between tasks."""

    phase: int = AMT_NEUTRAL
    gear: int = 0  # the gear it has requested from the gearbox
    clutch_pedal: float = 0.0
    last_shift_s: float = -1e9


def automated_controls(state: TransmissionState, request: DriverControls, selector: int, obs: np.ndarray,
                       tables: dk.DriverTables, period_s: float) -> tuple[TransmissionState, DriverControls]:
    """One task: the controls to apply for the person's `request` (pedal, brake, levers; its gear is the
    selected gear unless `selector` is SELECT_DRIVE), and the state after it."""
    p = tables.params
    speed_kmh = obs[dk.B_VEHICLE_SPEED_KMH]
    engine_rpm = obs[dk.B_ENGINE_SPEED_RPM]
    time_s = obs[dk.B_TIME_S]
    braking = request.brake >= LAUNCH_BRAKE  # braking, the clutch opens before the engine falls to idle
    stall_rpm = p[dk.P_IDLE_SPEED_RPM] + (p[dk.P_ANTI_STALL_MARGIN_RPM] if braking else -BELOW_IDLE_RPM)
    press_step = period_s / p[dk.P_ANTI_STALL_PRESS_S]
    pedal = request.pedal
    wanted = request.gear if selector == SELECT_GEAR else -1
    if wanted == 0:
        state = TransmissionState(AMT_NEUTRAL, 0, RELEASED, state.last_shift_s)
        return state, replace(request, gear=0, clutch_pedal=RELEASED)
    phase, gear, clutch = state.phase, state.gear, state.clutch_pedal
    standing = abs(speed_kmh) < STANDSTILL_KMH
    grade = obs[dk.B_ROAD_GRADIENT_PCT]
    if phase == AMT_NEUTRAL:
        gear = wanted if wanted > 0 else (dk.start_gear(grade, tables) if standing else
                                          _gear_for_speed(speed_kmh, grade, tables))
        phase, clutch = (AMT_STANDING, PRESSED) if standing else (AMT_CLOSING, PRESSED)
    elif phase in (AMT_ENGAGED, AMT_CLOSING) and wanted > 0 and wanted != gear:
        phase, gear, clutch = AMT_SHIFTING, wanted, PRESSED
        state = replace(state, last_shift_s=time_s)
    elif phase == AMT_ENGAGED and wanted < 0 and time_s - state.last_shift_s >= p[dk.P_MIN_SHIFT_INTERVAL_S]:
        torque = dk.pedal_torque_nm(pedal, engine_rpm, tables)
        since_shift_s = time_s - state.last_shift_s
        choice = dk.gear_choice(gear, obs, obs[dk.B_VEHICLE_ACCELERATION_M_S2], since_shift_s, torque, tables)
        if choice != gear:
            phase, gear, clutch = AMT_SHIFTING, choice, PRESSED
            state = replace(state, last_shift_s=time_s)
    released = pedal <= LAUNCH_PEDAL
    near_idle = dk.stall_risk(obs, gear, tables)  # engine and gearbox near idle: the clutch drags it down
    if phase == AMT_ENGAGED and (engine_rpm < stall_rpm or (near_idle and (braking or released))):
        # the engine is dragged toward idle in gear: a lower gear while the truck rolls fast enough for one
        # (in D, not braking to a stop), else the clutch opens before the engine stalls
        lower = min(gear - 1, _gear_for_speed(speed_kmh, grade, tables))
        if wanted < 0 and not braking and lower >= 1 and \
                dk.speed_after_shift_kmh(speed_kmh, grade, tables) >= p[dk.P_START_SPEED_KMH]:
            phase, gear, clutch = AMT_SHIFTING, lower, PRESSED
            state = replace(state, last_shift_s=time_s)
        else:
            phase = AMT_CLOSING
    if phase == AMT_SHIFTING:
        clutch = PRESSED
        if obs[dk.B_SHIFTING] == 0.0 and int(obs[dk.B_GEAR]) == gear:
            phase = AMT_CLOSING
    elif phase == AMT_STANDING:
        clutch = PRESSED
        if pedal > LAUNCH_PEDAL and request.brake < LAUNCH_BRAKE:
            phase = AMT_LAUNCHING
    elif phase in (AMT_LAUNCHING, AMT_CLOSING):
        if standing and pedal <= LAUNCH_PEDAL:
            phase, clutch = AMT_STANDING, PRESSED
            if wanted < 0:
                gear = dk.start_gear(grade, tables)
        else:
            release_s = p[dk.P_CLUTCH_RELEASE_S] if phase == AMT_LAUNCHING else p[dk.P_SHIFT_CLUTCH_RELEASE_S]
            if engine_rpm < stall_rpm or (released and near_idle):
                # pressed while the engine is dragged down (a clutch still locked as it goes down is not
                # engaged again), held open while closing it would drag the released engine down
                clutch = min(clutch + press_step, PRESSED)
            else:
                clutch = max(clutch - period_s / release_s * max(pedal, 0.3), RELEASED)
                if obs[dk.B_CLUTCH_LOCKED] != 0.0 or clutch == RELEASED:
                    phase, clutch = AMT_ENGAGED, RELEASED
            if phase == AMT_CLOSING and wanted < 0 and clutch == PRESSED and not standing:
                best = _gear_for_speed(speed_kmh, grade, tables)  # coasting down with the clutch open
                if best != gear:
                    phase, gear = AMT_SHIFTING, best
                    state = replace(state, last_shift_s=time_s)
    out_pedal = 0.0 if phase == AMT_SHIFTING else pedal
    state = TransmissionState(phase, gear, clutch, state.last_shift_s)
    return state, replace(request, pedal=out_pedal, gear=gear, clutch_pedal=clutch)


def _gear_for_speed(speed_kmh: float, grade_pct: float, tables: dk.DriverTables) -> int:
    """The gear to engage rolling at a speed: the driver model's, holding the speed on the grade."""
    speed = max(speed_kmh, 0.0)
    return dk.gear_for_speed(speed, grade_pct, dk.resistance_n(speed, grade_pct, tables), tables)
