"""The V-6's fixed step, compiled, with each cylinder's stroke boundaries found by the bench's comparator.

Per step h (t[k-1] to t[k]) and per cylinder, `events.blocks.comparator_step` on the cylinder's angle phi
against pi, 2 pi, 3 pi and 4 pi (= 0 of the next cycle) fires with alpha, the crossing's place in the step
(the first source: "the comparison between the reference positions (0, pi, 2 pi, 3 pi) and the crankshaft
positions ... is performed with blocks coming from the RT-Events library").

Compensated (`compensate=True`), each event acts at its instant inside the step:
- the charge integrator (a reset integrator of m_ao) restarts at the intake start and carries what was
  pumped from then to t[k] (`events.blocks.reset_integrator_step`, trapezoidal);
- m_a, the burned fraction and N are latched at the crossing (`events.blocks.latch_step`);
- the crankshaft torque over the step is the exact work of the half-sines over the angle the crank turns
  (theta1 - theta0 = N0 h + a h^2 / 2, a extrapolated from the last two steps) divided by that angle;
- the crank angle wraps at 4 pi by subtracting 4 pi (a compensated self-resetting integrator).
Conventional (`compensate=False`): every event acts at the grid point after it, the torque is sampled at
the step-start angle and held (forward Euler on N), the crank angle resets to 0 at the wrap: the reset walk
of the first source, the crank phase drifting later every cycle.
The manifold, valves, burned fraction, oxygen sensor and the charge integrators are integrated by Heun
(trapezoidal) in both, with N linear over the step.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from server.sim.events.blocks import RISING, comparator_step, latch_step, reset_integrator_step
from server.sim.events.integrators import TRAPEZOIDAL
from server.sim.si_engine import model as md
from server.sim.si_engine import params as pm

WORK_SIZE = 3 * md.X_SIZE  # k1, k2, predicted state


@njit(cache=True, nogil=True)
def plant_step(x, z, modes, u, p, offsets, h: float, compensate: bool, work) -> None:
    """One fixed step of the V-6 in place (x, z, modes), inputs u held."""
    hold = u[md.U_SPEED_HOLD_RAD_S]
    if hold > 0.0:
        x[md.X_SPEED_RAD_S] = hold
        z[md.Z_LAST_ACCEL] = 0.0
        z[md.Z_EARLIER_ACCEL] = 0.0
    theta0 = x[md.X_CRANK_RAD]
    w0 = x[md.X_SPEED_RAD_S]
    j = md.inertia_kg_m2(u, p)
    k1 = work[0:md.X_SIZE]
    k2 = work[md.X_SIZE:2 * md.X_SIZE]
    xp = work[2 * md.X_SIZE:3 * md.X_SIZE]
    if compensate:
        a_pred = 2.0 * z[md.Z_LAST_ACCEL] - z[md.Z_EARLIER_ACCEL]
        swing = w0 * h + 0.5 * a_pred * h * h
        work_j = 0.0
        for i in range(pm.CYLINDERS):
            phi0 = md.cylinder_phase_rad(theta0, offsets[i])
            phi1 = phi0 + swing
            fired, alpha = comparator_step(phi0, phi1, 2.0 * math.pi, RISING)
            if fired:  # ignition inside the step: its torque from the speed at the crossing
                md.apply_boundary(i, md.EXPANSION, 0.0, 0.0, w0 + alpha * a_pred * h, x, z, modes, u)
                modes[md.M_CRANK_EVENTS] -= 1  # counted once, below, with the other boundaries
            if modes[md.M_STROKE_BASE + i] == md.EXPANSION:
                work_j += md.pulse_work_j(phi0, phi1, z[md.Z_TORQUE_BASE + i])
        torque = work_j / swing if swing > 0.0 else md.crank_torque_nm(theta0, modes, z, offsets)
        load = md.load_torque_nm(w0 + 0.5 * a_pred * h, u, p)
        w1 = w0 + h * (torque - load) / j
        theta1 = theta0 + swing
    else:
        torque = md.crank_torque_nm(theta0, modes, z, offsets)
        w1 = w0 + h * (torque - md.load_torque_nm(w0, u, p)) / j
        theta1 = theta0 + 0.5 * h * (w0 + w1)
    if hold > 0.0:
        w1 = hold
        theta1 = theta0 + hold * h
    accel = (w1 - w0) / h
    z[md.Z_EARLIER_ACCEL] = z[md.Z_LAST_ACCEL]
    z[md.Z_LAST_ACCEL] = accel

    # Heun on the smooth states and the charge integrators, N linear from w0 to w1
    md.smooth_derivatives(x, w0, u, z[md.Z_EXHAUST_AFR], p, k1)
    for s in range(md.X_SIZE):
        xp[s] = x[s] + h * k1[s]
    md.smooth_derivatives(xp, w1, u, z[md.Z_EXHAUST_AFR], p, k2)
    f0 = x[md.X_BURNED_FRACTION]
    for s in md.SMOOTH_STATES:
        x[s] = x[s] + 0.5 * h * (k1[s] + k2[s])
    f1 = x[md.X_BURNED_FRACTION]

    for i in range(pm.CYLINDERS):
        phi0 = md.cylinder_phase_rad(theta0, offsets[i])
        phi1 = phi0 + (theta1 - theta0)
        c = md.X_CHARGE_BASE + i
        q0 = x[c]
        reset, alpha0 = comparator_step(phi0, phi1, md.FOUR_PI, RISING)
        x[c] = reset_integrator_step(q0, k1[c], k2[c], h, reset, alpha0, 0.0, TRAPEZOIDAL, compensate)
        if reset:
            md.apply_boundary(i, md.INTAKE, 0.0, 0.0, 0.0, x, z, modes, u)
        for b in (md.COMPRESSION, md.EXPANSION, md.EXHAUST):
            fired, alpha = comparator_step(phi0, phi1, b * math.pi, RISING)
            if not fired:
                continue
            if b == md.EXPANSION and compensate:
                modes[md.M_CRANK_EVENTS] += 1  # applied before the torque, above
                continue
            charge = latch_step(0.0, q0, x[c], True, alpha, compensate)
            burned = latch_step(0.0, f0, f1, True, alpha, compensate)
            speed = latch_step(0.0, w0, w1, True, alpha, compensate)
            md.apply_boundary(i, b, charge, burned, speed, x, z, modes, u)

    if theta1 >= md.FOUR_PI:
        theta1 = theta1 - md.FOUR_PI if compensate else 0.0
    x[md.X_CRANK_RAD] = theta1
    x[md.X_SPEED_RAD_S] = w1
    modes[md.M_STEP] += 1


@njit(cache=True, nogil=True)
def advance(x, z, modes, u, p, offsets, n_steps: int, h: float, compensate: bool, work) -> None:
    """n_steps fixed steps with the inputs held."""
    for _ in range(n_steps):
        plant_step(x, z, modes, u, p, offsets, h, compensate, work)


def new_work() -> np.ndarray:
    """The kernel's scratch, allocated once per run."""
    return np.zeros(WORK_SIZE)
