"""The V-6's equations, one definition each, for the fixed-step kernel and the variable-step reference.

Crossley and Cook (1991), as params.py says where the coefficients come from:
- throttle air flow m_ai = f(theta) g(P_m), f a cubic in the throttle angle, g the pressure-ratio function
  (choked, 1, below half the upstream pressure; subsonic above; reversed flow above the upstream pressure);
- manifold pressure by the ideal gas law at constant temperature: dP_m/dt = RT/V_m (m_ai + m_egr - m_ao);
- pumping air flow into the cylinders m_ao = -0.366 + 0.08979 N P_m - 0.0337 N P_m^2 + 0.0001 N^2 P_m;
- torque from the air charge m_a (g, the air pumped over one intake stroke), AFR, spark advance and speed
  (their regression, brake torque: friction is inside its speed terms, the fit was on brake torque);
- J dN/dt = T_engine - T_load.

What the bench adds, with no source beyond standard mean-value practice: six cylinders whose strokes
follow the crank angle, each cylinder's torque delivered over its expansion stroke as a half-sine of the
crank angle whose cycle mean is its share (1/6) of the regression's torque; the regression's m_a is the
cylinder's intake-stroke integral of m_ao (as in C&C, whose 4-cylinder engine has one intake per 180 deg),
the cylinder's own air 2/3 of it (six 180 deg intakes share the flow over 720 deg); the induction-to-power
delay is then the 180 deg from intake end to ignition, as in C&C. An EGR valve feeding exhaust gas into
the manifold (its flow by the same pressure-ratio function from the exhaust back pressure), the manifold's
burned-gas fraction F, which dilutes the fresh air of the charge; first-order throttle and EGR valves; the
oxygen sensor's first-order lag on the exhaust AFR; a dynamometer (set torque plus a fan law) and a simple
vehicle (one gear, clutch locked: its mass reflected on the crankshaft, rolling and air drag); the
dynamometer in speed mode holds N (for the physics checks at a given speed).
"""

from __future__ import annotations

import math

from numba import njit

from server.sim.si_engine import params as pm

FOUR_PI = 4.0 * math.pi
PULSE_GAIN = math.pi / 3.0  # half-sine amplitude per Nm of cycle-mean torque: a pi-long half-sine in 4 pi
FRESH_SHARE = 4.0 / pm.CYLINDERS  # a cylinder's share of its intake stroke's pumped flow: 2/3
RPM_PER_RAD_S = 30.0 / math.pi

# --- continuous state x (the reference's y has the same layout) -----------------------------------
X_CRANK_RAD = 0  # theta in [0, 4 pi)
X_SPEED_RAD_S = 1  # N
X_MANIFOLD_BAR = 2  # P_m
X_THROTTLE_DEG = 3  # throttle valve angle, after its first-order lag
X_EGR_POSITION = 4  # EGR valve 0 .. 1
X_BURNED_FRACTION = 5  # manifold burned-gas fraction F
X_O2_AFR = 6  # exhaust AFR as the oxygen sensor's element sees it (first-order lag)
X_CHARGE_BASE = 7  # + cylinder: reset integrator of m_ao, g (reset at intake start)
X_SIZE = X_CHARGE_BASE + pm.CYLINDERS
SMOOTH_STATES = (X_MANIFOLD_BAR, X_THROTTLE_DEG, X_EGR_POSITION, X_BURNED_FRACTION, X_O2_AFR)

# --- latched values z ------------------------------------------------------------------------------
Z_AIR_CHARGE_BASE = 0  # + cylinder: m_a latched at intake end, g
Z_AFR_BASE = 6  # + cylinder: its AFR, fresh air over fuel, latched at intake end
Z_TORQUE_BASE = 12  # + cylinder: regression torque at its ignition, Nm (engine-equivalent cycle mean)
Z_SPARK_BASE = 18  # + cylinder: spark advance latched at ignition, deg BTDC
Z_EXHAUST_AFR = 24  # AFR of the cylinder whose exhaust stroke began last
Z_LAST_ACCEL = 25  # mean engine acceleration of the last step, rad/s^2
Z_EARLIER_ACCEL = 26
Z_SIZE = 27

# --- discrete modes --------------------------------------------------------------------------------
M_STEP = 0
M_CRANK_EVENTS = 1  # stroke boundaries passed (all cylinders)
M_STROKE_BASE = 2  # + cylinder: 0 intake, 1 compression, 2 expansion, 3 exhaust
M_SIZE = M_STROKE_BASE + pm.CYLINDERS

# --- inputs u (from the ECU's actuators and the test: held between ECU tasks) -----------------------
U_THROTTLE_CMD_DEG = 0
U_FUEL_G = 1  # fuel per cylinder per cycle, g
U_SPARK_DEG = 2
U_EGR_CMD = 3
U_DYNO_NM = 4  # dynamometer set torque
U_VEHICLE = 5  # 1: the simple vehicle is coupled
U_O2_TAU_FACTOR = 6  # 1 healthy; > 1 the slow-sensor fault
U_SPEED_HOLD_RAD_S = 7  # > 0: the dynamometer holds the engine at this speed (speed mode); 0: torque mode
U_SIZE = 8

INTAKE, COMPRESSION, EXPANSION, EXHAUST = 0, 1, 2, 3


@njit(cache=True, nogil=True)
def pressure_ratio(p_bar: float, upstream_bar: float) -> float:
    """Crossley & Cook's g(P): 1 choked (P <= Pu/2), subsonic up to Pu, reversed flow up to 2 Pu, then -1."""
    if p_bar <= 0.5 * upstream_bar:
        return 1.0
    if p_bar <= upstream_bar:
        return 2.0 / upstream_bar * math.sqrt(max(p_bar * upstream_bar - p_bar * p_bar, 0.0))
    if p_bar <= 2.0 * upstream_bar:
        return -2.0 / p_bar * math.sqrt(max(p_bar * upstream_bar - upstream_bar * upstream_bar, 0.0))
    return -1.0


@njit(cache=True, nogil=True)
def throttle_flow_g_s(throttle_deg: float, p_bar: float, p) -> float:
    """m_ai = f(theta) g(P_m), f = 2.821 - 0.05231 theta + 0.10299 theta^2 - 0.00063 theta^3 (C&C)."""
    th = min(max(throttle_deg, 0.0), p[pm.P_THROTTLE_MAX_DEG])
    f = 2.821 - 0.05231 * th + 0.10299 * th * th - 0.00063 * th * th * th
    return f * pressure_ratio(p_bar, p[pm.P_AMBIENT_BAR])


@njit(cache=True, nogil=True)
def pumping_flow_g_s(speed_rad_s: float, p_bar: float) -> float:
    """m_ao = -0.366 + 0.08979 N P - 0.0337 N P^2 + 0.0001 N^2 P (C&C), not below 0."""
    n = speed_rad_s
    flow = -0.366 + 0.08979 * n * p_bar - 0.0337 * n * p_bar * p_bar + 0.0001 * n * n * p_bar
    return max(flow, 0.0)


@njit(cache=True, nogil=True)
def egr_flow_g_s(position: float, p_bar: float, p) -> float:
    """EGR valve flow from the exhaust back pressure by the same pressure-ratio function (bench)."""
    opening = min(max(position, 0.0), 1.0)
    return p[pm.P_EGR_FLOW_MAX_G_S] * opening * pressure_ratio(p_bar, p[pm.P_EXHAUST_BAR])


@njit(cache=True, nogil=True)
def torque_regression_nm(air_g: float, afr: float, spark_deg: float, speed_rad_s: float) -> float:
    """C&C's brake torque: -181.3 + 379.36 m + 21.91 AFR - 0.85 AFR^2 + 0.26 s - 0.0028 s^2 + 0.027 N
    - 0.000107 N^2 + 0.00048 N s + 2.55 s m - 0.05 s^2 m (AFR clamped to params.AFR_RANGE)."""
    a = min(max(afr, 10.0), 20.0)
    s = spark_deg
    n = speed_rad_s
    m = air_g
    return (-181.3 + 379.36 * m + 21.91 * a - 0.85 * a * a + 0.26 * s - 0.0028 * s * s + 0.027 * n
            - 0.000107 * n * n + 0.00048 * n * s + 2.55 * s * m - 0.05 * s * s * m)


@njit(cache=True, nogil=True)
def mbt_spark_deg(air_g: float, speed_rad_s: float) -> float:
    """The spark advance where the regression's torque peaks (dT/ds = 0), for the ECU's spark map."""
    return (0.26 + 0.00048 * speed_rad_s + 2.55 * air_g) / (0.0056 + 0.1 * air_g)


@njit(cache=True, nogil=True)
def vehicle_speed_m_s(speed_rad_s: float, u, p) -> float:
    """The simple vehicle's speed, or 0 when it is not coupled."""
    if u[U_VEHICLE] < 0.5:
        return 0.0
    return speed_rad_s * p[pm.P_WHEEL_RADIUS_M] / p[pm.P_OVERALL_RATIO]


@njit(cache=True, nogil=True)
def load_torque_nm(speed_rad_s: float, u, p) -> float:
    """Dynamometer set torque plus its fan law, plus the vehicle's road load at the crankshaft."""
    load = u[U_DYNO_NM] + p[pm.P_DYNO_FAN_NM_S2] * speed_rad_s * abs(speed_rad_s)
    if u[U_VEHICLE] >= 0.5:
        v = vehicle_speed_m_s(speed_rad_s, u, p)
        force = (p[pm.P_VEHICLE_MASS_KG] * 9.81 * p[pm.P_ROLLING_COEFF]
                 + 0.5 * p[pm.P_AIR_DENSITY_KG_M3] * p[pm.P_DRAG_AREA_M2] * v * abs(v))
        load += force * p[pm.P_WHEEL_RADIUS_M] / p[pm.P_OVERALL_RATIO]
    return load


@njit(cache=True, nogil=True)
def inertia_kg_m2(u, p) -> float:
    """Engine and dynamometer rotor inertia, plus the vehicle's mass reflected when it is coupled."""
    j = p[pm.P_INERTIA_KG_M2] + p[pm.P_DYNO_INERTIA_KG_M2]
    if u[U_VEHICLE] >= 0.5:
        r = p[pm.P_WHEEL_RADIUS_M] / p[pm.P_OVERALL_RATIO]
        j += p[pm.P_VEHICLE_MASS_KG] * r * r
    return j


@njit(cache=True, nogil=True)
def smooth_derivatives(x, speed_rad_s: float, u, exhaust_afr: float, p, dx) -> None:
    """d/dt of the manifold, valves, burned fraction, O2 sensor and the charge integrators (all m_ao)."""
    pm_bar = x[X_MANIFOLD_BAR]
    m_ai = throttle_flow_g_s(x[X_THROTTLE_DEG], pm_bar, p)
    m_egr = egr_flow_g_s(x[X_EGR_POSITION], pm_bar, p)
    m_ao = pumping_flow_g_s(speed_rad_s, pm_bar)
    gain = p[pm.P_MANIFOLD_GAIN]
    dx[X_MANIFOLD_BAR] = gain * (m_ai + m_egr - m_ao)
    cmd = min(max(u[U_THROTTLE_CMD_DEG], 0.0), p[pm.P_THROTTLE_MAX_DEG])
    dx[X_THROTTLE_DEG] = (cmd - x[X_THROTTLE_DEG]) / p[pm.P_THROTTLE_TAU_S]
    dx[X_EGR_POSITION] = (min(max(u[U_EGR_CMD], 0.0), 1.0) - x[X_EGR_POSITION]) / p[pm.P_EGR_TAU_S]
    manifold_mass_g = max(pm_bar, 1e-3) / gain
    f = x[X_BURNED_FRACTION]
    dx[X_BURNED_FRACTION] = (max(m_egr, 0.0) * (1.0 - f) - f * max(m_ai, 0.0)) / manifold_mass_g
    dx[X_O2_AFR] = (exhaust_afr - x[X_O2_AFR]) / (p[pm.P_O2_TAU_S] * u[U_O2_TAU_FACTOR])
    for i in range(pm.CYLINDERS):
        dx[X_CHARGE_BASE + i] = m_ao


@njit(cache=True, nogil=True)
def cylinder_phase_rad(crank_rad: float, offset_rad: float) -> float:
    """The cylinder's own angle in its 720 deg cycle, [0, 4 pi), 0 at its intake start."""
    phi = crank_rad - offset_rad
    phi -= FOUR_PI * math.floor(phi / FOUR_PI)
    return phi


@njit(cache=True, nogil=True)
def cylinder_torque_nm(phi: float, stroke: int, torque_nm: float) -> float:
    """Instantaneous torque of a cylinder: the half-sine over its expansion stroke, else none."""
    if stroke != EXPANSION:
        return 0.0
    return PULSE_GAIN * torque_nm * math.sin(phi - 2.0 * math.pi)


@njit(cache=True, nogil=True)
def pulse_work_j(phi0: float, phi1: float, torque_nm: float) -> float:
    """Work of a cylinder's half-sine over the crank swing [phi0, phi1] (exact, for the compensated step)."""
    a = max(phi0, 2.0 * math.pi)
    b = min(phi1, 3.0 * math.pi)
    if b <= a:
        return 0.0
    return PULSE_GAIN * torque_nm * (math.cos(a - 2.0 * math.pi) - math.cos(b - 2.0 * math.pi))


@njit(cache=True, nogil=True)
def crank_torque_nm(crank_rad: float, modes, z, offsets) -> float:
    """Instantaneous crankshaft torque: the sum over the cylinders at this crank angle."""
    total = 0.0
    for i in range(pm.CYLINDERS):
        phi = cylinder_phase_rad(crank_rad, offsets[i])
        total += cylinder_torque_nm(phi, modes[M_STROKE_BASE + i], z[Z_TORQUE_BASE + i])
    return total


@njit(cache=True, nogil=True)
def mean_torque_nm(z) -> float:
    """Cycle-mean torque: the mean of the six cylinders' regression torques at their last ignition."""
    total = 0.0
    for i in range(pm.CYLINDERS):
        total += z[Z_TORQUE_BASE + i]
    return total / pm.CYLINDERS


@njit(cache=True, nogil=True)
def apply_boundary(cylinder: int, boundary: int, charge_g: float, burned_fraction: float, speed_rad_s: float,
                   x, z, modes, u) -> None:
    """What a cylinder's stroke boundary does, at the values the caller found at its instant.

    0 (intake start): the stroke becomes intake (the caller resets the charge integrator). 1 (intake end):
    m_a latched, the cylinder's AFR = fresh air (2/3 m_a (1 - F)) over the injected fuel. 2 (ignition):
    the regression's torque from m_a, AFR, the spark and N, delivered over the expansion stroke. 3
    (exhaust start): this cylinder's AFR is the exhaust's.
    """
    modes[M_STROKE_BASE + cylinder] = boundary
    modes[M_CRANK_EVENTS] += 1
    if boundary == COMPRESSION:
        z[Z_AIR_CHARGE_BASE + cylinder] = charge_g
        fresh = FRESH_SHARE * charge_g * (1.0 - burned_fraction)
        z[Z_AFR_BASE + cylinder] = fresh / max(u[U_FUEL_G], 1e-6)
    elif boundary == EXPANSION:
        spark = u[U_SPARK_DEG]
        z[Z_SPARK_BASE + cylinder] = spark
        z[Z_TORQUE_BASE + cylinder] = torque_regression_nm(z[Z_AIR_CHARGE_BASE + cylinder],
                                                           z[Z_AFR_BASE + cylinder], spark, speed_rad_s)
    elif boundary == EXHAUST:
        z[Z_EXHAUST_AFR] = z[Z_AFR_BASE + cylinder]
