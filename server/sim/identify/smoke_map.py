"""The PLD's smoke map calibrated against the engine's turbocharger, so the engine delivers its full-load
curve the way VECTO's curve is measured (at steady state) and builds it up as its PT1 column says.

Per speed of the full-load curve the smoke limit's minimum air/fuel ratio is chosen, as an engine
calibrator would:
- at most the air/fuel ratio the settled full-load boost gives at the curve's full-load quantity, less a
  margin (`SETTLED_MARGIN`), so that with the boost settled at full pedal the full-load limit, not the
  smoke limit, decides: the settled torque is the curve's;
- as rich as needed, down to `AIR_FUEL_RATIO_FLOOR`, for the build-up from drag to full load at that
  speed to reach 63.2 % of the step within `BUILD_UP_ALLOWANCE` of the curve's PT1 time constant, with
  the PLD's transient full-load limit (a PT1 of that time constant) acting too; where the turbo lag alone
  is quicker than that, the leanest ratio the first rule allows (the smoke limit then still acts while
  the boost builds).

The build-up is simulated on a dynamometer at constant speed: the PLD's 10 ms task (smoke and transient
limits on the sampled boost, `pld.smoke_limit_quantity_mg` and `pld.transient_full_load_nm`) and the
mean-value turbocharger (`plant.turbo`) integrated in between. `smoke_map(engine)` is computed once per
engine in a process; the closed loop hands its curve to the PLD.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from server.sim.ecu import pld
from server.sim.plant import turbo as tb
from server.sim.trucks.params import Engine

CHARGE_AIR_TEMPERATURE_DEGC = 47.0  # after the charge-air cooler, as the closed loop's sensor reads it
SETTLED_MARGIN = 0.03  # the smoke limit at the settled full-load boost lies this much above full load
AIR_FUEL_RATIO_FLOOR = 15.0  # richest smoke limit the calibration allows (lambda about 1.03)
BUILD_UP_ALLOWANCE = 1.05  # the build-up may take this much longer than the PT1 constant
BUILD_UP_SHARE = 1.0 - math.exp(-1.0)  # a first-order lag reaches 63.2 % of its step at its time constant
TASK_S = 0.01  # the PLD's task period
SUBSTEPS = 5  # turbo integration steps per task
HORIZON_S = 8.0
BISECTIONS = 20


@dataclass(frozen=True)
class SmokeMap:
    """The calibrated smoke limit over the full-load curve's speeds, with what the calibration found."""

    speed_rpm: np.ndarray
    air_fuel_ratio: np.ndarray  # the smoke limit's minimum air/fuel ratio at each speed
    settled_air_fuel_ratio: np.ndarray  # at the settled full-load boost and the curve's full-load quantity
    build_up_s: np.ndarray  # the simulated build-up time (to 63.2 %) with this map
    pt1_s: np.ndarray  # the curve's PT1 time constants


@njit(cache=True, nogil=True)
def build_up_time_s(turbo_state: np.ndarray, speed_rpm: float, drag_nm: float, full_nm: float,
                    nm_per_mg: float, air_mg_per_bar: float, air_fuel_ratio: float, pt1_s: float,
                    params: np.ndarray, work: np.ndarray, history: np.ndarray) -> float:
    """A full-load request from drag at constant speed: the time the PLD's quantity first reaches 63.2 %
    of the full-load quantity (interpolated between tasks; infinite if not within `HORIZON_S`). Each
    task the PLD decides a quantity (smoke and transient limits on the sampled boost); each cylinder
    takes it at its crank event, so what the turbine sees is the mean of the PLD's quantities over the
    last engine cycle (`history` holds one cycle of tasks, at least one). `turbo_state` starts at the
    motored engine's equilibrium. The torque map is linear in the quantity (torque = drag + nm_per_mg *
    q), as `pld.torque_map_from_efficiency` makes it."""
    q_full = (full_nm - drag_nm) / nm_per_mg
    previous_nm = drag_nm
    history[:] = 0.0
    cycle_tasks = history.shape[0]
    burnt_sum = 0.0
    before = 0.0
    for k in range(round(HORIZON_S / TASK_S)):
        q_smoke = air_mg_per_bar * turbo_state[tb.P2] * 1e-5 / air_fuel_ratio
        transient_nm = pld.transient_full_load_nm(full_nm, previous_nm, pt1_s, TASK_S)
        q = max(min(q_full, q_smoke, (transient_nm - drag_nm) / nm_per_mg), 0.0)
        previous_nm = drag_nm + nm_per_mg * q
        burnt_sum += q - history[k % cycle_tasks]
        history[k % cycle_tasks] = q
        burnt = burnt_sum / cycle_tasks
        fraction = q / q_full
        if fraction >= BUILD_UP_SHARE:
            return 0.0 if k == 0 else (k - 1 + (BUILD_UP_SHARE - before) / (fraction - before)) * TASK_S
        before = fraction
        for _ in range(SUBSTEPS):
            tb.turbo_step_rk4(turbo_state, burnt, speed_rpm, TASK_S / SUBSTEPS, params, work)
    return math.inf


@functools.lru_cache(maxsize=8)
def smoke_map(engine: Engine) -> SmokeMap:
    """The smoke limit's air/fuel ratio over the engine's full-load speeds (see the module docstring)."""
    params = pld.pld_params_for_engine(engine)
    turbo = tb.turbo_params_for(engine)
    turbo_array = turbo.compile()
    work = tb.new_work()
    curves = engine.curves
    heating_j_per_mg = 1e-6 * engine.fuel_lower_heating_value_j_kg
    nm_per_mg = engine.cylinders * engine.indicated_efficiency * heating_j_per_mg / (4.0 * math.pi)
    air_mg_per_bar = pld.smoke_limit_quantity_mg(  # the trapped air per stroke at 1 bar, mg
        1.0, CHARGE_AIR_TEMPERATURE_DEGC, params.cylinder_displacement_m3, params.volumetric_efficiency, 1.0)
    lo_rpm, hi_rpm = tb.SPEED_RANGE_RPM
    ratios, settled, times = [], [], []
    for speed, full, drag, pt1 in zip(curves.speed_rpm, curves.full_load_torque_nm, curves.drag_torque_nm,
                                      curves.full_load_pt1_s, strict=True):
        n = min(max(speed, lo_rpm), hi_rpm)
        q_full = max((full - drag) / nm_per_mg, 0.0)
        lo_q, hi_q = tb.QUANTITY_RANGE_MG
        boost_bar = tb.steady_state(turbo, min(max(q_full, lo_q), hi_q), n)[tb.P2] * 1e-5
        settled_ratio = air_mg_per_bar * boost_bar / q_full if q_full > 0.0 else 40.0
        lean = min(max(settled_ratio * (1.0 - SETTLED_MARGIN), AIR_FUEL_RATIO_FLOOR), 40.0)
        motored = tb.steady_state(turbo, 0.0, n)
        history = np.zeros(max(round(120.0 / n / TASK_S), 1))

        def time_with(ratio: float, motored=motored, n=n, full=full, drag=drag, pt1=pt1,
                      history=history) -> float:
            if full <= drag:
                return 0.0
            return build_up_time_s(motored.copy(), n, drag, full, nm_per_mg, air_mg_per_bar, ratio, pt1,
                                   turbo_array, work, history)

        target_s = pt1 * BUILD_UP_ALLOWANCE
        ratio = lean
        if time_with(lean) > target_s and time_with(AIR_FUEL_RATIO_FLOOR) < target_s:
            rich = AIR_FUEL_RATIO_FLOOR  # fast enough; `lean` too slow: bisect between them
            for _ in range(BISECTIONS):
                middle = 0.5 * (rich + lean)
                if time_with(middle) > target_s:
                    lean = middle
                else:
                    rich = middle
            ratio = rich
        elif time_with(lean) > target_s:
            ratio = AIR_FUEL_RATIO_FLOOR
        ratios.append(ratio)
        settled.append(settled_ratio)
        times.append(time_with(ratio))
    return SmokeMap(np.asarray(curves.speed_rpm, dtype=float), np.array(ratios), np.array(settled),
                    np.array(times), np.asarray(curves.full_load_pt1_s, dtype=float))
