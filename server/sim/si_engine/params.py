"""The V-6's parameters: Crossley and Cook's coefficients, the V-6 layout and what the bench adds, as one
flat float64 array for the kernels (indices P_*).

Sources. The throttle, pressure-ratio, manifold, pumping and torque coefficients are Crossley and Cook,
"A nonlinear engine modelling for drivetrain system development", IEE Control 91 / SAE 910258 (1991), as
MathWorks reproduces them in its Simulink example "Modeling Engine Timing Using Triggered Subsystems"
(sldemo_engine), and as the Modelica Standard Library's Modelica.Clocked.Examples.Systems.Utilities.
ComponentsThrottleControl (ThrottleBody, IntakeManifold, TorqueGeneration) reproduces them; the values
here were checked against that library's text, not against the 1991 paper itself (the library notes that
the paper prints the throttle cubic's coefficient as 0.0063 where the reproductions use 0.00063).
Units are theirs: pressure in bar, air flow in g/s, engine speed N in rad/s, throttle and spark in
degrees, torque in Nm; the inertia 0.14 kg m^2 is sldemo_engine's.

The bench's own values (no source; said where used): the throttle valve's and EGR valve's first-order time
constants, the EGR valve's flow and the exhaust back pressure, the oxygen sensor's time constant, the
dynamometer's fan-law coefficient and rotor inertia, and the simple vehicle.
"""

from __future__ import annotations

import math

import numpy as np

CYLINDERS = 6
FIRING_INTERVAL_RAD = 4.0 * math.pi / CYLINDERS  # 120 deg: even-firing V-6
STOICHIOMETRIC_AFR = 14.64  # the torque regression's and the ECU's stoichiometry (gasoline)

# --- indices into the parameter array -----------------------------------------------------------
P_INERTIA_KG_M2 = 0  # J, Crossley & Cook (sldemo_engine: 0.14)
P_MANIFOLD_GAIN = 1  # RT/V_m, bar per g, Crossley & Cook (0.41328)
P_AMBIENT_BAR = 2  # upstream of the throttle (1 bar)
P_THROTTLE_TAU_S = 3  # throttle valve's first-order lag (bench: 0.05 s, an electronic throttle body)
P_THROTTLE_MAX_DEG = 4  # the throttle polynomial's range used (bench: 0 .. 25 deg; see model.throttle_flow)
P_EGR_TAU_S = 5  # EGR valve's first-order lag (bench: 0.1 s)
P_EGR_FLOW_MAX_G_S = 6  # EGR valve's choked flow fully open (bench: 4 g/s)
P_EXHAUST_BAR = 7  # exhaust back pressure upstream of the EGR valve (bench: 1.1 bar)
P_O2_TAU_S = 8  # heated EGO sensor's first-order lag (bench: 0.1 s; the slow-sensor fault multiplies it)
P_DYNO_FAN_NM_S2 = 9  # dynamometer's speed-squared absorption, Nm per (rad/s)^2 (bench: 3e-4)
P_VEHICLE_MASS_KG = 10  # simple vehicle (bench: 1500 kg)
P_WHEEL_RADIUS_M = 11  # (bench: 0.3 m)
P_OVERALL_RATIO = 12  # engine to wheel, one gear, clutch locked (bench: 10)
P_ROLLING_COEFF = 13  # (bench: 0.012)
P_DRAG_AREA_M2 = 14  # c_d A (bench: 0.7 m^2)
P_AIR_DENSITY_KG_M3 = 15  # (1.2)
P_DYNO_INERTIA_KG_M2 = 16  # the dynamometer's rotor, always coupled (bench: 0.3 kg m^2)
P_SIZE = 17

# Crossley & Cook's polynomials (coefficient tuples, lowest order first where a polynomial in one variable)
THROTTLE_POLY = (2.821, -0.05231, 0.10299, -0.00063)  # f(theta), g/s, theta in deg
PUMPING = (-0.366, 0.08979, -0.0337, 0.0001)  # m_ao = c0 + c1 N P + c2 N P^2 + c3 N^2 P, g/s
# T = t0 + t1 m + t2 AFR + t3 AFR^2 + t4 s + t5 s^2 + t6 N + t7 N^2 + t8 N s + t9 s m + t10 s^2 m
TORQUE = (-181.3, 379.36, 21.91, -0.85, 0.26, -0.0028, 0.027, -0.000107, 0.00048, 2.55, -0.05)
AFR_RANGE = (10.0, 20.0)  # the torque regression is evaluated with the AFR clamped to this (bench)


def parameter_array() -> np.ndarray:
    """The P_* array of the bench's V-6."""
    p = np.zeros(P_SIZE)
    p[P_INERTIA_KG_M2] = 0.14
    p[P_MANIFOLD_GAIN] = 0.41328
    p[P_AMBIENT_BAR] = 1.0
    p[P_THROTTLE_TAU_S] = 0.05
    p[P_THROTTLE_MAX_DEG] = 25.0
    p[P_EGR_TAU_S] = 0.1
    p[P_EGR_FLOW_MAX_G_S] = 4.0
    p[P_EXHAUST_BAR] = 1.1
    p[P_O2_TAU_S] = 0.1
    p[P_DYNO_FAN_NM_S2] = 3.0e-4
    p[P_VEHICLE_MASS_KG] = 1500.0
    p[P_WHEEL_RADIUS_M] = 0.3
    p[P_OVERALL_RATIO] = 10.0
    p[P_ROLLING_COEFF] = 0.012
    p[P_DRAG_AREA_M2] = 0.7
    p[P_AIR_DENSITY_KG_M3] = 1.2
    p[P_DYNO_INERTIA_KG_M2] = 0.3
    return p


def cylinder_offsets_rad() -> np.ndarray:
    """Each cylinder's crank angle at the start of its intake stroke, in firing order (120 deg apart)."""
    return np.arange(CYLINDERS) * FIRING_INTERVAL_RAD
