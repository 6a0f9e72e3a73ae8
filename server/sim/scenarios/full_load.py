"""The engine's full-load curve checked on a dynamometer in the closed loop: at each speed of the curve the
whole loop (plant with the physical turbocharger, sensors, FMR and PLD over CAN) runs with the engine
held at that speed, clutch open; first motored at pedal 0, then at full pedal until the boost has settled.

Per speed: the curve's torque, the settled torque (the crankshaft's mean torque over whole engine cycles
at the end: work over angle), and the build-up time from drag to full load: from the ECU task whose
torque request first reaches full load (the pedal's path through the sensors, their plausibility
checks, the FMR and CAN takes a few tasks before that) to the first instant the cycle-mean torque,
centred on each ECU task, passes 63.2 % of the step from the motored torque to the settled one; beside
the curve's PT1 time constant. `TORQUE_TOLERANCE` and `BUILD_UP_TOLERANCE` say
where they differ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from server.sim.driver.controls import DriverControls
from server.sim.ecu import pld
from server.sim.loop.closed_loop import ClosedLoop
from server.sim.plant import kernel as md
from server.sim.trucks.params import Truck

TORQUE_TOLERANCE = 0.02  # settled torque within 2 % of the curve's
BUILD_UP_TOLERANCE = 0.30  # build-up time within 30 % of the PT1 constant
MOTORED_S = 3.0  # at pedal 0 before the step: the turbo settles at the motored state
SETTLE_S = 12.0  # at full pedal after the step: the boost settles
MEASURE_CYCLES = 10  # engine cycles the settled torque is averaged over
BUILD_UP_SHARE = 1.0 - math.exp(-1.0)


@dataclass(frozen=True)
class FullLoadPoint:
    """One speed of the curve on the dynamometer."""

    speed_rpm: float
    curve_torque_nm: float
    settled_torque_nm: float
    pt1_s: float
    build_up_s: float

    @property
    def torque_error(self) -> float:
        """(settled - curve) / curve; 0 where the curve gives no torque."""
        if self.curve_torque_nm <= 0.0:
            return 0.0
        return (self.settled_torque_nm - self.curve_torque_nm) / self.curve_torque_nm

    @property
    def torque_ok(self) -> bool:
        return abs(self.torque_error) <= TORQUE_TOLERANCE

    @property
    def build_up_ok(self) -> bool:
        """Within tolerance of the PT1 constant (a constant of 0 asks for no more than one ECU task)."""
        if self.curve_torque_nm <= 0.0:
            return True
        if self.pt1_s <= 0.0:
            return self.build_up_s <= 0.02
        return abs(self.build_up_s / self.pt1_s - 1.0) <= BUILD_UP_TOLERANCE

    def as_dict(self) -> dict:
        return {
            "speed_rpm": self.speed_rpm, "curve_torque_nm": self.curve_torque_nm,
            "settled_torque_nm": self.settled_torque_nm, "torque_error": self.torque_error,
            "pt1_s": self.pt1_s, "build_up_s": self.build_up_s, "torque_ok": self.torque_ok,
            "build_up_ok": self.build_up_ok,
        }


def _cycle_mean_torque_nm(time_s: np.ndarray, work_j: np.ndarray, speed_rpm: float) -> np.ndarray:
    """The crankshaft's mean torque over one engine cycle centred on each sample (work over angle);
    NaN where the cycle reaches beyond the samples."""
    cycle_s = 120.0 / speed_rpm
    omega = speed_rpm * math.pi / 30.0
    before = np.interp(time_s - cycle_s / 2.0, time_s, work_j, left=np.nan)
    after = np.interp(time_s + cycle_s / 2.0, time_s, work_j, right=np.nan)
    return (after - before) / (omega * cycle_s)


def dynamometer_point(truck: Truck, speed_rpm: float, curve_torque_nm: float, pt1_s: float) -> FullLoadPoint:
    """The full-pedal step at one speed (see the module docstring)."""
    loop = ClosedLoop(truck)
    loop.reset(engine_speed_rpm=speed_rpm)
    loop.plant.set_input("engine_speed_hold_rpm", speed_rpm)
    task_s = loop.task_steps * loop.step_s
    times, works = [], []
    step_s = math.inf

    def run(seconds: float) -> float:
        """Tasks for `seconds`; the first instant the PLD's request reached full load (or inf)."""
        requested = math.inf
        for _ in range(round(seconds / task_s)):
            loop.advance_task()
            times.append(loop.time_s)
            works.append(loop.plant.x[md.X_ENGINE_WORK_J])
            if requested == math.inf and loop.pld.state_f[pld.P_TORQUE_REQUEST_NM] >= curve_torque_nm:
                requested = loop.time_s - task_s  # the task's quantity acts from its start
        return requested

    loop.set_controls(DriverControls(pedal=0.0))
    run(MOTORED_S)
    loop.set_controls(DriverControls(pedal=1.0))
    step_s = run(SETTLE_S)
    t, work = np.array(times), np.array(works)
    omega = speed_rpm * math.pi / 30.0
    window_s = MEASURE_CYCLES * 120.0 / speed_rpm
    settled = float((work[-1] - np.interp(t[-1] - window_s, t, work)) / (omega * window_s))
    mean = _cycle_mean_torque_nm(t, work, speed_rpm)
    motored = float(np.nanmean(mean[(t > MOTORED_S - 1.0) & (t < MOTORED_S - 0.5)]))
    after = t > step_s
    reached = np.nonzero(after & (mean >= motored + BUILD_UP_SHARE * (settled - motored)))[0]
    build_up = math.inf
    if reached.size:
        k = int(reached[0])
        share = motored + BUILD_UP_SHARE * (settled - motored)
        alpha = (share - mean[k - 1]) / (mean[k] - mean[k - 1]) if mean[k] != mean[k - 1] else 1.0
        build_up = float(t[k - 1] + alpha * (t[k] - t[k - 1]) - step_s)
    return FullLoadPoint(speed_rpm, curve_torque_nm, settled, pt1_s, max(build_up, 0.0))


def full_load_check(truck: Truck) -> list[FullLoadPoint]:
    """Every speed of the engine's full-load curve on the dynamometer."""
    curves = truck.engine.curves
    return [dynamometer_point(truck, n, full, pt1) for n, full, pt1 in
            zip(curves.speed_rpm, curves.full_load_torque_nm, curves.full_load_pt1_s, strict=True)]
