"""The V-6's variable-step reference: the same equations (model.py) integrated by scipy's solve_ivp
(DOP853, tight tolerances) between the exact instants of the stroke boundaries, found by a terminal event
function on the crank angle, with the same ECU, sensors and test inputs at the exact task instants.

Every cylinder's boundaries (its angle through 0, pi, 2 pi, 3 pi) fall on multiples of pi/3 of the crank
angle (six cylinders 120 deg apart), so one event function, the crank angle against the next multiple of
pi/3, finds them all; at each, `model.apply_boundary` acts with the state at the event (a charge
integrator restarts from zero exactly) and the integration restarts from there. The crank angle wraps at
4 pi exactly. This is the yardstick the first source measures its fixed-step runs against ("a
variable-step, Simulink simulation of the engine model ... considered the yardstick, or reference").
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.integrate import solve_ivp

from server.errors import UserInputError
from server.sim.si_engine import ecu as ec
from server.sim.si_engine import loop as lp
from server.sim.si_engine import model as md
from server.sim.si_engine import params as pm
from server.sim.si_engine import sensors as sn

DEFAULT_RTOL = 1e-9
RTOL_RANGE = (1e-12, 1e-5)
BOUNDARY_RAD = math.pi / 3.0
ATOL = np.array([1e-9, 1e-8, 1e-10, 1e-9, 1e-10, 1e-10, 1e-9] + [1e-12] * pm.CYLINDERS)


@njit(cache=True, nogil=True)
def reference_rhs(y, z, modes, u, p, offsets):
    """dy/dt: the crank angle and speed from the instantaneous crankshaft torque, the smooth states."""
    dy = np.zeros(md.X_SIZE)
    md.smooth_derivatives(y, y[md.X_SPEED_RAD_S], u, z[md.Z_EXHAUST_AFR], p, dy)
    w = y[md.X_SPEED_RAD_S]
    dy[md.X_CRANK_RAD] = w
    torque = md.crank_torque_nm(y[md.X_CRANK_RAD], modes, z, offsets)
    if u[md.U_SPEED_HOLD_RAD_S] > 0.0:
        dy[md.X_SPEED_RAD_S] = 0.0
    else:
        dy[md.X_SPEED_RAD_S] = (torque - md.load_torque_nm(w, u, p)) / md.inertia_kg_m2(u, p)
    return dy


@njit(cache=True, nogil=True)
def apply_crank_boundary(multiple: int, y, z, modes, u) -> None:
    """The boundaries of every cylinder at crank angle multiple * pi/3 (cylinder i at 120 i deg)."""
    for i in range(pm.CYLINDERS):
        d = multiple - 2 * i
        if d % 3 != 0:
            continue
        boundary = (d // 3) % 4
        c = md.X_CHARGE_BASE + i
        if boundary == md.INTAKE:
            y[c] = 0.0
        md.apply_boundary(i, boundary, y[c], y[md.X_BURNED_FRACTION], y[md.X_SPEED_RAD_S], y, z, modes, u)


@dataclass(frozen=True)
class ReferenceRun(lp.TaskRows):
    """The reference's rows and what it cost."""

    rtol: float
    rhs_calls: int
    segments: int
    success: bool
    message: str


def check_rtol(rtol: float) -> float:
    lo, hi = RTOL_RANGE
    if not (lo <= rtol <= hi):
        raise UserInputError(f"rtol must be within [{lo:g}, {hi:g}], got {rtol:g}")
    return float(rtol)


def run_reference(inputs: lp.TestInputs, rtol: float = DEFAULT_RTOL, seed: int = 0) -> ReferenceRun:
    """The whole test at variable step, the ECU at its exact instants."""
    rtol = check_rtol(rtol)
    state = lp.initial_state(seed)
    p = pm.parameter_array()
    offsets = pm.cylinder_offsets_rad()
    table = ec.spark_map()
    readings = np.zeros(sn.S_SIZE)
    rows = np.empty((inputs.tasks + 1, lp.N_SIGNALS))
    rows[0] = lp.initial_row(state)
    y = state.x.copy()
    z, modes, u, e, rng = state.z, state.modes, state.u, state.e, state.rng
    calls = 0
    segments = 0
    success, message = True, "ok"
    start = time.perf_counter()

    def fun(_t, yy):
        return reference_rhs(yy, z, modes, u, p, offsets)

    for k in range(inputs.tasks):
        t = k * ec.TASK_S
        t_end = (k + 1) * ec.TASK_S
        lp.apply_test_inputs(u, inputs.dyno_nm[k], inputs.vehicle[k], int(inputs.faults[k]))
        lp.ecu_step(y, u, e, rng, p, inputs.pedal[k], int(inputs.faults[k]), table, ec.SPARK_SPEEDS_RPM,
                    ec.SPARK_CHARGES_G, readings)
        while t < t_end:
            multiple = int(math.floor(y[md.X_CRANK_RAD] / BOUNDARY_RAD + 1e-9)) + 1
            target = multiple * BOUNDARY_RAD

            def crossing(_t, yy, target=target):
                return yy[md.X_CRANK_RAD] - target

            crossing.terminal = True
            crossing.direction = 1.0
            sol = solve_ivp(fun, (t, t_end), y, method="DOP853", rtol=rtol, atol=ATOL, events=crossing)
            calls += sol.nfev
            segments += 1
            if sol.status == -1:
                success, message = False, f"solve_ivp failed at t = {t:.6f} s: {sol.message}"
                break
            if sol.status == 1:
                t = float(sol.t_events[0][0])
                y = sol.y_events[0][0].copy()
                y[md.X_CRANK_RAD] = target
                apply_crank_boundary(multiple % 12, y, z, modes, u)
                if multiple >= 12:
                    y[md.X_CRANK_RAD] = 0.0
            else:
                y = sol.y[:, -1].copy()
                t = t_end
        if not success:
            rows = rows[:k + 1]
            break
        modes[md.M_STEP] = k + 1
        lp.record_row(t_end, y, z, modes, u, e, p, offsets, rows[k + 1])
    wall = time.perf_counter() - start
    return ReferenceRun(data=rows, wall_time_s=wall, rtol=rtol, rhs_calls=calls, segments=segments,
                        success=success, message=message)
